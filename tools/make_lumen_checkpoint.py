"""Make the shipped lumen checkpoint the chapter loads: wof_teach/checkpoints/fit_lumen.pt.

Chapter "One-shot coronary lumen". Runs exactly what `wof fit --task lumen --train PATCH --out
FILE` runs (the default network, pipeline.LUMEN_DEFAULT_GRAPH with LUMEN_DEFAULT_ENCODER and
LUMEN_DEFAULT_HEAD, the tube prior, painted lesions; the paper's schedule, 280 steps of 10 crops) on the first training patch of tools/lumen_folds.py, every
vessel of it ("Pat"); then predicts unseen patches of the fold script's test cohort from their
centerlines and scores them (lumen_folds.scores: the whole reference, and the part within the rays'
reach) beside the trivial tube of the training lumen's mean radius. The
scores, the commit and the settings go into the checkpoint's "provenance". Rerun it:

    .venv/bin/python tools/make_lumen_checkpoint.py            # about 10-20 minutes on 2 CPU cores
    .venv/bin/python tools/make_lumen_checkpoint.py --quick --out /tmp/lumen.pt   # CI: a few steps
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path


from lumen_folds import IN_REACH, TEST_COHORT_SEED, TRAIN_COHORT_SEED, patch_folders, scores
from one_shot_folds import run_args, run_record
from wof_teach import checkpoint, io, pipeline
from wof_teach.tasks.lumen import lumen_targets_mm, mean_radius_mm, trivial_lumen_mask, vessel_rays
from wof_teach.train_lumen import predict_lumen, training_vessels

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "wof_teach" / "checkpoints" / "fit_lumen.pt"
QUICK = dict(steps=2, n_test=1, batch_size=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graph", default=pipeline.LUMEN_DEFAULT_GRAPH, choices=["gat", "gem-cnn", "gem-unet"])
    parser.add_argument("--prior", default="tube", choices=["tube", "cylinder"])
    parser.add_argument("--steps", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--n-test", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script works")
    args = run_args(parser, QUICK)
    warnings.filterwarnings("ignore", message=".*radius of curvature.*")
    train_dir = patch_folders(args.cache, TRAIN_COHORT_SEED, 1)[0]
    test_dirs = patch_folders(args.cache, TEST_COHORT_SEED, args.n_test)
    provenance = {"script": "tools/make_lumen_checkpoint.py", **run_record(args), "train_subject": train_dir.name}
    changes = {} if args.batch_size is None else {"batch_size": args.batch_size}
    result = pipeline.fit_lumen_checkpoint([train_dir], args.out, graph=args.graph, prior=args.prior,
                                           steps=args.steps, seed=args.seed, provenance=provenance, **changes)
    fitted = pipeline.load_fitted(result.path)
    train_subject = io.load_subject(train_dir)
    masks = training_vessels(train_subject)[0].masks
    radius = mean_radius_mm([lumen_targets_mm(masks, vessel_rays(c, args.prior))
                             for c in train_subject.centerlines if c.name in fitted.record["training"]["vessels"]])
    rows = []
    for d in test_dirs:
        subject = io.load_subject(d)
        predicted = predict_lumen(fitted.model, subject, args.prior).mask
        trivial = trivial_lumen_mask(radius, [vessel_rays(c, args.prior) for c in subject.centerlines],
                                     subject.affine, subject.image_hu.shape)
        rows.append({"subject": d.name, "model": scores(predicted, subject, args.prior),
                     "trivial": scores(trivial, subject, args.prior)})
    record = checkpoint.read_checkpoint(result.path, "fit")
    record["provenance"] = {**provenance, "train_radius_mm": radius, "fit_seconds": result.seconds, "unseen": rows}
    checkpoint.save_checkpoint(record, result.path)
    for row in rows:
        m, t = row["model"][IN_REACH], row["trivial"][IN_REACH]
        print(f"{row['subject']} (within reach of the rays): model DSC {m['dsc']:.3f} HD95 "
              f"{m['hd95_mm']:.2f} | trivial DSC {t['dsc']:.3f} HD95 {t['hd95_mm']:.2f}")
    print(f"wrote {result.path} ({result.seconds / 60:.1f} min fit)")


if __name__ == "__main__":
    main()
