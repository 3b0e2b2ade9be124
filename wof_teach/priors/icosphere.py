"""Build the icosphere prior: a regular icosahedron subdivided level by level, coarse-first.

Chapter "Geometric priors". Vertices are unit directions (unitless); a ray from a seed c through
vertex v is c + t * v, t in mm. Angles: theta_rad from +z, phi_rad from +x towards +y."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from .hierarchy import Hierarchy, nearest_parents
from .mesh import Mesh, side_keys

GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0
# The 12 vertices (0, +-1, +-GOLDEN) and their cyclic permutations (scaled onto the unit sphere
# below) and 20 faces counter-clockwise seen from outside: the listing PyTorch3D's ico_sphere uses.
ICOSAHEDRON_VERTICES = (
    (-1, GOLDEN, 0), (1, GOLDEN, 0), (-1, -GOLDEN, 0), (1, -GOLDEN, 0),
    (0, -1, GOLDEN), (0, 1, GOLDEN), (0, -1, -GOLDEN), (0, 1, -GOLDEN),
    (GOLDEN, 0, -1), (GOLDEN, 0, 1), (-GOLDEN, 0, -1), (-GOLDEN, 0, 1),
)
ICOSAHEDRON_FACES = (
    (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
    (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
    (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
    (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
)


@dataclass(frozen=True, eq=False)
class SphereCoords:
    """Where each icosphere vertex points, as a direction and as spherical angles."""

    directions: Tensor  # (V, 3) unit ray directions, world frame
    theta_rad: Tensor   # (V,) polar angle from +z, in [0, pi]
    phi_rad: Tensor     # (V,) azimuth from +x towards +y, in (-pi, pi]; 0 at the poles

    def select(self, ids: Tensor) -> SphereCoords:
        """The coordinates of vertices `ids` (V',) int64, in that order."""
        return SphereCoords(self.directions[ids], self.theta_rad[ids], self.phi_rad[ids])

    @classmethod
    def join(cls, parts: Sequence[SphereCoords]) -> SphereCoords:
        """The coordinates of several icospheres joined into one (`join_meshes`), part after part."""
        return cls(*(torch.cat([getattr(p, name) for p in parts])
                     for name in ("directions", "theta_rad", "phi_rad")))


def spherical_angles_rad(directions: Tensor) -> tuple[Tensor, Tensor]:
    """Polar and azimuthal angle of unit vectors.

    Args:
        directions: (V, 3) unit vectors, world frame.

    Returns:
        theta_rad (V,) in [0, pi] from +z; phi_rad (V,) in (-pi, pi] from +x towards +y.
    """
    x, y, z = directions.unbind(dim=1)
    theta_rad = torch.arccos(z.clamp(-1.0, 1.0))
    phi_rad = torch.atan2(y, x)
    # atan2 gives -pi for y = -0.0 and x < 0; fold it onto +pi so the range is half-open.
    phi_rad = torch.where(phi_rad <= -math.pi, phi_rad + 2 * math.pi, phi_rad)
    return theta_rad, phi_rad


def subdivide(vertices: Tensor, faces: Tensor) -> tuple[Tensor, Tensor]:
    """Split every triangle into four, adding one vertex per edge at its midpoint, on the sphere.

    Args:
        vertices: (V, 3) unit vectors.
        faces: (F, 3) int64, counter-clockwise seen from outside.

    Returns:
        vertices (V + E, 3): the old ones first, then one per edge of `unique_edges(faces)`, in
            that order (this is what makes the ordering coarse-first);
        faces (4F, 3): face 4f + i is child i of old face f (i = 0, 1, 2 at its corners a, b, c;
            i = 3 the middle triangle), orientation kept.
    """
    # The same unique() of side keys as unique_edges, so edge e's midpoint becomes vertex V + e;
    # side_edge[3f + s] = e says side s (ab, bc, ca) of face f is edge e.
    n = len(vertices)
    keys, side_edge = torch.unique(side_keys(faces, n).reshape(-1), return_inverse=True)  # (E,), (3F,)
    edges = torch.stack([keys // n, keys % n], dim=1)                     # (E, 2)
    midpoints = F.normalize(vertices[edges[:, 0]] + vertices[edges[:, 1]], dim=1)  # (E, 3)
    m_ab, m_bc, m_ca = (len(vertices) + side_edge.reshape(-1, 3)).unbind(dim=1)  # (F,) each
    a, b, c = faces.unbind(dim=1)
    children = torch.stack([torch.stack([a, m_ab, m_ca], dim=1),
                            torch.stack([b, m_bc, m_ab], dim=1),
                            torch.stack([c, m_ca, m_bc], dim=1),
                            torch.stack([m_ab, m_bc, m_ca], dim=1)], dim=1)  # (F, 4, 3)
    return torch.cat([vertices, midpoints]), children.reshape(-1, 3)


@functools.lru_cache(maxsize=None)
def _icosphere_float64(level: int) -> tuple[Tensor, Tensor]:
    """(V, 3) float64 vertices and (F, 3) faces of one level, built from the cached level below."""
    if level == 0:
        return (F.normalize(torch.tensor(ICOSAHEDRON_VERTICES, dtype=torch.float64), dim=1),
                torch.tensor(ICOSAHEDRON_FACES, dtype=torch.int64))
    return subdivide(*_icosphere_float64(level - 1))


@functools.lru_cache(maxsize=None)
def _parents(level: int) -> tuple[Tensor, ...]:
    """Per coarse level k < level: (V,) nearest level-k vertex (chords order like geodesics)."""
    fine = _icosphere_float64(level)[0].numpy()
    return tuple(nearest_parents(fine, _icosphere_float64(k)[0].numpy()) for k in range(level))


def icosphere_counts(level: int) -> tuple[int, int, int]:
    """(V, E, F) of the icosphere of `level`: 10 * 4^l + 2, 30 * 4^l, 20 * 4^l."""
    return 10 * 4 ** level + 2, 30 * 4 ** level, 20 * 4 ** level


def icosphere(level: int, *, dtype: torch.dtype = torch.float32) -> Mesh:
    """The unit icosphere of a subdivision level, with its hierarchy and spherical angles.

    Level 0 is the regular icosahedron; each level splits every face into four with new vertices at
    the edge midpoints, pushed onto the sphere. Vertices are in coarse-first order: the first
    10 * 4^k + 2 vertices of any level are the vertices of level k, in the same order. Levels are
    built once and cached.

    Args:
        level: subdivision steps, >= 0 (the paper uses 4, 2 and 0: 2562, 162 and 12 vertices).
        dtype: float dtype of vertices and angles.

    Returns:
        Mesh with vertices (V, 3) unit vectors, faces (F, 3) outward, `sphere` (directions equal to
        the vertices, theta_rad, phi_rad) and `hierarchy` over levels 0..level.
    """
    if isinstance(level, bool) or not isinstance(level, int) or level < 0:
        raise ValueError(f"icosphere level must be an int >= 0, got {level!r}")
    vertices, faces = _icosphere_float64(level)
    theta_rad, phi_rad = spherical_angles_rad(vertices)
    hierarchy = Hierarchy(
        level=level, n_fine=len(vertices), coarse_levels=tuple(range(level)),
        coarse_ids=tuple(torch.arange(icosphere_counts(k)[0]) for k in range(level)),
        coarse_faces=tuple(_icosphere_float64(k)[1].clone() for k in range(level)),
        parents=tuple(p.clone() for p in _parents(level)))
    sphere = SphereCoords(directions=vertices.to(dtype=dtype, copy=True),
                          theta_rad=theta_rad.to(dtype), phi_rad=phi_rad.to(dtype))
    return Mesh(vertices=vertices.to(dtype=dtype, copy=True), faces=faces.clone(),
                hierarchy=hierarchy, sphere=sphere)
