"""How much a mesh network's output changes when its input mesh is relabelled and moved rigidly.

Chapter "Gauge equivariance". A network of scalar outputs that uses only the mesh's intrinsic
geometry should give, vertex by vertex, the same output for the same surface whatever the
vertex numbering and wherever the surface sits in space. GEM-CNN computes its gauges from each
vertex's own edges, so relabelling changes the gauges too; the regular nonlinearity is only
equivariant up to its sampling, so the change is small but not zero (bench/bench_nn.py prints it
beside the reference gem_cnn package's figure; tests/test_gem.py bounds it).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from wof_teach.augment import random_rotation
from wof_teach.priors import Mesh


def relabel_rotation_change(model: nn.Module, mesh: Mesh, x: Tensor, generator: torch.Generator) -> float:
    """Relative change ||y' - y|| / ||y|| of model(x, mesh) (V, C_out) under a random relabelling
    and a uniformly random rotation of the mesh, both drawn from `generator`.

    Args:
        model: called as model(x, mesh) with x (V, C_in), vertex-wise outputs.
        mesh: its vertices (V, 3) in any units and faces (F, 3).
        x: (V, C_in) input features, one row per vertex of `mesh`.
        generator: the permutation and the rotation are drawn from it, in that order.

    Returns:
        The relative change (0 for an exactly invariant network), in x's precision.
    """
    perm = torch.randperm(mesh.n_vertices, generator=generator)
    rotation = random_rotation(generator).to(mesh.vertices.dtype)
    relabelled = mesh.permute(perm)
    moved = Mesh(relabelled.vertices @ rotation.T, relabelled.faces)
    with torch.no_grad():
        y, y_moved = model(x, mesh)[perm], model(x[perm], moved)
    return float((y_moved - y).norm() / y.norm())
