"""Move gauge-equivariant features between levels of a prior: pooling and unpooling by transport.

Chapter "Multiresolution" (GEM-UNet; the pooling of Suk et al. 2024). A fine vertex i belongs to
one coarse parent c (`Hierarchy.parent`). Its features live in i's gauge; to average them at c
they are first parallel-transported into c's gauge, by the angle g_{i->c} that carries i's x-axis
into c's tangent plane (the same discrete transport as along a mesh edge). Unpooling copies c's
features back to each child, transported by the inverse angle -g_{i->c}.

Written with explicit index tensors (`index_add_`, gathers): the reference gem_cnn pooling went
wrong when PyTorch Geometric changed how a message-passing layer reads `size` for
target-to-source flow (PyG >= 2.0.4), so nothing here goes through a MessagePassing layer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

from .gem_kernel import rotate_features
from wof_teach.priors import start_offsets

from .geometry import GemGeometry, rotate_onto


@dataclass(frozen=True, eq=False)  # eq=False: fields are tensors
class PoolGeometry:
    """Where each fine vertex pools to and how its gauge turns on the way.

    Changing the fine gauges by g (V,) and the coarse ones by h (V_c,) changes `transport_rad` to
    transport - h[parent] + g (`change_pool_gauges`); pooled features then change by rho(-h).
    """

    parent: Tensor         # (V,) int64 index of each fine vertex's parent among the coarse ones
    transport_rad: Tensor  # (V,) g_{i->c}: an angle a in i's gauge is a + g in its parent's
    n_coarse: int          # V_c

    @cached_property
    def n_children(self) -> Tensor:
        """(V_c,) how many fine vertices pool into each coarse vertex (>= 1 in a hierarchy)."""
        return torch.bincount(self.parent, minlength=self.n_coarse)


def pool_geometry(fine: GemGeometry, coarse: GemGeometry, parent: Tensor) -> PoolGeometry:
    """The transport from every fine vertex's gauge into its coarse parent's gauge.

    Args:
        fine: geometry of the fine mesh (V vertices): its normals and gauges are used.
        coarse: geometry of the coarse mesh (V_c vertices).
        parent: (V,) int64 parent of each fine vertex, indexing the coarse mesh's vertices.

    Returns:
        PoolGeometry in the fine geometry's dtype.
    """
    n_fine, n_coarse = fine.n_vertices, coarse.n_vertices
    if parent.shape != (n_fine,) or parent.dtype != torch.int64:
        raise ValueError(f"parent must be a ({n_fine},) int64 tensor (one coarse index per fine "
                         f"vertex), got {tuple(parent.shape)} {parent.dtype}")
    if n_fine and (int(parent.min()) < 0 or int(parent.max()) >= n_coarse):
        raise ValueError(f"parent must index the {n_coarse} coarse vertices, got "
                         f"{int(parent.min())}..{int(parent.max())}")
    n_c, x_c = coarse.normals[parent], coarse.gauge_x[parent]                     # (V, 3) each
    y_c = torch.linalg.cross(n_c, x_c, dim=1)
    x_moved = rotate_onto(fine.gauge_x, fine.normals, n_c)                         # (V, 3)
    transport = torch.atan2((x_moved * y_c).sum(1), (x_moved * x_c).sum(1))       # (V,)
    return PoolGeometry(parent=parent, transport_rad=transport, n_coarse=n_coarse)


def join_pool_geometries(parts: Sequence[PoolGeometry]) -> PoolGeometry:
    """The pooling of several meshes joined into one (`priors.join_meshes`): fine and coarse
    vertices part after part, each part's parents shifted by the coarse vertices before it."""
    if not parts:
        raise ValueError("join_pool_geometries needs at least one pooling")
    offsets = start_offsets([p.n_coarse for p in parts])
    return PoolGeometry(parent=torch.cat([p.parent + o for p, o in zip(parts, offsets)]),
                        transport_rad=torch.cat([p.transport_rad for p in parts]),
                        n_coarse=sum(p.n_coarse for p in parts))


def change_pool_gauges(pool: PoolGeometry, fine_rad: Tensor, coarse_rad: Tensor) -> PoolGeometry:
    """The same pooling seen with fine gauges turned by fine_rad (V,) and coarse by coarse_rad (V_c,)."""
    return dataclasses.replace(
        pool, transport_rad=pool.transport_rad - coarse_rad[pool.parent] + fine_rad)


def pool(x: Tensor, geometry: PoolGeometry) -> Tensor:
    """Average each coarse vertex's children, transported into its gauge.

    Args:
        x: (V, C, 2M+1) fine features, each in its vertex's gauge.

    Returns:
        (V_c, C, 2M+1) coarse features in the coarse gauges.
    """
    _check_rows(x, geometry.parent.shape[0], "x", "fine")
    moved = rotate_features(x, geometry.transport_rad.to(x.dtype))                # (V, C, k)
    total = x.new_zeros(geometry.n_coarse, *x.shape[1:]).index_add_(0, geometry.parent, moved)
    return total / geometry.n_children.clamp(min=1).to(x.dtype)[:, None, None]


def unpool(y: Tensor, geometry: PoolGeometry) -> Tensor:
    """Give every fine vertex its parent's features, transported back into its own gauge.

    Args:
        y: (V_c, C, 2M+1) coarse features.

    Returns:
        (V, C, 2M+1) fine features; `pool(unpool(y))` is y.
    """
    _check_rows(y, geometry.n_coarse, "y", "coarse")
    return rotate_features(y[geometry.parent], -geometry.transport_rad.to(y.dtype))


def _check_rows(x: Tensor, n_rows: int, name: str, level: str) -> None:
    if x.ndim != 3 or x.shape[0] != n_rows or x.shape[2] % 2 != 1:
        raise ValueError(f"{name} must be (V, C, 2M+1) with V = {n_rows} {level} vertices, got "
                         f"{tuple(x.shape)}")
