"""GEM-UNet: gauge-equivariant residual blocks at three levels of a prior's own subdivision.

Chapter "Multiresolution" (paper section "Multiresolution GCN", appendix A.3). The encoder runs
GEM blocks on the fine mesh, pools to a coarser level of the same prior (`pool`), runs blocks
there, pools again to the coarsest level; the decoder unpools, concatenates the encoder's
features of that level (the skip connection) and runs blocks, up to the fine mesh.

    fine    enc[0] -----------------------------(skip)--- cat -> dec[0] -> head
              | pool                                       ^ unpool
    middle    enc[1] ------------(skip)--- cat -> dec[1] --'
                | pool                       ^ unpool
    coarse      bottom ----------------------'
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from wof_teach.priors import Mesh

from .gem import GEM_MAX_ORDER, GEM_N_SAMPLES, GEM_WIDTH, GEMResBlock
from .geometry import (DEFAULT_N_RINGS, GemGeometry, change_gauges, compute_gem_geometry, gem_geometry,
                       join_gem_geometries)
from .pool import (PoolGeometry, change_pool_gauges, join_pool_geometries, pool, pool_geometry,
                   unpool)

UNET_BLOCKS = (GEM_WIDTH, GEM_WIDTH)  # appendix A.3 "conv blocks [16, 16]" at every level
UNET_DEPTH = 3                        # resolutions, fine to coarse
SPHERE_LEVEL_STEPS = (0, 2, 4)        # icosphere 4 -> levels 4, 2, 0
RING_LEVEL_STEPS = (0, 2, 3)          # cylinder and tube 4 -> levels 4, 2, 1


def unet_levels(mesh: Mesh, depth: int = UNET_DEPTH) -> tuple[int, ...]:
    """The paper's levels for a prior, fine to coarse: L, L-2, L-4 for an icosphere and
    L, L-2, L-3 for a ring grid (cylinder, tube), clipped at the prior's coarsest level; where
    clipping leaves fewer than `depth`, the `depth` finest levels (icosphere 2: 2, 1, 0)."""
    if mesh.hierarchy is None:
        raise ValueError("GEM-UNet needs a mesh that carries its subdivision hierarchy (an "
                         "icosphere, cylinder or tube from wof_teach.priors); this one has none")
    steps = RING_LEVEL_STEPS if mesh.rings is not None else SPHERE_LEVEL_STEPS
    fine, coarsest = mesh.hierarchy.level, mesh.hierarchy.levels[0]
    levels = tuple(dict.fromkeys(max(fine - s, coarsest) for s in steps))  # keeps order, no repeats
    if depth == len(steps) and len(levels) == depth:
        return levels
    finest = tuple(reversed(mesh.hierarchy.levels))[:depth]
    if len(finest) < depth:
        raise ValueError(f"a depth-{depth} GEM-UNet needs {depth} levels, but the prior has only "
                         f"levels {mesh.hierarchy.levels}; use a finer prior or a smaller depth")
    return finest


@dataclass(frozen=True, eq=False)
class MultiresGeometry:
    """GEM geometry of every level, fine first, and the pooling from each level to the next."""

    levels: tuple[int, ...]               # fine to coarse
    geometries: tuple[GemGeometry, ...]   # one per level
    pools: tuple[PoolGeometry, ...]       # pools[k]: level k -> level k + 1


def join_multires_geometries(parts: Sequence[MultiresGeometry]) -> MultiresGeometry:
    """The levels of several meshes joined into one (`priors.join_meshes`), level by level
    (`join_gem_geometries`) and pooling by pooling (`join_pool_geometries`); the parts must run
    at the same levels."""
    if not parts:
        raise ValueError("join_multires_geometries needs at least one geometry")
    if len({g.levels for g in parts}) > 1:
        raise ValueError(f"the parts must run at the same levels, got {[g.levels for g in parts]}")
    return MultiresGeometry(
        levels=parts[0].levels,
        geometries=tuple(join_gem_geometries(level) for level in zip(*(g.geometries for g in parts))),
        pools=tuple(join_pool_geometries(pool) for pool in zip(*(g.pools for g in parts))))


def change_multires_gauges(geometry: MultiresGeometry, g_rad: tuple[Tensor, ...]) -> MultiresGeometry:
    """The same levels seen with each level's gauges turned by g_rad[k] (V_k,), fine first.

    Each level changes as in `change_gauges`, each pooling as in `change_pool_gauges`; a GEM-UNet's
    scalar output does not depend on them (chapter "Multiresolution").
    """
    if len(g_rad) != len(geometry.levels):
        raise ValueError(f"g_rad needs one angle tensor per level {geometry.levels}, got {len(g_rad)}")
    return MultiresGeometry(
        levels=geometry.levels,
        geometries=tuple(change_gauges(g, a) for g, a in zip(geometry.geometries, g_rad)),
        pools=tuple(change_pool_gauges(p, g_rad[k], g_rad[k + 1]) for k, p in enumerate(geometry.pools)))


MULTIRES_KEY = "gem_multires"  # key of the levels' geometry kept on the fine Mesh


def compute_multires_geometry(mesh: Mesh, levels: tuple[int, ...], *,
                              n_rings: int = DEFAULT_N_RINGS) -> MultiresGeometry:
    """Geometries of `mesh.at_level(l)` for each l of `levels` (fine to coarse) and their pools.

    The fine level's geometry is the one kept on `mesh` (`gem_geometry`), shared with a GEM-CNN
    on the same template; the coarse meshes are built here and only their geometries are kept.
    """
    meshes = [mesh.at_level(level) for level in levels]
    geometries = tuple(gem_geometry(m, n_rings=n_rings) if m is mesh
                       else compute_gem_geometry(m, n_rings=n_rings) for m in meshes)
    pools = tuple(pool_geometry(geometries[k], geometries[k + 1], meshes[k].hierarchy.parent(coarse))
                  for k, coarse in enumerate(levels[1:]))
    return MultiresGeometry(levels=levels, geometries=geometries, pools=pools)


def multires_geometry(mesh: Mesh, levels: tuple[int, ...], *,
                      n_rings: int = DEFAULT_N_RINGS) -> MultiresGeometry:
    """`compute_multires_geometry`, computed on first use and kept on the mesh (`Mesh.derived`)."""
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a wof_teach.priors.Mesh, got {type(mesh).__name__}")
    return mesh.derived((MULTIRES_KEY, tuple(levels), n_rings),
                        lambda m: compute_multires_geometry(m, tuple(levels), n_rings=n_rings))


def with_turned_multires_gauges(mesh: Mesh, levels: tuple[int, ...], g_rad: tuple[Tensor, ...], *,
                                n_rings: int = DEFAULT_N_RINGS) -> Mesh:
    """The same mesh, as a new Mesh object whose levels' gauges are turned by g_rad[k] (V_k,).

    Pass it to a GEM-UNet with these `levels` in place of `mesh` (chapter "Multiresolution"): the
    network reads `change_multires_gauges(multires_geometry(mesh, levels), g_rad)`.
    """
    turned = change_multires_gauges(multires_geometry(mesh, levels, n_rings=n_rings), g_rad)
    copy = dataclasses.replace(mesh)                       # same tensors, nothing kept yet
    copy.derived((MULTIRES_KEY, tuple(levels), n_rings), lambda _: turned)
    return copy


class GEMUNet(nn.Module):
    """The paper's GEM-UNet: GEM residual blocks at three levels, transport pooling, skips.

    Every level of the encoder and the decoder has one residual block per entry of `blocks`
    (the coarsest level one block: it is encoder and decoder at once). Features inside carry
    irreps 0..max_order; the input lifts from scalars and the last block returns to scalars.

    Args:
        in_channels: scalar features per fine vertex.
        out_channels: predictions per fine vertex.
        blocks: widths of the residual blocks at each level.
        depth: number of levels (>= 2), fine to coarse (see `unet_levels` for the default ones).
        levels: override the levels, fine to coarse (each in the prior's hierarchy).
        max_order, n_rings, n_samples: as GEMCNN.

    Size: with 64 inputs and 1 output the defaults have 338,289 parameters against the paper's
    326K (appendix A.3: "depth layers 3, conv blocks [16, 16]"; 3.7 % more). The paper does not
    say how a decoder level takes its skip or what runs at the coarsest level; we concatenate
    (so each decoder level's first block reads 32 channels and has a GEMConv shortcut: 70,448
    parameters where a 16-channel block has 28,192) and run one block at the coarsest level.
    Each nearby variant misses 326K by more (no coarsest block: 310,097; self-interaction
    shortcuts in the decoder: 287,089; summed skips: 253,777), so we keep these choices; the
    orders, rings and samples are GEMCNN's.

    Shapes:
        x (V, in_channels), mesh with V vertices and a hierarchy -> (V, out_channels). The
        levels' geometry is computed on the first call and kept on the mesh (`multires_geometry`).
    """

    def __init__(self, in_channels: int, out_channels: int, *, blocks: tuple[int, ...] = UNET_BLOCKS,
                 depth: int = UNET_DEPTH, levels: tuple[int, ...] | None = None,
                 max_order: int = GEM_MAX_ORDER, n_rings: int = DEFAULT_N_RINGS,
                 n_samples: int = GEM_N_SAMPLES) -> None:
        super().__init__()
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 2:
            raise ValueError(f"depth must be an int >= 2 (a U needs two levels), got {depth!r}")
        if not blocks or any(not isinstance(w, int) or w < 1 for w in blocks):
            raise ValueError(f"blocks must be a non-empty tuple of positive widths, got {blocks!r}")
        if levels is not None and len(levels) != depth:
            raise ValueError(f"levels {levels} must list depth={depth} levels, fine to coarse")
        self.in_channels, self.depth, self.levels, self.n_rings = in_channels, depth, levels, n_rings
        kw = dict(n_rings=n_rings, n_samples=n_samples)
        order, width = max_order, blocks[-1]

        def stack(c_in: int, widths: tuple[int, ...], o_in: int, o_out: int) -> nn.ModuleList:
            sizes, orders = (c_in, *widths), (o_in,) + (order,) * (len(widths) - 1) + (o_out,)
            return nn.ModuleList(GEMResBlock(sizes[i], sizes[i + 1], orders[i], orders[i + 1], **kw)
                                 for i in range(len(widths)))

        self.encoder = nn.ModuleList([stack(in_channels, blocks, 0, order)]
                                     + [stack(width, blocks, order, order) for _ in range(depth - 2)])
        self.bottom = stack(width, blocks[-1:], order, order)
        self.decoder = nn.ModuleList([stack(2 * width, blocks, order, 0)]
                                     + [stack(2 * width, blocks, order, order) for _ in range(depth - 2)])
        self.head = nn.Linear(width, out_channels)

    def mesh_levels(self, mesh: Mesh) -> tuple[int, ...]:
        """The levels this network runs at on `mesh`, fine to coarse."""
        return self.levels if self.levels is not None else unet_levels(mesh, self.depth)

    def geometry(self, mesh: Mesh) -> MultiresGeometry:
        """The multiresolution geometry this network uses on `mesh` (kept on the mesh)."""
        return multires_geometry(mesh, self.mesh_levels(mesh), n_rings=self.n_rings)

    def forward(self, x: Tensor, mesh: Mesh) -> Tensor:
        geo = self.geometry(mesh)
        n_fine = geo.geometries[0].n_vertices
        if x.ndim != 2 or x.shape != (n_fine, self.in_channels):
            raise ValueError(f"x must be (V, C) = ({n_fine}, {self.in_channels}): "
                             f"{self.in_channels} scalar features per mesh vertex, got "
                             f"{tuple(x.shape)}")
        h, skips = x[:, :, None], []                                   # (V, C, 1): order 0
        for k, stage in enumerate(self.encoder):
            h = _run(stage, h, geo.geometries[k])
            skips.append(h)
            h = pool(h, geo.pools[k])                                  # to level k + 1
        h = _run(self.bottom, h, geo.geometries[-1])
        for k in reversed(range(self.depth - 1)):
            h = torch.cat([unpool(h, geo.pools[k]), skips[k]], dim=1)  # (V_k, 2 width, 2M+1)
            h = _run(self.decoder[k], h, geo.geometries[k])
        return self.head(h[:, :, 0])                                   # (V, out_channels)


def _run(stage: nn.ModuleList, h: Tensor, geometry: GemGeometry) -> Tensor:
    for block in stage:
        h = block(h, geometry)
    return h
