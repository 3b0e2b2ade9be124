"""Run a graph network on several meshes at once: a batch of views as one graph.

Chapter "One-shot coronary lumen" (its fit draws ten crops of different shape per step). The
meshes are joined with no edge between them (`priors.join_meshes`) and the geometry the network
reads is joined from each part's own (kept on the part, so a template that repeats computes it
once), so every part is computed exactly as on its own, in one call and one backward pass.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn

from wof_teach.priors import Mesh, join_meshes

from .gat import GAT, GCN
from .gem import GEMCNN
from .geometry import GEOMETRY_KEY, gem_geometry, join_gem_geometries
from .unet import MULTIRES_KEY, GEMUNet, join_multires_geometries


def batch_graph(meshes: Sequence[Mesh], network: nn.Module) -> Mesh:
    """`meshes` joined into one Mesh for `network` (a GAT, GCN, GEMCNN or GEMUNet): call the
    network on it with the parts' features stacked in order, (sum V_i, C), and split its output
    by the parts' vertex counts.

    Raises:
        ValueError: for another network, or parts a GEM-UNet would run at different levels
            (`join_multires_geometries`).
    """
    joined = join_meshes(meshes)
    if isinstance(network, GEMUNet):
        geometry = join_multires_geometries([network.geometry(m) for m in meshes])
        if network.mesh_levels(joined) != geometry.levels:     # what its forward will look up
            raise ValueError(f"the joined mesh would run at levels {network.mesh_levels(joined)}, "
                             f"its parts at {geometry.levels}")
        joined.derived((MULTIRES_KEY, geometry.levels, network.n_rings), lambda _: geometry)
    elif isinstance(network, GEMCNN):
        fine = join_gem_geometries([gem_geometry(m, n_rings=network.n_rings) for m in meshes])
        joined.derived((GEOMETRY_KEY, network.n_rings), lambda _: fine)
    elif not isinstance(network, (GAT, GCN)):
        raise ValueError(f"batch_graph knows GAT, GCN, GEMCNN and GEMUNet, got "
                         f"{type(network).__name__}")
    return joined
