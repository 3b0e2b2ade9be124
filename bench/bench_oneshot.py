"""Benchmark: `wof fit` (the default network for a task) and `wof predict` per subject, beside another.

Goals (issue "One-shot meshing, end to end"): the default fit of the pericardium at most 10
minutes on 2 CPU cores; prediction at most 2 s per subject, every step counted (load the
folder, cast the rays, run the network, build the meshes, voxelise the masks, write the files).
The same figures for GAT + the 1D encoder (or, where that is the default, the paper's GEM-UNet +
MAE) are printed beside, measured in the same run. Fit
time is measured over --fit-steps steps and scaled to the full schedule (steps cost the same
throughout: the views are drawn the same way at every step).

    .venv/bin/python bench/bench_oneshot.py [--task pericardium] [--fit-steps 20] [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from data_synth.cohort import write_subject
from wof_teach import io, train
from wof_teach.pipeline import DEFAULT_LEVEL, DEFAULTS, MESHES_DIR, default_config, default_spec, fit_model
from wof_teach.priors import icosphere
from wof_teach.surfaces import write_mesh
from wof_teach.tasks import get_task

FIT_GOAL_MIN, PREDICT_GOAL_S = 10.0, 2.0


def predict_steps_s(model, task, subject_dir: Path, config, template, out: Path) -> dict[str, float]:
    """Seconds of each step of one `wof predict` of one subject (as pipeline.predict_folders does)."""
    t = {}
    t0 = time.perf_counter()
    subject = io.load_subject(subject_dir, require=[task.landmark])
    t["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    origins, directions, rays = train.subject_rays(task, subject, config)
    t["rays"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    radii = train.predicted_radii(model, task, rays, template, config)
    t["network"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    surfaces = task.surfaces(template, origins, directions, radii)
    t["meshes"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    masks = task.masks(surfaces, subject.affine, subject.shape)
    t["masks"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    (out / MESHES_DIR).mkdir(parents=True, exist_ok=True)
    for name, mask in masks.items():
        io.write_mask(out / f"{name}.nii.gz", mask, subject.affine)
    for name, mesh in surfaces.items():
        write_mesh(mesh, out / MESHES_DIR / f"{name}.vtp")
    t["write"] = time.perf_counter() - t0
    t["total"] = sum(t.values())
    return t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pericardium", choices=["pericardium", "lv-myo"])
    parser.add_argument("--level", type=int, default=DEFAULT_LEVEL)
    parser.add_argument("--fit-steps", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    task = get_task(args.task)
    tmp = Path(tempfile.mkdtemp(prefix="bench_oneshot_"))
    train_dir = write_subject(tmp / "train", "heart", 12)
    test_dir = write_subject(tmp / "test", "heart", 13)
    full = default_config(task, level=args.level)
    config = default_config(task, level=args.level, steps=args.fit_steps)
    default = DEFAULTS[task.name]
    print(f"{task.name}, icosphere level {args.level}, {torch.get_num_threads()} threads, "
          f"{io.load_subject(test_dir).shape} voxels")
    print(f"{'network':>22} | fit min (full {full.steps} steps) | predict s: load rays network meshes masks write = total")
    # beside the default: GAT + the 1D encoder with the paper's linear read-out
    mine = (default.graph, default.encoder, default.head)
    other = ("gat", "conv", "linear") if mine != ("gat", "conv", "linear") else ("gem-unet", "mae", "linear")
    for graph, encoder, head in (mine, other):
        spec = default_spec(task, level=args.level, graph=graph, encoder=encoder, head=head)
        model, predict_config, log = fit_model(task, [io.load_subject(train_dir)], spec, config)
        fit_min = log.seconds / args.fit_steps * full.steps / 60
        template = icosphere(args.level)
        runs = [predict_steps_s(model, task, test_dir, predict_config, template, tmp / f"out_{graph}_{head}_{i}")
                for i in range(args.repeat + 1)][1:]                                # first: warm-up
        med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        steps = " ".join(f"{med[k]:.2f}" for k in ("load", "rays", "network", "meshes", "masks", "write"))
        print(f"{graph + '+' + encoder + ('' if head == 'linear' else '+' + head):>22} | {fit_min:6.1f} (goal {FIT_GOAL_MIN:g})          | "
              f"{steps} = {med['total']:.2f} (goal {PREDICT_GOAL_S:g})")


if __name__ == "__main__":
    main()
