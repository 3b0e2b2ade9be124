"""The paper's mesh-quality table (Table 5) on unseen phantoms: marching cubes, remeshed, template, ours.

Chapter "Measuring a segmentation". For each of N unseen heart phantoms (the fold script's test
cohort, fatty style) and each structure (the pericardium; the LV myocardium):

- MC: marching cubes of the *reference* mask (the paper meshes one-shot nnUNet masks; a reference
  mask is the best any voxel method could hand to marching cubes, so this row is flattering). Its
  self-intersections are counted on the same mesh in voxel index space (baselines.marching_cubes
  in_voxels): in world mm the affine's rounding turns faces that touch at half-voxel positions
  into apparent crossings (about 500 per pericardium, found by libigl and MeshLab alike);
- MC + R: the same, Taubin-smoothed and isotropically remeshed with MeshLab to the paper's vertex
  counts (appendix A.4; Geogram, which the paper used, is not on PyPI);
- template: the undeformed icosphere the sphere tasks deform;
- proposed: the shipped one-shot checkpoint's prediction (wof_teach/checkpoints/fit_<task>.pt),
  for the myocardium its two surfaces (endocardium and epicardium), each a closed mesh.

And the paper's lumen rows: on N unseen coronary patches (tools/lumen_folds.py's test cohort) each
vessel's tube surface from the shipped fit_lumen.pt, on the right-angled tube (what the fit trains
on) and on the equilateral one (odd rings turned by half an angle step; the same network run on
that graph), with the lumen's DSC / ASSD / HD95 of each beside the table.

Columns are metrics.mesh_quality's (definitions and their reasoning in metrics/quality.py), as
mean (standard deviation) over the phantoms, beside the paper's rows. JSON and Markdown go to
results/mesh_quality.{json,md} with the commit. Rerun it:

    .venv/bin/python tools/mesh_quality_table.py              # about 3 minutes on 2 CPU cores
    .venv/bin/python tools/mesh_quality_table.py --quick --out /tmp/q.json
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lumen_folds import IN_REACH, patch_folders
from lumen_folds import TEST_COHORT_SEED as LUMEN_TEST_SEED
from lumen_folds import scores as lumen_scores
from one_shot_folds import TEST_COHORT_SEED, git_commit, phantom_folders
from wof_teach import baselines, io, pipeline, train
from wof_teach.train_lumen import predict_lumen
from wof_teach.metrics import mesh_quality, self_intersections
from wof_teach.priors import Mesh, icosphere

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ("min_angle_mean_deg", "min_angle_min_deg", "aspect_ratio_mean", "aspect_ratio_max",
           "normal_consistency_mean", "normal_consistency_min", "sj_emd", "self_intersecting_pairs")
# Table 5 of the paper, in COLUMNS order: (mean, sd) per column
PAPER = {
    ("pericardium", "MC"): [(39.91, 1.68), (29.58, 1.54), (1.39, 0.03), (1.59, 0.04), (0.31, 0.01), (0.00, 0.00), (0.52, 0.01), (0.00, 0.00)],
    ("pericardium", "MC + R"): [(52.78, 0.20), (22.21, 3.53), (1.10, 0.00), (2.69, 0.84), (0.98, 0.00), (0.09, 0.07), (0.14, 0.00), (0.03, 0.14)],
    ("pericardium", "proposed"): [(53.91, 0.29), (32.96, 4.13), (1.09, 0.00), (1.56, 0.18), (0.99, 0.00), (0.48, 0.09), (0.13, 0.00), (0.00, 0.00)],
    ("lv_myocardium", "MC"): [(41.22, 2.16), (28.65, 2.23), (1.37, 0.04), (1.82, 0.14), (0.29, 0.02), (0.00, 0.00), (0.52, 0.01), (0.00, 0.00)],
    ("lv_myocardium", "MC + R"): [(50.97, 1.75), (4.63, 3.85), (1.17, 0.08), (39.09, 41.29), (0.95, 0.03), (0.00, 0.00), (0.15, 0.01), (45.72, 59.57)],
    ("lv_myocardium", "proposed"): [(52.39, 1.03), (7.86, 3.72), (1.13, 0.02), (6.00, 1.71), (0.95, 0.01), (0.00, 0.00), (0.14, 0.00), (0.00, 0.00)],
    ("lumen", "proposed (right)"): [(34.81, 1.82), (9.46, 4.83), (1.63, 0.14), (21.37, 54.23), (0.96, 0.01), (0.14, 0.15), (0.32, 0.01), (0.48, 2.63)],
    ("lumen", "proposed (equilateral)"): [(40.91, 3.20), (13.47, 6.86), (1.37, 0.14), (10.32, 20.54), (0.96, 0.01), (0.18, 0.17), (0.17, 0.02), (0.18, 1.27)],
}
PAPER_ROWS = {"pericardium": ("MC", "MC + R", "proposed"), "lv_myocardium": ("MC", "MC + R", "proposed"),
              "lumen": ("proposed (right)", "proposed (equilateral)")}
TRIANGULATIONS = ("right", "equilateral")
TASK_OF = {"pericardium": "pericardium", "lv_myocardium": "lv-myo"}


def as_mesh(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    return Mesh(torch.as_tensor(vertices, dtype=torch.float64), torch.as_tensor(faces, dtype=torch.int64))


def meshes_of(structure: str, subject: io.Subject, fitted, level: int) -> dict[str, Mesh]:
    """Row name -> mesh of `structure` in `subject` for every row of the table."""
    mask, affine = subject.masks[structure], subject.affine
    rows = {"MC": as_mesh(*baselines.marching_cubes(mask, affine)),
            "MC + R": as_mesh(*baselines.remeshed_marching_cubes(mask, affine, baselines.PAPER_VERTICES[structure])),
            "template": icosphere(level, dtype=torch.float64)}
    surfaces = train.predict(fitted.model, fitted.task, subject, fitted.config).surfaces
    for name, mesh in surfaces.items():
        label = "proposed" if len(surfaces) == 1 else f"proposed ({name.removeprefix('lv_')})"
        rows[label] = Mesh(mesh.vertices.double(), mesh.faces)
    return rows


def markdown(result: dict) -> str:
    heads = ["min angle mean (deg)", "min angle min (deg)", "aspect ratio mean", "aspect ratio max",
             "normal consistency mean", "normal consistency min", "EMD", "self-intersections"]
    lines = [f"# Mesh quality (paper Table 5) on {result['settings']['n_subjects']} unseen phantoms", "",
             f"commit `{result['commit']}`, {result['date']}, {result['machine']}", "",
             "MC and MC + R mesh the *reference* masks (the paper: one-shot nnUNet masks); proposed is the "
             "shipped checkpoint of each task. Mean (standard deviation) over phantoms; paper rows in italics. "
             "Lumen: every vessel's open tube (no caps) predicted by the shipped lumen checkpoint on the "
             "lumen fold script's unseen coronary patches, one row per triangulation of the tube (the network "
             "is trained on the right-angled one and run on both), mean over vessel meshes.", "",
             "| structure | mesh | " + " | ".join(heads) + " |", "|---|---|" + "---|" * len(heads)]
    for structure, rows in result["rows"].items():
        for name, stats in rows.items():
            lines.append(f"| {structure} | {name} | " + " | ".join(f"{m:.2f} ({s:.2f})" for m, s in stats) + " |")
        for name in PAPER_ROWS[structure]:
            lines.append(f"| {structure} | *paper: {name}* | "
                         + " | ".join(f"*{m:.2f} ({s:.2f})*" for m, s in PAPER[(structure, name)]) + " |")
    for triangulation, m in result.get("lumen_accuracy", {}).items():
        lines.append(f"\nlumen, {triangulation} tube: DSC {m['dsc']:.3f}, ASSD {m['assd_mm']:.2f} mm, HD95 "
                     f"{m['hd95_mm']:.2f} mm (within 6.4 mm of a centerline, mean over patches)")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-subjects", type=int, default=5)
    parser.add_argument("--n-lumen", type=int, default=5, help="unseen coronary patches for the lumen rows")
    parser.add_argument("--spacing-mm", type=float, help="isotropic phantom spacing (default: the style's own)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "mesh_quality.json")
    parser.add_argument("--quick", action="store_true", help="one coarse phantom: only checks the script runs")
    args = parser.parse_args()
    if args.quick:
        args.n_subjects, args.spacing_mm, args.n_lumen = 1, 3.0, 1
    torch.set_num_threads(args.threads)
    fitted = {s: pipeline.load_fitted(pipeline.shipped_fit(t)) for s, t in TASK_OF.items()}
    values: dict[str, dict[str, list[list[float]]]] = {}
    for folder in phantom_folders(args.cache, "fatty", TEST_COHORT_SEED, args.n_subjects, args.spacing_mm):
        subject = io.load_subject(folder)
        for structure, fit in fitted.items():
            for name, mesh in meshes_of(structure, subject, fit, fit.config.level).items():
                q = mesh_quality(mesh)._asdict()
                if name == "MC":             # intersections where exact predicates see the touches as touches
                    in_voxels = baselines.marching_cubes(subject.masks[structure], subject.affine, in_voxels=True)
                    q["self_intersecting_pairs"] = len(self_intersections(as_mesh(*in_voxels)).pairs)
                values.setdefault(structure, {}).setdefault(name, []).append([float(q[c]) for c in COLUMNS])
        print(f"{folder.name}: done", flush=True)
    lumen_fit = pipeline.load_fitted(pipeline.shipped_fit("lumen"))
    accuracy: dict[str, list[dict]] = {}
    for folder in patch_folders(args.cache, LUMEN_TEST_SEED, args.n_lumen):
        subject = io.load_subject(folder)
        for triangulation in TRIANGULATIONS:
            prediction = predict_lumen(lumen_fit.model, subject, lumen_fit.config.prior,
                                       triangulation=triangulation)
            accuracy.setdefault(triangulation, []).append(lumen_scores(prediction.mask, subject)[IN_REACH])
            for mesh in prediction.surfaces.values():
                q = mesh_quality(Mesh(mesh.vertices.double(), mesh.faces))._asdict()
                values.setdefault("lumen", {}).setdefault(f"proposed ({triangulation})", []).append(
                    [float(q[c]) for c in COLUMNS])
        print(f"{folder.name}: done", flush=True)
    result = {"commit": git_commit(), "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.machine(),
              "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
              "columns": list(COLUMNS),
              "paper": {s: {n: PAPER[(s, n)] for (s2, n) in PAPER if s2 == s} for s in PAPER_ROWS},
              "rows": {s: {n: [(float(m), float(sd)) for m, sd in zip(np.mean(v, 0), np.std(v, 0))]
                           for n, v in rows.items()} for s, rows in values.items()},
              "per_subject": values,
              "lumen_accuracy": {t: {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
                                 for t, rows in accuracy.items()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
