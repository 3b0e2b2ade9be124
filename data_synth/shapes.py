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
        q = (points_mm - self.center_mm) @ self.rotation              # (N, 3) ellipsoid frame
        k0 = np.linalg.norm(q / self.semi_axes_mm, axis=1)            # (N,)
        k1 = np.linalg.norm(q / self.semi_axes_mm**2, axis=1)         # (N,)
        return k0 * (k0 - 1.0) / np.maximum(k1, EPS_MM)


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


@dataclass(frozen=True)
class Intersection:
    parts: tuple

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.max([p.sdf(points_mm) for p in self.parts], axis=0)


@dataclass(frozen=True)
class Union:
    parts: tuple

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.min([p.sdf(points_mm) for p in self.parts], axis=0)


@dataclass(frozen=True)
class Difference:
    """`keep` minus `cut`."""

    keep: Shape
    cut: Shape

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return np.maximum(self.keep.sdf(points_mm), -self.cut.sdf(points_mm))


@dataclass(frozen=True)
class Offset:
    """`shape` grown by `offset_mm` (negative shrinks); exact where the base value is a distance."""

    shape: Shape
    offset_mm: float

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        return self.shape.sdf(points_mm) - self.offset_mm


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

    def closest(self, points_mm: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest polyline point for each query.

        Returns:
            distance (Q,) mm, radius (Q,) mm interpolated there, and arc parameter (Q,) in
            segment units (i + fraction along segment i).
        """
        n = len(self.points_mm)
        _, idx = self._tree.query(points_mm, k=min(k, n))
        idx = idx.reshape(len(points_mm), -1)                             # (Q, k)
        best_d = np.full(len(points_mm), np.inf)
        best_r = np.zeros(len(points_mm))
        best_s = np.zeros(len(points_mm))
        for seg_start in (idx - 1, idx):                                  # segments on both sides
            i = np.clip(seg_start, 0, n - 2)                              # (Q, k) segment index
            a, b = self.points_mm[i], self.points_mm[i + 1]              # (Q, k, 3)
            ab = b - a
            t = np.clip(((points_mm[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), EPS_MM),
                        0.0, 1.0)                                         # (Q, k)
            d = np.linalg.norm(points_mm[:, None] - (a + t[..., None] * ab), axis=-1)   # (Q, k)
            r = (1 - t) * self.radii_mm[i] + t * self.radii_mm[i + 1]
            j = np.argmin(d, axis=1)                                      # (Q,)
            rows = np.arange(len(points_mm))
            better = d[rows, j] < best_d
            best_d = np.where(better, d[rows, j], best_d)
            best_r = np.where(better, r[rows, j], best_r)
            best_s = np.where(better, i[rows, j] + t[rows, j], best_s)
        return best_d, best_r, best_s

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        # Beyond reach_mm of every polyline point, reach - max radius is a valid lower bound.
        out = np.full(len(points_mm), max(self.reach_mm - float(self.radii_mm.max()), 0.0))
        near_d, _ = self._tree.query(points_mm, k=1, distance_upper_bound=self.reach_mm)
        near = np.isfinite(near_d)
        if near.any():
            d, r, _ = self.closest(points_mm[near])
            out[near] = d - r
        return out
