"""Benchmark: forward time of the graph networks at icosphere and tube levels 4, 5, 6 (CPU).

Beside the paper's appendix table B (CPU): GAT icosphere-4 0.061 s, GEM-CNN icosphere-4 0.129 s,
GEM-UNet icosphere-4 0.215 s. Targets: GEM-CNN icosphere-4 forward at most 60 ms on 2 cores, cost
growing at most linearly with the vertices; GEM-UNet icosphere-4 at most 100 ms. Geometry
precompute is timed apart (it is cached per mesh). Medians of --repeat calls after a warm-up, inputs of 64 scalars per vertex.

    .venv/bin/python bench/bench_nn.py [--repeat 11]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from timing import median_ms

from wof_teach import priors
from wof_teach.nn import GAT, GEMCNN, GEMUNet
from wof_teach.nn.gem_geometry import compute_gem_geometry

PAPER_CPU_S = {("GAT", "icosphere", 4): 0.061, ("GEM-CNN", "icosphere", 4): 0.129,
               ("GEM-UNet", "icosphere", 4): 0.215}
IN_CHANNELS = 64


def meshes():
    line = np.stack([np.zeros(400), np.zeros(400), np.linspace(0, 99.75, 400)], axis=1)   # 100 mm
    for level in (4, 5, 6):
        yield "icosphere", level, priors.icosphere(level)
    for level in (4, 5, 6):
        yield "tube", level, priors.tube(torch.tensor(line), level, radius_mm=2.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=11)
    args = parser.parse_args()
    models = {"GAT": GAT(IN_CHANNELS, 1), "GEM-CNN": GEMCNN(IN_CHANNELS, 1),
              "GEM-UNet": GEMUNet(IN_CHANNELS, 1)}
    print(f"{torch.get_num_threads()} threads; parameters: "
          + ", ".join(f"{k} {sum(p.numel() for p in m.parameters())}" for k, m in models.items()))
    base = {}
    for kind, level, mesh in meshes():
        x = torch.randn(mesh.n_vertices, IN_CHANNELS)
        row = f"{kind:9s} level {level}: {mesh.n_vertices:7d} vertices"
        for name, model in models.items():
            model.eval()
            with torch.no_grad():
                ms = median_ms(lambda: model(x, mesh), args.repeat if mesh.n_vertices < 50_000 else 3)
            key = (name, kind)
            base.setdefault(key, (mesh.n_vertices, ms))
            per_vertex = (ms / base[key][1]) / (mesh.n_vertices / base[key][0])
            paper = PAPER_CPU_S.get((name, kind, level))
            row += f" | {name} {ms:8.1f} ms ({per_vertex:.2f}x per vertex vs level 4"
            row += f"; paper {1e3 * paper:.0f} ms)" if paper else ")"
        row += f" | GEM geometry {median_ms(lambda: compute_gem_geometry(mesh), 3):.1f} ms"
        print(row)


if __name__ == "__main__":
    main()
