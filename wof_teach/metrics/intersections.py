"""Find the face pairs of a triangle mesh that cut through each other (self-intersections).

Chapter "Measuring a segmentation" (the Self-intersections column of the paper's Table 5).
Positions are whatever the mesh holds (world mm); the tests are scale-free.

Two independent implementations, so each checks the other (tests/test_quality.py):
- "libigl": candidate pairs whose bounding spheres overlap (a k-d tree on face centroids), then
  libigl's triangle-triangle test (Guigue-Devillers orientation predicates) on each pair.
- "pymeshlab": MeshLab's per-face self-intersection selection (VCG's face-face test on a uniform
  grid); it returns faces, not pairs.
trimesh's `is_watertight` and manifold3d's status do not see self-intersections at all.

Faces that share an edge never count (their common edge is a contact, not a cut), nor do faces that
only touch (meet in a single point, e.g. a vertex lying exactly in another face's plane) or overlap
while coplanar: both occur on the marching-cubes lattice without the surface crossing itself. Faces that share
one vertex count when the edge of either opposite to the shared vertex pierces the other face; this
is how VCG treats them, and how a vertex pushed through the surface shows up next to its fan.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from wof_teach.priors import Mesh

METHODS = ("libigl", "pymeshlab")
CONTACT_RTOL = 1e-9  # an intersection segment shorter than this (relative to edges) is a touch
PIERCE_EPS = 1e-12  # relative to |edge| |face normal|: a segment touching a face's plane is no cut


class SelfIntersections(NamedTuple):
    """Which faces of a mesh cut through others."""

    pairs: np.ndarray  # (P, 2) int64 face pairs (f, g), f < g, that intersect; lexicographic
    faces: np.ndarray  # (F,) bool, True = the face belongs to at least one such pair


def self_intersections(mesh: Mesh) -> SelfIntersections:
    """The face pairs that intersect (libigl's triangle-triangle test on nearby pairs).

    Args:
        mesh: any triangle mesh (open or closed).

    Returns:
        SelfIntersections; pairs has P = 0 rows for a mesh free of self-intersections.
    """
    import igl  # libigl: only self-intersection counting needs it

    vertices = mesh.vertices.detach().cpu().double().numpy()       # (V, 3)
    faces = mesh.faces.cpu().numpy()                                # (F, 3)
    corners = vertices[faces]                                       # (F, 3, 3)
    candidates = _nearby_pairs(corners)                             # (C, 2)
    shared = (faces[candidates[:, 0], :, None] == faces[candidates[:, 1], None, :])  # (C, 3, 3)
    keep = (shared.sum(axis=(1, 2)) <= 1) & _straddles(corners, candidates, shared)
    candidates, shared = candidates[keep], shared[keep]             # (C', 2), (C', 3, 3)
    n_shared = shared.sum(axis=(1, 2))                              # (C',) 0 or 1
    hits = []
    for (f, g) in candidates[n_shared == 0]:
        a, b = corners[f], corners[g]
        hit, coplanar, start, end = igl.tri_tri_intersection_test_3d(a[0:1], a[1:2], a[2:3],
                                                                      b[0:1], b[1:2], b[2:3])
        # A cut crosses along a segment; a single point (or no finite segment) is a touch, which
        # the marching-cubes lattice makes often: a vertex lying exactly in another face's plane.
        length = float(np.linalg.norm(end - start))
        scale = CONTACT_RTOL * float(np.linalg.norm(a[1] - a[0]) + np.linalg.norm(b[1] - b[0]))
        if hit and not coplanar and length > scale:
            hits.append((f, g))
    one = candidates[n_shared == 1]                                  # (C1, 2) share one vertex
    at_f, at_g = np.nonzero(shared[n_shared == 1])[1:]               # (C1,) shared corner in f, g
    opposite = (np.arange(3)[None] != np.arange(3)[:, None])         # (3, 3) row i: corners but i
    edge_f = corners[one[:, 0, None], np.nonzero(opposite[at_f])[1].reshape(-1, 2)]  # (C1, 2, 3)
    edge_g = corners[one[:, 1, None], np.nonzero(opposite[at_g])[1].reshape(-1, 2)]  # (C1, 2, 3)
    cut = _pierces(edge_f, corners[one[:, 1]]) | _pierces(edge_g, corners[one[:, 0]])  # (C1,)
    hits.extend(map(tuple, one[cut]))
    pairs = np.array(sorted(hits), dtype=np.int64).reshape(-1, 2)   # (P, 2)
    flagged = np.zeros(len(faces), dtype=bool)
    flagged[pairs.ravel()] = True
    return SelfIntersections(pairs, flagged)


def self_intersecting_faces(mesh: Mesh, *, method: str = "libigl") -> np.ndarray:
    """(F,) bool, True = the face cuts through another face, by either implementation.

    Args:
        mesh: any triangle mesh.
        method: "libigl" (faces of `self_intersections` pairs) or "pymeshlab" (MeshLab's
            compute_selection_by_self_intersections_per_face).
    """
    if method == "libigl":
        return self_intersections(mesh).faces
    if method != "pymeshlab":
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    import pymeshlab

    meshset = pymeshlab.MeshSet()
    meshset.add_mesh(pymeshlab.Mesh(mesh.vertices.detach().cpu().double().numpy(),
                                    mesh.faces.cpu().numpy().astype(np.int32)))
    meshset.compute_selection_by_self_intersections_per_face()
    return meshset.current_mesh().face_selection_array().astype(bool)


def _nearby_pairs(corners: np.ndarray) -> np.ndarray:
    """(C, 2) int64 face pairs f < g whose bounding spheres (about the centroids) overlap."""
    centroids = corners.mean(axis=1)                                         # (F, 3)
    radii = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)  # (F,)
    tree = cKDTree(centroids)
    pairs = tree.query_pairs(2.0 * float(radii.max()), output_type="ndarray")  # (C', 2), i < j
    gap = np.linalg.norm(centroids[pairs[:, 0]] - centroids[pairs[:, 1]], axis=1)
    return pairs[gap <= radii[pairs[:, 0]] + radii[pairs[:, 1]]].astype(np.int64)


def _straddles(corners: np.ndarray, pairs: np.ndarray, shared: np.ndarray) -> np.ndarray:
    """(C,) bool: neither face lies strictly on one side of the other's plane (else no cut).

    A vectorised filter before the per-pair tests; on a smooth surface it removes nearly every
    candidate, since neighbours bend away from each other's tangent plane. A shared vertex is left
    out of the test: a face touching another's plane only there cannot cut it.

    Args:
        corners: (F, 3, 3) face corners.
        pairs: (C, 2) face pairs.
        shared: (C, 3, 3) corner i of the first face is corner j of the second.
    """
    keep = np.ones(len(pairs), dtype=bool)
    for this, other in ((0, 1), (1, 0)):
        tri = corners[pairs[:, this]]                                         # (C, 3, 3)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])       # (C, 3)
        # c pair, k corner of the other face, x xyz
        side = np.einsum("ckx,cx->ck", corners[pairs[:, other]] - tri[:, :1], normal)  # (C, 3)
        on_this = shared.any(axis=1 + this)                                   # (C, 3) other's corner k shared
        keep &= ~(np.all((side > 0) | on_this, axis=1) | np.all((side < 0) | on_this, axis=1))
    return keep


def _pierces(segments: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(C,) bool: open segment c (C, 2, 3) crosses the interior of triangle c (C, 3, 3)."""
    p, q = segments[:, 0], segments[:, 1]                                     # (C, 3) each
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]               # (C, 3) each
    normal = np.cross(b - a, c - a)                                           # (C, 3)
    side_p = np.einsum("cx,cx->c", p - a, normal)                             # (C,)
    side_q = np.einsum("cx,cx->c", q - a, normal)                             # (C,)
    scale = np.linalg.norm(q - p, axis=1) * np.linalg.norm(normal, axis=1) * PIERCE_EPS
    # both ends on one side, or one end in the plane: a touch, not a cut
    crosses = (side_p * side_q < 0) & (np.minimum(abs(side_p), abs(side_q)) > scale)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p + (q - p) * (side_p / (side_p - side_q))[:, None]               # (C, 3) on the plane
    inside = np.ones(len(p), dtype=bool)
    for v0, v1 in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("cx,cx->c", np.cross(v1 - v0, x - v0), normal) > 0
    return crosses & inside
