"""Convex implicit shapes for the lean phantom style: smooth polytopes and tapered bodies.

Chapter "Synthetic CCTA". World mm. Both shapes are convex, so every ray from any point inside
leaves them exactly once: a landmark a few mm off centre still sees a star-shaped structure.
Like data_synth.shapes, `sdf` maps (N, 3) points to (N,) mm, negative inside, with the exact
surface as its zero set and the distance approximated near it (partial volume needs no more).
A point's value may differ in the last bit between batches of different sizes (BLAS products),
as data_synth.shapes.Ellipsoid's may: far below any voxel, radius or mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHUNK_POINTS = 8192               # points per block of the (N, F) plane distances (fits in cache)
EXACT_BAND_MM = 12.0              # SmoothPolytope: exact log-sum-exp this close to the surface
MIN_GRADIENT = 1e-3               # floor of |grad f| in the first-order distance estimate, 1/mm
MAX_PROFILE_SLOPE = 4.0           # |phi'| cap near the tip (per tip length), where the profile turns vertical
BISECTIONS = 60


def _project(points_mm: np.ndarray, origin_mm: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Coordinates of (N, 3) points along each column of `axes` (3, M): M arrays (N,)."""
    local = (points_mm - origin_mm) @ axes                                             # (N, M)
    return tuple(np.ascontiguousarray(local[:, m]) for m in range(axes.shape[1]))


@dataclass(frozen=True)
class SmoothPolytope:
    """A convex body bounded by planes with rounded edges (log-sum-exp of the plane distances).

    f(p) = rounding * log sum_i exp(((p - c) . n_i - b_i) / rounding). f is convex in p (so the
    body is convex) and |grad f| <= 1 (a convex combination of unit normals), so f is a lower
    bound on the distance outside; on a flat face away from the edges it is the distance to
    that face's plane; at the edges it rounds the corner over about `rounding_mm`. The body
    lies inside the polytope max_i(...) < 0.
    """

    center_mm: np.ndarray     # (3,) a point inside; offsets are measured from it
    normals: np.ndarray       # (F, 3) unit outward normals, world frame
    offsets_mm: np.ndarray    # (F,) distance of each plane from center_mm along its normal
    rounding_mm: float        # the log-sum-exp temperature, mm

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N,) mm: the log-sum-exp within EXACT_BAND_MM, the plane bound beyond.

        Far from the surface the value is max_i ((p - c) . n_i - b_i) instead, which has the same
        sign there (max <= f <= max + rounding * log F) and still bounds the distance; the
        renderer and the masks never look closer than that to tell the two apart.
        """
        points_mm = np.asarray(points_mm, dtype=np.float64)
        out = np.empty(len(points_mm))
        scaled_normals = self.normals / self.rounding_mm                               # (F, 3) 1/mm
        scaled_offsets = self.offsets_mm / self.rounding_mm                            # (F,)
        inner_mm = -EXACT_BAND_MM - self.rounding_mm * np.log(len(self.normals))
        for start in range(0, len(points_mm), CHUNK_POINTS):
            rel = points_mm[start:start + CHUNK_POINTS] - self.center_mm                 # (n, 3)
            d = rel @ scaled_normals.T                                                 # (n, F) in rounding units
            d -= scaled_offsets
            top = d.max(axis=1)                                                        # (n,)
            value = top * self.rounding_mm
            band = (value > inner_mm) & (value < EXACT_BAND_MM)
            # Subtract the largest term before exp (no overflow); the sum is then in [1, F].
            near = np.exp(d[band] - top[band, None]).sum(axis=1)
            value[band] += self.rounding_mm * np.log(near)
            out[start:start + CHUNK_POINTS] = value
        return out


@dataclass(frozen=True)
class TaperedBody:
    """A convex body along an axis: one ellipse, scaled by a concave profile, cut flat at the base.

    Local coordinates: s = (p - base) . axis (0 at the base plane, `length_mm` at the tip) and
    q = the two coordinates along frame columns 1, 2. The cross-section at s is the ellipse with
    semi-axes phi(s) * semi_axes_mm centred at phi(s) * shift_mm: the set {(s, q): q in phi(s) K}
    with K a fixed ellipse around 0, which is convex because phi is concave. The profile phi:

    - base side, 0 <= s <= s_w (s_w = widest_fraction * length): an ellipse arc from
      phi(0) = base_ratio up to phi(s_w) = 1 with zero slope there;
    - tip side, s_w <= s <= length: a superellipse (1 - u^m)^(1/m), u = (s - s_w) / (length - s_w);
      m = 2 is an ellipsoid's tip, larger m a blunter (bullet) one, smaller m a pointier one.
    """

    base_mm: np.ndarray       # (3,) centre of the base section
    frame: np.ndarray         # (3, 3) columns: axis (base -> tip), two cross-section axes
    length_mm: float          # base to tip
    semi_axes_mm: np.ndarray  # (2,) widest cross-section's semi-axes along frame columns 1, 2
    shift_mm: np.ndarray      # (2,) widest cross-section's centre off the axis (|shift / semi| < 1)
    widest_fraction: float    # s_w / length
    base_ratio: float         # phi(0), in (0, 1]
    tip_exponent: float       # m >= 1

    @property
    def widest_mm(self) -> float:
        return self.widest_fraction * self.length_mm

    def profile(self, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """phi(s) (N,) and its slope dphi/ds (N,) in 1/mm; s is clipped to [0, length]."""
        s = np.clip(s_mm, 0.0, self.length_mm)
        s_w, m = self.widest_mm, self.tip_exponent
        half = s_w / np.sqrt(1.0 - self.base_ratio**2)             # the base arc's half-length
        v = np.clip((s_w - s) / half, 0.0, 1.0)                     # 0 at s_w, sqrt(1 - base^2) at 0
        base_phi = np.sqrt(1.0 - v**2)
        base_slope = v / np.maximum(base_phi, MIN_GRADIENT) / half
        u = np.clip((s - s_w) / (self.length_mm - s_w), 0.0, 1.0)
        u_m = u**m
        rest = np.maximum(1.0 - u_m, 0.0)                                   # phi^m
        tip_phi = rest ** (1.0 / m)
        # dphi/du = -u^(m-1) phi^(1-m) = -(u^m / u) (phi / phi^m)
        tip_slope = -(u_m / np.maximum(u, MIN_GRADIENT)) * (tip_phi / np.maximum(rest, MIN_GRADIENT**m)) \
            / (self.length_mm - s_w)
        on_base = s < s_w
        return np.where(on_base, base_phi, tip_phi), np.where(on_base, base_slope, tip_slope)

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        points_mm = np.asarray(points_mm, dtype=np.float64)
        out = np.empty(len(points_mm))
        for start in range(0, len(points_mm), CHUNK_POINTS):     # cache-sized blocks: many temporaries
            out[start:start + CHUNK_POINTS] = self._sdf_block(points_mm[start:start + CHUNK_POINTS])
        return out

    def _sdf_block(self, points_mm: np.ndarray) -> np.ndarray:
        s, q1, q2 = _project(points_mm, self.base_mm, self.frame)
        phi, slope = self.profile(s)
        a1, a2 = self.semi_axes_mm
        w1, w2 = (q1 - phi * self.shift_mm[0]) / a1, (q2 - phi * self.shift_mm[1]) / a2   # ellipse units
        rho = np.sqrt(w1**2 + w2**2)
        f = rho - phi                                               # dimensionless, < 0 inside
        # grad f = (-phi' (1 + g . shift), g), g = d rho / dq = (w1 / a1, w2 / a2) / rho
        safe = np.maximum(rho, MIN_GRADIENT)
        g1, g2 = w1 / a1 / safe, w2 / a2 / safe
        max_slope = MAX_PROFILE_SLOPE / (self.length_mm - self.widest_mm)
        slope = np.clip(slope, -max_slope, max_slope)
        ds = -slope * (1.0 + g1 * self.shift_mm[0] + g2 * self.shift_mm[1])
        grad = np.maximum(np.sqrt(ds**2 + g1**2 + g2**2), 1.0 / max(a1, a2))
        value = f / grad                                            # first-order distance, mm
        past_tip = s > self.length_mm                               # nearest surface point: the tip
        value = np.where(past_tip, np.hypot(np.hypot(q1, q2), s - self.length_mm), value)
        # The body lies in the cylinder of its widest section (phi <= 1), so the distance is at
        # least the distance to that cylinder: keeps the estimate honest far from the surface,
        # where the first-order value can shrink. Inside, every term is negative: same sign.
        c1, c2 = (q1 - self.shift_mm[0]) / a1, (q2 - self.shift_mm[1]) / a2
        k0, k1 = np.sqrt(c1**2 + c2**2), np.sqrt((c1 / a1) ** 2 + (c2 / a2) ** 2)
        cylinder = np.where(k1 > MIN_GRADIENT, k0 * (k0 - 1.0) / np.maximum(k1, MIN_GRADIENT), -min(a1, a2))
        value = np.maximum(np.maximum(value, cylinder), s - self.length_mm)
        return np.maximum(value, -s)                                # cut flat at the base plane

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """The world box of the elliptic cylinder that holds the body (phi <= 1 everywhere)."""
        axis, f1, f2 = self.frame.T
        ends = np.stack([self.base_mm, self.base_mm + self.length_mm * axis])          # (2, 3)
        center_shift = self.shift_mm[0] * f1 + self.shift_mm[1] * f2                   # (3,) at phi = 1
        half = np.sqrt((self.semi_axes_mm[0] * f1) ** 2 + (self.semi_axes_mm[1] * f2) ** 2)   # (3,)
        # phi scales the shift too, so the shifted ellipse's box and the unshifted one together hold it
        lo = ends.min(axis=0) - half + np.minimum(center_shift, 0.0)
        hi = ends.max(axis=0) + half + np.maximum(center_shift, 0.0)
        return lo, hi


@dataclass(frozen=True)
class EllipticCylinder:
    """An infinite cylinder along world z with an elliptic cross-section (semi-axes along x, y).

    The value is the 2-D version of data_synth.shapes.Ellipsoid's estimate, k0 (k0 - 1) / k1
    with k0 = |q / a|, k1 = |q / a^2| for q the (x, y) offset: exact sign and zero set.
    """

    center_mm: np.ndarray      # (3,) a point on the axis
    semi_axes_mm: np.ndarray   # (2,) x, y

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        points_mm = np.asarray(points_mm, dtype=np.float64)
        out = np.empty(len(points_mm))
        for start in range(0, len(points_mm), CHUNK_POINTS):
            out[start:start + CHUNK_POINTS] = self._sdf_block(points_mm[start:start + CHUNK_POINTS])
        return out

    def _sdf_block(self, points_mm: np.ndarray) -> np.ndarray:
        ax, ay = self.semi_axes_mm
        x, y = (points_mm[:, 0] - self.center_mm[0]) / ax, (points_mm[:, 1] - self.center_mm[1]) / ay
        k0 = np.sqrt(x**2 + y**2)
        k1 = np.sqrt((x / ax) ** 2 + (y / ay) ** 2)
        return np.where(k1 > MIN_GRADIENT, k0 * (k0 - 1.0) / np.maximum(k1, MIN_GRADIENT), -min(ax, ay))


def exit_radius_mm(sdf, center_mm: np.ndarray, directions: np.ndarray, max_mm: float) -> np.ndarray:
    """Where each ray from `center_mm` leaves a convex body: (R, 3) unit directions -> (R,) mm.

    Bisection on [0, max_mm]: for a convex body with the centre inside, the inside of each ray is
    one interval starting at 0, so no marching is needed.
    """
    directions = np.asarray(directions, dtype=np.float64)
    if sdf(np.asarray(center_mm, dtype=np.float64)[None])[0] >= 0.0:
        raise ValueError(f"centre {center_mm} mm is not inside the body")
    lo, hi = np.zeros(len(directions)), np.full(len(directions), float(max_mm))
    if np.any(sdf(center_mm + hi[:, None] * directions) < 0.0):
        raise ValueError(f"some rays are still inside at max_mm={max_mm}; increase it")
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = sdf(center_mm + mid[:, None] * directions) < 0.0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return 0.5 * (lo + hi)
