"""Make the shipped spherical-MAE checkpoint, wof_teach/checkpoints/mae_teach.pt, from phantoms.

Generates heart phantoms (cached in --cache, reused when present), pretrains the `teach` config on
rays from their pericardium landmarks (pretrain.TEACH: batches of 8 augmented views, 256 samples x
0.5 mm per ray, icosphere level 3 = 642 rays, 95% hidden; one cosine cycle over --steps), then
scores masked-ray reconstruction on held-out phantoms of the same styles beside two baselines and
prints it all. The defaults make the shipped checkpoint: 8 phantoms of each of data_synth's two
styles (fatty, lean), each on its own grid (the lean style's anisotropic voxels), 8000 steps on 2
torch threads; `--styles fatty --spacing-mm 1.5` gives the one-style isotropic checkpoint that was
shipped before (results/one_shot_*'s @mae_fatty rows).

Level 3, not the paper's 4: on one free core of this 2-core machine a level-4 step (2562 rays,
batch 8) took 1.6 s against 0.22 s at level 3, and after 100 level-4 steps the model had only
learned the mean ray; the minutes the script may take buy ~7x more level-3 steps. The harmonic
positions are continuous, so the encoder embeds level-4 rays all the same. With another process
on the second core, pass `--threads 1`: casting 8 views then took 0.07 s on 1 thread against 0.63
s on 2. Anyone can rerun it:

    .venv/bin/python tools/make_mae_checkpoint.py      # about 80 minutes on 2 free CPU cores (75 pretraining)
    .venv/bin/python tools/make_mae_checkpoint.py --steps 20 --out /tmp/try.pt   # a quick look
    # earlier checkpoints, still named in results/one_shot_*: @mae_fatty rows (the one shipped
    # until the 8000-step one, 13 min here; held-out MSE 0.458 x the mean ray's on fatty phantoms)
    # and @mae_both rows (35 min here; 0.501 x):
    .venv/bin/python tools/make_mae_checkpoint.py --styles fatty --spacing-mm 1.5 --steps 3000 \
        --threads 1 --out mae_fatty.pt
    .venv/bin/python tools/make_mae_checkpoint.py --steps 4000 --out mae_both.pt

The checkpoint keeps the weights only (no optimiser state, so it stays small and cannot be
resumed), plus the mean training ray (the mean-ray baseline), the phantom seeds it was made
from and the scores printed here.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from data_synth import styles
from data_synth.cohort import subject_seeds
from one_shot_folds import phantom_folders as style_folders
from wof_teach import mae, pretrain

OUT = Path(__file__).resolve().parents[1] / "wof_teach" / "checkpoints" / "mae_teach.pt"
TRAIN_COHORT_SEED = 7          # issue 7; subject_seeds(7, n) are the training phantoms
HELDOUT_COHORT_SEED = 7007     # held-out phantoms; tests/test_pretrain.py uses the same stream
KIND = "heart"
MEAN_RAY_VIEWS = 256           # augmented training views averaged for the mean-ray baseline
HELDOUT_VIEWS_PER_SUBJECT = 4
EVAL_SEED = 1
SHIPPED_STYLES = ("fatty", "lean")   # the shipped checkpoint: both styles, each on its own grid
SHIPPED_STEPS = 8000                # held-out MSE 0.469 x the mean ray against 0.501 x at 4000


def phantom_folders(cache: Path, styles: list[str], cohort_seed: int, n: int,
                    spacing_mm: float | None) -> list[Path]:
    """n heart phantoms of a cohort in each style as subject folders under `cache` (made once, then
    reused; one_shot_folds' folders); spacing None keeps each style's own grid."""
    return [f for style in styles for f in style_folders(cache, style, cohort_seed, n, spacing_mm)]


def folder_mb(folders: list[Path]) -> float:
    return sum(f.stat().st_size for d in folders for f in d.rglob("*") if f.is_file()) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--styles", nargs="+", default=list(SHIPPED_STYLES), choices=list(styles.STYLES),
                        help="data_synth phantom styles, n-train and n-heldout phantoms of each")
    parser.add_argument("--n-train", type=int, default=8, help="training phantoms per style")
    parser.add_argument("--n-heldout", type=int, default=4, help="held-out phantoms per style")
    parser.add_argument("--spacing-mm", type=float, default=0,
                        help="isotropic phantom spacing in mm; 0: each style's own grid")
    parser.add_argument("--steps", type=int, default=SHIPPED_STEPS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_mae_phantoms")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (see the docstring)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.spacing_mm == 0:
        args.spacing_mm = None
    torch.manual_seed(args.seed)

    t = time.perf_counter()
    train_dirs = phantom_folders(args.cache, args.styles, TRAIN_COHORT_SEED, args.n_train, args.spacing_mm)
    heldout_dirs = phantom_folders(args.cache, args.styles, HELDOUT_COHORT_SEED, args.n_heldout, args.spacing_mm)
    sources = pretrain.load_sources(train_dirs)
    heldout = pretrain.load_sources(heldout_dirs)
    voxels_mb = sum(s.caster.shape[0] * s.caster.shape[1] * s.caster.shape[2] * 4 for s in sources) / 1e6
    spacing = "their own spacing" if args.spacing_mm is None else f"{args.spacing_mm:g} mm"
    print(f"data: {len(sources)} {KIND} phantoms ({', '.join(args.styles)}) at {spacing}, {folder_mb(train_dirs):.1f} MB on "
          f"disk, {voxels_mb:.0f} MB as float32 volumes; {len(heldout)} held out "
          f"({time.perf_counter() - t:.0f} s to make or load)")

    # one cosine cycle over the steps after the warm-up, as TEACH has for its own 3000
    config = replace(pretrain.TEACH, steps=args.steps, seed=args.seed,
                     t0_steps=max(1, args.steps - pretrain.TEACH.warmup_steps))
    model = mae.SphereMAE(mae.get_config("teach"))
    n_params = sum(p.numel() for p in model.parameters())
    log = pretrain.fit_mae(model, sources, config)
    print(f"pretraining: {config.steps} steps x {config.batch_size} views, {n_params / 1e6:.2f}M parameters, "
          f"{log.seconds / 60:.1f} min; loss {np.mean(log.losses[:20]):.4f} -> {np.mean(log.losses[-20:]):.4f}")

    mean = pretrain.mean_ray(sources, config, MEAN_RAY_VIEWS, seed=args.seed)
    views = pretrain.landmark_views(heldout, config, HELDOUT_VIEWS_PER_SUBJECT * len(heldout), EVAL_SEED)
    errors = pretrain.reconstruction_errors(model, views, mean, config.mask_ratio, EVAL_SEED)
    print(f"held-out masked-ray MSE ({len(views)} views, {config.mask_ratio:.0%} hidden, intensities in [-1, 1]):")
    for name, value in errors._asdict().items():
        print(f"  {name:16s} {value:.4f}")

    record = {**mae.model_record(model), "pretrain": pretrain.settings_record(config), "step": config.steps,
              "mean_ray": mean, "heldout_mse": errors._asdict(),
              "data": {"kind": KIND, "styles": args.styles, "spacing_mm": args.spacing_mm,
                       "train_seeds": [str(s) for s in subject_seeds(TRAIN_COHORT_SEED, args.n_train)],
                       "pretrain_seconds": log.seconds}}
    pretrain.save_checkpoint(record, args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB); total {(time.perf_counter() - t) / 60:.1f} min")


if __name__ == "__main__":
    main()
