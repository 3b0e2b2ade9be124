"""Lay out the ring-and-angle vertex grid shared by the cylinder and tube priors, coarse-first.

Chapter "Geometric priors". Grid indices (ring r along the axis, angle index j around it) and angles
in rad; cylinder.py and tube.py place the rings in world mm."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .hierarchy import Hierarchy, nearest_parents, start_offsets

TRIANGULATIONS = ("right", "equilateral")
BASE_ANGLES = 3  # level 0: a triangular cross-section; every level doubles the angles (48 at 4)


def n_angles(level: int) -> int:
    """Vertices per ring at a level: 3 * 2^level."""
    return BASE_ANGLES * 2 ** level


def n_rings_at(n_rings: int, level: int, coarse_level: int) -> int:
    """Rings left at `coarse_level` keeping every 2^(level - coarse_level)-th ring from ring 0.

    e.g. 33 rings at level 4 -> 17 at level 3, 9 at level 2, 3 at level 0.
    """
    return (n_rings - 1) // 2 ** (level - coarse_level) + 1


@dataclass(frozen=True, eq=False)
class RingFrames:
    """Where each cylinder or tube vertex sits: its ring, its angle, and each ring's frame.

    Vertex v lies at origins_mm[ring[v]] + radius * directions[v], with directions[v] =
    cos(angle_rad[v]) * normals[ring[v]] + sin(angle_rad[v]) * binormals[ring[v]]: in the plane
    through the ring's origin orthogonal to its tangent, which is where its ray is cast.
    (normals, binormals, tangents) is right-handed: angles run counter-clockwise about the tangent.
    """

    ring: Tensor          # (V,) int64 ring of each vertex, 0 at the start of the centerline
    angle_rad: Tensor     # (V,) about the tangent, from normal towards binormal, [0, 2 pi)
    arclength_mm: Tensor  # (R,) distance of each ring from ring 0 along the centerline, mm
    origins_mm: Tensor    # (R, 3) ring centres on the centerline, world mm
    tangents: Tensor      # (R, 3) unit centerline direction at each ring, world frame
    normals: Tensor       # (R, 3) unit first axis of each ring's plane (angle 0), world frame
    binormals: Tensor     # (R, 3) unit second axis (angle pi / 2) = tangents x normals, world frame

    @property
    def directions(self) -> Tensor:
        """(V, 3) unit ray direction of each vertex, in its ring's plane, world frame."""
        cos, sin = torch.cos(self.angle_rad)[:, None], torch.sin(self.angle_rad)[:, None]  # (V, 1)
        return cos * self.normals[self.ring] + sin * self.binormals[self.ring]              # (V, 3)

    def to(self, dtype: torch.dtype) -> RingFrames:
        """The same frames with every float field in `dtype`."""
        return RingFrames(ring=self.ring, angle_rad=self.angle_rad.to(dtype),
                          arclength_mm=self.arclength_mm.to(dtype),
                          origins_mm=self.origins_mm.to(dtype), tangents=self.tangents.to(dtype),
                          normals=self.normals.to(dtype), binormals=self.binormals.to(dtype))

    def select(self, ids: Tensor) -> RingFrames:
        """The frames of vertices `ids` (V',) int64, in that order; the rings stay as they are."""
        return RingFrames(self.ring[ids], self.angle_rad[ids], self.arclength_mm, self.origins_mm,
                          self.tangents, self.normals, self.binormals)

    @classmethod
    def join(cls, parts: Sequence[RingFrames]) -> RingFrames:
        """The frames of several ring meshes joined into one (`join_meshes`): rings and vertices
        part after part, each part's ring index shifted by the rings before it. Only the fine
        level's frames: a joined mesh's coarse levels are its parts' (`nn.batch_graph`)."""
        offsets = start_offsets([p.origins_mm.shape[0] for p in parts])
        return cls(torch.cat([p.ring + o for p, o in zip(parts, offsets)]),
                   *(torch.cat([getattr(p, name) for p in parts])
                     for name in ("angle_rad", "arclength_mm", "origins_mm", "tangents", "normals",
                                  "binormals")))

    def coarsen(self, ids: Tensor, ring_step: int) -> RingFrames:
        """The frames of a coarser level: vertices `ids` (V_k,), which all sit on every
        `ring_step`-th ring, renumbered so coarse ring i is this ring i * ring_step."""
        ring = self.ring[ids]
        if not bool((ring % ring_step == 0).all()):
            raise ValueError(f"these rings have no level {ring_step} times coarser: its vertices do "
                             f"not all sit on every {ring_step}-th ring (a join of ring meshes, "
                             f"join_meshes, keeps only its fine level; nn.batch_graph joins the "
                             f"parts' coarse levels)")
        n_coarse = (self.origins_mm.shape[0] - 1) // ring_step + 1
        keep = torch.arange(n_coarse) * ring_step  # (R_k,) e.g. step 4: rings 0, 4, 8, ...
        return RingFrames(ring // ring_step, self.angle_rad[ids], self.arclength_mm[keep],
                          self.origins_mm[keep], self.tangents[keep], self.normals[keep],
                          self.binormals[keep])


class RingLayout(NamedTuple):
    """The topology of a ring grid and where each vertex sits on it."""

    ring: Tensor       # (V,) int64 ring of each vertex
    angle_rad: Tensor  # (V,) float64 angle of each vertex around its ring, [0, 2 pi)
    faces: Tensor      # (F, 3) int64, counter-clockwise seen from outside
    hierarchy: Hierarchy


def _stagger(ring: Tensor, triangulation: str) -> Tensor:
    """1 for rings turned by half an angle step (odd rings, equilateral scheme), else 0."""
    return ring % 2 if triangulation == "equilateral" else torch.zeros_like(ring)


def _grid(n_rings: int, level: int, triangulation: str) -> tuple[Tensor, Tensor]:
    """Grid point g = r * n + j of every vertex, in coarse-first order.

    A grid point is in the coarser level k (f = 2^(level - k)) when its ring is a multiple of f and
    its angle is one of level k's: the level-k angle index jc on coarse ring rc = r / f is the
    level-`level` index j = jc * f + (f / 2) * stagger(rc), as fine ring r is even and unturned.
    Vertices are sorted by the coarsest level containing them, then ring, then angle; as that order
    restricted to level k is level k's own order, level k's vertices come first.

    Returns:
        order (V,) grid point of each vertex and vertex_of (V,) vertex of each grid point.
    """
    n = n_angles(level)
    ring = torch.arange(n_rings).repeat_interleave(n)  # (R n,) e.g. n = 3: 0 0 0 1 1 1 2 ...
    j = torch.arange(n).repeat(n_rings)                # (R n,) e.g. n = 3: 0 1 2 0 1 2 0 ...
    birth = torch.full_like(ring, level)               # (R n,) coarsest level with this point
    for k in range(level - 1, -1, -1):
        f = 2 ** (level - k)
        offset = (f // 2) * _stagger(ring // f, triangulation)  # (R n,) e.g. f = 4, turned: 2
        birth[(ring % f == 0) & ((j - offset) % f == 0)] = k
    order = torch.argsort(birth * ring.numel() + ring * n + j)  # (V,) by birth, ring, angle
    vertex_of = torch.empty_like(order)
    vertex_of[order] = torch.arange(order.numel())  # e.g. order [1, 2, 0] -> vertex_of [2, 0, 1]
    return order, vertex_of


def _grid_faces(n_rings: int, level: int, triangulation: str) -> Tensor:
    """(2 (R - 1) n, 3) int64 faces in grid points, strip by strip, two triangles per quad.

    Quad (a, b, c, d) has a, b on ring r at angles j, j + 1 and d, c above them on ring r + 1, so
    a -> b -> c -> d runs counter-clockwise seen from outside. "right" splits every quad along b-d
    into two right-angled triangles. "equilateral" does the same on strips whose lower ring is
    unturned and splits along a-c where it is turned: the diagonal always joins the two vertices
    that the half-step stagger brought together, giving a zig-zag of nearly equilateral triangles.
    """
    n = n_angles(level)
    r = torch.arange(n_rings - 1)[:, None]  # (R - 1, 1)
    j = torch.arange(n)[None, :]             # (1, n)
    a, b = r * n + j, r * n + (j + 1) % n    # (R - 1, n) each; % n closes the ring at the seam
    d, c = a + n, b + n
    along_bd = torch.stack([torch.stack([a, b, d], -1), torch.stack([b, c, d], -1)], dim=-2)
    along_ac = torch.stack([torch.stack([a, b, c], -1), torch.stack([a, c, d], -1)], dim=-2)
    turned = (_stagger(r, triangulation) == 1)[..., None, None]  # (R - 1, 1, 1, 1)
    return torch.where(turned, along_ac, along_bd).reshape(-1, 3)  # (R - 1, n, 2, 3) -> (F, 3)


def ring_layout(n_rings: int, level: int, *, triangulation: str, radius_mm: float,
                ring_spacing_mm: float) -> RingLayout:
    """Vertex order, angles, faces and hierarchy of a ring grid with 3 * 2^level angles per ring.

    Coarser level k keeps every 2^(level - k)-th ring and angle (levels with fewer than 2 rings are
    left out). Parents are nearest on the cylinder unrolled into a plane: a vertex at angle a on
    ring r sits at (radius_mm * a, ring_spacing_mm * r), wrapped around every 2 pi radius_mm.

    Args:
        n_rings: R, rings at `level`, >= 2.
        level: subdivision level.
        triangulation: "right" or "equilateral" (see _grid_faces).
        radius_mm: cylinder radius, only to measure nearness for the parent maps.
        ring_spacing_mm: distance between rings at `level`, likewise.
    """
    n = n_angles(level)
    order, vertex_of = _grid(n_rings, level, triangulation)
    ring, j = order // n, order % n      # (V,) each; e.g. n = 48: grid point 50 is ring 1, angle 2
    angle_rad = (j + 0.5 * _stagger(ring, triangulation)).double() * (2 * math.pi / n)  # (V,)
    faces = vertex_of[_grid_faces(n_rings, level, triangulation)]             # (F, 3)

    unrolled = np.stack([radius_mm * angle_rad.numpy(), ring_spacing_mm * ring.double().numpy()], 1)
    circumference_mm = 2 * math.pi * radius_mm
    coarse_levels, coarse_ids, coarse_faces, parents = [], [], [], []
    for k in range(level):
        f, n_k = 2 ** (level - k), n_rings_at(n_rings, level, k)
        if n_k < 2:
            continue
        # Level k's grid point (rc, jc) is this grid's (rc f, jc f + (f / 2) stagger(rc)).
        rc = torch.arange(n_k).repeat_interleave(n_angles(k))   # (V_k,) per level-k grid point
        jc = torch.arange(n_angles(k)).repeat(n_k)               # (V_k,)
        # e.g. f = 2, equilateral: level-k point (1, 0) is turned, so it is this grid's (2, 1).
        fine_point = rc * f * n + jc * f + (f // 2) * _stagger(rc, triangulation)  # (V_k,)
        order_k, vertex_of_k = _grid(n_k, k, triangulation)
        in_fine = vertex_of[fine_point]                          # (V_k,) per level-k grid point
        assert torch.equal(in_fine[order_k], torch.arange(n_k * n_angles(k))), "coarse-first order"
        coarse_levels.append(k)
        coarse_ids.append(torch.arange(n_k * n_angles(k)))
        coarse_faces.append(vertex_of_k[_grid_faces(n_k, k, triangulation)])
        # Tile the coarse vertices one circumference left and right so nearness wraps at the seam;
        # rank ties by (axial, then angular) position: the coarse vertex behind wins.
        coarse = unrolled[: n_k * n_angles(k)]                                # (V_k, 2)
        shifts_mm = (-circumference_mm, 0.0, circumference_mm)
        tiled = np.concatenate([coarse + [dx, 0.0] for dx in shifts_mm])      # (3 V_k, 2)
        by_position = np.lexsort((tiled[:, 0], tiled[:, 1]))  # (3 V_k,) by axial, then angular
        tie_rank = np.argsort(by_position)                    # (3 V_k,) each point's place there
        labels = np.tile(np.arange(len(coarse)), 3)                           # (3 V_k,)
        parents.append(nearest_parents(unrolled, tiled, coarse_labels=labels, tie_rank=tie_rank))
    hierarchy = Hierarchy(level=level, n_fine=len(order), coarse_levels=tuple(coarse_levels),
                          coarse_ids=tuple(coarse_ids), coarse_faces=tuple(coarse_faces),
                          parents=tuple(parents))
    return RingLayout(ring=ring, angle_rad=angle_rad, faces=faces, hierarchy=hierarchy)
