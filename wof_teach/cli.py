"""The `wof` command: one entry point for the library's long-running steps.

Chapter "Introduction" (set-up). Subcommands are added as the library grows (DESIGN.md lists
pretrain, fit, predict and evaluate); each turns bad input into one line on stderr naming the
file or argument and what is wrong, with exit code 2.

    wof --version
    wof doctor          check that this machine can run the book (torch, off-screen 3D)
    wof pretrain --data DIR... --out mae.pt [--config teach|paper] [--steps N] [--resume]
    wof fit      --task pericardium|lv-myo|lumen --train SUBJECT [...] --out model.pt
                 [--model gat|gem-cnn|gem-unet] [--encoder conv|mae|mae-tuned] [--head linear|boundary]
                 [--prior tube|cylinder] [--vessel NAME ...] [--steps N] [--seed S]
    wof predict  --model model.pt --subject SUBJECT [...] --out OUTDIR [--format .vtp .stl .ply]

Data-parallel pretraining: launch the same command under torchrun, e.g.
    torchrun --nproc_per_node 2 -m wof_teach.cli pretrain --data phantoms/ --out mae.pt
    torchrun --nproc_per_node 8 $(which wof) pretrain --config paper --data scans/ --out mae.pt
Each process takes an equal share of every batch (gloo on CPUs; nccl, one GPU each, on GPUs).
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path
from importlib import metadata
from typing import Callable, Sequence

EXIT_OK = 0
EXIT_FAILED_CHECK = 1
EXIT_BAD_INPUT = 2


def _version() -> str:
    try:
        return metadata.version("wof-teach")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


def _check_torch() -> str:
    import torch

    x = torch.linspace(0.0, 1.0, 5, dtype=torch.float64)
    if not torch.allclose(x.sum(), torch.tensor(2.5, dtype=torch.float64)):
        raise RuntimeError("torch arithmetic gave a wrong sum")
    return f"torch {torch.__version__}, {torch.get_num_threads()} threads"


def _check_library() -> str:
    """The packages `wof fit` / `wof predict` / `wof pretrain` import (pyproject's dependencies)."""
    found = []
    for module, dist in (("numpy", "numpy"), ("scipy", "scipy"), ("skimage", "scikit-image"),
                         ("nibabel", "nibabel"), ("torch_geometric", "torch-geometric"), ("e3nn", "e3nn"),
                         ("pymeshlab", "pymeshlab"), ("igl", "libigl")):
        __import__(module)
        found.append(f"{dist} {metadata.version(dist)}")
    from wof_teach import train  # noqa: F401  (the engine imports every module the command needs)

    return ", ".join(found)


def _book_extras_missing() -> list[str]:
    """The book's packages (pip install 'wof-teach[viz]') that this environment lacks."""
    import importlib.util

    return [m for m in ("pyvista", "anywidget", "ipywidgets", "matplotlib") if importlib.util.find_spec(m) is None]


def _check_offscreen_3d() -> str:
    missing = _book_extras_missing()
    if missing:
        raise SkippedCheck(f"{', '.join(missing)} not installed: the command works without them; the book and "
                           "the 3D views need pip install 'wof-teach[viz]'")
    import numpy as np

    from wof_teach import viz

    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    view = viz.render_static(viz.scene((vertices, faces), window_size=(160, 120)))
    if len(view.png) < 500 or len(view.vtkjs_html) < 100_000:
        raise RuntimeError("the off-screen render came back empty")
    return f"PNG {len(view.png) / 1e3:.0f} kB, vtk.js page {len(view.vtkjs_html) / 1e6:.1f} MB"


class SkippedCheck(Exception):
    """A check that does not apply to this installation (reported, not failed)."""


CHECKS: dict[str, Callable[[], str]] = {
    "torch": _check_torch,
    "library (wof fit / predict / pretrain)": _check_library,
    "off-screen 3D (pyvista/VTK)": _check_offscreen_3d,
}


def doctor_command(args: argparse.Namespace) -> int:
    """Run every check in CHECKS and print one line each; exit 1 if any failed."""
    print(f"wof-teach {_version()} on Python {platform.python_version()} ({platform.machine()})")
    failed = 0
    for name, check in CHECKS.items():
        try:
            print(f"  ok    {name}: {check()}")
        except SkippedCheck as why:
            print(f"  skip  {name}: {why}")
        except Exception as err:  # report every failing check, not just the first
            failed += 1
            print(f"  FAIL  {name}: {type(err).__name__}: {err}")
    return EXIT_FAILED_CHECK if failed else EXIT_OK


def pretrain_command(args: argparse.Namespace) -> int:
    """Pretrain a spherical MAE on rays from the pericardium landmarks of every subject under --data."""
    from wof_teach.pretrain_run import pretrain_folders

    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"--out {out}: is a folder; name the checkpoint file to write (e.g. {out / 'mae.pt'})")
    if out.exists() and not args.resume:
        raise ValueError(f"--out {out}: exists; pass --resume to continue it, or choose another file")
    if args.resume and not out.is_file():
        raise ValueError(f"--out {out}: --resume needs this checkpoint, and there is none")
    changes = {k: v for k, v in [("steps", args.steps), ("batch_size", args.batch_size),
                                 ("learning_rate", args.lr), ("mask_ratio", args.mask_ratio),
                                 ("level", args.level), ("seed", args.seed)] if v is not None}
    run = pretrain_folders(args.data, out, args.config, resume=args.resume,
                           save_every=args.save_every, progress=not args.no_progress, **changes)
    if run.rank == 0 and run.log.losses:
        print(f"wof pretrain: {run.config_name} MAE, {run.n_subjects} subjects, step {run.config.steps}, "
              f"masked-ray MSE {run.log.losses[-1]:.4f}, {run.log.seconds / 60:.1f} min; wrote {out}")
    return EXIT_OK


def fit_command(args: argparse.Namespace) -> int:
    """Fit a one-shot model on annotated subject folders and write its checkpoint."""
    from wof_teach import pipeline

    if args.task == "lumen":
        return _fit_lumen(args, pipeline)
    sphere_only = [f"--{k}" for k in ("prior", "vessel") if getattr(args, k) is not None]
    if sphere_only:
        raise ValueError(f"{' '.join(sphere_only)}: only for --task lumen (the {args.task} task casts "
                         f"from a landmark)")
    if args.harmonic_mm is not None and args.harmonic_mm < 0:
        raise ValueError(f"--harmonic-mm {args.harmonic_mm}: give a threshold in mm, or 0 for no filter")
    extra = {} if args.harmonic_mm is None else {"harmonic_mm": args.harmonic_mm}
    result = pipeline.fit_checkpoint(args.task, args.train, args.out, graph=args.model,
                                     encoder=args.encoder, head=args.head,
                                     level=pipeline.DEFAULT_LEVEL if args.level is None else args.level,
                                     steps=args.steps, seed=args.seed, mae_path=args.mae,
                                     progress=not args.no_progress, **extra)
    print(f"wof fit: {args.task}, {len(result.losses)} steps in {result.seconds / 60:.1f} min, "
          f"last loss {result.losses[-1]:.2f} mm; wrote {result.path}")
    return EXIT_OK


def _fit_lumen(args: argparse.Namespace, pipeline) -> int:
    """`wof fit --task lumen`: the tube model on the subjects' centerlines (train_lumen)."""
    sphere_only = [f"--{k.replace('_', '-')}" for k in ("level", "harmonic_mm") if getattr(args, k) is not None]
    if sphere_only:
        raise ValueError(f"{' '.join(sphere_only)}: not for --task lumen (its rays, 48 per ring, are "
                         f"the paper's; choose --model, --encoder, --head and --prior)")
    if args.mae is not None:
        raise ValueError(f"--mae {args.mae}: not for --task lumen (the MAE encodes 256-sample sphere "
                         f"rays; the lumen's are 32 samples)")
    if args.encoder is not None and args.encoder.startswith("mae"):
        raise ValueError(f"--encoder {args.encoder}: not for --task lumen (the MAE encodes 256-sample "
                         f"sphere rays; the lumen's are 32 samples): choose conv or conv-pos")
    result = pipeline.fit_lumen_checkpoint(args.train, args.out, graph=args.model, encoder=args.encoder,
                                           head=args.head, prior=args.prior,
                                           vessels=args.vessel, steps=args.steps, seed=args.seed,
                                           progress=not args.no_progress)
    print(f"wof fit: lumen, {len(result.losses)} steps in {result.seconds / 60:.1f} min, "
          f"last loss {result.losses[-1]:.3f} mm^2; wrote {result.path}")
    return EXIT_OK


def predict_command(args: argparse.Namespace) -> int:
    """Mesh subject folders with a fitted model: masks/ and meshes/ per subject."""
    from wof_teach import pipeline

    folders = pipeline.predict_folders(args.model, args.subject, args.out, formats=args.format,
                                       overwrite=args.overwrite, progress=not args.no_progress)
    print(f"wof predict: {len(folders)} subject{'s' if len(folders) > 1 else ''}; wrote {args.out}")
    return EXIT_OK


def evaluate_command(args: argparse.Namespace) -> int:
    """Score predicted masks (and meshes) against reference subjects: a table, or JSON with --json."""
    import json

    from wof_teach import evaluate as scoring

    results = scoring.evaluate(args.pred, args.ref, convention=args.convention)
    print(json.dumps(scoring.to_json(results), indent=2) if args.json else scoring.format_table(results))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wof", description="World of Forms, taught: one-shot "
                                     "surface meshing in coronary CT angiography.")
    parser.add_argument("--version", action="version", version=f"wof-teach {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("doctor", help="check that this machine can run the library and the book")
    p.set_defaults(run=doctor_command)
    p = sub.add_parser("pretrain", help="pretrain a spherical MAE on rays from many scans (torchrun for several processes)")
    p.add_argument("--data", nargs="+", required=True, metavar="DIR",
                   help="subject folders, or folders of subject folders (each needs landmarks.json "
                        "with pericardium_center)")
    p.add_argument("--out", required=True, help="checkpoint file to write (written atomically)")
    p.add_argument("--config", default="teach", choices=["teach", "paper"], help="model size (default teach)")
    p.add_argument("--steps", type=int, help="optimiser steps to reach (default: the config's)")
    p.add_argument("--batch-size", type=int, help="global batch, split over the processes")
    p.add_argument("--lr", type=float, help="peak learning rate")
    p.add_argument("--mask-ratio", type=float, help="fraction of rays hidden (default 0.95; the "
                                                  "authors' released configs use 0.98)")
    p.add_argument("--level", type=int, help="icosphere level of the rays (default: the config's, "
                                              "teach 3 = 642 rays, paper 4 = 2562)")
    p.add_argument("--seed", type=int, help="seed of the initial weights and of every view and mask")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint at --out")
    p.add_argument("--save-every", type=int, default=100, help="write the checkpoint every N steps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=pretrain_command)

    p = sub.add_parser("fit", help="fit a one-shot model on one (or a few) annotated subject folders")
    p.add_argument("--task", required=True, choices=["pericardium", "lv-myo", "lumen"], help="what to mesh")
    p.add_argument("--train", nargs="+", required=True, metavar="SUBJECT",
                   help="annotated subject folders (the task's masks and landmark; for the lumen "
                        "masks/lumen.nii.gz and centerlines.json)")
    p.add_argument("--out", required=True, help="checkpoint file to write (atomically)")
    p.add_argument("--model", choices=["gat", "gem-cnn", "gem-unet"],
                   help="graph network (default: gat for the pericardium, gem-unet for the LV and "
                        "the lumen; see pipeline.DEFAULTS for the measurements behind them)")
    p.add_argument("--prior", choices=["tube", "cylinder"],
                   help="lumen only: the graph follows the centerline (tube, default) or is straight "
                        "(cylinder)")
    p.add_argument("--vessel", nargs="+", metavar="NAME",
                   help="lumen only: train on these vessels of centerlines.json (one: the paper's "
                        "'CL'); default every vessel ('Pat')")
    p.add_argument("--encoder", choices=["conv", "conv-pos", "mae", "mae-tuned"],
                   help="ray encoder: the 1D ResNet (conv-pos: with a ray-position channel), the "
                        "shipped MAE frozen, or fine-tuned (default: conv for the pericardium, mae for the LV, "
                        "conv-pos for the lumen)")
    p.add_argument("--mae", metavar="FILE",
                   help="with --encoder mae or mae-tuned: the pretrained MAE to encode the rays with "
                        "(a wof pretrain checkpoint; default the shipped one, pretrained on phantoms)")
    p.add_argument("--head", choices=["linear", "boundary"],
                   help="read-out: the paper's linear layer on each vertex's graph feature, or the "
                        "boundary head (a soft argmax on the ray's own samples under the graph's "
                        "prior; see nn.boundary); default: the task's, pipeline.DEFAULTS")
    p.add_argument("--level", type=int, help="icosphere level of the template (default 3 "
                                              "= 642 rays on CPU; the paper uses 4)")
    p.add_argument("--steps", type=int, help="optimiser steps of 10 views (default: the task's; "
                                              "appendix A.3 is 280)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights and of every view")
    p.add_argument("--harmonic-mm", type=float, metavar="MM",
                   help="prediction's harmonic filter: radii further than MM from a robust smooth fit "
                        "of the shape become the fit (sphere_functions; 0: off); default: the task's, "
                        "pipeline.DEFAULTS (3 for the pericardium, off for the LV)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=fit_command)

    p = sub.add_parser("predict", help="mesh subject folders with a fitted model")
    p.add_argument("--model", required=True, help="checkpoint written by wof fit")
    p.add_argument("--subject", nargs="+", required=True, metavar="SUBJECT",
                   help="subject folders (image and the task's landmark, or centerlines.json for the lumen)")
    p.add_argument("--out", required=True, help="output folder (one subject: straight into it; "
                                                "several: one folder each, named after it)")
    p.add_argument("--format", nargs="+", default=[".vtp"], metavar="EXT",
                   help="mesh formats among .vtp .stl .ply (default .vtp)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=predict_command)

    p = sub.add_parser("evaluate", help="score predicted masks and meshes against reference subjects")
    p.add_argument("--pred", required=True, help="a wof predict output folder, or a folder of them")
    p.add_argument("--ref", required=True, help="the reference subject folder, or a folder of "
                                                "subjects matched to the predictions by name")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--convention", default="deepmind", choices=["deepmind", "monai"],
                   help="surface-distance convention (default deepmind: area-weighted surfels)")
    p.set_defaults(run=evaluate_command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "run", None) is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.run(args)
    except (ValueError, OSError) as err:   # OSError: unreadable or unwritable files
        print(f"wof {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
