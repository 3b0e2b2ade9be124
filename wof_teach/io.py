"""Read, write and validate the subject folder (DESIGN.md), the project's one data contract.

Chapter "Synthetic CCTA". Positions are world mm (the image affine's frame, nibabel RAS+); voxel
indices never leave this module and raycast.py."""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import secrets
import shutil
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np

STRUCTURES = ("pericardium", "lv_cavity", "lv_myocardium", "lumen")
LANDMARKS = ("pericardium_center", "lv_center")
CENTERLINES = "centerlines"  # the `require` name for centerlines.json

IMAGE_FILE = "image.nii.gz"
MASKS_DIR = "masks"
NIFTI_SUFFIX = ".nii.gz"
LANDMARKS_FILE = "landmarks.json"
CENTERLINES_FILE = "centerlines.json"
VESSEL_KEYS = ("name", "points", "radii")

GRID_ATOL_MM = 1e-4  # a mask is on the image grid when the affines agree this closely
HALF_VOXEL = 0.5  # voxel centres sit at integer indices, so the image spans -0.5 .. n - 0.5
MIN_VOXEL_VOLUME_MM3 = 1e-9  # below this the affine cannot be inverted meaningfully
JSON_DECIMALS = 6  # positions and radii are stored to 1e-6 mm
GZIP_LEVEL = 1  # nibabel's default: fast, and masks compress well anyway
GZIP_MTIME = 0  # a fixed header time, so the same subject always gives the same bytes
NIFTI_XFORM_SCANNER = 1  # qform/sform code "scanner-based anatomical coordinates"
INT16 = np.iinfo(np.int16)
NIFTI_ERRORS = (nib.filebasedimages.ImageFileError, nib.spatialimages.HeaderDataError, OSError,
                EOFError, ValueError, zlib.error)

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


def _checked_affine_and_points(affine: np.ndarray, points: np.ndarray,
                               what: str) -> tuple[np.ndarray, np.ndarray]:
    affine, points = np.asarray(affine, dtype=np.float64), np.asarray(points, dtype=np.float64)
    if affine.shape != (4, 4):
        raise ValueError(f"affine must be (4, 4), got {affine.shape}")
    if points.shape[-1:] != (3,):
        raise ValueError(f"{what} must be (..., 3), got {points.shape}; did you pass (3, N)?")
    return affine, points


# ---------------------------------------------------------------------------------------- load


def load_subject(path: PathLike, *, require: Iterable[str] = ()) -> Subject:
    """Read a subject folder and check every file in it against the contract.

    Args:
        path: the subject folder (holds image.nii.gz).
        require: what the caller needs: "centerlines", structure names ("lumen" or
            "masks/lumen") and landmark names ("lv_center" or "landmarks/lv_center").

    Returns:
        The subject; masks in STRUCTURES order, `path` set to `path`.

    Raises:
        SubjectError: a file is missing, unreadable or breaks the contract; the message starts
            with that file's path.
        ValueError: `require` names something the contract does not know.
    """
    root = Path(path)
    wanted = _parse_require(require)
    if not root.exists():
        raise _error(root, f"no such folder; expected a subject folder holding {IMAGE_FILE}")
    if not root.is_dir():
        raise _error(root, f"is a file, not a subject folder; pass the folder that holds "
                           f"{IMAGE_FILE} (here {root.parent}?)")
    image_path = root / IMAGE_FILE
    if not image_path.is_file():
        raise _error(image_path, "missing; every subject folder holds its CT here "
                                 "(DESIGN.md, 'The subject folder')")
    image_hu, affine = _read_nifti(image_path, dtype=np.float32)  # (I, J, K), (4, 4)
    _check_affine(affine, image_path)
    _check_image(image_hu, image_path)

    masks = _read_masks(root / MASKS_DIR, image_hu.shape, affine)
    landmarks_path, centerlines_path = root / LANDMARKS_FILE, root / CENTERLINES_FILE
    landmarks = _read_landmarks(landmarks_path) if landmarks_path.exists() else {}
    _check_landmarks(landmarks, affine, image_hu.shape, landmarks_path)
    centerlines = _read_centerlines(centerlines_path) if centerlines_path.exists() else ()
    _check_centerlines(centerlines, centerlines_path)
    _check_required(root, wanted, masks, landmarks, centerlines)
    return Subject(image_hu, affine, masks, landmarks, centerlines, path=root)


def load_masks(folder: PathLike, shape: tuple[int, int, int], affine: np.ndarray) -> dict[str, np.ndarray]:
    """Read a masks/ folder (e.g. of `wof predict` output, which has no image) onto a known grid.

    Args:
        folder: the folder of <structure>.nii.gz files.
        shape: (I, J, K) every mask must have.
        affine: (4, 4) voxel index -> world mm every mask must have (within GRID_ATOL_MM).

    Returns:
        structure -> (I, J, K) bool, in STRUCTURES order; {} when the folder does not exist.

    Raises:
        SubjectError: a mask is on another grid, not 0/1, empty, or of an unknown structure.
    """
    return _read_masks(Path(folder), tuple(shape), np.asarray(affine, dtype=np.float64))


def _parse_require(require: Iterable[str]) -> tuple[set[str], set[str], bool]:
    """Split `require` into (structures, landmarks, centerlines wanted)."""
    if isinstance(require, str):  # require="lumen" means one name, not five letters
        require = (require,)
    structures, landmarks, centerlines = set(), set(), False
    for item in require:
        prefix, _, name = item.rpartition("/")  # e.g. "masks/lumen" -> ("masks", "/", "lumen")
        if item == CENTERLINES:
            centerlines = True
        elif prefix in ("", MASKS_DIR) and name in STRUCTURES:
            structures.add(name)
        elif prefix in ("", "landmarks") and name in LANDMARKS:
            landmarks.add(name)
        else:
            raise ValueError(f"unknown requirement {item!r}; expected {CENTERLINES!r}, a structure "
                             f"{STRUCTURES} or a landmark {LANDMARKS}, optionally prefixed "
                             f"'masks/' or 'landmarks/'")
    return structures, landmarks, centerlines


def _read_nifti(path: Path, dtype: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """(I, J, K) voxel values (scl_slope/inter applied, as `dtype`) and the (4, 4) affine."""
    try:
        img = nib.load(path)
        if len(img.shape) != 3:  # checked before the voxels are read: a 4D series can be huge
            raise _error(path, f"{len(img.shape)}D image of shape {img.shape}; expected 3D "
                               f"(I, J, K). Is it a series (e.g. cardiac phases)? Pick one frame")
        values = np.asanyarray(img.dataobj, dtype=dtype)  # (I, J, K)
    except SubjectError:
        raise
    except NIFTI_ERRORS as err:
        detail = " ".join(str(err).split())  # nibabel's messages can span lines; ours is one
        raise _error(path, f"not a readable NIfTI ({type(err).__name__}: {detail}); is it "
                           f"truncated, or not a gzip-compressed .nii?") from err
    return values, np.asarray(img.affine, dtype=np.float64)


def _read_masks(folder: Path, shape: tuple[int, ...], affine: np.ndarray) -> dict[str, np.ndarray]:
    if not folder.exists():
        return {}
    if not folder.is_dir():
        raise _error(folder, f"is a file; expected a folder of <structure>{NIFTI_SUFFIX}")
    found = {}
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):  # .DS_Store and friends
            continue
        name = entry.name.removesuffix(NIFTI_SUFFIX)
        _check_structure_name(name if entry.name.endswith(NIFTI_SUFFIX) else entry.name, entry)
        values, mask_affine = _read_nifti(entry)  # (I', J', K'), (4, 4)
        _check_grid(values.shape, mask_affine, shape, affine, entry)
        found[name] = _mask_from_values(values, entry)  # (I, J, K) bool
    return {name: found[name] for name in STRUCTURES if name in found}


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise _error(path, f"not valid JSON: {err.msg} at line {err.lineno} column {err.colno}; "
                           f"a trailing comma or single quotes?") from err
    except (OSError, UnicodeDecodeError) as err:
        raise _error(path, f"unreadable ({type(err).__name__}: {err})") from err


def _read_landmarks(path: Path) -> dict[str, np.ndarray]:
    obj = _read_json(path)
    if not isinstance(obj, dict):
        raise _error(path, f'expected an object {{"lv_center": [x, y, z], ...}} in mm, got '
                           f"{_short(obj)}")
    return {name: _numbers(value, path, f"landmark '{name}'", length=3)
            for name, value in obj.items()}


def _read_centerlines(path: Path) -> tuple[Centerline, ...]:
    obj = _read_json(path)
    if not isinstance(obj, dict) or set(obj) != {"vessels"} or not isinstance(obj["vessels"], list):
        raise _error(path, f'expected {{"vessels": [{{"name": ..., "points": [[x, y, z], ...], '
                           f'"radii": [...]}}, ...]}}, got {_short(obj)}')
    centerlines = []
    for index, vessel in enumerate(obj["vessels"]):
        if not isinstance(vessel, dict):
            raise _error(path, f"vessel {index} must be an object, got {_short(vessel)}")
        unknown = sorted(set(vessel) - set(VESSEL_KEYS))
        if unknown:
            raise _error(path, f"vessel {index} has unknown keys {unknown}; allowed: "
                               f"{list(VESSEL_KEYS)} (a typo of 'radii'?)")
        name, points = vessel.get("name"), vessel.get("points")
        if not isinstance(name, str) or not name:
            raise _error(path, f"vessel {index} needs a non-empty string 'name', got "
                               f"{_short(name)}")
        label = f"vessel {index} '{name}'"
        if not isinstance(points, list):
            raise _error(path, f"{label} needs 'points' [[x, y, z], ...] in mm, got "
                               f"{_short(points)}")
        points_mm = np.array([_numbers(p, path, f"{label} point {k}", length=3)
                              for k, p in enumerate(points)]).reshape(-1, 3)  # (N, 3)
        radii = vessel.get("radii")
        radii_mm = None if radii is None else _numbers(radii, path, f"{label} 'radii'")  # (N,)
        centerlines.append(Centerline(name, points_mm, radii_mm))
    return tuple(centerlines)


def _numbers(value: Any, where: Path, what: str, length: int | None = None) -> np.ndarray:
    """A JSON list of numbers as a float64 array; bools and strings are not numbers."""
    ok = isinstance(value, list) and (length is None or len(value) == length) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not ok:
        expected = f"{length} numbers" if length else "a list of numbers"
        raise _error(where, f"{what} must be {expected} (mm), got {_short(value)}")
    return np.array(value, dtype=np.float64)


def _short(value: Any, n_chars: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n_chars else text[:n_chars] + "..."


def _check_required(root: Path, wanted: tuple[set[str], set[str], bool],
                    masks: Mapping[str, np.ndarray], landmarks: Mapping[str, np.ndarray],
                    centerlines: Sequence[Centerline]) -> None:
    structures, landmark_names, need_centerlines = wanted
    missing_masks = [s for s in STRUCTURES if s in structures and s not in masks]
    if missing_masks:
        raise _error(root / MASKS_DIR / f"{missing_masks[0]}{NIFTI_SUFFIX}", f"missing; structure "
                     f"'{missing_masks[0]}' is required (masks present: {list(masks)})")
    missing_landmarks = [n for n in LANDMARKS if n in landmark_names and n not in landmarks]
    landmarks_path, centerlines_path = root / LANDMARKS_FILE, root / CENTERLINES_FILE
    if missing_landmarks and not landmarks_path.exists():
        raise _error(landmarks_path, f"missing; landmark '{missing_landmarks[0]}' is required")
    if missing_landmarks:
        raise _error(landmarks_path, f"no '{missing_landmarks[0]}' (has: {list(landmarks)}); "
                                     f"landmark '{missing_landmarks[0]}' is required")
    if need_centerlines and not centerlines_path.exists():
        raise _error(centerlines_path, "missing; centerlines are required")
    if need_centerlines and not centerlines:
        raise _error(centerlines_path, 'no vessels ("vessels": []); centerlines are required')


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
    upper_vox = np.asarray(shape, dtype=np.float64) - HALF_VOXEL  # (3,)
    for name, xyz_mm in landmarks.items():
        if name not in LANDMARKS:
            raise _error(where, f"unknown landmark '{name}'; allowed: {list(LANDMARKS)}")
        xyz_mm = np.asarray(xyz_mm, dtype=np.float64)
        if xyz_mm.shape != (3,) or not np.all(np.isfinite(xyz_mm)):
            raise _error(where, f"landmark '{name}' must be 3 finite numbers (mm), got "
                                f"{_short(xyz_mm.tolist())}")
        ijk = world_to_voxel(affine, xyz_mm)  # (3,)
        if np.any(ijk < -HALF_VOXEL) or np.any(ijk > upper_vox):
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


# ---------------------------------------------------------------------------------------- save


def save_subject(subject: Subject, path: PathLike, *, overwrite: bool = False,
                 extra_files: Mapping[str, str | bytes] | None = None) -> Path:
    """Validate a subject and write it as a subject folder, all or nothing.

    The image is stored as int16 when every value is an integer in int16 range (the CT
    convention), else float32; masks as uint8 0/1. Both carry the affine as qform and sform
    (code 1, scanner), which NIfTI-1 stores in float32. Landmarks and centerlines are rounded to
    JSON_DECIMALS (1e-6 mm). Files are byte-for-byte the same for the same subject.

    Args:
        subject: what to write; `subject.path` is ignored.
        path: the folder to create.
        overwrite: replace an existing folder at `path` (only once the new one is complete).
        extra_files: more files to write inside the folder before it appears, as
            {relative path: text or bytes}, e.g. data_synth's {"truth/phantom.json": ...}.

    Returns:
        `path`, as a Path.

    Raises:
        SubjectError: the subject breaks the contract (the message names the file under `path`
            it would have gone to), or `path` exists and `overwrite` is False.
    """
    target = Path(path)
    _check_subject(subject, target)
    extra = dict(extra_files or {})
    for rel in extra:
        parts = Path(rel).parts
        if Path(rel).is_absolute() or ".." in parts or not parts or parts[0] in (IMAGE_FILE, MASKS_DIR):
            raise ValueError(f"extra_files: {rel!r} must be a relative path inside the folder, "
                             f"not under {IMAGE_FILE} or {MASKS_DIR}/")
    with atomic_folder(target, overwrite=overwrite) as folder:
        _write_subject(subject, folder)
        for rel, content in sorted(extra.items()):
            dest = folder / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                dest.write_bytes(content)
            else:
                dest.write_text(content)
    return target


def _check_subject(subject: Subject, root: Path) -> None:
    image_path = root / IMAGE_FILE
    affine = np.asarray(subject.affine, dtype=np.float64)
    _check_affine(affine, image_path)
    image_hu = np.asarray(subject.image_hu)
    _check_image(image_hu, image_path)
    for name, mask in subject.masks.items():
        mask_path = root / MASKS_DIR / f"{name}{NIFTI_SUFFIX}"
        _check_structure_name(name, mask_path)
        _check_grid(np.shape(mask), affine, image_hu.shape, affine, mask_path)
        _mask_from_values(np.asarray(mask), mask_path)
    _check_landmarks(subject.landmarks_mm, affine, image_hu.shape, root / LANDMARKS_FILE)
    _check_centerlines(subject.centerlines, root / CENTERLINES_FILE)


def _write_subject(subject: Subject, folder: Path) -> None:
    affine = np.asarray(subject.affine, dtype=np.float64)
    _write_nifti_gz(folder / IMAGE_FILE, _image_for_storage(np.asarray(subject.image_hu)), affine)
    if subject.masks:
        (folder / MASKS_DIR).mkdir()
    for name in (s for s in STRUCTURES if s in subject.masks):
        mask = np.asarray(subject.masks[name]).astype(np.uint8)  # (I, J, K) 0/1
        _write_nifti_gz(folder / MASKS_DIR / f"{name}{NIFTI_SUFFIX}", mask, affine)
    if subject.landmarks_mm:
        names = [name for name in LANDMARKS if name in subject.landmarks_mm]  # fixed order
        _write_json(folder / LANDMARKS_FILE,
                    {name: _rounded(subject.landmarks_mm[name]) for name in names})
    if subject.centerlines:
        vessels = [{"name": line.name, "points": _rounded(line.points_mm)} |
                   ({} if line.radii_mm is None else {"radii": _rounded(line.radii_mm)})
                   for line in subject.centerlines]
        _write_json(folder / CENTERLINES_FILE, {"vessels": vessels})


def _image_for_storage(image_hu: np.ndarray) -> np.ndarray:
    """int16 when lossless (whole HU in range, the CT convention: half the bytes), else float32."""
    whole = np.array_equal(image_hu, np.round(image_hu))
    if whole and image_hu.min() >= INT16.min and image_hu.max() <= INT16.max:
        return image_hu.astype(np.int16)
    return image_hu.astype(np.float32)


def _write_nifti_gz(path: Path, data: np.ndarray, affine: np.ndarray) -> None:
    """Write a .nii.gz ourselves, with a fixed gzip mtime and no file name in the gzip header,
    so that the bytes depend only on `data` and `affine` (not on nibabel's version or the clock)."""
    img = nib.Nifti1Image(data, affine)
    img.set_qform(affine, code=NIFTI_XFORM_SCANNER)
    img.set_sform(affine, code=NIFTI_XFORM_SCANNER)
    img.header.set_xyzt_units(xyz="mm")
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw,
                                                compresslevel=GZIP_LEVEL, mtime=GZIP_MTIME) as gz:
        gz.write(img.to_bytes())


def write_mask(path: PathLike, mask: np.ndarray, affine: np.ndarray) -> Path:
    """Write a bool mask (I, J, K) as uint8 0/1 .nii.gz on the grid of `affine` (4, 4), the way
    subject folders hold masks (masks/<structure>.nii.gz)."""
    path = Path(path)
    if not str(path).endswith(NIFTI_SUFFIX):
        raise ValueError(f"{path}: a mask file must end in {NIFTI_SUFFIX}")
    _write_nifti_gz(path, np.asarray(mask, dtype=bool).astype(np.uint8), np.asarray(affine, dtype=np.float64))
    return path


def _rounded(values: np.ndarray) -> list:
    """Array -> nested lists of Python floats rounded to JSON_DECIMALS; -0.0 becomes 0.0."""
    return (np.round(np.asarray(values, dtype=np.float64), JSON_DECIMALS) + 0.0).tolist()


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(_json_text(obj) + "\n", encoding="utf-8")


def _json_text(value: Any, depth: int = 0) -> str:
    """JSON with indent 2, except that a list of numbers stays on one line: [x, y, z]."""
    pad, inner = "  " * depth, "  " * (depth + 1)
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(k)}: {_json_text(v, depth + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
        items = [f"{inner}{_json_text(v, depth + 1)}" for v in value]
        return "[\n" + ",\n".join(items) + f"\n{pad}]"
    return json.dumps(value, allow_nan=False)


@contextlib.contextmanager
def atomic_folder(path: PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder in a temporary sibling and move it to `path` only if the block succeeds.

    Yields an empty folder `.<name>.tmp-<hex>` beside `path`. On a clean exit it is renamed to
    `path` (an existing folder there is moved aside first and deleted afterwards); on any
    exception it is deleted and `path` is left as it was.

    Args:
        path: the folder to create.
        overwrite: replace an existing folder at `path`.

    Yields:
        The temporary folder to write into.

    Raises:
        SubjectError: `path` exists and `overwrite` is False, or `path` is a file.
    """
    target = Path(os.path.abspath(path))  # so that "." and "out/" have a name and a parent
    _check_can_replace(target, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    folder = _fresh_sibling(target, "tmp")
    try:
        yield folder
        _check_can_replace(target, overwrite)  # something may have appeared there meanwhile
        _move_into_place(folder, target)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def _check_can_replace(target: Path, overwrite: bool) -> None:
    if target.exists() and not overwrite:
        raise _error(target, "exists; pass overwrite=True to replace it")
    if target.exists() and not target.is_dir():
        raise _error(target, "exists and is not a folder; refusing to replace it")


def _fresh_sibling(target: Path, kind: str) -> Path:
    """Create an empty hidden folder beside `target` (mkdir, so it gets the umask's permissions)."""
    folder = target.with_name(f".{target.name}.{kind}-{secrets.token_hex(4)}")
    folder.mkdir()  # 2**32 names: a clash would raise FileExistsError rather than share a folder
    return folder


def _move_into_place(folder: Path, target: Path) -> None:
    if not target.exists():
        os.rename(folder, target)
        return
    old = target.with_name(f".{target.name}.old-{secrets.token_hex(4)}")
    os.rename(target, old)
    try:
        os.rename(folder, target)
    except BaseException:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)
