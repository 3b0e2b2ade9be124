"""Measure mesh quality: triangle angles, aspect ratio, scaled Jacobian, normals (paper Table 5).

Chapters "Geometric priors" (triangulations) and "Measuring a segmentation". All measures are
unitless and invariant to scale; an equilateral triangle scores 60 degrees, 1 and 1.

The paper (Table 5) reports minimum angle, aspect ratio, normal consistency, the Earth Mover's
Distance (EMD) of the scaled-Jacobian distribution to the ideal (all ones) and self-intersections,
without defining the middle two. What was measured here (icosphere-4 template, marching cubes (MC)
of a 30-voxel ball, the same remeshed to 5124 vertices; figures in the chapter and in the report
of issue 11) and what follows from it:

- Normal consistency: the default is the mean (and min) over interior edges of the cosine between
  the unit normals of the two faces that share the edge (PyTorch3D's `mesh_normal_consistency` is
  1 minus this mean). It reproduces the paper's template (0.999 vs 0.99) and remeshed (0.99 vs 0.98)
  levels, but not its MC figure (0.93 here vs 0.31). No adjacent-normal cosine can give 0.31 on a
  consistently oriented MC surface: about 3/4 of its adjacent faces are coplanar (cosine 1) and the
  rest meet at 35-70 degrees (cosine >= 1/3), so the mean is at least ~0.84. The option
  method="vertex_agreement" (fraction of edges whose two vertex normals agree within 5 degrees)
  gives MC 0.30, close to the paper's 0.31, but it calls a smooth mesh with 0.3 mm of radial noise
  inconsistent (0.12), which the paper's predicted meshes (0.99) cannot be; so it is not the default.
  If about 20 % of the MC faces had been flipped, both the paper's MC normal consistency (0.31) and
  its MC EMD (0.52, with a sign-aware scaled Jacobian) would follow; that is the likeliest source.
- EMD: in one dimension the EMD (Wasserstein-1) between the scaled Jacobians SJ_f and a point mass
  at 1 is exactly mean_f(1 - SJ_f) (what `scipy.stats.wasserstein_distance(sj, ones)` returns).
  This keeps the paper's ordering (template < remeshed < MC: 0.046 < 0.10 < 0.27) at about half
  its levels (0.13 < 0.14 < 0.52). The option method="signed_range" measures SJ on Verdict's
  signed range [-1, 1] (SJ -> 2 SJ - 1), doubling the distance, which matches the paper's
  pericardium and myocardium rows; its lumen rows fit neither (the equilateral-lumen row pairs a mean
  minimum angle of 40.9 degrees with EMD 0.17, while mean(1 - SJ) >= 1 - (2 / sqrt 3) sin(40.9 deg)
  = 0.24 because sin is concave), so no single reading reproduces every row.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from wof_teach.priors import Mesh, side_keys

from .intersections import self_intersections

SQRT3 = math.sqrt(3.0)
NORMAL_METHODS = ("dihedral", "vertex_agreement")
EMD_METHODS = ("wasserstein", "signed_range")
VERTEX_AGREEMENT_DEG = 5.0  # vertex normals closer than this agree (method="vertex_agreement")


def triangle_angles_rad(mesh: Mesh) -> Tensor:
    """Interior angle at each corner of each face.

    Args:
        mesh: any triangle mesh.

    Returns:
        (F, 3) angles in rad; column i is the angle at vertex faces[:, i]; each row sums to pi.
    """
    corners = mesh.vertices[mesh.faces]               # (F, 3, 3) corner, xyz
    to_next = corners.roll(-1, dims=1) - corners      # (F, 3, 3) corner i -> corner i + 1
    to_prev = corners.roll(1, dims=1) - corners       # (F, 3, 3) corner i -> corner i - 1
    sin_part = torch.linalg.cross(to_next, to_prev, dim=2).norm(dim=2)  # (F, 3) |u||v| sin
    cos_part = (to_next * to_prev).sum(dim=2)                           # (F, 3) |u||v| cos
    return torch.atan2(sin_part, cos_part)  # atan2 stays accurate for angles near 0 and pi


def min_angle_deg(mesh: Mesh) -> Tensor:
    """(F,) smallest interior angle of each face, degrees (60 equilateral, 45 right isosceles)."""
    return torch.rad2deg(triangle_angles_rad(mesh).min(dim=1).values)


def aspect_ratio(mesh: Mesh) -> Tensor:
    """(F,) Verdict aspect ratio h_max (a + b + c) / (4 sqrt(3) area).

    h_max is the longest side. 1 for equilateral, (1 + sqrt(2)) / sqrt(3) = 1.3938 for a right
    isosceles triangle, inf for a degenerate one.
    """
    corners = mesh.vertices[mesh.faces]                                   # (F, 3, 3)
    sides = (corners.roll(-1, dims=1) - corners).norm(dim=2)              # (F, 3) a, b, c
    return sides.max(dim=1).values * sides.sum(dim=1) / (4 * SQRT3 * mesh.face_areas)


def scaled_jacobian(mesh: Mesh) -> Tensor:
    """(F,) Verdict scaled Jacobian (2 / sqrt(3)) min_i sin(angle_i), in [0, 1].

    1 for equilateral, sqrt(2/3) = 0.8165 for a right isosceles triangle, 0 for a degenerate one.
    """
    return (2 / SQRT3) * torch.sin(triangle_angles_rad(mesh)).min(dim=1).values


def normal_consistency(mesh: Mesh, *, method: str = "dihedral",
                       tol_deg: float = VERTEX_AGREEMENT_DEG) -> Tensor:
    """Per-edge agreement of normals across each interior edge (see the module docstring).

    Args:
        mesh: triangle mesh with consistently oriented faces; edges on a boundary are skipped.
        method: "dihedral": cosine between the unit normals of the two faces on the edge (1 flat,
            0 a right-angled crease, -1 folded back); "vertex_agreement": 1.0 where the two
            end vertices' normals lie within `tol_deg` of each other, else 0.0.
        tol_deg: the agreement angle of "vertex_agreement", degrees.

    Returns:
        (E_interior,) per-edge values; "dihedral" in [-1, 1], "vertex_agreement" in {0, 1}.
    """
    if method == "vertex_agreement":
        normals = mesh.vertex_normals                                         # (V, 3)
        cos = (normals[mesh.edges[:, 0]] * normals[mesh.edges[:, 1]]).sum(dim=1)  # (E,)
        return (cos > math.cos(math.radians(tol_deg))).to(normals.dtype)
    if method != "dihedral":
        raise ValueError(f"method must be one of {NORMAL_METHODS}, got {method!r}")
    face_a, face_b = _edge_face_pairs(mesh)                                   # (E', ) each
    return (mesh.face_normals[face_a] * mesh.face_normals[face_b]).sum(dim=1)  # (E',)


def scaled_jacobian_emd(mesh: Mesh, *, method: str = "wasserstein") -> float:
    """Earth Mover's Distance from the faces' scaled Jacobians to the ideal (every face at 1).

    Args:
        mesh: any triangle mesh.
        method: "wasserstein": mean_f (1 - SJ_f), the exact 1D EMD to a point mass at 1 (each face
            weighs the same); "signed_range": the same on Verdict's signed range, 2 mean(1 - SJ).

    Returns:
        EMD in SJ units: 0 for an all-equilateral mesh, at most 1 ("wasserstein") or 2.
    """
    if method not in EMD_METHODS:
        raise ValueError(f"method must be one of {EMD_METHODS}, got {method!r}")
    emd = float((1.0 - scaled_jacobian(mesh)).mean())
    return 2.0 * emd if method == "signed_range" else emd


class MeshQuality(NamedTuple):
    """One mesh summarised by the columns of the paper's Table 5 (default definitions)."""

    n_vertices: int
    n_faces: int
    min_angle_mean_deg: float      # mean over faces of each face's smallest angle
    min_angle_min_deg: float       # the smallest angle in the mesh
    aspect_ratio_mean: float       # Verdict aspect ratio, 1 = equilateral
    aspect_ratio_max: float
    normal_consistency_mean: float  # dihedral cosine over interior edges
    normal_consistency_min: float
    sj_emd: float                  # mean(1 - scaled Jacobian), the EMD to all ones
    self_intersecting_pairs: int   # face pairs that cut through each other (libigl)
    self_intersecting_faces: int   # faces in at least one such pair


def mesh_quality(mesh: Mesh) -> MeshQuality:
    """The Table 5 columns of one mesh (module docstring: what each definition is and why).

    Args:
        mesh: a triangle mesh with at least one interior edge, world mm (or any unit).
    """
    crossings = self_intersections(mesh)
    return _columns(mesh, len(crossings.pairs), int(crossings.faces.sum()))


def mesh_quality_of_parts(parts: Sequence[Mesh]) -> MeshQuality:
    """The Table 5 columns of a surface made of separate meshes, e.g. the lumen's closed tube per
    vessel.

    Angles, aspect ratios, normal consistency and EMD run over the faces and interior edges of all
    parts together (the parts' vertices stacked into one mesh); self-intersections are counted
    within each part and summed. The vessels of one tree overlap where they branch, so a crossing
    between two parts belongs to their union, not to either mesh.

    Args:
        parts: at least one triangle mesh, all in the same units.
    """
    if not parts:
        raise ValueError("mesh_quality_of_parts needs at least one mesh")
    offsets = [0]
    for part in parts[:-1]:
        offsets.append(offsets[-1] + part.n_vertices)
    stacked = Mesh(torch.cat([p.vertices for p in parts]),
                   torch.cat([p.faces + offset for p, offset in zip(parts, offsets)]))
    crossings = [self_intersections(p) for p in parts]
    return _columns(stacked, sum(len(c.pairs) for c in crossings),
                    sum(int(c.faces.sum()) for c in crossings))


def _columns(mesh: Mesh, crossing_pairs: int, crossing_faces: int) -> MeshQuality:
    """MeshQuality of `mesh` with its self-intersection counts given."""
    if mesh.n_faces < 2:
        raise ValueError(f"mesh_quality needs at least 2 faces, got {mesh.n_faces}")
    min_angle = min_angle_deg(mesh)                                          # (F,)
    aspect = aspect_ratio(mesh)                                              # (F,)
    normals = normal_consistency(mesh)                                       # (E',)
    if normals.numel() == 0:
        raise ValueError("mesh_quality: no two faces share an edge, so normal consistency is "
                         "undefined; is the mesh a triangle soup (duplicated vertices)?")
    return MeshQuality(
        n_vertices=mesh.n_vertices, n_faces=mesh.n_faces,
        min_angle_mean_deg=float(min_angle.mean()), min_angle_min_deg=float(min_angle.min()),
        aspect_ratio_mean=float(aspect.mean()), aspect_ratio_max=float(aspect.max()),
        normal_consistency_mean=float(normals.mean()), normal_consistency_min=float(normals.min()),
        sj_emd=scaled_jacobian_emd(mesh),
        self_intersecting_pairs=crossing_pairs, self_intersecting_faces=crossing_faces,
    )


def _edge_face_pairs(mesh: Mesh) -> tuple[Tensor, Tensor]:
    """The two faces on each interior edge: (E',) and (E',) face indices.

    Edges used by exactly two faces only: a boundary edge has one face, a non-manifold edge more,
    and neither has a single dihedral angle."""
    keys = side_keys(mesh.faces, mesh.n_vertices).reshape(-1)                   # (3F,) ab, bc, ca
    _, edge_id, count = torch.unique(keys, return_inverse=True, return_counts=True)
    owner = torch.arange(mesh.n_faces).repeat_interleave(3)                     # (3F,) e.g. 0,0,0,1,..
    order = torch.argsort(edge_id, stable=True)                                 # (3F,) grouped by edge
    interior = count[edge_id[order]] == 2                                       # (3F,)
    grouped = owner[order][interior].reshape(-1, 2)                             # (E', 2)
    return grouped[:, 0], grouped[:, 1]
