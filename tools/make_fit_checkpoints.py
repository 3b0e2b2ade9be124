"""Make the shipped one-shot checkpoints the chapters load: wof_teach/checkpoints/fit_<task>.pt.

Chapters "One-shot pericardium" and "One-shot LV and myocardium". For each task this runs
exactly what `wof fit --task TASK --train PHANTOM --out FILE` runs (the default model of
pipeline.DEFAULTS, appendix A.3: 280 steps of 10 views, icosphere level 3) on the first training
phantom of tools/one_shot_folds.py (fatty style, the style's own grid), then predicts unseen
phantoms of both styles from their landmarks and scores them beside the trivial predictor
fitted on the same phantom. The scores, the commit and the settings go into the checkpoint's
"provenance", so a chapter can say what the file it loads was measured to do. Rerun it:

    .venv/bin/python tools/make_fit_checkpoints.py                   # about 12 minutes on 2 CPU cores
    .venv/bin/python tools/make_fit_checkpoints.py --quick --out-dir /tmp/ck   # CI: a few steps
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from one_shot_folds import TEST_COHORT_SEED, TRAIN_COHORT_SEED, git_commit, phantom_folders
from wof_teach import checkpoint, io, pipeline, train
from wof_teach.evaluate import score_masks
from wof_teach.priors import icosphere

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "wof_teach" / "checkpoints"
TASKS = ("pericardium", "lv-myo")
QUICK = dict(steps=2, level=2, n_test=1, spacing_mm=3.0)


def checkpoint_path(out_dir: Path, task: str) -> Path:
    return out_dir / f"fit_{task}.pt"


def score_unseen(path: Path, train_dir: Path, test_dirs: dict[str, list[Path]]) -> dict:
    """Per style: the checkpoint's and the trivial predictor's scores on each unseen phantom."""
    fitted = pipeline.load_fitted(path)
    task, template = fitted.task, icosphere(fitted.config.level)
    train_subject = io.load_subject(train_dir)
    out = {}
    for style, dirs in test_dirs.items():
        rows = []
        for d in dirs:
            subject = io.load_subject(d)
            predicted = train.predict(fitted.model, task, subject, fitted.config, template=template).masks
            trivial = task.trivial_masks(train_subject.masks, train_subject.affine,
                                         subject.landmarks_mm[task.landmark], subject.affine, subject.shape)
            rows.append({"subject": d.name, "model": score_masks(predicted, subject.masks, subject.affine),
                         "trivial": score_masks(trivial, subject.masks, subject.affine)})
        out[style] = rows
    return out


def mean_scores(rows: list[dict], key: str) -> dict[str, dict[str, float]]:
    structures = rows[0][key]
    return {s: {m: float(np.mean([r[key][s][m] for r in rows])) for m in structures[s]} for s in structures}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--steps", type=int, help="optimiser steps (default: the task's, as wof fit)")
    parser.add_argument("--level", type=int, default=pipeline.DEFAULT_LEVEL)
    parser.add_argument("--n-test", type=int, default=10, help="unseen phantoms per style")
    parser.add_argument("--spacing-mm", type=float, help="isotropic phantom spacing (default: the style's own)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--out-dir", type=Path, default=OUT_DIR)
    parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script works")
    args = parser.parse_args()
    if args.quick:
        for k, v in QUICK.items():
            setattr(args, k, v)
    torch.set_num_threads(args.threads)
    train_dir = phantom_folders(args.cache, "fatty", TRAIN_COHORT_SEED, 1, args.spacing_mm)[0]
    test_dirs = {style: phantom_folders(args.cache, style, TEST_COHORT_SEED, args.n_test, args.spacing_mm)
                 for style in ("fatty", "lean")}
    commit = git_commit()                        # the code that runs: before anything is written
    for task in args.tasks:
        path = checkpoint_path(args.out_dir, task)
        settings = {"task": task, "train": train_dir.name, "style": "fatty", "steps": args.steps,
                    "level": args.level, "n_test": args.n_test, "spacing_mm": args.spacing_mm,
                    "threads": args.threads}
        provenance = {"script": "tools/make_fit_checkpoints.py", "commit": commit,
                      "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.machine(),
                      "settings": settings}
        result = pipeline.fit_checkpoint(task, [train_dir], path, level=args.level, steps=args.steps,
                                         provenance=provenance, progress=False)
        unseen = score_unseen(path, train_dir, test_dirs)
        record = checkpoint.read_checkpoint(path, "fit")
        record["provenance"]["unseen"] = unseen
        record["training"]["subjects"] = [train_dir.name]          # not this machine's cache path
        checkpoint.save_checkpoint(record, path)
        print(f"{task}: fitted in {result.seconds / 60:.1f} min -> {path}")
        for style, rows in unseen.items():
            model, trivial = mean_scores(rows, "model"), mean_scores(rows, "trivial")
            for s in model:
                print(f"  {style:5s} {s:14s} DSC {model[s]['dice']:.3f} HD95 {model[s]['hd95_mm']:5.2f} mm"
                      f"   trivial DSC {trivial[s]['dice']:.3f} HD95 {trivial[s]['hd95_mm']:5.2f} mm"
                      f"   ({len(rows)} unseen)")


if __name__ == "__main__":
    main()
