"""Benchmark: `wof fit --task lumen` (the default network) and `wof predict` per subject, beside GAT.

Both networks with the default encoder and head (pipeline.LUMEN_DEFAULT_ENCODER, _HEAD) and the
painted training copy (its painting time is added to the fit once).

Goals (issue "One-shot coronary lumen meshing"): the default lumen fit at most 10 minutes on 2
CPU cores; prediction at most 2 s per subject with four vessels, every step counted (load the
folder, cast the rays and run the network on every vessel, close the meshes, voxelise the mask,
write the files). GAT with the tube prior is measured beside it in the same run. Fit time is
measured over --fit-steps steps and scaled to the full schedule (every step draws 10 crops of
the same length, so steps cost the same throughout).

    .venv/bin/python bench/bench_lumen.py [--fit-steps 10] [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from data_synth.cohort import write_subject
from wof_teach import io, raycast
from wof_teach.pipeline import LUMEN_DEFAULT_ENCODER, LUMEN_DEFAULT_GRAPH, LUMEN_DEFAULT_HEAD, MESHES_DIR
from wof_teach.surfaces import capped, write_mesh
from wof_teach.tasks.lumen import (LUMEN, N_SAMPLES, RAY_LENGTH_MM, STEP_MM, lumen_mask, lumen_surface,
                                   vessel_rays)
from wof_teach.train_lumen import LumenFitConfig, build_lumen_model, fit_lumen, vessels_for_fit

FIT_GOAL_MIN, PREDICT_GOAL_S = 10.0, 2.0
TRAIN_SEED, TEST_SEED = 101, 202          # coronary patches; 202 holds four vessels (LM, LAD, LCx, RCA)


@torch.no_grad()
def predict_steps_s(model, prior: str, subject_dir: Path, out: Path) -> dict[str, float]:
    """Seconds of each step of one `wof predict` of one lumen subject (as pipeline.predict_folders)."""
    t = {}
    t0 = time.perf_counter()
    subject = io.load_subject(subject_dir, require=[io.CENTERLINES])
    t["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    caster = raycast.image_caster(subject.image_hu, subject.affine)
    rays = [vessel_rays(c, prior) for c in subject.centerlines]
    samples = [caster.sample(r.origins_mm.float(), r.directions.float(), N_SAMPLES, STEP_MM) for r in rays]
    t["rays"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    radii = [model(s, r.graph)[:, 0].double().clamp(0, 1) * RAY_LENGTH_MM for s, r in zip(samples, rays)]
    t["network"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    surfaces = [lumen_surface(r, rad) for r, rad in zip(rays, radii)]
    closed = [capped(s) for s in surfaces]
    t["meshes"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mask = lumen_mask(surfaces, subject.affine, subject.image_hu.shape)
    t["mask"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    (out / MESHES_DIR).mkdir(parents=True, exist_ok=True)
    io.write_mask(out / f"{LUMEN}.nii.gz", mask, subject.affine)
    for r, mesh in zip(rays, closed):
        write_mesh(mesh, out / MESHES_DIR / f"{LUMEN}_{r.name}.vtp")
    t["write"] = time.perf_counter() - t0
    t["total"] = sum(t.values())
    return t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fit-steps", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--prior", default="tube", choices=["tube", "cylinder"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message=".*radius of curvature.*")
    tmp = Path(tempfile.mkdtemp(prefix="bench_lumen_"))
    train_dir = write_subject(tmp / "train", "coronary", TRAIN_SEED)
    test_dir = write_subject(tmp / "test", "coronary", TEST_SEED)
    test = io.load_subject(test_dir)
    full = LumenFitConfig(prior=args.prior)
    config = LumenFitConfig(prior=args.prior, steps=args.fit_steps)
    start = time.perf_counter()              # the painted copies are made once per fit: counted once
    vessels = vessels_for_fit(io.load_subject(train_dir), config)
    paint_s = time.perf_counter() - start
    print(f"lumen, {args.prior} prior, {torch.get_num_threads()} threads; test patch {test.image_hu.shape} "
          f"voxels, {len(test.centerlines)} vessels ({', '.join(c.name for c in test.centerlines)})")
    print(f"{'network':>10} | fit min (full {full.steps} steps) | predict s: load rays network meshes mask write = total")
    for graph in dict.fromkeys((LUMEN_DEFAULT_GRAPH, "gat")):
        torch.manual_seed(0)
        model = build_lumen_model(graph, encoder=LUMEN_DEFAULT_ENCODER, head=LUMEN_DEFAULT_HEAD)
        log = fit_lumen(model, vessels, config)
        fit_min = (log.seconds / args.fit_steps * full.steps + paint_s) / 60
        model.eval()
        runs = [predict_steps_s(model, args.prior, test_dir, tmp / f"out_{graph}_{i}")
                for i in range(args.repeat + 1)][1:]                                  # first: warm-up
        med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        steps = " ".join(f"{med[k]:.2f}" for k in ("load", "rays", "network", "meshes", "mask", "write"))
        print(f"{graph:>10} | {fit_min:6.1f} (goal {FIT_GOAL_MIN:g})          | {steps} = {med['total']:.2f} "
              f"(goal {PREDICT_GOAL_S:g})")


if __name__ == "__main__":
    main()
