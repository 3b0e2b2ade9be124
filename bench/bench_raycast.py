"""Benchmark: ray casting from one seed (icosphere 4) and along a centerline (tube level 4).

Targets (issue "Geometric priors and ray casting"): icosphere-4 rays (2562 x 256 samples at
0.5 mm) in at most 10 ms on 2 cores and at least 5x faster than scipy's map_coordinates on the
same rays in the same run (the paper reports 81 ms on CPU). Also tube level 4: 48 angles x 100
rings x 32 samples at 0.2 mm. Figures are medians of --repeat calls after one warm-up.

    .venv/bin/python bench/bench_raycast.py [--repeat 31]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from timing import median_ms
from scipy.ndimage import map_coordinates

from data_synth import cohort
from wof_teach import priors, raycast

TARGET_MS, TARGET_SPEEDUP = 10.0, 5.0


def voxel_coordinates(affine: np.ndarray, origins: np.ndarray, dirs: np.ndarray, n: int, step: float) -> np.ndarray:
    """(3, R * n) voxel coordinates of every sample, for map_coordinates."""
    t = step * np.arange(1, n + 1)
    pts = (origins[:, None] + t[None, :, None] * dirs[:, None]).reshape(-1, 3)
    return np.linalg.solve(affine[:3, :3], (pts - affine[:3, 3]).T)


def reference(volume: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    return map_coordinates(volume, ijk, order=1, mode="grid-constant", cval=raycast.AIR_HU, prefilter=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=31)
    args = parser.parse_args()
    subject, _ = cohort.make_subject("heart", 5)
    volume = torch.tensor(subject.image_hu, dtype=torch.float32)
    affine = torch.tensor(subject.affine)
    print(f"volume {tuple(volume.shape)} float32, spacing {np.round(subject.spacing_mm, 3)} mm, "
          f"rotated affine; {torch.get_num_threads()} threads")

    ico = priors.icosphere(4)
    sphere = raycast.template_rays(ico, torch.tensor(subject.landmarks_mm["pericardium_center"]))
    centerline = next(c for c in subject.centerlines if c.name == "LAD").points_mm
    tube = priors.tube(torch.tensor(centerline[40:141]), 4)             # 50 mm of mid LAD: 100 rings
    tube_rays = raycast.template_rays(tube)
    cases = [("icosphere-4", sphere, raycast.SPHERE_SAMPLES, raycast.SPHERE_STEP_MM),
             (f"tube-4 ({tube.rings.origins_mm.shape[0]} rings)", tube_rays, raycast.TUBE_SAMPLES,
              raycast.TUBE_STEP_MM)]
    caster = raycast.RayCaster(volume, affine)
    prep_ms = median_ms(lambda: raycast.RayCaster(volume, affine), args.repeat)
    vol_np, aff_np = subject.image_hu.astype(np.float32), subject.affine
    for name, (origins, dirs), n, step in cases:
        o, d = origins.to(torch.float32), dirs.to(torch.float32)
        ours = median_ms(lambda: caster.sample(o, d, n, step), args.repeat)
        one_off = median_ms(lambda: raycast.sample_rays(volume, affine, o, d, n, step), args.repeat)
        ijk = voxel_coordinates(aff_np, origins.double().numpy(), dirs.double().numpy(), n, step)
        # the baseline gets its coordinates for free; ours computes them inside every call
        ref = median_ms(lambda: reference(vol_np, ijk), max(3, args.repeat // 4))
        diff = np.abs(caster.sample(o, d, n, step).numpy().ravel() - reference(vol_np, ijk)).max()
        verdict = ""
        if name.startswith("icosphere"):
            ok = ours <= TARGET_MS and ref / ours >= TARGET_SPEEDUP
            verdict = f" -> target <= {TARGET_MS:.0f} ms and >= {TARGET_SPEEDUP:.0f}x: {'met' if ok else 'NOT met'}"
        print(f"{name:22s} {len(o):6d} rays x {n:3d}: RayCaster.sample {ours:6.2f} ms, sample_rays "
              f"(incl. preparing the volume) {one_off:6.2f} ms, map_coordinates (coordinates given) {ref:6.2f} ms, "
              f"speed-up {ref / ours:4.1f}x, max |diff| {diff:.2e} HU{verdict}")
    print(f"preparing a RayCaster for this volume: {prep_ms:.2f} ms")


if __name__ == "__main__":
    main()
