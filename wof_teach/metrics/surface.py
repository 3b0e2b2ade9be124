"""How far apart two mask surfaces are: ASSD and HD95 in world mm, on any image grid.

Chapter "Measuring a segmentation". Masks are (I, J, K) bool on one grid; the affine (voxel index ->
world mm) may rotate, flip and stretch the axes, and every distance is measured in world mm.

Two conventions are in use and give different numbers on the same masks
(/work/shared/notes/ccta-facts.md, "Metric conventions"):

- "deepmind" (the default; Nikolov et al. 2021, the `surface-distance` package): the surface is
  made of surface elements ("surfels"), the marching-cubes triangles inside each 2x2x2 block of
  voxels. Each block whose 8 voxels are mixed contributes one point, the voxel corner at its centre,
  weighted by the world-mm area of its triangles. Directed distances run from each such corner of
  one mask to the nearest corner of the other; their averages and 95th percentiles are
  area-weighted.
- "monai" (MONAI's `compute_hausdorff_distance` / `compute_average_surface_distance`): the surface
  is the set of boundary voxels, mask XOR its erosion (6-connected), each counted once; distances
  run between voxel centres; the percentile is numpy's linear one.

Why the default is "deepmind": its weights are areas, so ASSD and HD95 are estimates of the
integrals over the continuous surface, the quantities that `mesh_distance.py` measures on meshes
without a grid; they change little when the same shape is sampled on a rotated or anisotropic grid.
Counting boundary voxels instead weights a surface by how many voxels it cuts, which depends on its
orientation to the grid and on the spacing (a 0.4 x 0.4 x 2 mm grid has five times more boundary
voxels per mm^2 on a face normal to z than on one normal to x). MONAI's numbers are offered because
much of the literature (and nnU-Net evaluations run through MONAI) reports them.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from skimage import measure

CONVENTIONS = ("deepmind", "monai")
HD_PERCENTILE = 95.0  # the robust Hausdorff distance of the paper's tables
MASK_LEVEL = 0.5  # marching cubes between a set (1) and an empty (0) voxel
MAX_TRIANGLES_PER_BLOCK = 5  # the most a marching-cubes cube case produces
HALF_VOXEL = 0.5  # a block's corner sits half a voxel before the voxel that starts it


class SurfaceDistances(NamedTuple):
    """Symmetric and directed surface distances between a prediction and a reference, world mm."""

    assd_mm: float              # average symmetric surface distance (pooled over both surfaces)
    hd95_mm: float              # max of the two directed 95th percentiles
    hd_mm: float                # Hausdorff distance: the largest distance either way
    mean_pred_to_ref_mm: float  # average distance from the prediction's surface to the reference's
    mean_ref_to_pred_mm: float  # average distance from the reference's surface to the prediction's


class SurfacePoints(NamedTuple):
    """A mask surface as weighted points (the `convention`'s surfels or boundary voxels)."""

    points_mm: np.ndarray  # (N, 3) world mm
    weights: np.ndarray    # (N,) mm^2 for "deepmind" (surfel areas), 1 for "monai"


def surface_distances(prediction: np.ndarray, reference: np.ndarray, affine: np.ndarray, *,
                      convention: str = "deepmind") -> SurfaceDistances:
    """ASSD, HD95 and HD between the surfaces of two masks on one grid, world mm.

    With weights w (surfel areas, or 1 per boundary voxel) and directed distances d from each point
    of one surface to the nearest point of the other:
    ASSD = (sum_pred w d + sum_ref w d) / (sum_pred w + sum_ref w); HD95 = max(P95(pred -> ref),
    P95(ref -> pred)) with P95 area-weighted ("deepmind": the smallest d at which the cumulative
    weight reaches 95 %) or numpy's linear percentile ("monai").

    Args:
        prediction: (I, J, K) bool or 0/1, True = inside.
        reference: (I, J, K) bool or 0/1 on the same grid.
        affine: (4, 4) voxel index -> world mm; any invertible linear part.
        convention: "deepmind" (surface elements, area-weighted; the default, see the module
            docstring) or "monai" (boundary voxels, unweighted).

    Returns:
        SurfaceDistances in mm.

    Raises:
        ValueError: shapes differ, the affine is not (4, 4) invertible, the convention is unknown,
            or a mask is empty (no surface: the distances are undefined, and this says which).
    """
    pred, ref = np.asarray(prediction, dtype=bool), np.asarray(reference, dtype=bool)
    if pred.shape != ref.shape or pred.ndim != 3:
        raise ValueError(f"masks must be 3D on one grid: prediction {pred.shape}, "
                         f"reference {ref.shape}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    for name, mask in (("prediction", pred), ("reference", ref)):
        if not mask.any():
            raise ValueError(f"{name} mask is empty: it has no surface, so ASSD and HD95 are "
                             f"undefined")
    pred_pts = surface_points(pred, affine, convention=convention)
    ref_pts = surface_points(ref, affine, convention=convention)
    d_pr = cKDTree(ref_pts.points_mm).query(pred_pts.points_mm)[0]     # (N_pred,) mm
    d_rp = cKDTree(pred_pts.points_mm).query(ref_pts.points_mm)[0]     # (N_ref,) mm
    percentile = _weighted_percentile if convention == "deepmind" else _linear_percentile
    pooled_w = np.concatenate([pred_pts.weights, ref_pts.weights])    # (N_pred + N_ref,)
    return SurfaceDistances(
        assd_mm=float(np.concatenate([d_pr, d_rp]) @ pooled_w / pooled_w.sum()),
        hd95_mm=max(percentile(d_pr, pred_pts.weights), percentile(d_rp, ref_pts.weights)),
        hd_mm=float(max(d_pr.max(), d_rp.max())),
        mean_pred_to_ref_mm=float(d_pr @ pred_pts.weights / pred_pts.weights.sum()),
        mean_ref_to_pred_mm=float(d_rp @ ref_pts.weights / ref_pts.weights.sum()),
    )


def surface_points(mask: np.ndarray, affine: np.ndarray, *, convention: str = "deepmind") -> SurfacePoints:
    """The surface of a non-empty mask as weighted points in world mm.

    Args:
        mask: (I, J, K) bool, True = inside.
        affine: (4, 4) voxel index -> world mm.
        convention: "deepmind": voxel corners whose 2x2x2 block is mixed, weighted by the world
            area of the block's marching-cubes triangles (mm^2); "monai": centres of the voxels of
            mask XOR erosion(mask), weight 1. Voxels on the image border count as boundary in both
            (the grid is taken as padded with empty voxels).
    """
    affine = _checked_affine(affine)
    mask = np.asarray(mask, dtype=bool)
    if convention == "monai":
        boundary = mask ^ ndimage.binary_erosion(mask)            # (I, J, K); border_value 0
        ijk = np.argwhere(boundary).astype(np.float64)            # (N, 3) voxel index
        return SurfacePoints(_to_world(affine, ijk), np.ones(len(ijk)))
    if convention != "deepmind":
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    lo = np.argwhere(mask).min(axis=0)                            # (3,) bounding box start
    hi = np.argwhere(mask).max(axis=0) + 1                        # (3,) bounding box end
    box = np.pad(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], 1)  # (n0 + 2, n1 + 2, n2 + 2)
    codes = _block_codes(box)                                     # (n0 + 1, n1 + 1, n2 + 1) uint8
    border = (codes != 0) & (codes != 255)                        # mixed blocks
    # Block q of the padded box spans voxels q - 1 .. q of the crop, so its centre (a voxel
    # corner) is at crop index q - 1/2, e.g. block 0 sits half a voxel before voxel `lo`.
    corners_vox = np.argwhere(border) + lo - HALF_VOXEL           # (N, 3) voxel index
    areas_mm2 = _block_areas_mm2(affine)[codes[border]]           # (N,)
    return SurfacePoints(_to_world(affine, corners_vox), areas_mm2)


def _block_codes(box: np.ndarray) -> np.ndarray:
    """(n0 - 1, n1 - 1, n2 - 1) uint8: bit 4a + 2b + c is voxel (q + (a, b, c)) of the box."""
    n0, n1, n2 = (n - 1 for n in box.shape)
    codes = np.zeros((n0, n1, n2), dtype=np.uint8)
    for a, b, c in np.ndindex(2, 2, 2):
        codes |= box[a:a + n0, b:b + n1, c:c + n2].astype(np.uint8) << (4 * a + 2 * b + c)
    return codes


@cache
def _block_triangle_areas() -> np.ndarray:
    """(256, 5, 3) vector areas (voxel units) of the marching-cubes triangles of each block code.

    Each code is polygonised on its own (scikit-image's Lorensen table, level 0.5, so vertices sit
    at edge midpoints). Codes with more than four voxels set take the triangles of their complement:
    the same surface with the other side inside, so that a block and its complement always have the
    same area (this reproduces the surface-distance package's table, tests/test_metrics.py).
    """
    table = np.zeros((256, MAX_TRIANGLES_PER_BLOCK, 3))
    for code in range(1, 255):
        minority = code if bin(code).count("1") <= 4 else 255 - code
        block = np.array([(minority >> (4 * a + 2 * b + c)) & 1 for a, b, c in np.ndindex(2, 2, 2)],
                         dtype=np.float32).reshape(2, 2, 2)
        verts, faces, _, _ = measure.marching_cubes(np.pad(block, 1), MASK_LEVEL, method="lorensen")
        tri = verts[faces]                                                    # (T', 3, 3)
        tri = tri[np.all((tri.mean(axis=1) > 1) & (tri.mean(axis=1) < 2), axis=1)]  # this block's
        table[code, :len(tri)] = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return table


def _block_areas_mm2(affine: np.ndarray) -> np.ndarray:
    """(256,) world area of each block code's triangles: |cof(A) a| summed over its triangles.

    A linear map A carries a triangle's vector area a to cof(A) a = det(A) A^-T a, so rotations keep
    areas, and an anisotropic spacing s scales the component along axis 0 by s1 s2, and so on."""
    linear = affine[:3, :3]
    cofactor = np.linalg.det(linear) * np.linalg.inv(linear).T                 # (3, 3)
    # c block code, t triangle, i/j world/voxel axis
    world = np.einsum("ij,ctj->cti", cofactor, _block_triangle_areas())        # (256, 5, 3)
    return np.linalg.norm(world, axis=2).sum(axis=1)                           # (256,)


def _weighted_percentile(distances: np.ndarray, weights: np.ndarray) -> float:
    """The smallest distance at which the cumulative weight reaches HD_PERCENTILE % (DeepMind)."""
    order = np.argsort(distances, kind="stable")
    cumulative = np.cumsum(weights[order]) / weights.sum()               # (N,) rising to 1
    idx = min(int(np.searchsorted(cumulative, HD_PERCENTILE / 100.0)), len(order) - 1)
    return float(distances[order[idx]])


def _linear_percentile(distances: np.ndarray, weights: np.ndarray) -> float:
    """The linear-interpolation percentile as MONAI takes it, torch.quantile of float32 distances,
    so the figure is MONAI's to the last float32 digit (numpy's float64 np.percentile differs by
    about 5e-8 mm on random masks of 1.2M voxels); weights are all 1 here."""
    import torch

    return float(torch.quantile(torch.as_tensor(distances, dtype=torch.float32), HD_PERCENTILE / 100))


def _checked_affine(affine: np.ndarray) -> np.ndarray:
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
        raise ValueError(f"affine must be a finite (4, 4) voxel -> world mm matrix, got shape "
                         f"{affine.shape}")
    if abs(np.linalg.det(affine[:3, :3])) < np.finfo(np.float64).eps:
        raise ValueError(f"affine's linear part is singular: {affine[:3, :3].round(4).tolist()}")
    return affine


def _to_world(affine: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    return ijk @ affine[:3, :3].T + affine[:3, 3]                              # (N, 3) world mm
