"""Lumen fold tables: train on one centerline (CL) or one patient (Pat), test on unseen patches.

Issue 13's measure (paper Table 4). For each training mode and each fold, one data_synth coronary
patch (a different one per fold) is fitted with `train_lumen.fit_lumen` (the paper's schedule,
the library's default encoder and head and its painted lesions unless --encoder, --head,
--paint-every-mm, --paint-copies, --paint-max-severity, --paint-concentric, --evidence-weight,
--prior-width say otherwise; rows are
labelled "graph:prior encoder+head" and what was changed): on the vessel the patch follows ("cl",
the paper's CL) or on every vessel in it ("pat"). Every test patch (never trained on, shared by the folds) is predicted from its
centerlines and scored against its reference lumen mask: DSC, ASSD and HD95 (mm). Beside every
figure the trivial predictor of the same training data: a tube of the training lumen's mean
radius around every test centerline; and the fit on its own training patch. Per test patch also:

- stenosis grading: every stenosis of the phantom (truth/phantom.json) whose lesion and reference
  rings lie inside the patch, on more unseen patches than are scored (--n-grade, default 40: ten
  patches hold three stenoses), graded (tasks.lumen.diameter_stenosis_pct) from the predicted radii
  and, as a check of the read-out itself, from the reference mask's radii, beside the true severity;
- the leak into blood pools: the share of the predicted lumen's voxels inside a ventricle or an
  atrium (exact phantom shapes) and outside the reference lumen, for patches whose lumen comes
  within 1 mm of one, beside the trivial tube's;
- self-intersecting face pairs of every vessel's mesh (exact, libigl).

With --save-fits DIR each fold's fit is kept as a `wof fit` checkpoint (for `wof predict` and
tools/stenosis_readouts.py, which grades the stenoses from each part of its boundary head).

Rerun it:

    .venv/bin/python tools/lumen_folds.py --modes pat cl
    .venv/bin/python tools/lumen_folds.py --models gat:tube gem-cnn:tube gem-unet:cylinder --folds 3
    .venv/bin/python tools/lumen_folds.py --modes pat --folds 1 --paint-copies 4 --evidence-weight 0.1 --merge
    .venv/bin/python tools/lumen_folds.py --quick      # CI: a few steps on two small patches
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from itertools import product
from pathlib import Path

import numpy as np
import torch

from data_synth.cohort import load_truth, subject_seeds, write_subject
from one_shot_folds import RESULTS, run_args, run_record, summary
from wof_teach import io, metrics
from wof_teach.evaluate import score_masks
from wof_teach.pipeline import LUMEN_DEFAULT_ENCODER, LUMEN_DEFAULT_GRAPH, LUMEN_DEFAULT_HEAD, save_fit
from wof_teach.tasks.lumen import (LUMEN, RAY_LENGTH_MM, Lesion, lesion_grade, lumen_targets_mm,
                                   mean_radius_mm, trivial_lumen_mask, vessel_rays)
from wof_teach.tasks.base import MaskRays
from wof_teach.train_lumen import (LUMEN_ENCODERS, LumenFitConfig, build_lumen_model, fit_lumen, predict_lumen,
                                    vessels_for_fit)

TRAIN_COHORT_SEED = 13          # issue 13: subject_seeds(13, folds) are the training patches
TEST_COHORT_SEED = 1313         # the unseen test patches
MODES = ("pat", "cl")
POOL_NEAR_MM = 1.0              # a patch whose lumen comes this close to a chamber tests the leak
POOLS = ("lv_cavity", "rv_cavity", "la_blood", "ra_blood")   # data_synth Heart blood shapes
QUICK = dict(folds=1, n_test=2, n_grade=3, steps=2, batch_size=2)
IN_REACH = "lumen_in_reach"     # the reference within RAY_LENGTH_MM of a centerline (see scores)
# the fit options a row's label names when given (after "graph:prior encoder+head")
FIT_OPTIONS = ("steps", "batch_size", "paint_every_mm", "paint_copies", "paint_max_severity",
               "paint_concentric", "evidence_weight")     # LumenFitConfig fields these options set
LABELLED = (("paint_every_mm", " paint {:g} mm"), ("paint_copies", " x{}"),
            ("paint_max_severity", " severity to {:g}"), ("paint_concentric", " concentric {:g}"),
            ("evidence_weight", " evidence {:g}"), ("prior_width", " width {:g}"),
            ("evidence_stride", " stride {}"), ("evidence_channels", " {} channels"))


def patch_folders(cache: Path, cohort_seed: int, n: int) -> list[Path]:
    """n data_synth coronary patches as subject folders under `cache` (made once, then reused)."""
    folders = []
    for s in subject_seeds(cohort_seed, n):
        folder = cache / f"coronary_{s}"
        if not folder.exists():
            write_subject(folder, "coronary", s)
        folders.append(folder)
    return folders


def followed_vessel(folder: Path) -> str:
    """The vessel a patch was cut along (the CL mode's one training centerline)."""
    return load_truth(folder)[1].vessel


def pools_of(folder: Path):
    """The phantom behind a patch and the implicit shapes of its chambers' blood (world mm)."""
    phantom, _ = load_truth(folder)
    heart = phantom.build_heart()
    return phantom, [getattr(heart, name) for name in POOLS]


def pool_gap_mm(subject: io.Subject, pools) -> float:
    """The smallest distance from the lumen surface (centerline radii) to a chamber's blood, mm."""
    gaps = [np.min([p.sdf(np.asarray(c.points_mm)) for p in pools], axis=0)
            - (0.0 if c.radii_mm is None else np.asarray(c.radii_mm))
            for c in subject.centerlines]
    return float(np.min(np.concatenate(gaps)))


def leak_share(mask: np.ndarray, reference: np.ndarray, affine: np.ndarray, pools) -> float:
    """The share of `mask`'s voxels whose centres lie in a chamber's blood outside the reference
    lumen (where a phantom vessel brushes a chamber, the reference lumen wins those voxels)."""
    ijk = np.argwhere(mask & ~reference)
    if not mask.any():
        return 0.0
    centres = io.voxel_to_world(affine, ijk.astype(np.float64))
    inside = np.min([p.sdf(centres) for p in pools], axis=0) < 0 if len(ijk) else np.zeros(0, bool)
    return float(inside.sum() / mask.sum())


def phantom_lesions(folder: Path) -> list[tuple[Lesion, float, bool]]:
    """Every stenosis of the phantom behind a patch: (the lesion, its true percent diameter
    reduction, calcified or not)."""
    phantom, _ = load_truth(folder)
    out = []
    for st in phantom.stenoses:
        vessel = phantom.vessel(st.vessel)
        centre = vessel.points_mm[int(np.argmin(np.abs(vessel.arc_mm - st.center_mm)))]
        out.append((Lesion(st.vessel, centre, st.length_mm), 100 * st.severity, st.calcified))
    return out


def stenosis_grades(folder: Path, subject: io.Subject, predicted_radii: dict[str, torch.Tensor],
                    prior: str) -> list[dict]:
    """Each phantom stenosis inside the patch: its true severity and the grades read off the
    predicted radii and off the reference mask's radii (percent diameter reduction)."""
    masks = MaskRays.from_masks({LUMEN: subject.masks[LUMEN]}, subject.affine)
    lines = {c.name: c for c in subject.centerlines}
    out = []
    for lesion, true_pct, calcified in phantom_lesions(folder):
        if lesion.vessel not in lines:
            continue
        rays = vessel_rays(lines[lesion.vessel], prior)
        reference = lesion_grade(rays, lumen_targets_mm(masks, rays), lesion)
        predicted = lesion_grade(rays, predicted_radii[lesion.vessel], lesion)
        if reference is None or predicted is None:       # outside the patch, or cut by its edge
            continue
        out.append({"vessel": lesion.vessel, "true_pct": true_pct, "predicted_pct": predicted,
                    "reference_mask_pct": reference, "calcified": calcified})
    return out


def scores(mask: np.ndarray, subject: io.Subject, prior: str = "tube") -> dict[str, dict[str, float]]:
    """DSC, ASSD and HD95 of `mask` against the reference lumen: the whole of it ("lumen"), and the
    part within the rays' reach, RAY_LENGTH_MM of a centerline ("lumen_in_reach"). A vessel of the
    mask that has no centerline (a phantom vessel that leaves the patch and comes back holds
    one centerline for its longest run only) cannot be meshed from the centerlines; the second
    figure leaves it out of the reference, for the model and the trivial tube alike."""
    reach = trivial_lumen_mask(RAY_LENGTH_MM, [vessel_rays(c, prior) for c in subject.centerlines],
                               subject.affine, subject.image_hu.shape)
    reference = subject.masks[LUMEN]
    out = {}
    for name, ref in ((LUMEN, reference), (IN_REACH, reference & reach)):
        v = score_masks({LUMEN: mask}, {LUMEN: ref}, subject.affine)[LUMEN]
        out[name] = {"dsc": v["dice"], "assd_mm": v["assd_mm"], "hd95_mm": v["hd95_mm"]}
    return out


def holds_stenosis(folder: Path, subject: io.Subject, max_gap_mm: float = 1.0) -> bool:
    """Whether a stenosis of the phantom lies within max_gap_mm of one of the patch's centerline
    points (a cheap test before predicting a patch only to grade it; lesion_grade decides)."""
    lines = {c.name: np.asarray(c.points_mm) for c in subject.centerlines}
    return any(lesion.vessel in lines and
               np.linalg.norm(lines[lesion.vessel] - lesion.centre_mm, axis=1).min() <= max_gap_mm
               for lesion, _, _ in phantom_lesions(folder))


def run_fold(model: str, mode: str, train_dir: Path, test_dirs: list[Path], grade_dirs: list[Path],
             args, seed: int) -> dict:
    """One fold: fit on `train_dir`, score every patch of `test_dirs`; grade stenoses and measure
    leaks on `grade_dirs` (test_dirs first, then more unseen patches of the same cohort)."""
    graph, prior = model.split(":")
    train_subject = io.load_subject(train_dir)
    names = None if mode == "pat" else [followed_vessel(train_dir)]
    config = LumenFitConfig(prior=prior, seed=seed, **{k: getattr(args, k) for k in FIT_OPTIONS
                                                      if getattr(args, k) is not None})
    vessels = vessels_for_fit(train_subject, config, names)
    torch.manual_seed(seed)
    net = build_lumen_model(graph, encoder=args.encoder, head=args.head,
                            **{k: getattr(args, k) for k in ("prior_width", "evidence_stride", "evidence_channels")
                               if getattr(args, k) is not None})
    log = fit_lumen(net, vessels, config)
    # the boundary head's settings as built (defaults filled in), for the fold record and checkpoint
    head_spec = ({"prior_width": None, "evidence_stride": None, "evidence_channels": None} if net.head is None
                 else {"prior_width": net.head.prior_width, "evidence_stride": net.head.local.stride,
                       "evidence_channels": net.head.local.channels})
    if args.save_fits is not None:      # the fold's fit, for tools/stenosis_readouts.py and wof predict
        spec = {"graph": graph, "encoder": args.encoder, "head": args.head,
                **({} if net.head is None else head_spec)}
        args.save_fits.mkdir(parents=True, exist_ok=True)
        save_fit(args.save_fits / f"{mode}_{model.replace(':', '_')}_fold{seed - args.seed}.pt", LUMEN, spec,
                 config.to_record(), net, [train_subject], log, run_record(args),
                 vessels=[v.name for v in vessels if not v.painted])
    chosen = [c for c in train_subject.centerlines if names is None or c.name in names]
    train_radius = mean_radius_mm([lumen_targets_mm(vessels[0].masks, vessel_rays(c, prior)) for c in chosen])
    own = scores(predict_lumen(net, train_subject, prior).mask, train_subject, prior)
    tests, trivial, grades, leaks, checks, seconds = [], [], [], [], [], []
    for k, d in enumerate(grade_dirs):
        subject = io.load_subject(d)
        _, pools = pools_of(d)
        gap = pool_gap_mm(subject, pools)
        scored = k < len(test_dirs)           # the rest only grade stenoses and measure leaks
        if not (scored or gap < POOL_NEAR_MM or holds_stenosis(d, subject)):
            continue
        t0 = time.perf_counter()
        prediction = predict_lumen(net, subject, prior)
        predict_seconds = time.perf_counter() - t0
        if scored or gap < POOL_NEAR_MM:          # the trivial tube is scored, or its leak measured
            rays = [vessel_rays(c, prior) for c in subject.centerlines]
            trivial_mask = trivial_lumen_mask(train_radius, rays, subject.affine, subject.image_hu.shape)
        if scored:
            seconds.append(predict_seconds)
            tests.append(scores(prediction.mask, subject, prior))
            trivial.append(scores(trivial_mask, subject, prior))
            checks.append({name: int(len(metrics.self_intersections(mesh).pairs))
                           for name, mesh in prediction.surfaces.items()})
        grades.extend({"subject": d.name, **g} for g in stenosis_grades(d, subject, prediction.radii_mm, prior))
        if gap < POOL_NEAR_MM:
            leaks.append({"subject": d.name, "gap_mm": gap,
                          "leak": leak_share(prediction.mask, subject.masks[LUMEN], subject.affine, pools),
                          "trivial_leak": leak_share(trivial_mask, subject.masks[LUMEN], subject.affine, pools)})
    return {"train": train_dir.name, "mode": mode, "model": model, "seed": seed,
            "encoder": args.encoder, "head": args.head,
            "vessels": [v.name for v in vessels if not v.painted], "paint_every_mm": config.paint_every_mm,
            "paint_copies": config.paint_copies, "paint_max_severity": config.paint_max_severity,
            "paint_concentric": config.paint_concentric, "evidence_weight": config.evidence_weight,
            **head_spec,
            "train_radius_mm": train_radius,
            "fit_seconds": log.seconds, "predict_seconds_per_subject": float(np.median(seconds)),
            "final_loss_mm2": float(np.mean(log.losses[-10:])), "own_scan": own, "test": tests,
            "trivial": trivial, "stenoses": grades, "leaks": leaks, "self_intersections": checks,
            "test_subjects": [d.name for d in test_dirs], "grading_patches": len(grade_dirs)}


def stenosis_line(folds: list[dict]) -> str:
    grades = [g for f in folds for g in f["stenoses"]]
    if not grades:
        return "no stenosis inside the test patches"
    err = np.array([abs(g["predicted_pct"] - g["true_pct"]) for g in grades])
    ref = np.array([abs(g["reference_mask_pct"] - g["true_pct"]) for g in grades])
    return (f"{len(grades)} stenosis gradings: predicted within 10 points of the truth {np.mean(err <= 10):.0%} "
            f"(median error {np.median(err):.1f}); the reference mask's radii {np.mean(ref <= 10):.0%} "
            f"(median {np.median(ref):.1f})")


def leak_line(folds: list[dict]) -> str:
    leaks = [x for f in folds for x in f["leaks"]]
    if not leaks:
        return f"no test patch with a chamber within {POOL_NEAR_MM} mm of the lumen"
    return (f"{len(leaks)} predictions near a chamber: leak {np.mean([x['leak'] for x in leaks]):.1%} mean, "
            f"{np.max([x['leak'] for x in leaks]):.1%} max (trivial tube "
            f"{np.mean([x['trivial_leak'] for x in leaks]):.1%})")


def markdown(result: dict) -> str:
    n_test = result["settings"]["n_test"]
    lines = [f"# One-shot lumen: one training patch per fold, {n_test} unseen patches", "",
             "Stenoses graded and leaks measured on the first `n_grade` unseen patches of the same cohort "
             f"(a fold's `grading_patches`; folds without it: the {n_test} scored ones).", "",
             *[f"run {i}: commit `{r['commit']}`, {r['date']}, {r['machine']}; rows {', '.join(r['rows'])}; "
               f"settings `{json.dumps(r['settings'])}`" for i, r in enumerate(result["runs"])], "",
             "| training | model:prior | rows | reference | DSC | ASSD mm | HD95 mm | folds |",
             "|---|---|---|---|---|---|---|---|"]
    notes = []
    for mode, by_model in result["modes"].items():
        for model, folds in by_model.items():
            for (key, label), (structure, what) in product(
                    (("test", "unseen"), ("trivial", "trivial tube"), ("own_scan", "own training patch")),
                    ((LUMEN, "whole mask"), (IN_REACH, "within 6.4 mm of a centerline"))):
                ms = summary(folds, key)[structure]
                lines.append(f"| {mode.upper() if mode == 'cl' else 'Pat'} | {model} | {label} | {what} | "
                             f"{ms['dsc'][0]:.3f} ({ms['dsc'][1]:.3f}) | {ms['assd_mm'][0]:.2f} ({ms['assd_mm'][1]:.2f}) | "
                             f"{ms['hd95_mm'][0]:.2f} ({ms['hd95_mm'][1]:.2f}) | {len(folds)} |")
            pairs = sum(sum(c.values()) for f in folds for c in f["self_intersections"])
            notes.append(f"- {mode} {model}: {stenosis_line(folds)}; {leak_line(folds)}; self-intersecting "
                         f"face pairs over every test mesh {pairs}; fit {np.mean([f['fit_seconds'] for f in folds]) / 60:.1f} "
                         f"min per fold, predict {np.median([f['predict_seconds_per_subject'] for f in folds]):.2f} s per patch")
    return "\n".join(lines + ["", "mean (standard deviation over folds) of each fold's mean over its test patches", "",
                              *notes]) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                        help="pat: every vessel of the training patch; cl: the one it follows")
    parser.add_argument("--models", nargs="+", default=[f"{LUMEN_DEFAULT_GRAPH}:tube"],
                        help="graph:prior, e.g. gem-unet:tube (default), gat:tube, gem-unet:cylinder")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--n-test", type=int, default=10)
    parser.add_argument("--steps", type=int, help="optimiser steps (default: the paper's 280)")
    parser.add_argument("--batch-size", type=int, help="views per step (default 10)")
    parser.add_argument("--encoder", default=LUMEN_DEFAULT_ENCODER, choices=list(LUMEN_ENCODERS))
    parser.add_argument("--head", default=LUMEN_DEFAULT_HEAD, choices=["linear", "boundary"])
    parser.add_argument("--paint-every-mm", type=float,
                        help="a painted lesion per this much training vessel (default 10; 0: none)")
    parser.add_argument("--paint-copies", type=int,
                        help="painted copies of the training scan (default LumenFitConfig's)")
    parser.add_argument("--paint-max-severity", type=float,
                        help="painted plaques' highest centre severity, 0..1 (default lesions.SEVERITY's)")
    parser.add_argument("--paint-concentric", type=float,
                        help="the share of painted plaques made concentric (default 0: all eccentric)")
    parser.add_argument("--evidence-weight", type=float,
                        help="a boundary head's evidence loss weight, mm^2 per nat (default LumenFitConfig's)")
    parser.add_argument("--prior-width", type=float,
                        help="the boundary head's prior width, ray lengths (default train_lumen.LUMEN_PRIOR_WIDTH)")
    parser.add_argument("--evidence-stride", type=int, choices=[1, 2],
                        help="the boundary head's evidence on every sample (1) or every other (2; "
                             "default train_lumen.LUMEN_EVIDENCE_STRIDE)")
    parser.add_argument("--evidence-channels", type=int,
                        help="channels of the boundary head's evidence CNN (default nn.boundary.LOCAL_WIDTH)")
    parser.add_argument("--save-fits", type=Path,
                        help="write each fold's fit checkpoint to this folder (<mode>_<model>_fold<i>.pt)")
    parser.add_argument("--n-grade", type=int, default=40,
                        help="unseen patches whose stenoses are graded and leaks measured (the "
                             "first --n-test of them also scored; at least --n-test)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--out", type=Path, help="JSON to write (default results/one_shot_lumen.json)")
    parser.add_argument("--merge", action="store_true",
                        help="add this run's modes x models to the existing JSON (each run keeps its commit)")
    parser.add_argument("--first-fold", type=int, default=0,
                        help="run folds first-fold .. first-fold + folds - 1 after the stored ones (with --merge)")
    parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script works")
    args = run_args(parser, QUICK)
    warnings.filterwarnings("ignore", message=".*radius of curvature.*")   # sharp phantom bends: counted, not printed
    out = args.out or (RESULTS / f"one_shot_lumen{'_quick' if args.quick else ''}.json")
    changed = "".join(form.format(getattr(args, name)) for name, form in LABELLED
                      if getattr(args, name) is not None)
    labels = {m: f"{m} {args.encoder}+{args.head}{changed}" for m in args.models}
    run = {**run_record(args), "rows": [f"{mode} {labels[model]}" for mode in args.modes for model in args.models]}
    result = json.loads(out.read_text()) if args.merge and out.exists() else {"runs": [], "modes": {}}
    result["runs"].append(run)
    result["settings"] = run["settings"]
    kept = {}                                     # (mode, model) -> the stored folds this run extends
    for mode, model in product(args.modes, args.models):
        kept[mode, model] = list(result["modes"].get(mode, {}).get(labels[model], [])) if args.first_fold else []
        if len(kept[mode, model]) != args.first_fold:
            raise SystemExit(f"--first-fold {args.first_fold}: {out} holds {len(kept[mode, model])} folds of "
                             f"{mode} {labels[model]}; add folds right after the stored ones")
    train_dirs = patch_folders(args.cache, TRAIN_COHORT_SEED, args.first_fold + args.folds)[args.first_fold:]
    if args.n_grade < args.n_test:
        raise SystemExit(f"--n-grade {args.n_grade}: must be at least --n-test ({args.n_test})")
    grade_dirs = patch_folders(args.cache, TEST_COHORT_SEED, args.n_grade)   # the first n_test: test_dirs
    test_dirs = grade_dirs[:args.n_test]
    for mode in args.modes:
        for model in args.models:
            folds = kept[mode, model]
            for i, train_dir in enumerate(train_dirs, start=args.first_fold):
                folds.append({**run_fold(model, mode, train_dir, test_dirs, grade_dirs, args, args.seed + i),
                              "commit": run["commit"]})
                result["modes"].setdefault(mode, {})[labels[model]] = folds
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(json.dumps(result, indent=1) + "\n")           # after every fold
                out.with_suffix(".md").write_text(markdown(result))
                print(f"{mode} {labels[model]} fold {i}: " + json.dumps(summary([folds[-1]], "test")), flush=True)
    print(markdown(result))


if __name__ == "__main__":
    main()
