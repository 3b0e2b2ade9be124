"""Meshes the conventional way: marching cubes on a voxel mask, for comparison with the method.

Chapters "Synthetic CCTA" and "Mesh quality". Vertices are world mm: marching cubes runs in
voxel index space and the image affine carries the result into the world, so rotated,
anisotropic and flipped grids all give correctly placed, outward-oriented surfaces.
"""

from __future__ import annotations

import numpy as np
from skimage import measure

MASK_LEVEL = 0.5


def marching_cubes(mask: np.ndarray, affine: np.ndarray, level: float = MASK_LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """The surface of a binary mask as a closed, outward-oriented triangle mesh in world mm.

    The mask is padded by one empty voxel on every side, so a structure touching the image
    border still gives a closed surface (capped at the border).

    Args:
        mask: (I, J, K) bool or 0/1, True = inside.
        affine: (4, 4) voxel index -> world mm.
        level: iso-value between 0 and 1 (0.5: the surface halfway between voxel centres).

    Returns:
        vertices (V, 3) world mm and faces (F, 3) int64 with normals pointing out of the mask.
    """
    mask = np.asarray(mask)
    if mask.ndim != 3:
        raise ValueError(f"mask must be 3D (I, J, K), got shape {mask.shape}")
    if not mask.any():
        raise ValueError("mask is empty: there is no surface to extract")
    padded = np.pad(mask.astype(np.float32), 1)
    verts_vox, faces, _, _ = measure.marching_cubes(padded, level=level)
    verts_vox -= 1.0                                                         # undo the padding
    vertices = verts_vox @ affine[:3, :3].T + affine[:3, 3]                  # (V, 3) world mm
    faces = faces.astype(np.int64)
    if signed_volume_mm3(vertices, faces) < 0:                               # affine or skimage flipped it
        faces = faces[:, ::-1].copy()
    return vertices, faces


def signed_volume_mm3(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh, positive when its faces point outward (mm^3)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))                     # (F, 3) each
    return float(np.einsum("fi,fi->f", a, np.cross(b, c)).sum() / 6.0)
