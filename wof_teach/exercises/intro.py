"""Check the introduction's exercises: where a ray from a seed leaves a sphere, and an ellipsoid.

Chapter "Introduction" (book/intro.ipynb). Positions are world mm; directions are unit vectors."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies

ELLIPSOID_BISECTIONS = 80       # halvings of a < 300 mm bracket: far below float64 resolution


def _ray_sphere_radius(seed_mm: np.ndarray, directions: np.ndarray, center_mm: np.ndarray,
                       radius_mm: float) -> np.ndarray:
    """Reference answer: distance t_mm >= 0 with |seed + t d - center| = radius, seed inside."""
    offset_mm = seed_mm - center_mm                                      # (3,)
    b_mm = directions @ offset_mm                                        # (R,) d . (s - c)
    c_mm2 = offset_mm @ offset_mm - radius_mm**2                         # < 0 inside
    return -b_mm + np.sqrt(b_mm**2 - c_mm2)                              # (R,) the positive root


@checker
def check_ray_sphere_radius(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(seed_mm (3,), directions (R, 3), center_mm (3,), radius_mm) -> (R,) t_mm``."""
    axes = np.eye(3)
    diag = np.array([[1.0, 1.0, 1.0]]) / np.sqrt(3.0)
    rng = np.random.default_rng(0)
    random_dirs = rng.normal(size=(16, 3))
    random_dirs /= np.linalg.norm(random_dirs, axis=1, keepdims=True)
    origin = np.zeros(3)
    cases = [
        Case("seed at the centre", (origin, axes, origin, 5.0), np.full(3, 5.0),
             "With the seed at the centre every ray has length radius_mm."),
        Case("seed 2 mm off-centre along x",
             (np.array([2.0, 0.0, 0.0]), np.vstack([axes[:1], -axes[:1], axes[1:2]]), origin, 5.0),
             np.array([3.0, 7.0, np.sqrt(21.0)]),
             "Along +x the ray has 5 - 2 = 3 mm to go, along -x 5 + 2 = 7 mm; along +y "
             "Pythagoras gives sqrt(25 - 4). Keep the larger root of the quadratic."),
        Case("one diagonal ray", (origin, diag, np.array([1.0, 1.0, 1.0]), 2.0),
             _ray_sphere_radius(origin, diag, np.array([1.0, 1.0, 1.0]), 2.0),
             "Solve |s + t d - c|^2 = r^2 for t: t^2 + 2 t d.(s - c) + |s - c|^2 - r^2 = 0."),
        Case("16 random rays", (np.array([1.0, -2.0, 0.5]), random_dirs, np.array([0.0, 1.0, 0.0]), 9.0),
             _ray_sphere_radius(np.array([1.0, -2.0, 0.5]), random_dirs, np.array([0.0, 1.0, 0.0]), 9.0),
             "Handle all R rays at once: directions is (R, 3), the answer (R,)."),
    ]
    return run_cases("ray_sphere_radius", on_copies(fn, ("seed_mm", "directions", "center_mm", "radius_mm")),
                     cases)


def _ellipsoid_exit_bisect(seed_mm: np.ndarray, directions: np.ndarray, center_mm: np.ndarray,
                           semi_axes_mm: np.ndarray) -> np.ndarray:
    """Independent reference: bisect f(t) = |(s + t d - c) / a|^2 - 1 on [0, t_far] along each ray.

    f < 0 at t = 0 (seed inside) and f is a convex quadratic in t, so it crosses 0 once ahead."""
    lo = np.zeros(len(directions))                                       # (R,) inside
    hi = np.full(len(directions), 2 * semi_axes_mm.max() + np.linalg.norm(seed_mm - center_mm))
    for _ in range(ELLIPSOID_BISECTIONS):
        mid = (lo + hi) / 2
        p = (seed_mm + mid[:, None] * directions - center_mm) / semi_axes_mm   # (R, 3) unit-sphere frame
        inside = (p * p).sum(axis=1) < 1.0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return (lo + hi) / 2


def _ellipsoid_mistakes(seed_mm: np.ndarray, directions: np.ndarray, center_mm: np.ndarray,
                        semi_axes_mm: np.ndarray) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of ray_ellipsoid_radius on these inputs."""
    def roots(offset_mm: np.ndarray, sign: float = 1.0, divide: bool = True) -> np.ndarray:
        o, d = offset_mm / semi_axes_mm, directions / semi_axes_mm      # (3,), (R, 3) axes scaled to 1
        a, b, c = (d * d).sum(axis=1), d @ o, o @ o - 1.0                # A t^2 + 2 B t + C = 0
        root = -b + sign * np.sqrt(b**2 - a * c)                         # (R,)
        return root / a if divide else root

    offset = seed_mm - center_mm
    return (
        (1 / np.linalg.norm(directions / semi_axes_mm, axis=1),
         "that is the formula for a seed at the centre; here the seed is off-centre: solve for t "
         "with the offset o = seed_mm - center_mm."),
        (roots(-offset), "the offset has the wrong sign: o = seed_mm - center_mm, not center_mm - seed_mm."),
        (roots(offset, sign=-1.0), "these distances are negative: that root lies behind the seed; "
                                   "take (-B + sqrt(B^2 - A C)) / A."),
        (roots(offset, divide=False), "divide by the leading coefficient A = sum_i d_i^2 / a_i^2: once "
                                      "the axes are scaled, d / a_i is no longer a unit vector."),
    )


@checker
def check_ray_ellipsoid_radius(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(seed_mm (3,), directions (R, 3), center_mm (3,), semi_axes_mm (3,)) -> (R,) t_mm``
    for an ellipsoid whose semi-axes lie along the world x, y, z axes.

    The references are hand-worked distances and a bisection on the ellipsoid's implicit function,
    which does not use the quadratic formula; the inputs must come back unchanged.
    """
    axes_mm = np.array([45.0, 35.0, 30.0])
    rng = np.random.default_rng(1)
    random_dirs = rng.normal(size=(16, 3))
    random_dirs /= np.linalg.norm(random_dirs, axis=1, keepdims=True)
    eight_dirs = random_dirs[:8]
    xyz = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    along_x = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    origin, centre, seed = np.zeros(3), np.array([1.0, 2.0, -1.0]), np.array([6.0, -4.0, 3.0])

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_ellipsoid_mistakes(*args))

    cases = [
        case("seed at the centre, along the axes", (origin, xyz, origin, axes_mm), axes_mm,
             "From the centre a ray along an axis has that semi-axis to go: 45, 35 and 30 mm."),
        case("seed at the centre, oblique rays", (centre, eight_dirs, centre, axes_mm),
             1 / np.linalg.norm(eight_dirs / axes_mm, axis=1),
             "With the seed at the centre the answer is the chapter's r(d) = (sum_i d_i^2 / a_i^2)^(-1/2)."),
        case("seed 10 mm off-centre along x", (np.array([10.0, 0, 0]), along_x, origin, axes_mm),
             np.array([35.0, 55.0, 35.0 * np.sqrt(1 - (10 / 45) ** 2)]),
             "Along +x 45 - 10 = 35 mm remain, along -x 45 + 10 = 55 mm; along +y the ray leaves "
             "where (10/45)^2 + (t/35)^2 = 1."),
        case("16 random rays from an off-centre seed", (seed, random_dirs, centre, axes_mm),
             _ellipsoid_exit_bisect(seed, random_dirs, centre, axes_mm),
             "Handle all R rays at once: directions is (R, 3), the answer (R,)."),
    ]
    return run_cases("ray_ellipsoid_radius", on_copies(fn, ("seed_mm", "directions", "center_mm",
                                                             "semi_axes_mm")), cases)
