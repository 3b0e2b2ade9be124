"""Implicit shapes in world mm: each gives a signed function whose zero set is the exact surface.

Chapter "Synthetic CCTA". Every shape maps points (N, 3) in world mm to values (N,) in mm that
are negative inside, positive outside and zero exactly on the surface. Away from the surface
the value approximates the signed distance (|gradient| close to 1), which the CT renderer uses
for partial-volume edges; masks and reference radii use only the sign and the zero set, so
they are exact at any resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

EPS_MM = 1e-9


class Shape(Protocol):
    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N,) mm, negative inside."""


def rotation_from_axis(axis: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """A (3, 3) rotation whose first column is `axis` (normalised), turned by `roll_rad` about it."""
    e1 = np.asarray(axis, dtype=np.float64)
    e1 = e1 / np.linalg.norm(e1)
    helper = np.array([0.0, 0.0, 1.0]) if abs(e1[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(helper, e1)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    e2, e3 = c * e2 + s * e3, -s * e2 + c * e3
    return np.stack([e1, e2, e3], axis=1)


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes `semi_axes_mm` along the columns of `rotation`, centred at `center_mm`.

    The value is Quilez's first-order distance estimate k0 (k0 - 1) / k1 with k0 = |q / a| and
    k1 = |q / a^2| (q in the ellipsoid frame): exact sign, exact zero set, close to the distance.
    """

    center_mm: np.ndarray      # (3,)
    rotation: np.ndarray       # (3, 3) columns = the semi-axis directions, world frame
    semi_axes_mm: np.ndarray   # (3,)

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        # q / a and q / a^2 in one product each: x_i = ((p - c) R)_i / a_i
        x = (points_mm - self.center_mm) @ (self.rotation / self.semi_axes_mm)        # (N, 3)
        k0 = np.sqrt(np.einsum("ni,ni->n", x, x))                                     # |q / a|
        y = x / self.semi_axes_mm
        k1 = np.sqrt(np.einsum("ni,ni->n", y, y))                                     # |q / a^2|
        # at the very centre k0 = k1 = 0; the estimate's limit there lies in [-max a, -min a]
        return np.where(k1 > EPS_MM, k0 * (k0 - 1.0) / np.maximum(k1, EPS_MM), -self.semi_axes_mm.min())

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned world box of the ellipsoid."""
        half = np.sqrt(((self.rotation * self.semi_axes_mm) ** 2).sum(axis=1))
        return self.center_mm - half, self.center_mm + half


@dataclass(frozen=True)
class HalfSpace:
    """Points with (p - point) . normal <= 0; the value is the exact signed distance to the plane."""

    point_mm: np.ndarray   # (3,)
    normal: np.ndarray     # (3,) unit, pointing out of the half-space

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return (points_mm - self.point_mm) @ self.normal


@dataclass(frozen=True)
class Capsule:
    """All points within `radius_mm` of the segment a-b (exact signed distance)."""

    a_mm: np.ndarray
    b_mm: np.ndarray
    radius_mm: float

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.minimum(self.a_mm, self.b_mm) - self.radius_mm
        return lo, np.maximum(self.a_mm, self.b_mm) + self.radius_mm

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        ab = self.b_mm - self.a_mm
        t = np.clip((points_mm - self.a_mm) @ ab / (ab @ ab), 0.0, 1.0)    # (N,)
        closest = self.a_mm + t[:, None] * ab                              # (N, 3)
        return np.linalg.norm(points_mm - closest, axis=1) - self.radius_mm


@dataclass(frozen=True)
class StarShape:
    """A star-convex body around `center_mm`: inside where |p - c| < R(d), d = (p - c) / |p - c|.

    R(d) = sum_k coeffs[k] * monomial_k(d) with the monomials d_x^a d_y^b d_z^c, a + b + c <= degree
    (on the unit sphere these span the spherical harmonics up to that degree). Every ray from the
    centre leaves the body exactly once, at t = R(d).
    """

    center_mm: np.ndarray   # (3,)
    coeffs_mm: np.ndarray   # (K,) for the monomials of `monomial_exponents(degree)`
    degree: int

    def radius_mm(self, directions: np.ndarray) -> np.ndarray:
        """(R, 3) unit directions -> (R,) distance from the centre to the surface, mm.

        Nested Horner evaluation, sum_a x^a sum_b y^b sum_c C[a, b, c] z^c: about 80 times faster
        than forming every monomial, and the one definition of R used everywhere.
        """
        table = coefficient_table(self.coeffs_mm, self.degree)           # (D+1, D+1, D+1)
        x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
        out = np.zeros(len(directions))
        for a in range(self.degree, -1, -1):
            in_x = np.zeros(len(directions))
            for b in range(self.degree - a, -1, -1):
                top = self.degree - a - b
                in_y = np.full(len(directions), table[a, b, top])
                for c in range(top - 1, -1, -1):
                    in_y *= z
                    in_y += table[a, b, c]
                in_x *= y
                in_x += in_y
            out *= x
            out += in_x
        return out

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        offset = points_mm - self.center_mm                         # (N, 3)
        dist = np.linalg.norm(offset, axis=1)                       # (N,)
        directions = offset / np.maximum(dist, EPS_MM)[:, None]
        return dist - self.radius_mm(directions)


def monomial_exponents(degree: int) -> np.ndarray:
    """(K, 3) exponents (a, b, c) with a + b + c <= degree, in a fixed order."""
    return np.array([(a, b, n - a - b) for n in range(degree + 1)
                     for a in range(n, -1, -1) for b in range(n - a, -1, -1)], dtype=np.int64)


def coefficient_table(coeffs: np.ndarray, degree: int) -> np.ndarray:
    """(K,) coefficients in `monomial_exponents` order -> (D+1, D+1, D+1) table C[a, b, c]."""
    table = np.zeros((degree + 1,) * 3)
    for (a, b, c), value in zip(monomial_exponents(degree), coeffs):
        table[a, b, c] = value
    return table


def monomials(directions: np.ndarray, degree: int) -> np.ndarray:
    """(R, 3) -> (R, K) values of every monomial of `monomial_exponents(degree)`."""
    exps = monomial_exponents(degree)                                          # (K, 3)
    powers = directions[:, None, :] ** exps[None, :, :]                        # (R, K, 3)
    return powers.prod(axis=2)


def bounds_of(shape: Shape) -> tuple[np.ndarray, np.ndarray] | None:
    """An axis-aligned world box (lo, hi) that holds the whole shape, or None when unbounded."""
    get = getattr(shape, "bounds_mm", None)
    return get() if get is not None else None


@dataclass(frozen=True)
class Intersection:
    parts: tuple

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.max([p.sdf(points_mm) for p in self.parts], axis=0)

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray] | None:
        boxes = [b for b in map(bounds_of, self.parts) if b is not None]
        if not boxes:
            return None
        return np.max([b[0] for b in boxes], axis=0), np.min([b[1] for b in boxes], axis=0)


@dataclass(frozen=True)
class Union:
    parts: tuple

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.min([p.sdf(points_mm) for p in self.parts], axis=0)

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray] | None:
        boxes = [bounds_of(p) for p in self.parts]
        if any(b is None for b in boxes):
            return None
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


@dataclass(frozen=True)
class Difference:
    """`keep` minus `cut`."""

    keep: Shape
    cut: Shape

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.maximum(self.keep.sdf(points_mm), -self.cut.sdf(points_mm))

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray] | None:
        return bounds_of(self.keep)


@dataclass(frozen=True)
class Offset:
    """`shape` grown by `offset_mm` (negative shrinks); exact where the base value is a distance."""

    shape: Shape
    offset_mm: float

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return self.shape.sdf(points_mm) - self.offset_mm

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray] | None:
        box = bounds_of(self.shape)
        if box is None:
            return None
        # Offsets of approximate distances can reach a little further than offset_mm.
        grow = max(self.offset_mm, 0.0) * 1.5 + 1.0
        return box[0] - grow, box[1] + grow


@dataclass(frozen=True)
class Tube:
    """A tube of varying radius around a polyline: the centerline is the polyline itself.

    Value at p: |p - c(p)| - r(c(p)), where c(p) is the closest point of the polyline and r is
    interpolated linearly along the segment that holds it. Far from the curve (more than
    `reach_mm`) the value is only a lower bound, which is all the renderer needs there.
    """

    points_mm: np.ndarray   # (N, 3) dense polyline, world mm
    radii_mm: np.ndarray    # (N,) radius at each point, mm
    reach_mm: float = 8.0
    _tree: cKDTree = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.points_mm))

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        pad = float(self.radii_mm.max()) + 0.5
        return self.points_mm.min(axis=0) - pad, self.points_mm.max(axis=0) + pad

    def closest(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest polyline point for each query (Q, 3) within `reach_mm` of the polyline.

        Returns:
            distance (Q,) mm (inf beyond reach), the radius (Q,) mm interpolated there, and the
            arc parameter (Q,) in segment units (i + fraction along segment i).
        """
        d, i, t = closest_on_polyline(self.points_mm, self._tree, points_mm, self.reach_mm)
        return d, (1.0 - t) * self.radii_mm[i] + t * self.radii_mm[i + 1], i + t

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        d, r, _ = self.closest(points_mm)
        # Beyond reach_mm of every polyline point, reach - max radius is a valid lower bound.
        far_mm = max(self.reach_mm - float(self.radii_mm.max()), 0.0)
        return np.where(np.isfinite(d), d - r, far_mm)


_CLOSEST_CACHE: dict = {}
CLOSEST_NEIGHBOURS = 4


def closest_on_polyline(polyline_mm: np.ndarray, tree: cKDTree, points_mm: np.ndarray,
                        reach_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance from each point to a polyline, the segment it is closest to and where on it.

    The true closest segment touches one of the CLOSEST_NEIGHBOURS nearest polyline vertices for
    points near a smooth, densely sampled curve. Tubes that share a polyline (lumen, wall,
    plaque) ask the same question of the same points, so the last answer is kept.

    Returns:
        distance (Q,) mm (inf for points farther than `reach_mm` from every vertex), segment
        index i (Q,), fraction t (Q,) in [0, 1] along segment i (0 where far).
    """
    key = (id(polyline_mm), len(polyline_mm), reach_mm, points_mm.shape,
           points_mm[:1].tobytes(), points_mm[-1:].tobytes())
    if key in _CLOSEST_CACHE:
        return _CLOSEST_CACHE[key]
    n_all = len(points_mm)
    out_d = np.full(n_all, np.inf)
    out_i = np.zeros(n_all, dtype=np.int64)
    out_t = np.zeros(n_all)
    near_d, _ = tree.query(points_mm, k=1, distance_upper_bound=reach_mm)
    near = np.isfinite(near_d)
    points_mm = points_mm[near]
    if len(points_mm) == 0:
        return out_d, out_i, out_t
    n = len(polyline_mm)
    _, idx = tree.query(points_mm, k=min(CLOSEST_NEIGHBOURS, n))
    idx = idx.reshape(len(points_mm), -1)                                  # (Q, k)
    rows = np.arange(len(points_mm))
    best_d = np.full(len(points_mm), np.inf)
    best_i = np.zeros(len(points_mm), dtype=np.int64)
    best_t = np.zeros(len(points_mm))
    for seg_start in (idx - 1, idx):                                       # segments on both sides
        i = np.clip(seg_start, 0, n - 2)                                   # (Q, k)
        a = polyline_mm[i]                                                 # (Q, k, 3)
        ab = polyline_mm[i + 1] - a
        ap = points_mm[:, None] - a
        t = np.clip(np.einsum("qkc,qkc->qk", ap, ab) / np.maximum(np.einsum("qkc,qkc->qk", ab, ab), EPS_MM),
                    0.0, 1.0)                                              # (Q, k)
        off = ap - t[..., None] * ab
        d = np.sqrt(np.einsum("qkc,qkc->qk", off, off))                    # (Q, k)
        j = np.argmin(d, axis=1)                                           # (Q,)
        better = d[rows, j] < best_d
        best_d = np.where(better, d[rows, j], best_d)
        best_i = np.where(better, i[rows, j], best_i)
        best_t = np.where(better, t[rows, j], best_t)
    out_d[near], out_i[near], out_t[near] = best_d, best_i, best_t
    _CLOSEST_CACHE.clear()
    _CLOSEST_CACHE[key] = (out_d, out_i, out_t)
    return out_d, out_i, out_t
