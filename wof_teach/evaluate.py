"""Score predicted masks and meshes against reference subjects (what `wof evaluate` prints).

Chapter "Measuring a segmentation". A prediction folder is what `wof predict` writes:
masks/<structure>.nii.gz on the reference image's grid and, optionally, meshes/<structure>.vtp in
world mm (the lumen: meshes/lumen_<vessel>.vtp, one per vessel; see mesh_files). Per structure:
DSC, ASSD and HD95 (mm, metrics.surface's default "deepmind" convention) and, where a mesh
exists, its quality (metrics.quality.MeshQuality).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wof_teach import io
from wof_teach.metrics import MeshQuality, dice, mesh_quality_of_parts, surface_distances

MESHES_DIR = "meshes"
MESH_SUFFIX = ".vtp"
# The mesh scored beside a structure's mask: its own, or the surface `wof predict` writes for it
# (the LV task meshes the endocardium, the cavity's boundary, and the epicardium, the myocardium's
# outer boundary).
MESH_OF = {"lv_cavity": "lv_endocardium", "lv_myocardium": "lv_epicardium"}
MISSING = "missing from the prediction"
SCORE_FIELDS = ("dice", "assd_mm", "hd95_mm")


class StructureScore(NamedTuple):
    """One structure of one subject; scores are None when the prediction lacks the structure."""

    structure: str
    dice: float | None
    assd_mm: float | None
    hd95_mm: float | None
    quality: MeshQuality | None  # None when the prediction has no mesh of it (mesh_files)
    note: str = ""               # e.g. MISSING


class SubjectScores(NamedTuple):
    name: str                          # the prediction folder's name
    scores: tuple[StructureScore, ...]  # in io.STRUCTURES order


def score_masks(masks: dict[str, np.ndarray], reference: dict[str, np.ndarray], affine: np.ndarray, *,
                convention: str = "deepmind") -> dict[str, dict[str, float]]:
    """Structure -> {"dice", "assd_mm", "hd95_mm"} of predicted masks against reference masks.

    Both are (I, J, K) bool on the grid of `affine` (4, 4). An empty prediction of a non-empty
    structure scores DSC 0 and, for ASSD and HD95, the image diagonal in mm (the worst distance
    there is), so a fold mean never hides a missing surface.
    """
    out = {}
    for structure, mask in masks.items():
        ref = reference[structure]
        if not mask.any() and ref.any():
            worst = float(np.linalg.norm(np.asarray(affine)[:3, :3] @ np.array(mask.shape)))
            out[structure] = {"dice": 0.0, "assd_mm": worst, "hd95_mm": worst}
            continue
        d = surface_distances(mask, ref, affine, convention=convention)
        out[structure] = {"dice": dice(mask, ref), "assd_mm": d.assd_mm, "hd95_mm": d.hd95_mm}
    return out


def evaluate(pred: Path | str, ref: Path | str, *, convention: str = "deepmind") -> list[SubjectScores]:
    """Score one prediction folder against one subject, or a folder of them against a cohort.

    A folder holding masks/ is one prediction and `ref` one subject folder; otherwise every
    sub-folder of `pred` is a prediction, scored against the subject of the same name in `ref`.

    Args:
        pred: a prediction folder, or a folder of prediction folders.
        ref: a subject folder (DESIGN.md), or a folder of them.
        convention: surface-distance convention, "deepmind" or "monai" (metrics.surface).

    Returns:
        one SubjectScores per prediction, sorted by name.

    Raises:
        ValueError: a folder or a reference subject is missing, a prediction is on another grid
            than its reference or has an empty mask, or no structure can be compared; the message
            names the file.
    """
    pred, ref = Path(pred), Path(ref)
    if not pred.is_dir():
        raise ValueError(f"--pred {pred}: no such folder; expected the output of wof predict")
    if (pred / io.MASKS_DIR).is_dir():
        return [evaluate_subject(pred, ref, convention=convention)]
    folders = sorted(p for p in pred.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise ValueError(f"--pred {pred}: holds neither {io.MASKS_DIR}/ nor prediction folders")
    if not ref.is_dir():
        raise ValueError(f"--ref {ref}: no such folder of subjects")
    missing = [p.name for p in folders if not (ref / p.name).is_dir()]
    if missing:
        raise ValueError(f"--ref {ref}: no subject folder for the predictions {missing}; "
                         f"predictions are matched to subjects by folder name")
    return [evaluate_subject(p, ref / p.name, convention=convention) for p in folders]


def evaluate_subject(pred: Path | str, ref: Path | str, *, convention: str = "deepmind") -> SubjectScores:
    """Score one prediction folder against one subject folder, structure by structure.

    Every structure with a reference mask gets a row; one the prediction lacks gets a row with
    no scores and note MISSING. A predicted structure without a reference mask is an error.
    """
    pred = Path(pred)
    subject = io.load_subject(ref)
    if not subject.masks:
        raise ValueError(f"{Path(ref) / io.MASKS_DIR}: the reference has no masks to compare with")
    predicted = io.load_masks(pred / io.MASKS_DIR, subject.image_hu.shape, subject.affine)
    extra = sorted(set(predicted) - set(subject.masks))
    if extra:
        raise ValueError(f"{pred / io.MASKS_DIR}: {extra} have no reference mask in "
                         f"{Path(ref) / io.MASKS_DIR}; cannot score them")
    if not predicted:
        raise ValueError(f"{pred / io.MASKS_DIR}: no masks; expected <structure>{io.NIFTI_SUFFIX} "
                         f"for some of {list(subject.masks)}")
    rows = []
    for structure, reference in subject.masks.items():
        if structure not in predicted:
            rows.append(StructureScore(structure, None, None, None, None, MISSING))
            continue
        distances = surface_distances(predicted[structure], reference, subject.affine,
                                      convention=convention)
        parts = [read_mesh(path) for path in mesh_files(pred, structure)]
        quality = mesh_quality_of_parts(parts) if parts else None
        rows.append(StructureScore(structure, dice(predicted[structure], reference),
                                   distances.assd_mm, distances.hd95_mm, quality))
    return SubjectScores(pred.name, tuple(rows))


def mesh_files(pred: Path | str, structure: str) -> list[Path]:
    """The mesh files of `structure` in a prediction folder, [] when there is none.

    meshes/<structure>.vtp; else the surface MESH_OF names (the LV's endocardium, epicardium);
    else one mesh per part, meshes/<structure>_<part>.vtp (the lumen's closed tube per vessel,
    scored together by metrics.mesh_quality_of_parts), sorted by name.
    """
    folder = Path(pred) / MESHES_DIR
    for stem in (structure, MESH_OF.get(structure)):
        if stem is not None and (folder / f"{stem}{MESH_SUFFIX}").is_file():
            return [folder / f"{stem}{MESH_SUFFIX}"]
    return sorted(folder.glob(f"{structure}_*{MESH_SUFFIX}")) if folder.is_dir() else []


def read_mesh(path: Path | str):
    """A .vtp triangle mesh as a priors.Mesh in world mm: the ASCII files `wof predict` writes
    are read directly; other .vtp files need pyvista (the book's extra)."""
    import torch

    from wof_teach.priors import Mesh
    from wof_teach.surfaces import read_mesh as read_ascii_vtp

    try:
        return read_ascii_vtp(path)
    except ValueError:
        pass                      # binary or appended VTK XML: let VTK read it
    try:
        import pyvista as pv
    except ImportError as err:
        raise ValueError(f"{path}: reading .vtp meshes needs pyvista (pip install "
                         f"'wof-teach[viz]'); or remove {MESHES_DIR}/ to score masks only") from err
    try:
        poly = pv.read(path).triangulate()
    except Exception as err:  # VTK reports a bad file in many ways
        raise ValueError(f"{path}: not a readable .vtp mesh ({type(err).__name__}: {err})") from err
    faces = np.asarray(poly.faces).reshape(-1, 4)[:, 1:]                      # (F, 3)
    return Mesh(torch.as_tensor(np.array(poly.points), dtype=torch.float64),
                torch.as_tensor(faces.copy(), dtype=torch.int64))


def summary(results: list[SubjectScores]) -> dict[str, dict[str, dict[str, float]]]:
    """structure -> score name -> {"mean", "std", "n"} over the subjects that have it (std: ddof 0)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for structure in io.STRUCTURES:
        rows = [r for s in results for r in s.scores if r.structure == structure and r.dice is not None]
        if not rows:
            continue
        out[structure] = {}
        for name in SCORE_FIELDS + (("min_angle_mean_deg", "normal_consistency_mean", "sj_emd",
                                     "self_intersecting_pairs")):
            values = [_value(r, name) for r in rows]
            values = [v for v in values if v is not None]
            if values:
                out[structure][name] = {"mean": float(np.mean(values)), "std": float(np.std(values)),
                                        "n": len(values)}
    return out


def to_json(results: list[SubjectScores]) -> dict:
    """A JSON-ready dict: {"subjects": {name: {structure: {...}}}, "summary": summary(results)}."""
    subjects = {}
    for s in results:
        subjects[s.name] = {}
        for r in s.scores:
            entry = {"dice": r.dice, "assd_mm": r.assd_mm, "hd95_mm": r.hd95_mm}
            if r.note:
                entry["note"] = r.note
            if r.quality is not None:
                entry["mesh_quality"] = r.quality._asdict()
            subjects[s.name][r.structure] = entry
    return {"subjects": subjects, "summary": summary(results)}


def format_table(results: list[SubjectScores]) -> str:
    """A plain-text table, one row per subject and structure, then mean and std rows."""
    head = (f"{'subject':<16} {'structure':<14} {'DSC':>6} {'ASSD mm':>8} {'HD95 mm':>8}  "
            f"{'min angle':>9} {'NC':>5} {'SJ EMD':>6} {'self-x':>6}")
    lines = [head, "-" * len(head)]
    for s in results:
        for r in s.scores:
            if r.dice is None:
                lines.append(f"{s.name:<16} {r.structure:<14} {r.note}")
                continue
            lines.append(f"{s.name:<16} {r.structure:<14} {r.dice:6.3f} {r.assd_mm:8.2f} "
                         f"{r.hd95_mm:8.2f}  {_quality_cells(r.quality)}")
    if len(results) > 1:
        for stat in ("mean", "std"):
            for structure, scores in summary(results).items():
                cells = [scores.get(n, {}).get(stat, math.nan) for n in SCORE_FIELDS]
                lines.append(f"{stat:<16} {structure:<14} {cells[0]:6.3f} {cells[1]:8.2f} "
                             f"{cells[2]:8.2f}")
    return "\n".join(lines)


def _quality_cells(q: MeshQuality | None) -> str:
    if q is None:
        return f"{'-':>9} {'-':>5} {'-':>6} {'-':>6}"
    return (f"{q.min_angle_mean_deg:9.2f} {q.normal_consistency_mean:5.3f} {q.sj_emd:6.3f} "
            f"{q.self_intersecting_pairs:6d}")


def _value(row: StructureScore, name: str) -> float | None:
    if name in SCORE_FIELDS:
        return getattr(row, name)
    return None if row.quality is None else float(getattr(row.quality, name))
