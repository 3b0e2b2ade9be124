"""One-shot fold tables: train on one phantom, test on unseen ones, beside the trivial predictor.

Issue 12's measure. For each phantom style and each fold, one training phantom (a different one
per fold) is fitted with `pipeline.fit_checkpoint`'s engine (appendix A.3 unless told otherwise),
then every test phantom (never trained on, shared by the folds) is predicted from its landmark and
scored against its reference masks: DSC, ASSD and HD95 (mm) per structure. Beside every figure:

- the trivial predictor fitted on the same training phantom: a ball of the training structure's
  equivalent radius (volume-preserving) around the test landmark; for the myocardium the shell
  between the balls of the cavity and of cavity + myocardium;
- the fit on its own training scan (a fit that cannot mesh the scan it saw will not mesh others).

An empty predicted mask scores DSC 0 and, for ASSD and HD95, the image diagonal (the worst
distance there is). Results go to a JSON file (every subject's scores, the settings, the commit) and a Markdown table
beside it. Rerun it:

    .venv/bin/python tools/one_shot_folds.py --task pericardium --styles fatty lean
    .venv/bin/python tools/one_shot_folds.py --task lv-myo --models gem-cnn:mae gat:mae gem-cnn:conv --folds 3
    .venv/bin/python tools/one_shot_folds.py --task lv-myo --mae mae_both.pt --merge   # rows @mae_both
    .venv/bin/python tools/one_shot_folds.py --quick      # CI: a few steps on small phantoms
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from data_synth.cohort import subject_seeds, write_subject
from data_synth.styles import DEFAULT_STYLE
from wof_teach import io, mae, metrics, pipeline, train, voxel_cnn
from wof_teach.evaluate import score_masks
from wof_teach.pipeline import (DEFAULT_LEVEL, DEFAULTS, HARMONIC_MM, WARP_MM, default_config, default_spec,
                                fit_model)
from wof_teach.priors import icosphere
from wof_teach.tasks import get_task

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
TRAIN_COHORT_SEED = 12         # issue 12: subject_seeds(12, folds) are the training phantoms
TEST_COHORT_SEED = 1212        # the unseen test phantoms
QUICK = dict(folds=1, n_test=2, steps=2, level=2, spacing_mm=3.0)   # level 2: the least a GEM-UNet takes
VOXEL_CNN = "voxel-cnn"        # --models name of the one-shot 3D U-Net baseline (wof_teach.voxel_cnn)
QUICK_VOXEL = dict(crop_voxels=16, spacing_mm=10.0, widths=(4, 8))


# What these scripts write themselves: a stored table or a shipped fit being remade does not make
# the code that runs differ from the commit (the MAE checkpoint, which fits load, still counts).
OWN_OUTPUTS = (":(exclude)results/", ":(exclude)wof_teach/checkpoints/fit_*.pt")


def git_commit() -> str:
    """HEAD, with "+dirty" if tracked files other than OWN_OUTPUTS differ from it."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no",
                                "--", ".", *OWN_OUTPUTS], capture_output=True, text=True).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_args(parser: argparse.ArgumentParser, quick: dict) -> argparse.Namespace:
    """An experiment script's command line, parsed: --quick sets the `quick` values, and torch gets
    --threads threads (every script here has both options)."""
    args = parser.parse_args()
    if args.quick:
        for k, v in quick.items():
            setattr(args, k, v)
    torch.set_num_threads(args.threads)
    return args


def run_record(args: argparse.Namespace) -> dict:
    """What a stored result says of the run that made it: the commit (git_commit, read before
    anything is written), date, machine and threads, every setting, and the shipped MAE that
    rows with encoder "mae" load (mae_record)."""
    return {"commit": git_commit(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "mae": mae_record(getattr(args, "mae", None))}


def mae_record(path: Path | None = None) -> dict:
    """The MAE checkpoint rows with encoder "mae" load (default: the shipped teach one): the first 12
    hex digits of its file's SHA-256 and the phantom styles it was pretrained on (a record that
    names none was made from the default style)."""
    path = mae.pretrained_path("teach") if path is None else Path(path)
    record = mae.read_checkpoint(path)
    styles = record["data"].get("styles", [DEFAULT_STYLE]) if "data" in record else ["styles not recorded"]
    return {"sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:12], "styles": styles}


def model_name(defaults) -> str:
    """A fold table's row name for pipeline.FitDefaults: graph:encoder, then :head unless linear,
    then :harmonic when the prediction's harmonic filter is on and :warp when the views are warped."""
    extras = [name for name, on in (("harmonic", defaults.harmonic_mm), ("warp", defaults.warp_mm)) if on]
    head = "" if defaults.head == "linear" and not extras else f":{defaults.head}"
    return f"{defaults.graph}:{defaults.encoder}{head}" + "".join(f":{e}" for e in extras)


def phantom_folders(cache: Path, style: str, cohort_seed: int, n: int, spacing_mm: float | None) -> list[Path]:
    """n heart phantoms of one style as subject folders under `cache` (made once, then reused)."""
    folders = []
    for s in subject_seeds(cohort_seed, n):
        tag = "native" if spacing_mm is None else f"{spacing_mm:g}mm"
        folder = cache / f"heart_{style}_{tag}_{s}"
        if not folder.exists():
            spacing = None if spacing_mm is None else np.full(3, spacing_mm)
            write_subject(folder, "heart", s, spacing_mm=spacing, style=style)
        folders.append(folder)
    return folders


def trivial_masks(task, train_subject: io.Subject, subject: io.Subject) -> dict[str, np.ndarray]:
    """The task's trivial predictor fitted on `train_subject`, placed at `subject`'s landmark."""
    return task.trivial_masks(train_subject.masks, train_subject.affine,
                              subject.landmarks_mm[task.landmark], subject.affine, subject.shape)


def scores(masks: dict[str, np.ndarray], subject: io.Subject) -> dict[str, dict[str, float]]:
    """Structure -> DSC, ASSD (mm), HD95 (mm) against the subject's reference masks."""
    return {s: {"dsc": v["dice"], "assd_mm": v["assd_mm"], "hd95_mm": v["hd95_mm"]}
            for s, v in score_masks(masks, subject.masks, subject.affine).items()}


def run_fold(task_name: str, model: str, train_dir: Path, test_dirs: list[Path], args, seed: int) -> dict:
    task = get_task(task_name)
    if model == VOXEL_CNN:
        return run_voxel_fold(task, train_dir, test_dirs, args, seed)
    parts = model.split("@")[0].split(":")                      # e.g. gat:conv:boundary:harmonic
    graph, encoder = parts[:2]
    head, extras = (parts[2] if len(parts) > 2 else "linear"), parts[3:]
    if not set(extras) <= {"harmonic", "warp"}:
        raise SystemExit(f"--models {model}: the parts after the head may only be 'harmonic' and 'warp'")
    spec = default_spec(task, level=args.level, graph=graph, encoder=encoder, head=head)
    pretrained = None
    if args.mae is not None and encoder.startswith("mae"):     # loaded per fold: mae-tuned trains it
        spec, pretrained = pipeline.spec_with_mae(spec, args.mae)
    config = default_config(task, level=args.level, seed=seed, steps=args.steps,
                            intensity=None if args.intensity == "default" else args.intensity == "on",
                            harmonic_mm=HARMONIC_MM if "harmonic" in extras else 0.0,
                            warp_mm=WARP_MM if "warp" in extras else 0.0)
    train_subject = io.load_subject(train_dir)
    net, config, log = fit_model(task, [train_subject], spec, config, pretrained=pretrained)
    template = icosphere(args.level)
    t0 = time.perf_counter()
    own = scores(train.predict(net, task, train_subject, config, template=template).masks, train_subject)
    tests, trivial, checks, unfiltered = [], [], [], []
    plain = replace(config, harmonic_mm=0.0)              # the same fit without the harmonic filter
    for d in test_dirs:
        subject = io.load_subject(d)
        prediction = train.predict(net, task, subject, config, template=template)
        tests.append(scores(prediction.masks, subject))
        trivial.append(scores(trivial_masks(task, train_subject, subject), subject))
        checks.append(mesh_checks(prediction))
        if config.harmonic_mm > 0:
            unfiltered.append(scores(train.predict(net, task, subject, plain, template=template).masks, subject))
    seconds = (time.perf_counter() - t0) / (len(test_dirs) + 1)
    fold = {"train": train_dir.name, "model": model, "seed": seed, "fit_seconds": log.seconds,
            "predict_seconds_per_subject": seconds, "final_loss_mm": float(np.mean(log.losses[-10:])),
            "own_scan": own, "test": tests, "trivial": trivial, "mesh_checks": checks,
            "test_subjects": [d.name for d in test_dirs], "harmonic_degrees": list(config.harmonic_degrees),
            "warp_mm": config.warp_mm}
    if unfiltered:                    # what the filter adds
        fold["test_unfiltered"] = unfiltered
    return fold


def run_voxel_fold(task, train_dir: Path, test_dirs: list[Path], args, seed: int) -> dict:
    """The voxel CNN baseline on one fold: the task's structures, cropped at the task's landmark."""
    config = voxel_cnn.VoxelCNNConfig(structures=task.structures, landmark=task.landmark, seed=seed,
                                      **({"steps": args.steps} if args.steps else {}),
                                      **(QUICK_VOXEL if args.quick else {}))
    train_subject = io.load_subject(train_dir)
    torch.manual_seed(seed)
    net = voxel_cnn.UNet3D(len(config.structures), config.widths)
    log = voxel_cnn.fit_voxel_cnn(net, [voxel_cnn.voxel_scan(train_subject, config)], config)
    t0 = time.perf_counter()
    own = scores(voxel_cnn.predict_voxel_cnn(net, train_subject, config), train_subject)
    tests, trivial = [], []
    for d in test_dirs:
        subject = io.load_subject(d)
        tests.append(scores(voxel_cnn.predict_voxel_cnn(net, subject, config), subject))
        trivial.append(scores(trivial_masks(task, train_subject, subject), subject))
    return {"train": train_dir.name, "model": VOXEL_CNN, "seed": seed, "fit_seconds": log.seconds,
            "predict_seconds_per_subject": (time.perf_counter() - t0) / (len(test_dirs) + 1),
            "final_loss": float(np.mean(log.losses[-10:])), "voxel_config": config.to_record(),
            "own_scan": own, "test": tests, "trivial": trivial, "test_subjects": [d.name for d in test_dirs]}


def mesh_checks(prediction: train.Prediction) -> dict[str, int]:
    """Self-intersecting face pairs of every predicted surface (exact, libigl), and the rays on
    which an inner surface lies outside the one around it (nested tasks)."""
    out = {f"self_intersections_{name}": int(len(metrics.self_intersections(mesh).pairs))
           for name, mesh in prediction.surfaces.items()}
    radii = list(prediction.radii_mm.values())
    if len(radii) == 2:
        out["rays_inner_outside_outer"] = int((radii[0] > radii[1]).sum())
    return out


def summary(folds: list[dict], key: str) -> dict[str, dict[str, tuple[float, float]]]:
    """structure -> metric -> (mean over folds of the per-fold test mean, std over folds)."""
    per_fold: dict[str, dict[str, list[float]]] = {}
    for f in folds:
        rows = f[key] if isinstance(f[key], list) else [f[key]]
        for structure in rows[0]:
            for metric in rows[0][structure]:
                per_fold.setdefault(structure, {}).setdefault(metric, []).append(
                    float(np.mean([r[structure][metric] for r in rows])))
    return {s: {m: (float(np.mean(v)), float(np.std(v))) for m, v in ms.items()} for s, ms in per_fold.items()}


def mae_line(run: dict) -> str:
    """A run line's words on the MAE its rows loaded (runs made before runs recorded it say nothing)."""
    if "mae" not in run:
        return ""
    return f"MAE `{run['mae']['sha256']}` pretrained on {' + '.join(run['mae']['styles'])}; "


def markdown(result: dict) -> str:
    lines = [f"# One-shot {result['task']}: one training phantom per fold, "
             f"{result['settings']['n_test']} unseen phantoms", "",
             *[f"run {i}: commit `{r['commit']}`, {r['date']}, {r['machine']}; rows {', '.join(r.get('rows', []))}; "
               f"{mae_line(r)}settings `{json.dumps(r['settings'])}`"
               for i, r in enumerate(result.get("runs", [result]))], "",
             "| style | model | rows | structure | DSC | ASSD mm | HD95 mm | folds |",
             "|---|---|---|---|---|---|---|---|"]
    for style, by_model in result["styles"].items():
        for model, folds in by_model.items():
            for key, label in (("test", "unseen"), ("test_unfiltered", "unseen, no harmonic filter"),
                               ("trivial", "trivial ball"), ("own_scan", "own training scan")):
                if not all(key in f for f in folds):
                    continue
                for structure, ms in summary(folds, key).items():
                    cells = [f"{ms[m][0]:.3f} ({ms[m][1]:.3f})" if m == "dsc" else f"{ms[m][0]:.2f} ({ms[m][1]:.2f})"
                             for m in ("dsc", "assd_mm", "hd95_mm")]
                    lines.append(f"| {style} | {model} | {label} | {structure} | " + " | ".join(cells) + f" | {len(folds)} |")
    checks = [c for by in result["styles"].values() for fs in by.values() for f in fs for c in f.get("mesh_checks", [])]
    if checks:
        lines += ["", "mesh checks over every test prediction: " + ", ".join(
            f"{k} total {sum(c[k] for c in checks)}" for k in checks[0])]
    lines += ["", "mean (standard deviation over folds) of each fold's mean over its test phantoms; "
              "fit minutes per fold: " + ", ".join(
                  f"{m} {np.mean([f['fit_seconds'] for f in fs]) / 60:.1f}"
                  for by in result["styles"].values() for m, fs in by.items())]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pericardium", choices=["pericardium", "lv-myo"])
    parser.add_argument("--styles", nargs="+", default=["fatty", "lean"], help="data_synth phantom styles")
    parser.add_argument("--models", nargs="+", help="graph:encoder[:head[:extra ...]], e.g. gem-unet:mae (the "
                        "linear read-out), gat:conv:boundary, gat:conv:boundary:harmonic (the prediction's "
                        "harmonic filter) or gem-unet:mae:boundary:warp (training views through "
                        "augment.SineWarp) (default: the task's default), or "
                        f"{VOXEL_CNN} for the one-shot 3D U-Net baseline")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--n-test", type=int, default=10)
    parser.add_argument("--steps", type=int, help="optimiser steps (default: the task's, as wof fit)")
    parser.add_argument("--intensity", choices=["default", "on", "off"], default="default",
                        help="intensity draws (pipeline.INTENSITY_DRAWS): as wof fit, or forced")
    parser.add_argument("--level", type=int, default=DEFAULT_LEVEL)
    parser.add_argument("--mae", type=Path, help="MAE checkpoint for the rows with encoder mae (default: the "
                        "shipped one); their row names get @<file stem>, e.g. gem-unet:mae:boundary@mae_both")
    parser.add_argument("--spacing-mm", type=float, help="isotropic phantom spacing (default: the style's own)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--out", type=Path, help="JSON to write (default results/one_shot_<task>.json)")
    parser.add_argument("--merge", action="store_true",
                        help="add this run's styles x models to the existing JSON (each run keeps its commit "
                             "and settings under 'runs') instead of replacing it")
    parser.add_argument("--first-fold", type=int, default=0,
                        help="start at this fold; with --merge the new folds are added after the stored "
                             "ones (which must number exactly this many)")
    parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script works")
    args = run_args(parser, QUICK)
    defaults = DEFAULTS[args.task]
    models = args.models or [model_name(defaults)]
    if args.mae is not None:                       # rows on another MAE are other rows
        models = [f"{m}@{args.mae.stem}" if m.split(":")[1:2] in (["mae"], ["mae-tuned"]) else m
                  for m in models]
    out = args.out or (RESULTS / f"one_shot_{args.task}{'_quick' if args.quick else ''}.json")
    run = {**run_record(args), "rows": [f"{style} {model}" for style in args.styles for model in models]}
    if args.merge and out.exists():
        result = json.loads(out.read_text())
        if result.get("task") != args.task:
            raise SystemExit(f"--merge: {out} holds task {result.get('task')!r}, not {args.task!r}")
        result.setdefault("runs", [{k: result[k] for k in ("commit", "date", "machine", "settings")}])
        result["runs"].append(run)
    else:
        result = {"task": args.task, **{k: run[k] for k in ("commit", "date", "machine", "settings")},
                  "runs": [run], "styles": {}}
    for style in args.styles:
        train_dirs = phantom_folders(args.cache, style, TRAIN_COHORT_SEED, args.first_fold + args.folds,
                                     args.spacing_mm)[args.first_fold:]
        test_dirs = phantom_folders(args.cache, style, TEST_COHORT_SEED, args.n_test, args.spacing_mm)
        result["styles"].setdefault(style, {})
        for model in models:
            folds = list(result["styles"][style].get(model, [])) if args.first_fold else []
            if len(folds) != args.first_fold:
                raise SystemExit(f"--first-fold {args.first_fold}: {out} holds {len(folds)} folds of "
                                 f"{style} {model}; add folds right after the stored ones")
            for i, train_dir in enumerate(train_dirs, start=args.first_fold):
                folds.append({**run_fold(args.task, model, train_dir, test_dirs, args, args.seed + i),
                              "commit": run["commit"], "steps": args.steps, "level": args.level,
                              "intensity": args.intensity})
                result["styles"][style][model] = folds
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(json.dumps(result, indent=1) + "\n")           # after every fold
                print(f"{style} {model} fold {i}: " + json.dumps(summary([folds[-1]], "test")), flush=True)
    out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
