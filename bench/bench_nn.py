"""Benchmark the graph networks (CPU): parameters, gauge error, geometry precompute, forward times.

Beside the paper's appendix table B (CPU): GAT icosphere-4 0.061 s, GEM-CNN icosphere-4 0.129 s,
GEM-UNet icosphere-4 0.215 s. Targets: GEM-CNN icosphere-4 forward at most 60 ms on 2 cores, cost
growing at most linearly with the vertices; GEM-UNet icosphere-4 at most 100 ms; the GEM geometry
precompute at icosphere 4 at most 10 ms, printed twice: the geometry alone (gauges, log maps,
transport, ring weights: the counterpart of gem_cnn's precompute, which holds per edge the ring
weights times exp(i m theta)), and with the per-layer operators our GEMConv also keeps (those
angles combined with the transport and summed per vertex, which is what makes its forward fast); relabel + rigid rotation of icosphere 3 changing an
untrained GEM-CNN by at most 2.6e-2 (mean of 5 seeds). Each figure is printed beside the one
measured before issue 14 (performance-facts.md, same machine, 2 threads) and the reference
gem_cnn's. Medians of --repeat calls after a warm-up, inputs of 64 scalars per vertex.

    .venv/bin/python bench/bench_nn.py [--repeat 11] [--threads 2] [--skip-priors]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from timing import median_ms

from wof_teach import priors
from wof_teach.nn import GAT, GEMCNN, GEMConv, GEMUNet, gem_geometry
from wof_teach.nn.gem import slot_operator
from wof_teach.nn.invariance import relabel_rotation_change
from wof_teach.priors import Mesh

PAPER_CPU_S = {("GAT", "icosphere", 4): 0.061, ("GEM-CNN", "icosphere", 4): 0.129,
               ("GEM-UNet", "icosphere", 4): 0.215}
IN_CHANNELS = 64
LEVELS = (3, 4, 5, 6)
# performance-facts.md, measured 2026-12-15 before issue 14 (wof_teach / the gem_cnn package):
BEFORE_FORWARD_MS = {3: 11.4, 4: 36.8, 5: 157, 6: 632}
BEFORE_PRECOMPUTE_MS = {3: 15, 4: 58, 5: 253, 6: 1240}
GEM_CNN_PRECOMPUTE_MS = {3: 3.8, 4: 9.4, 5: 36, 6: 135}
BEFORE_GAUGE_ERROR = (3.6e-2, 5.6e-2)     # mean, max over 5 seeds
GEM_CNN_GAUGE_ERROR = (1.3e-2, 2.0e-2)
GAUGE_SEEDS = 5


def geometry_only(template: Mesh, model: GEMCNN) -> Mesh:
    """The GEM geometry of a fresh Mesh of the same vertices and faces (edges, normals, gauges,
    log maps, transport, ring weights): the counterpart of the reference gem_cnn's precompute."""
    fresh = Mesh(template.vertices, template.faces)
    gem_geometry(fresh, n_rings=model.n_rings)
    return fresh


def precompute(template: Mesh, model: GEMCNN) -> None:
    """Everything a GEM-CNN keeps about a mesh, from nothing: the geometry (`geometry_only`) and
    every convolution's operator (`slot_operator`)."""
    geometry = gem_geometry(geometry_only(template, model), n_rings=model.n_rings)
    for conv in model.modules():
        if isinstance(conv, GEMConv):
            slot_operator(geometry, conv.in_order, conv.out_order, torch.float32,
                          template.vertices.device)


def gauge_change(seed: int) -> float:
    """Relative change of an untrained GEM-CNN's output (64 -> 1, 3 blocks of width 16, order 2,
    7 samples) on icosphere 3 when the mesh is relabelled and rigidly rotated (float32)."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mesh, model = priors.icosphere(3), GEMCNN(IN_CHANNELS, 1)
    x = torch.randn(mesh.n_vertices, IN_CHANNELS, generator=generator)
    return relabel_rotation_change(model, mesh, x, generator)


def priors_table(models: dict, repeat: int) -> None:
    """Forward times of every model on icosphere and tube levels 4, 5, 6."""
    line = np.stack([np.zeros(400), np.zeros(400), np.linspace(0, 99.75, 400)], axis=1)   # 100 mm
    meshes = [("icosphere", level, priors.icosphere(level)) for level in (4, 5, 6)]
    meshes += [("tube", level, priors.tube(torch.tensor(line), level, radius_mm=2.0))
               for level in (4, 5, 6)]
    base = {}
    for kind, level, mesh in meshes:
        x = torch.randn(mesh.n_vertices, IN_CHANNELS)
        row = f"{kind:9s} level {level}: {mesh.n_vertices:7d} vertices"
        for name, model in models.items():
            with torch.no_grad():
                ms = median_ms(lambda: model(x, mesh), repeat if mesh.n_vertices < 50_000 else 3)
            key = (name, kind)
            base.setdefault(key, (mesh.n_vertices, ms))
            per_vertex = (ms / base[key][1]) / (mesh.n_vertices / base[key][0])
            paper = PAPER_CPU_S.get((name, kind, level))
            row += f" | {name} {ms:8.1f} ms ({per_vertex:.2f}x per vertex vs level 4"
            row += f"; paper {1e3 * paper:.0f} ms)" if paper else ")"
        print(row, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=11)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-priors", action="store_true", help="leave out the levels 4-6 table")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    models = {"GAT": GAT(IN_CHANNELS, 1).eval(), "GEM-CNN": GEMCNN(IN_CHANNELS, 1).eval(),
              "GEM-UNet": GEMUNet(IN_CHANNELS, 1).eval()}
    print(f"{torch.get_num_threads()} threads; parameters: "
          + ", ".join(f"{k} {sum(p.numel() for p in m.parameters()):,}" for k, m in models.items())
          + " (paper 84.6K, 86.2K, 326K)")

    changes = [gauge_change(seed) for seed in range(GAUGE_SEEDS)]
    print(f"relabel + rotation, icosphere 3, {GAUGE_SEEDS} seeds: mean {statistics.mean(changes):.1e}"
          f" / max {max(changes):.1e} (before {BEFORE_GAUGE_ERROR[0]:.1e} / {BEFORE_GAUGE_ERROR[1]:.1e};"
          f" gem_cnn {GEM_CNN_GAUGE_ERROR[0]:.1e} / {GEM_CNN_GAUGE_ERROR[1]:.1e})", flush=True)

    cnn, unet = models["GEM-CNN"], models["GEM-UNet"]
    for level in LEVELS:
        mesh = priors.icosphere(level)
        repeat = args.repeat if level < 6 else 3
        x = torch.randn(mesh.n_vertices, IN_CHANNELS)
        geo_ms = median_ms(lambda: geometry_only(mesh, cnn), repeat)
        pre_ms = median_ms(lambda: precompute(mesh, cnn), repeat)
        with torch.no_grad():
            cnn_ms = median_ms(lambda: cnn(x, mesh), repeat)
            unet_ms = median_ms(lambda: unet(x, mesh), repeat)
        print(f"icosphere {level}: GEM geometry {geo_ms:6.1f} ms (gem_cnn's precompute "
              f"{GEM_CNN_PRECOMPUTE_MS[level]} ms); with the convolution operators {pre_ms:7.1f} ms "
              f"(before {BEFORE_PRECOMPUTE_MS[level]} ms) | "
              f"GEM-CNN forward {cnn_ms:7.1f} ms (before {BEFORE_FORWARD_MS[level]} ms) | "
              f"GEM-UNet forward {unet_ms:7.1f} ms", flush=True)
    if not args.skip_priors:
        priors_table(models, args.repeat)


if __name__ == "__main__":
    main()
