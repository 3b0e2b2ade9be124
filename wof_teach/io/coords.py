"""Map between voxel indices and world positions through an image's affine.

Chapter "Synthetic CCTA". Positions are world mm (the image affine's frame, nibabel RAS+); voxel
coordinates are (fractional) indices, integers at voxel centres."""

from __future__ import annotations

import numpy as np

HALF_VOXEL = 0.5  # voxel centres sit at integer indices, so the image spans -0.5 .. n - 0.5


def voxel_to_world(affine: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """Map voxel coordinates to world positions.

    Args:
        affine: (4, 4) voxel index -> world mm.
        ijk: (..., 3) voxel coordinates (integer indices are voxel centres; fractions allowed).

    Returns:
        (..., 3) float64 positions, world mm.
    """
    affine, ijk = _checked_affine_and_points(affine, ijk, "ijk")
    return ijk @ affine[:3, :3].T + affine[:3, 3]  # (..., 3)


def world_to_voxel(affine: np.ndarray, xyz_mm: np.ndarray) -> np.ndarray:
    """Map world positions to (fractional) voxel coordinates; the inverse of voxel_to_world.

    Args:
        affine: (4, 4) voxel index -> world mm.
        xyz_mm: (..., 3) positions, world mm.

    Returns:
        (..., 3) float64 voxel coordinates; voxel centres are integers, the image spans
        -0.5 .. n - 0.5 along each axis.
    """
    affine, xyz_mm = _checked_affine_and_points(affine, xyz_mm, "xyz_mm")
    world_to_vox = np.linalg.inv(affine[:3, :3])  # (3, 3)
    return (xyz_mm - affine[:3, 3]) @ world_to_vox.T  # (..., 3)


def outside_image(affine: np.ndarray, shape: tuple[int, ...], xyz_mm: np.ndarray) -> np.ndarray:
    """(...,) bool: which positions (..., 3) world mm lie outside the image of `shape` on the grid
    `affine` (beyond the outer faces of its edge voxels: -0.5 .. n - 0.5 along each axis)."""
    ijk = world_to_voxel(affine, xyz_mm)                                   # (..., 3)
    upper = np.asarray(shape, dtype=np.float64)[:3] - HALF_VOXEL           # (3,)
    return np.any((ijk < -HALF_VOXEL) | (ijk > upper), axis=-1)


def _checked_affine_and_points(affine: np.ndarray, points: np.ndarray,
                               what: str) -> tuple[np.ndarray, np.ndarray]:
    affine, points = np.asarray(affine, dtype=np.float64), np.asarray(points, dtype=np.float64)
    if affine.shape != (4, 4):
        raise ValueError(f"affine must be (4, 4), got {affine.shape}")
    if points.shape[-1:] != (3,):
        raise ValueError(f"{what} must be (..., 3), got {points.shape}; did you pass (3, N)?")
    return affine, points
