"""Convert public-dataset layouts into subject folders: MM-WHS label maps, ASOCA NRRD + centerlines.

Chapter "Your own data". Positions are world mm in the project's frame (nibabel RAS+); NRRD files
are read by io.nrrd, which turns the frame each names ("left-posterior-superior" in ASOCA) into RAS+.
Voxel indices stay inside this package; a bad file is one SubjectError whose message starts with it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import ndimage

from .coords import outside_image, voxel_to_world, world_to_voxel
from .load import _read_nifti
from .nrrd import LPS, LPS_TO_RAS, NRRD_SPACES, RAS, read_nrrd
from .save import save_subject
from .subject import (Centerline, PathLike, Subject, _check_affine, _check_centerlines,
                      _check_grid, _check_image, _error, _mask_from_values)

# MM-WHS label codes (Zhuang et al. 2019). Names that are subject structures become masks; all of
# them together make the pericardium approximation (mmwhs_masks).
MMWHS_CODES: dict[str, int] = {"lv_cavity": 500, "lv_myocardium": 205, "rv_cavity": 600, "la_cavity": 420,
                               "ra_cavity": 550, "ascending_aorta": 820, "pulmonary_artery": 850}
PERICARDIUM_CLOSING_MM = 4.0  # closes gaps up to 8 mm: the unlabelled RV and atrial walls
LABEL_ATOL = 1e-3  # a float label map may hold 204.9999 for 205 (a scale factor): rounded
MIN_POINTS_IN_LUMEN = 0.5  # fewer centerline points than this in the (1-voxel grown) lumen: wrong frame


# ---------------------------------------------------------------------------- masks, landmarks


def label_codes(labels: np.ndarray, where: PathLike) -> np.ndarray:
    """(I, J, K) label values (any dtype) -> (I, J, K) int64 codes; refuses NaN and non-integers."""
    labels = np.asarray(labels)
    if not np.all(np.isfinite(labels)):
        raise _error(where, f"{int(np.count_nonzero(~np.isfinite(labels)))} label voxels are NaN/inf")
    codes = np.round(labels).astype(np.int64)  # (I, J, K)
    off = np.abs(labels - codes) > LABEL_ATOL
    if off.any():
        raise _error(where, f"{int(off.sum())} label voxels are not whole codes (e.g. "
                            f"{float(labels[off][0]):g}); was the label map resampled with linear "
                            f"interpolation? Resample labels with nearest neighbour")
    return codes


def mmwhs_masks(labels: np.ndarray, affine: np.ndarray, *, codes: Mapping[str, int] = MMWHS_CODES,
                closing_mm: float = PERICARDIUM_CLOSING_MM,
                where: PathLike = "label map") -> dict[str, np.ndarray]:
    """Masks of a subject folder from an MM-WHS-style label map.

    Every name of `codes` that is a subject structure (lv_cavity, lv_myocardium) becomes its
    mask, `labels == code`. MM-WHS has no pericardium label, so unless `codes` names one, the
    pericardium is approximated: the union of every code in `codes` (the blood pools, the LV
    myocardium, the great-vessel roots), closed by a ball of `closing_mm` (bridging the thin
    walls MM-WHS does not label: the RV free wall, the atrial walls) and with its holes filled.
    It lacks the epicardial fat and the sac itself (a few mm all round), and holds the great
    vessels as far as they are labelled, which may be beyond where the sac ends.

    Args:
        labels: (I, J, K) label codes (whole numbers, any dtype).
        affine: (4, 4) voxel index -> world mm (for the closing ball's size in voxels).
        codes: structure name -> label code.
        closing_mm: radius of the closing ball, mm.
        where: the label map's file, for error messages.

    Returns:
        structure -> (I, J, K) bool: lv_cavity and lv_myocardium where `codes` has them, and
        pericardium.

    Raises:
        SubjectError: a code of `codes` labels no voxel, or the labels are not whole codes.
    """
    values = label_codes(labels, where)
    present = np.unique(values)
    for name, code in codes.items():
        if code not in present:
            shown = present[present != 0][:12].tolist()
            raise _error(where, f"no voxel has code {code} ({name}); codes present: {shown}. Is it "
                                f"an MM-WHS label map, or were its codes renumbered? Pass codes=")
    masks = {name: values == code for name, code in codes.items()  # (I, J, K) bool each
             if name in ("lv_cavity", "lv_myocardium", "pericardium")}
    if "pericardium" not in masks:
        heart = np.isin(values, list(codes.values()))  # (I, J, K)
        masks["pericardium"] = _closed_and_filled(heart, np.linalg.norm(affine[:3, :3], axis=0), closing_mm)
    return masks


def _closed_and_filled(mask: np.ndarray, spacing_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """Morphological closing by a ball of `radius_mm` (via distance maps, exact on any spacing),
    then holes filled. Padded first, so the image border does not erode the mask."""
    pad = int(np.ceil(radius_mm / spacing_mm.min())) + 1
    padded = np.pad(mask, pad)  # (I + 2 pad, J + 2 pad, K + 2 pad)
    grown = ndimage.distance_transform_edt(~padded, sampling=spacing_mm) <= radius_mm  # dilation
    closed = ndimage.distance_transform_edt(grown, sampling=spacing_mm) > radius_mm  # erosion
    filled = ndimage.binary_fill_holes(closed | padded)
    return filled[pad:-pad, pad:-pad, pad:-pad]


def mask_center_mm(mask: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """A seed for a mask: its centroid, or, when the voxel at the centroid is outside the mask (a
    crescent, a horseshoe), the mask voxel deepest inside it (farthest from its boundary, in mm).

    Args:
        mask: (I, J, K) bool, not empty.
        affine: (4, 4) voxel index -> world mm.

    Returns:
        (3,) float64, world mm.
    """
    ijk = np.argwhere(mask)  # (N, 3)
    centroid_vox = ijk.mean(axis=0)  # (3,)
    if mask[tuple(np.round(centroid_vox).astype(int))]:
        return voxel_to_world(affine, centroid_vox)
    depth_mm = ndimage.distance_transform_edt(np.pad(mask, 1), sampling=np.linalg.norm(affine[:3, :3], axis=0))
    deepest = np.unravel_index(np.argmax(depth_mm), depth_mm.shape)  # in the padded grid
    return voxel_to_world(affine, np.array(deepest, dtype=np.float64) - 1.0)


# -------------------------------------------------------------------------------- converters


def convert_mmwhs(image_path: PathLike, label_path: PathLike, out: PathLike, *,
                  codes: Mapping[str, int] = MMWHS_CODES, closing_mm: float = PERICARDIUM_CLOSING_MM,
                  overwrite: bool = False) -> Path:
    """An MM-WHS-style CT (NIfTI) and label map (NIfTI, same grid) -> a subject folder at `out`.

    Writes image.nii.gz, masks/ (lv_cavity, lv_myocardium, pericardium: see mmwhs_masks for the
    pericardium approximation) and landmarks.json (lv_center, pericardium_center: mask_center_mm
    of each mask), all or nothing.

    Raises:
        SubjectError: a file is missing or unreadable, the image has NaN voxels, the label map is
            on another grid or lacks a code; the message starts with that file's path.
    """
    image_path, label_path = Path(image_path), Path(label_path)
    image_hu, affine = _read_source_nifti(image_path, "the CT image", np.float32)  # (I, J, K), (4, 4)
    _check_image(image_hu, image_path)  # NaN voxels: a clear error before anything is written
    labels, label_affine = _read_source_nifti(label_path, "the label map", np.float64)
    _check_grid(labels.shape, label_affine, image_hu.shape, affine, label_path)
    masks = mmwhs_masks(labels, affine, codes=codes, closing_mm=closing_mm, where=label_path)
    landmarks = {name: mask_center_mm(masks[structure], affine) for name, structure in
                 (("pericardium_center", "pericardium"), ("lv_center", "lv_cavity")) if structure in masks}
    return save_subject(Subject(image_hu, affine, masks, landmarks, ()), out, overwrite=overwrite)


def convert_asoca(image_path: PathLike, out: PathLike, centerlines: Sequence[np.ndarray], *,
                  radii_mm: Sequence[np.ndarray | None] | None = None, names: Sequence[str] | None = None,
                  lumen_path: PathLike | None = None, points_space: str | None = None,
                  overwrite: bool = False) -> Path:
    """An ASOCA-style CT (NRRD) with coronary centerlines -> a subject folder at `out`.

    Writes image.nii.gz, centerlines.json and, given `lumen_path` (ASOCA's annotation, a 0/1
    NRRD on the image grid), masks/lumen.nii.gz, all or nothing.

    Args:
        image_path: the CT, an NRRD in HU.
        out: the subject folder to create.
        centerlines: one (N, 3) array of points per vessel, mm, in `points_space`, ostium first.
        radii_mm: per vessel an (N,) array of lumen radii (mm) or None; None for all unknown.
        names: per vessel a unique name (default "vessel_0", "vessel_1", ...).
        lumen_path: the lumen annotation NRRD, or None.
        points_space: the points' frame, LPS or RAS; default the image's NRRD space (ASOCA: LPS).

    Raises:
        SubjectError: a file is missing or unreadable, the image has NaN voxels, the lumen mask is
            on another grid or not 0/1, or a centerline lies outside the image or mostly outside
            the lumen (points given in RAS while `points_space` says LPS, or the reverse?).
        ValueError: `names` or `radii_mm` do not have one entry per centerline.
    """
    image_path = Path(image_path)
    image = read_nrrd(image_path)
    image_hu = image.values.astype(np.float32)  # (I, J, K)
    _check_affine(image.affine, image_path)
    _check_image(image_hu, image_path)
    names = [f"vessel_{k}" for k in range(len(centerlines))] if names is None else list(names)
    radii_mm = [None] * len(centerlines) if radii_mm is None else list(radii_mm)
    if not len(names) == len(radii_mm) == len(centerlines):
        raise ValueError(f"{len(centerlines)} centerlines, {len(names)} names and {len(radii_mm)} "
                         f"radii arrays: need one of each per vessel")
    space = image.space if points_space is None else NRRD_SPACES.get(points_space.lower())
    if space is None:
        raise ValueError(f"points_space {points_space!r}: expected LPS or RAS")
    flip = LPS_TO_RAS[:3, :3] if space == LPS else np.eye(3)
    lines = []
    for name, points, radii in zip(names, centerlines, radii_mm):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1:] != (3,):
            raise ValueError(f"centerline '{name}': points must be (N, 3) mm, got shape {points.shape}")
        lines.append(Centerline(name, points @ flip, None if radii is None else np.asarray(radii, np.float64)))
    _check_centerlines(lines, f"centerlines for {image_path}")
    masks, grown = {}, None
    if lumen_path is not None:
        lumen_path, lumen = Path(lumen_path), read_nrrd(lumen_path)
        _check_grid(lumen.values.shape, lumen.affine, image_hu.shape, image.affine, lumen_path)
        masks["lumen"] = _mask_from_values(lumen.values, lumen_path)
        # grown by a voxel: a centerline may graze the lumen's edge
        grown = ndimage.binary_dilation(masks["lumen"], ndimage.generate_binary_structure(3, 3))
    for line in lines:
        _check_frame(line, image.affine, image_hu.shape, image_path, space, grown, lumen_path)
    return save_subject(Subject(image_hu, image.affine, masks, {}, tuple(lines)), out, overwrite=overwrite)


def _read_source_nifti(path: Path, what: str, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise _error(path, f"missing; expected {what} (NIfTI, .nii or .nii.gz)")
    values, affine = _read_nifti(path, dtype=dtype)  # (I, J, K), (4, 4)
    _check_affine(affine, path)
    return values, affine


def _check_frame(line: Centerline, affine: np.ndarray, shape: tuple[int, ...], image_path: Path,
                 space: str, lumen: np.ndarray | None, lumen_path: Path | None) -> None:
    """A centerline lies inside the image and, given a lumen mask, mostly inside the lumen: with an
    image centred near the world origin a frame mix-up (x, y negated) can stay inside the image."""
    ijk = world_to_voxel(affine, line.points_mm)  # (N, 3)
    outside = outside_image(affine, shape, line.points_mm)  # (N,)
    k = int(np.argmax(outside))
    if outside.any():
        where, found = image_path, (f"{int(outside.sum())} of {len(ijk)} points lie outside the image "
                                    f"{tuple(shape)} (point {k} maps to voxel {np.round(ijk[k], 1).tolist()})")
    elif lumen is not None and (share := lumen[tuple(np.round(ijk).astype(int).T)].mean()) < MIN_POINTS_IN_LUMEN:
        where, found = lumen_path, f"only {share:.0%} of its points lie in this lumen annotation"
    else:
        return
    raise _error(where, f"centerline '{line.name}': {found}; were they given in "
                        f"{RAS if space == LPS else LPS} while points_space is {space}?")
