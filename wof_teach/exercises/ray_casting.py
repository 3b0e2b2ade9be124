"""Check the ray-casting exercises: where the samples of a ray lie, and one trilinear read.

Chapter "Ray casting". Positions are world mm; a ray is origin + t * direction, t in mm; voxel
indices (i, j, k) follow the volume's axes and the affine's columns; intensities are HU."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies

AIR_HU = -1024.0     # read outside the volume (wof_teach.raycast.AIR_HU)


def _points(origins: Any, directions: Any, k: Any, step_mm: float) -> Any:
    """(R, len(k), 3) positions origin + k * step_mm * direction (torch)."""
    return origins[:, None] + step_mm * k.to(origins.dtype)[None, :, None] * directions[:, None]


def _ray_points_mistakes(origins: Any, directions: Any, n_samples: int,
                         step_mm: float) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of ray_points_mm on these (torch) inputs."""
    import torch

    k = torch.arange(1, n_samples + 1)
    mistakes = (
        (_points(origins, directions, k - 1, step_mm),
         "the samples start at the origin: k = 1..n_samples, so the first sample is one step out "
         "(the origin itself is not sampled)."),
        (_points(origins, directions, k, 1.0),
         "multiply k by step_mm: sample k lies k * step_mm mm along the ray, not k mm."),
        (_points(torch.zeros_like(origins), directions, k, step_mm),
         "add the origin: the samples lie at origin + k * step_mm * direction, not around the "
         "world's origin."),
        (_points(origins, directions, k[:-1], step_mm),
         "n_samples - 1 samples: k runs 1..n_samples inclusive, and arange stops before its end; "
         "torch.arange(1, n_samples + 1) * step_mm (a float arange's length is not to be trusted)."),
    )
    return tuple((answer.numpy(), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_ray_points(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(origins (R, 3), directions (R, 3), n_samples, step_mm) -> (R, n_samples, 3)``.

    Sample k (k = 1..n_samples) lies at origin + k * step_mm * direction: the origin itself is
    not sampled, as in wof_teach.raycast.
    """
    import torch

    def ref(o, d, n, s):
        return _points(o, d, torch.arange(1, n + 1), s)

    rng = torch.Generator().manual_seed(0)
    o2 = torch.randn(2, 3, generator=rng, dtype=torch.float64)
    d2 = torch.nn.functional.normalize(torch.randn(2, 3, generator=rng, dtype=torch.float64), dim=1)
    x = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    ex = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    cases = [
        Case("one ray along x", (x, ex, 3, 0.5), np.array([[[0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0]]]),
             "Sample k sits at k * step_mm along the ray, k = 1..n_samples: 0.5, 1.0, 1.5 mm here "
             "(not 0, 0.5, 1.0).", known_wrong=_ray_points_mistakes(x, ex, 3, 0.5)),
        Case("two rays, four samples", (o2, d2, 4, 0.7), ref(o2, d2, 4, 0.7).numpy(),
             "The answer is (R, n_samples, 3) = (2, 4, 3): if you got (4, 2, 3), you swapped R and "
             "n_samples; broadcast origins[:, None] with t[None, :, None] * directions[:, None].",
             known_wrong=_ray_points_mistakes(o2, d2, 4, 0.7)),
    ]
    return run_cases("ray_points_mm", on_copies(fn, ("origins", "directions", "n_samples", "step_mm")), cases)


def _to_index(affine: np.ndarray, points_mm: np.ndarray) -> np.ndarray:
    """(P, 3) fractional voxel indices of world points: A^-1 applied to (x, y, z, 1)."""
    return np.linalg.solve(affine[:3, :3], (points_mm - affine[:3, 3]).T).T          # (P, 3)


def _read(volume_hu: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """Trilinear values at fractional indices (P, 3); AIR_HU outside [0, n - 1] on any axis."""
    from scipy.ndimage import map_coordinates

    return map_coordinates(volume_hu, ijk.T, order=1, mode="constant", cval=AIR_HU)   # (P,)


def _swapped_weights(volume_hu: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """The blend with w_0(u) = u and w_1(u) = 1 - u (points inside the volume only)."""
    shape = np.array(volume_hu.shape)
    lower = np.clip(np.floor(ijk), 0, shape - 2).astype(int)                          # (P, 3)
    u = ijk - lower                                                                   # (P, 3)
    out = np.zeros(len(ijk))
    for corner in np.ndindex(2, 2, 2):                 # e.g. (0, 1, 1): i0, j0 + 1, k0 + 1
        c = np.array(corner)
        w = np.prod(np.where(c == 0, u, 1 - u), axis=1)                               # (P,)
        out += w * volume_hu[tuple((lower + c).T)]
    return out


def _trilinear_mistakes(volume_hu: np.ndarray, affine: np.ndarray,
                        points_mm: np.ndarray) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of trilinear_hu on these inputs."""
    ijk = _to_index(affine, points_mm)
    inside = np.all((ijk >= 0) & (ijk <= np.array(volume_hu.shape) - 1), axis=1)     # (P,)
    edge = np.clip(ijk, 0, np.array(volume_hu.shape) - 1)
    nearest = volume_hu[tuple(np.clip(np.rint(ijk), 0, np.array(volume_hu.shape) - 1).astype(int).T)]
    mistakes = [
        (_read(volume_hu, points_mm), "you used the world positions (mm) as voxel indices: map them "
                                      "through the inverse affine first, ijk = A^-1 (x, y, z, 1)."),
        (_read(volume_hu, points_mm @ affine[:3, :3].T + affine[:3, 3]),
         "the affine maps voxel index -> world mm; you need world -> index, its inverse."),
        (_read(volume_hu, np.linalg.solve(affine[:3, :3], points_mm.T).T),
         "the affine's translation (its last column) is missing: subtract it before inverting the 3x3 part."),
        (_read(volume_hu, ijk[:, ::-1]), "the axes are reversed: index i goes with the affine's first "
                                         "column and the volume's first axis, volume[i, j, k]."),
        (np.where(inside, nearest, AIR_HU), "that is the nearest voxel's value: blend the eight voxels "
                                            "around the point with the weights (1 - u) and u."),
        (np.where(inside, _read(volume_hu, edge), 0.0), "outside the volume the scan reads as air, "
                                                       "-1024 HU, not 0."),
        (_read(volume_hu, edge), "outside the volume the scan reads as air, -1024 HU, not the value "
                                 "at the nearest edge."),
    ]
    if inside.all():
        mistakes.append((_swapped_weights(volume_hu, ijk), "the weights are swapped: the lower voxel "
                                                           "gets 1 - u and the upper one u, with u "
                                                           "the fractional part of the index."))
    return tuple(mistakes)


@checker
def check_trilinear(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(volume_hu (I, J, K), affine (4, 4), points_mm (P, 3)) -> (P,)`` trilinear HU at
    world points, -1024 HU (air) where a point's fractional index lies outside [0, n - 1] on any
    axis.

    Hand-worked cases (one bright voxel; a linear ramp, which trilinear interpolation reproduces
    exactly) and scipy.ndimage.map_coordinates(order=1, mode="constant") on a rotated,
    anisotropic grid. The inputs must come back unchanged.
    """
    bright = np.zeros((5, 5, 5))
    bright[2, 2, 2] = 1000.0
    i, j, k = np.meshgrid(np.arange(6.0), np.arange(7.0), np.arange(8.0), indexing="ij")
    ramp = 100 * i + 10 * j + k                                      # (6, 7, 8): HU = 100 i + 10 j + k
    eye = np.eye(4)
    scaled = np.diag([0.5, 1.0, 2.0, 1.0])
    scaled[:3, 3] = [-1.0, 0.5, -2.0]
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotated = np.eye(4)
    rotated[:3, :3] = q @ np.diag([0.6, 0.8, 1.5])                    # columns: 0.6, 0.8, 1.5 mm voxels
    rotated[:3, 3] = [12.0, -30.0, 5.0]
    noise_hu = rng.normal(0.0, 300.0, size=(6, 7, 8))
    index = rng.uniform(0.2, 4.8, size=(12, 3))                       # inside even with the axes reversed

    def world(affine, ijk):
        return np.asarray(ijk, dtype=float) @ affine[:3, :3].T + affine[:3, 3]

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_trilinear_mistakes(*args))

    ramp_index = np.array([[1.25, 2.75, 3.4], [4.6, 0.2, 6.9]])
    cases = [
        case("one bright voxel, identity affine",
             (bright, eye, np.array([[2.0, 2, 2], [2, 2, 1.5], [2, 2, 1.75], [2.5, 2.5, 2.5]])),
             np.array([1000.0, 500.0, 750.0, 125.0]),
             "At index (2, 2, 1.75) the weight of voxel (2, 2, 2) is 0.75 (and 0.25 for (2, 2, 1)); "
             "at (2.5, 2.5, 2.5) each of the eight voxels gets 1/8."),
        case("a linear ramp on a scaled, shifted grid", (ramp, scaled, world(scaled, ramp_index)),
             np.array([155.9, 468.9]),
             "Trilinear interpolation reproduces a linear volume exactly: at index (1.25, 2.75, 3.4) "
             "the volume 100 i + 10 j + k reads 155.9 HU."),
        case("a rotated, anisotropic grid", (noise_hu, rotated, world(rotated, index)),
             _read(noise_hu, index),
             "ijk = A^-1 (x, y, z, 1), then the blend; this case compares with "
             "scipy.ndimage.map_coordinates(volume, ijk.T, order=1)."),
        case("points on the last voxel", (ramp, eye, np.array([[5.0, 6, 7], [5, 3.5, 2.25]])),
             np.array([567.0, 537.25]),
             "Index 5 is the last along i: floor(5) + 1 is past the end, so clamp the lower corner "
             "to n - 2 (the upper voxel then has weight 1)."),
        case("outside the volume", (ramp, eye, np.array([[-0.5, 2, 2], [2, 2, 7.5], [6.01, 0, 0]])),
             np.full(3, AIR_HU),
             "A point whose index lies outside [0, n - 1] on any axis reads air, -1024 HU; NumPy's "
             "negative indices wrap around, so test the range yourself."),
    ]
    return run_cases("trilinear_hu", on_copies(fn, ("volume_hu", "affine", "points_mm")), cases)
