"""Where a lumen fit's stenosis grades go wrong: its boundary head's parts, graded one by one.

Issue 13's stenosis measure (tools/lumen_folds.py: a grade within 10 points of the phantom's true
diameter reduction for 90 % of the stenoses) reads the percent diameter stenosis off the fit's
radii. A fit with the boundary head (nn.BoundaryHead) makes each radius from two parts, and this
script grades every stenosis from each part alone, beside the fit itself:

- `model`: the fit's radii (the posterior's soft argmax, what `wof predict` writes);
- `prior`: the graph network's centre mu alone (`BoundaryHead.prior_outputs`: the shape seen from
  the whole tube, what the linear read-out would give);
- `evidence`: the ray's own evidence alone, the place of its largest logit (no prior);
- `reference`: the reference mask's first exits on the same rays (the read-out's own ceiling).

On two sets of lesions:

- `test`: the stenoses of unseen coronary patches (the fold script's test cohort, the first
  --n-grade patches), graded against the phantom's true severity;
- `train`: the plaques painted into the fit's own training patch (`train_lumen.vessels_for_fit`:
  the fit's painting settings and seed), graded against the painted mask's grade: what the
  fit was trained on, so a readout that misses here under-fits rather than fails to generalise.

Per set and readout: the share within 10 points, the median absolute error and the mean signed
error (negative: the narrowing graded milder than it is). Rerun it:

    .venv/bin/python tools/stenosis_readouts.py                       # the shipped fit_lumen.pt
    .venv/bin/python tools/stenosis_readouts.py --model FIT.pt --out readouts.json
    .venv/bin/python tools/stenosis_readouts.py --quick               # CI: two patches
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from data_synth.cohort import write_subject
from lumen_folds import TEST_COHORT_SEED, holds_stenosis, patch_folders, phantom_lesions
from one_shot_folds import run_args, run_record
from wof_teach import io, raycast
from wof_teach.io.subject import Centerline
from wof_teach.model import SphereModel
from wof_teach.pipeline import load_fitted
from wof_teach.tasks.base import MaskRays
from wof_teach.tasks.lumen import (LUMEN, N_SAMPLES, RAY_LENGTH_MM, STEP_MM, VesselRays,
                                   diameter_stenosis_pct, lesion_grade, lumen_targets_mm,
                                   ring_radii_mm, vessel_rays)
from wof_teach.train_lumen import vessels_for_fit

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "wof_teach" / "checkpoints" / "fit_lumen.pt"
READOUTS = ("model", "prior", "evidence", "reference")
WITHIN_POINTS = 10.0            # issue 13: a grade within 10 percentage points
QUICK = dict(n_grade=2)


def readout_radii(model: SphereModel, rays_hu: Tensor, rays: VesselRays) -> dict[str, Tensor]:
    """Radii (V,) in mm from the fit and, with a boundary head, from its prior and its evidence
    alone (see the module docstring), for rays_hu (V, N_SAMPLES) in HU along `rays`."""
    with torch.no_grad():
        out, prior = model.outputs_and_prior(rays_hu, rays.graph)
        radii = {"model": out[:, 0]}
        if prior is not None:
            terms = model.boundary_terms(rays_hu, rays.graph)
            radii["prior"] = prior[:, 0]
            radii["evidence"] = terms.places[terms.evidence[:, 0].argmax(dim=-1)]
    return {k: (v.double() * RAY_LENGTH_MM).clamp(0.0, RAY_LENGTH_MM) for k, v in radii.items()}


def vessel_readouts(model: SphereModel, caster: raycast.RayCaster, masks: MaskRays, centerline: Centerline,
                    prior: str) -> tuple[VesselRays, dict[str, Tensor]]:
    """One vessel's rays (the fit's prior) and every readout's radii (V,) mm on them, the
    reference mask's first exits included."""
    rays = vessel_rays(centerline, prior)
    hu = caster.sample(rays.origins_mm.float(), rays.directions.float(), N_SAMPLES, STEP_MM)
    return rays, {**readout_radii(model, hu, rays), "reference": lumen_targets_mm(masks, rays)}


def test_grades(fitted, folders: list[Path]) -> list[dict]:
    """Every phantom stenosis of `folders` inside its patch: true severity and each readout's grade."""
    rows = []
    for folder in folders:
        subject = io.load_subject(folder)
        if not holds_stenosis(folder, subject):
            continue
        lines = {c.name: c for c in subject.centerlines}
        caster = raycast.image_caster(subject.image_hu, subject.affine)
        masks = MaskRays.from_masks({LUMEN: subject.masks[LUMEN]}, subject.affine)
        readouts = {}                                      # vessel -> its rays and radii, cast once
        for lesion, true_pct, calcified in phantom_lesions(folder):
            if lesion.vessel not in lines:
                continue
            if lesion.vessel not in readouts:
                readouts[lesion.vessel] = vessel_readouts(fitted.model, caster, masks, lines[lesion.vessel],
                                                          fitted.config.prior)
            rays, radii = readouts[lesion.vessel]
            grades = {k: lesion_grade(rays, r, lesion) for k, r in radii.items()}
            if any(g is None for g in grades.values()):        # outside the patch, or cut by its edge
                continue
            rows.append({"subject": folder.name, "vessel": lesion.vessel, "truth": true_pct,
                         "kind": "calcified" if calcified else "soft", **grades})
    return rows


def train_grades(fitted, train_dir: Path) -> list[dict]:
    """Every plaque painted into the fit's training patch (its painting settings, seed 0 as the
    fit's): the painted mask's grade as the truth, and each readout's grade."""
    config = fitted.config
    if config.paint_every_mm <= 0:
        return []
    subject = io.load_subject(train_dir)
    vessels = vessels_for_fit(subject, config, fitted.record.get("training", {}).get("vessels"))
    lines = {c.name: c for c in subject.centerlines}
    rows = []
    for vessel in vessels:
        if not vessel.painted:
            continue
        rays, radii = vessel_readouts(fitted.model, vessel.caster, vessel.masks, lines[vessel.name], config.prior)
        rings = {k: ring_radii_mm(rays, r) for k, r in radii.items()}
        arc = rays.mesh.rings.arclength_mm.double()
        for lesion in vessel.lesions:
            if lesion.kind == "pool":
                continue
            try:
                grades = {k: diameter_stenosis_pct(r, arc, lesion.centre_mm, lesion.length_mm)
                          for k, r in rings.items()}
            except ValueError:                              # a lesion too near the vessel's end
                continue
            rows.append({"vessel": vessel.name, "kind": lesion.kind, "truth": grades["reference"],
                         "painted_severity_pct": 100 * lesion.severity, **grades})
    return rows


def summary_lines(rows: list[dict], against: str) -> list[str]:
    """Per readout: within WITHIN_POINTS of `against`'s truth, median |error|, mean signed error."""
    if not rows:
        return [f"  no lesion ({against})"]
    truth = np.array([r["truth"] for r in rows])
    out = []
    for name in READOUTS:
        if name not in rows[0] or (name == "reference" and against == "painted mask"):
            continue
        err = np.array([r[name] for r in rows]) - truth
        out.append(f"  {name:9s} within {WITHIN_POINTS:g} points of the {against}: "
                   f"{np.mean(np.abs(err) <= WITHIN_POINTS):4.0%}, median |error| "
                   f"{np.median(np.abs(err)):5.1f}, mean error {err.mean():+6.1f} ({len(rows)} lesions)")
    return out


def training_patch(fitted, cache: Path) -> Path:
    """The fit's training patch: its recorded folder, else the data_synth patch of that name made in
    `cache` (patch folders are named coronary_<seed>)."""
    subjects = fitted.record.get("training", {}).get("subjects")
    if not subjects:
        raise SystemExit("the fit's record names no training subject: give it with --train PATCH")
    recorded = Path(subjects[0])
    if recorded.exists():
        return recorded
    folder = cache / recorded.name
    if not folder.exists():
        kind, _, seed = recorded.name.rpartition("_")
        if kind != "coronary" or not seed.isdigit():
            raise SystemExit(f"{recorded}: not found, and not a data_synth coronary patch to remake")
        write_subject(folder, "coronary", int(seed))
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=SHIPPED, help="a lumen fit checkpoint")
    parser.add_argument("--train", type=Path, help="the fit's training patch (default: its record's)")
    parser.add_argument("--n-grade", type=int, default=40, help="unseen test patches to grade")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "wof_fold_phantoms")
    parser.add_argument("--out", type=Path, help="JSON to write the grades and the run's record to")
    parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script works")
    args = run_args(parser, QUICK)
    warnings.filterwarnings("ignore", message=".*radius of curvature.*")
    record = run_record(args)
    fitted = load_fitted(args.model)
    if fitted.record.get("task") != LUMEN:
        raise SystemExit(f"{args.model}: a {fitted.record.get('task')} fit, not a lumen fit")
    test = test_grades(fitted, patch_folders(args.cache, TEST_COHORT_SEED, args.n_grade))
    train = train_grades(fitted, args.train or training_patch(fitted, args.cache))
    lines = [f"{args.model.name}: unseen stenoses (first {args.n_grade} test patches)",
             *summary_lines(test, "truth"),
             "painted plaques of its own training patch", *summary_lines(train, "painted mask")]
    print("\n".join(lines))
    if args.out:
        args.out.write_text(json.dumps({**record, "test": test, "train": train, "summary": lines},
                                       indent=1) + "\n")


if __name__ == "__main__":
    main()
