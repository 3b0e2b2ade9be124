"""Benchmark: how long one synthetic subject takes to make and write, and how big it is.

Targets (issue "Synthetic CCTA phantoms"; issue 12 for the lean style): a heart subject in at
most 10 s (the fatty style at 0.9 mm, the lean style at its own drawn spacing under its voxel
budget), a coronary patch in at most 5 s on a 2-core CPU, at most 50 MB per subject on disk.
Each figure is the median of --repeat runs with different seeds; the split into drawing the
phantom, rendering and writing shows where the time goes.

    .venv/bin/python bench/bench_data_synth.py [--repeat 3] [--style fatty lean]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from data_synth import styles
from data_synth.cohort import KINDS, TRUTH_FILE, truth_json, truth_record
from wof_teach import io

TARGETS_S = {"heart": 10.0, "coronary": 5.0}
TARGET_MB = 50.0
# The fatty style is timed at fixed spacings; the lean style at the spacing it draws (None).
SPACING_MM = {("fatty", "heart"): np.array([0.9, 0.9, 0.9]), ("fatty", "coronary"): np.array([0.35, 0.35, 0.35]),
              ("lean", "heart"): None}


def one_subject(style: str, kind: str, seed: int, folder: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    phantom = styles.draw_phantom(style, seed)
    t1 = time.perf_counter()
    subject, scan = styles.make_scan(style, kind, KINDS.index(kind), phantom, seed, SPACING_MM[style, kind])
    t2 = time.perf_counter()
    truth = truth_json(truth_record(kind, seed, phantom, scan, style=style))
    io.save_subject(subject, folder, extra_files={TRUTH_FILE: truth})
    t3 = time.perf_counter()
    size_mb = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6
    return {"draw_s": t1 - t0, "render_s": t2 - t1, "write_s": t3 - t2, "total_s": t3 - t0,
            "size_mb": size_mb, "voxels_m": float(np.prod(subject.shape)) / 1e6,
            "spacing_mm": subject.spacing_mm}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--style", nargs="+", choices=styles.STYLES, default=list(styles.STYLES))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for style, kind in ((s, k) for s in args.style for k in KINDS if (s, k) in SPACING_MM):
            runs = [one_subject(style, kind, 1000 + r, Path(tmp) / f"{style}_{kind}_{r}") for r in range(args.repeat)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0] if k != "spacing_mm"}
            ok = med["total_s"] <= TARGETS_S[kind] and max(r["size_mb"] for r in runs) <= TARGET_MB
            spacing = " / ".join("x".join(f"{v:.2f}" for v in r["spacing_mm"]) for r in runs)
            print(f"{style:5s} {kind:8s} spacing {spacing} mm, {med['voxels_m']:.2f} M voxels: "
                  f"median {med['total_s']:.2f} s (draw {med['draw_s']:.2f}, render {med['render_s']:.2f}, "
                  f"write {med['write_s']:.2f}) vs target {TARGETS_S[kind]:.0f} s "
                  f"= {med['total_s'] / TARGETS_S[kind]:.2f} of it; {med['size_mb']:.1f} MB on disk "
                  f"(target {TARGET_MB:.0f} MB) -> {'within target' if ok else 'OVER TARGET'}")


if __name__ == "__main__":
    main()
