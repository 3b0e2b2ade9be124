"""Record the coarser levels inside a subdivision prior and where each vertex pools into them.

Chapter "Multiresolution meshes" (GEM-UNet pooling). Indices only; positions enter solely to pick
the nearest coarse vertex while a hierarchy is built."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

TIE_TOL = 1e-9     # float64 distances this close are a tie (an edge midpoint, a square's centre)
N_CANDIDATES = 8   # nearest coarse points examined per fine point; ties involve at most 4


class Children(NamedTuple):
    """The inverse of a parent map, stored like a CSR matrix.

    The vertices that pool into coarse vertex c are members[offsets[c]:offsets[c + 1]], ascending.
    e.g. parent = [0, 0, 1, 0, 1] -> offsets = [0, 3, 5], members = [0, 1, 3, 2, 4].
    """

    offsets: Tensor  # (V_k + 1,) int64, offsets[0] = 0, offsets[-1] = V
    members: Tensor  # (V,) int64 vertex indices, grouped by parent


@dataclass(frozen=True, eq=False)
class Hierarchy:
    """The coarser versions of a prior of level L, each a subset of its vertices, and parent maps.

    Parent rule (the same for every prior): a vertex belongs to the nearest level-k vertex by
    geodesic distance on the prior's own surface (the unit sphere; the straight, unrolled cylinder
    for cylinders and tubes). Each map is computed directly from level L to level k, not composed,
    so every level-k vertex is its own parent. Exact ties (a midpoint between two coarse vertices)
    go to the lowest coarse index on the icosphere and to the coarse vertex behind (lower ring, then
    smaller angle) on ring grids. On ring grids this gives every interior coarse vertex the same
    block (2 x 2 vertices per level step on the right-angled grid); on the icosphere it favours low
    indices (from level 1 to 0, vertex 0 pools 6 vertices and vertex 9 only itself; from 4 to 2,
    13 to 19).

    Coarse levels keep their own vertex numbering (that of `icosphere(k)` or `cylinder(k, ...)`);
    `coarse_ids` says where each of their vertices sits in this mesh.
    """

    level: int                        # L, the level of the mesh that carries this hierarchy
    n_fine: int                       # V, the number of vertices of that mesh
    coarse_levels: tuple[int, ...]    # ascending, each < L
    # One entry per coarse level:
    coarse_ids: tuple[Tensor, ...]    # (V_k,) int64 index in this mesh of each level-k vertex
    coarse_faces: tuple[Tensor, ...]  # (F_k, 3) int64 level-k faces, in level-k numbering
    parents: tuple[Tensor, ...]       # (V,) int64 level-k index of each vertex's parent

    @property
    def levels(self) -> tuple[int, ...]:
        """All levels, coarse to fine, ending with the mesh's own."""
        return (*self.coarse_levels, self.level)

    def slot(self, level: int) -> int:
        """Position of `level` in `coarse_levels` (len(coarse_levels) for the mesh's own level)."""
        if level not in self.levels:
            raise ValueError(f"level {level} is not in this hierarchy; it has levels {self.levels}")
        return self.levels.index(level)

    def n_vertices(self, level: int) -> int:
        """V_k, the number of vertices at `level`."""
        i = self.slot(level)
        return self.n_fine if level == self.level else self.coarse_ids[i].shape[0]

    def ids_at(self, level: int) -> Tensor:
        """(V_k,) int64 index in this mesh of each vertex of a coarse `level`."""
        return self.coarse_ids[self._coarse_slot(level)]

    def faces_at(self, level: int) -> Tensor:
        """(F_k, 3) int64 faces of a coarse `level`, indexing that level's vertices."""
        return self.coarse_faces[self._coarse_slot(level)]

    def parent(self, level: int) -> Tensor:
        """(V,) int64: for each vertex, the index of its parent among the `level` vertices.

        At the mesh's own level every vertex is its own parent.
        """
        if level == self.level:
            self.slot(level)
            return torch.arange(self.n_fine)
        return self.parents[self._coarse_slot(level)]

    def children(self, level: int) -> Children:
        """The vertices that pool into each `level` vertex (the inverse of `parent(level)`)."""
        parent = self.parent(level)                           # (V,)
        members = torch.argsort(parent, stable=True)          # (V,) ascending within a group
        counts = torch.bincount(parent, minlength=self.n_vertices(level))  # (V_k,)
        offsets = torch.cat([counts.new_zeros(1), counts.cumsum(0)])       # (V_k + 1,)
        return Children(offsets=offsets, members=members)

    def permute(self, perm: Tensor, inverse: Tensor) -> Hierarchy:
        """The hierarchy after the mesh's vertex i became old vertex perm[i] (see Mesh.permute).

        Args:
            perm: (V,) int64 new -> old vertex index.
            inverse: (V,) int64 old -> new vertex index.
        """
        return Hierarchy(level=self.level, n_fine=self.n_fine, coarse_levels=self.coarse_levels,
                         coarse_ids=tuple(inverse[ids] for ids in self.coarse_ids),
                         coarse_faces=self.coarse_faces,
                         parents=tuple(p[perm] for p in self.parents))

    def restrict(self, level: int) -> Hierarchy:
        """The hierarchy of the coarse `level` mesh (see Mesh.at_level): levels below it only."""
        ids = self.ids_at(level)                        # (V_k,) where the level-k vertices sit here
        index_in_level = torch.full((self.n_fine,), -1, dtype=torch.int64)
        index_in_level[ids] = torch.arange(ids.shape[0])  # (V,) level-k index, -1 if not at level k
        keep = [i for i, k in enumerate(self.coarse_levels) if k < level]
        coarse_ids = tuple(index_in_level[self.coarse_ids[i]] for i in keep)
        assert all(bool((c >= 0).all()) for c in coarse_ids), "levels must be nested"
        return Hierarchy(level=level, n_fine=ids.shape[0],
                         coarse_levels=tuple(self.coarse_levels[i] for i in keep),
                         coarse_ids=coarse_ids,
                         coarse_faces=tuple(self.coarse_faces[i] for i in keep),
                         parents=tuple(self.parents[i][ids] for i in keep))

    def _coarse_slot(self, level: int) -> int:
        i = self.slot(level)
        if level == self.level:
            raise ValueError(f"level {level} is the mesh's own level, not a coarse one")
        return i


def start_offsets(counts: Sequence[int]) -> list[int]:
    """Where each part starts when parts of these sizes are laid end to end: e.g. 8, 8, 5 -> 0, 8,
    16 (the shift of every index of a part in a join)."""
    return np.cumsum([0, *counts[:-1]]).tolist()


def join_hierarchies(parts: Sequence[Hierarchy]) -> Hierarchy:
    """The hierarchy of several meshes joined into one (`Mesh.join_meshes`): at every level the
    vertices of part 0, then those of part 1, and so on, so each index moves by the vertices of
    the parts before it (fine indices by their fine counts, coarse ones by their level's counts).

    The join keeps the coarse levels that every part has: a short tube has no level with fewer
    than two rings (`rings.ring_layout`), e.g. 9 rings at level 4 have no level 0 where 33 rings
    have one. A network that needs a level the join lacks says so (`nn.batch.batch_graph`).

    Args:
        parts: hierarchies of the same level, at least one.
    """
    if not parts:
        raise ValueError("join_hierarchies needs at least one hierarchy")
    first = parts[0]
    for i, h in enumerate(parts):
        if h.level != first.level:
            raise ValueError(f"part {i} is a level-{h.level} mesh, part 0 a level-{first.level} one: "
                             f"only hierarchies of the same level join")
    common = tuple(k for k in first.coarse_levels if all(k in h.coarse_levels for h in parts))
    fine_offsets = start_offsets([h.n_fine for h in parts])
    coarse_ids, coarse_faces, parents = [], [], []
    for level in common:
        slots = [h.slot(level) for h in parts]
        offsets = start_offsets([h.n_vertices(level) for h in parts])
        coarse_ids.append(torch.cat([h.coarse_ids[i] + o for h, i, o in zip(parts, slots, fine_offsets)]))
        coarse_faces.append(torch.cat([h.coarse_faces[i] + o for h, i, o in zip(parts, slots, offsets)]))
        parents.append(torch.cat([h.parents[i] + o for h, i, o in zip(parts, slots, offsets)]))
    return Hierarchy(level=first.level, n_fine=sum(h.n_fine for h in parts),
                     coarse_levels=common, coarse_ids=tuple(coarse_ids),
                     coarse_faces=tuple(coarse_faces), parents=tuple(parents))


def nearest_parents(fine_pts: np.ndarray, coarse_pts: np.ndarray, *,
                    coarse_labels: np.ndarray | None = None,
                    tie_rank: np.ndarray | None = None) -> Tensor:
    """For each fine point, the coarse vertex nearest to it; ties go to the lowest `tie_rank`.

    Args:
        fine_pts: (V, D) float64 positions of the fine vertices.
        coarse_pts: (C, D) float64 positions of the coarse vertices (or copies of them, e.g. a
            cylinder unrolled and tiled left and right so nearness wraps across the seam).
        coarse_labels: (C,) int64 coarse vertex that each point stands for; default 0..C-1.
        tie_rank: (C,) int64 priority among equally near points, lower wins; default 0..C-1.

    Returns:
        (V,) int64 label of each fine point's parent.
    """
    n_coarse = coarse_pts.shape[0]
    labels = np.arange(n_coarse) if coarse_labels is None else coarse_labels
    rank = np.arange(n_coarse) if tie_rank is None else tie_rank
    k = min(N_CANDIDATES, n_coarse)
    dist, idx = cKDTree(coarse_pts).query(fine_pts, k=k)   # (V, k) each, nearest first
    dist, idx = dist.reshape(len(fine_pts), k), idx.reshape(len(fine_pts), k)
    tied = dist <= dist[:, :1] + TIE_TOL                     # (V, k); column 0 is the nearest
    candidate_rank = np.where(tied, rank[idx], np.iinfo(np.int64).max)  # (V, k)
    best = idx[np.arange(len(fine_pts)), candidate_rank.argmin(axis=1)]  # (V,)
    return torch.from_numpy(np.asarray(labels[best], dtype=np.int64))
