"""The subject folder's contract: its file names, the Subject it holds, and the checks on each part.

Chapter "Synthetic CCTA". Positions are world mm (the image affine's frame, nibabel RAS+); voxel
indices never leave this package and raycast.py. load.py reads a folder, save.py writes one; both
run the checks here, so that what is saved loads again."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .coords import HALF_VOXEL, outside_image, world_to_voxel

STRUCTURES = ("pericardium", "lv_cavity", "lv_myocardium", "lumen")
LANDMARKS = ("pericardium_center", "lv_center")
CENTERLINES = "centerlines"  # the `require` name for centerlines.json

IMAGE_FILE = "image.nii.gz"
MASKS_DIR = "masks"
NIFTI_SUFFIX = ".nii.gz"
LANDMARKS_FILE = "landmarks.json"
CENTERLINES_FILE = "centerlines.json"

GRID_ATOL_MM = 1e-4  # a mask is on the image grid when the affines agree this closely
MIN_VOXEL_VOLUME_MM3 = 1e-9  # below this the affine cannot be inverted meaningfully

PathLike = str | os.PathLike


class SubjectError(ValueError):
    """Bad subject input. str(err) always starts with the offending file's path."""


def _error(where: PathLike, what: str) -> SubjectError:
    return SubjectError(f"{where}: {what}")


@dataclass(frozen=True, eq=False)  # eq=False: fields are arrays, so compare them yourself
class Centerline:
    """One vessel's centerline, ordered from its ostium outwards."""

    name: str  # e.g. "LAD"; unique within a subject
    points_mm: np.ndarray  # (N, 3) float64, world mm; at least 2 distinct points
    radii_mm: np.ndarray | None = None  # (N,) float64 lumen radius per point, mm; None = unknown


@dataclass(frozen=True, eq=False)
class Subject:
    """One CT and the annotations that live beside it in a subject folder."""

    image_hu: np.ndarray  # (I, J, K) float32, HU, voxel order of `affine`
    affine: np.ndarray  # (4, 4) float64, voxel index -> world mm
    masks: dict[str, np.ndarray]  # structure (one of STRUCTURES) -> (I, J, K) bool, True = inside
    landmarks_mm: dict[str, np.ndarray]  # name (one of LANDMARKS) -> (3,) float64, world mm
    centerlines: tuple[Centerline, ...]  # the vessels of centerlines.json, in file order
    path: Path | None = None  # the folder it was loaded from; None if built in memory

    @property
    def spacing_mm(self) -> np.ndarray:
        """(3,) voxel edge lengths along I, J, K, mm (column norms of the affine's linear part)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def shape(self) -> tuple[int, ...]:
        """Image shape (I, J, K)."""
        return self.image_hu.shape


def _short(value: Any, n_chars: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n_chars else text[:n_chars] + "..."


# ------------------------------------------------------------------------- checks (load + save)


def _check_affine(affine: np.ndarray, where: Path) -> None:
    if (affine.shape != (4, 4) or not np.all(np.isfinite(affine))
            or not np.array_equal(affine[3], [0.0, 0.0, 0.0, 1.0])):
        raise _error(where, f"affine must be a finite (4, 4) matrix with last row [0, 0, 0, 1], "
                            f"got {_short(affine.tolist())}")
    if abs(np.linalg.det(affine[:3, :3])) < MIN_VOXEL_VOLUME_MM3:
        raise _error(where, f"affine {np.round(affine, 4).tolist()} is singular (voxel volume "
                            f"~0 mm^3); is a voxel size (pixdim) zero in the header?")


def _check_image(image_hu: np.ndarray, where: Path) -> None:
    if image_hu.ndim != 3 or min(image_hu.shape) < 1:
        raise _error(where, f"expected a non-empty 3D (I, J, K) image, got shape {image_hu.shape}")
    n_bad = int(np.count_nonzero(~np.isfinite(image_hu)))
    if n_bad:
        raise _error(where, f"{n_bad} of {image_hu.size} voxels are not finite (NaN/inf); was it "
                            f"resampled with NaN padding? Fill with air (-1024 HU) instead")


def _check_structure_name(name: str, where: Path) -> None:
    if name not in STRUCTURES:
        raise _error(where, f"unknown structure '{name}'; allowed: "
                            f"{', '.join(s + NIFTI_SUFFIX for s in STRUCTURES)} (DESIGN.md)")


def _check_grid(shape: tuple[int, ...], affine: np.ndarray, image_shape: tuple[int, ...],
                image_affine: np.ndarray, where: Path) -> None:
    same = tuple(shape) == tuple(image_shape) and np.allclose(affine, image_affine, rtol=0.0,
                                                              atol=GRID_ATOL_MM)
    if not same:
        raise _error(where, f"grid {tuple(shape)} with affine {np.round(affine, 4).tolist()} "
                            f"differs from the image grid {tuple(image_shape)} with affine "
                            f"{np.round(image_affine, 4).tolist()}; was the mask resampled, "
                            f"reoriented or saved from another image?")


def _mask_from_values(values: np.ndarray, where: Path) -> np.ndarray:
    """(I, J, K) 0/1 values (any dtype) -> (I, J, K) bool, refusing other values and empty masks."""
    bad = (values != 0) & (values != 1)  # (I, J, K)
    if bad.any():
        found = np.unique(values[bad])[:5].tolist()
        raise _error(where, f"mask values must be 0/1, also found {found}; is it a label map "
                            f"(e.g. MM-WHS codes) that needs splitting into one mask per "
                            f"structure?")
    mask = values == 1  # (I, J, K)
    if not mask.any():
        raise _error(where, "empty mask (no voxel set); drop the file, or check the export that "
                            "made it (wrong label code?)")
    return mask


def _check_landmarks(landmarks: Mapping[str, np.ndarray], affine: np.ndarray,
                     shape: tuple[int, ...], where: Path) -> None:
    for name, xyz_mm in landmarks.items():
        if name not in LANDMARKS:
            raise _error(where, f"unknown landmark '{name}'; allowed: {list(LANDMARKS)}")
        xyz_mm = np.asarray(xyz_mm, dtype=np.float64)
        if xyz_mm.shape != (3,) or not np.all(np.isfinite(xyz_mm)):
            raise _error(where, f"landmark '{name}' must be 3 finite numbers (mm), got "
                                f"{_short(xyz_mm.tolist())}")
        if outside_image(affine, shape, xyz_mm):
            ijk = world_to_voxel(affine, xyz_mm)  # (3,)
            raise _error(where, f"landmark '{name}' {np.round(xyz_mm, 3).tolist()} mm maps to "
                                f"voxel {np.round(ijk, 2).tolist()}, outside the image "
                                f"{tuple(shape)}; is it in LPS while the affine is RAS?")


def _check_centerlines(centerlines: Sequence[Centerline], where: Path) -> None:
    seen = set()
    for index, line in enumerate(centerlines):
        label = f"vessel {index} '{line.name}'"
        if line.name in seen:
            raise _error(where, f"{label}: name used twice; vessel names must be unique")
        seen.add(line.name)
        points_mm = np.asarray(line.points_mm, dtype=np.float64)
        if points_mm.ndim != 2 or points_mm.shape[1] != 3 or not np.all(np.isfinite(points_mm)):
            raise _error(where, f"{label}: points must be finite (N, 3) mm, got shape "
                                f"{points_mm.shape}")
        n_distinct = len(np.unique(points_mm, axis=0))
        if n_distinct < 2:
            raise _error(where, f"{label} has {n_distinct} distinct point(s); a centerline needs "
                                f"at least 2. Was it truncated, or is it only the ostium seed?")
        if line.radii_mm is None:
            continue
        radii_mm = np.asarray(line.radii_mm, dtype=np.float64)
        if radii_mm.shape != (len(points_mm),):
            raise _error(where, f"{label}: {radii_mm.size} radii for {len(points_mm)} points; "
                                f"need one radius per point")
        if not np.all(np.isfinite(radii_mm)) or np.any(radii_mm < 0):
            raise _error(where, f"{label}: radii must be finite and >= 0 mm, got "
                                f"{_short(radii_mm.tolist())}")
