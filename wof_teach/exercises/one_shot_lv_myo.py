"""Check the LV exercises: the balanced wall loss and two nested surfaces.

Chapter "One-shot LV and myocardium". Radii and wall thicknesses are mm along each ray."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, _scalar, checker, run_cases
from .inputs import on_copies


@checker
def check_balanced_myo_loss(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(thickness (R,), reference (R,), min_wall_mm) -> scalar`` (mm): the mean error over
    the rays whose reference wall is at least min_wall_mm thick, plus the mean predicted thickness
    over the others (the valve rays), each 0 when it has no rays (tasks.lv_myo's L_myo)."""
    import torch

    from wof_teach.tasks.lv_myo import MIN_WALL_MM, LVMyoTask

    def library(t: np.ndarray, ref: np.ndarray) -> float:          # the task's own L_myo (min wall MIN_WALL_MM)
        t, ref = torch.as_tensor(t, dtype=torch.float64), torch.as_tensor(ref, dtype=torch.float64)
        r_in = torch.full_like(ref, 20.0)
        return float(LVMyoTask().loss_terms(torch.stack([r_in, t], 1), torch.stack([r_in, ref, r_in + ref], 1))[1])

    pred, ref = np.array([2.0, 3.0, 4.0, 1.5]), np.array([2.0, 5.0, 4.0, 0.0])
    thin_p, thin_r = np.array([1.0, 2.0]), np.array([0.5, 2.0])
    rng = np.random.default_rng(9)
    rand_p, rand_r = rng.uniform(0, 6, 12), np.where(rng.uniform(size=12) < 0.3, 0.0, rng.uniform(2, 8, 12))
    as_torch = lambda *a: tuple(torch.as_tensor(x, dtype=torch.float64) if isinstance(x, np.ndarray) else x for x in a)
    cases = [
        Case("three wall rays, one valve ray", as_torch(pred, ref, 1.0), np.array(2 / 3 + 1.5),
             "Wall rays 0-2 have errors 0, 2, 0 (mean 0.667 mm); the valve ray predicts a 1.5 mm wall "
             "where there is none: L_myo = 0.667 + 1.5 = 2.167 mm.",
             known_wrong=((0.875, "that is the plain mean absolute error over all four rays: the one valve "
                                  "ray then weighs a quarter, and a network can ignore the valves. Average "
                                  "the wall rays and the valve rays separately, then add."),
                          (2 / 3, "the valve rays are missing: over rays with no wall (reference below "
                                  "min_wall_mm) add the mean predicted thickness."),
                          (1.5, "the wall rays are missing: add the mean |error| over the rays whose "
                                "reference wall is at least min_wall_mm."))),
        Case("a wall thinner than min_wall_mm", as_torch(thin_p, thin_r, 1.0), np.array(1.0),
             "The 0.5 mm reference wall is below min_wall_mm = 1: it counts as a valve ray, whose error is "
             "its predicted thickness (1 mm); the other ray is exact.",
             known_wrong=((0.25, "a reference wall below min_wall_mm (here 0.5 mm < 1 mm) counts as 'no "
                                 "myocardium': compare with >= min_wall_mm, not > 0."),)),
        Case("no valve rays", as_torch(np.array([1.0, 2.0]), np.array([1.0, 3.0]), 1.0), np.array(0.5),
             "Both rays cross the wall (errors 0 and 1): the valve term has no rays and adds 0, not the "
             "mean of nothing (NaN)."),
        Case("twelve random rays", as_torch(rand_p, rand_r, MIN_WALL_MM), np.array(library(rand_p, rand_r)),
             "mean(|t - ref|[ref >= min_wall]) + mean(t[ref < min_wall]), each 0 without rays."),
    ]
    checked = on_copies(fn, ("thickness", "reference", "min_wall_mm"))
    return run_cases("balanced_myo_loss", lambda t, r, m: _scalar(checked(t, r, m)), cases)


@checker
def check_nested_radii(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(raw (R, 2), min_wall_mm) -> (R, 2)``: per ray the endocardial radius max(raw_0, 0)
    and the epicardial radius r_in + |raw_1|, with walls thinner than min_wall_mm dropped to 0
    (tasks.lv_myo.LVMyoTask.radii_mm)."""
    import torch

    from wof_teach.tasks.lv_myo import MIN_WALL_MM, LVMyoTask

    one = lambda r_in, t: torch.tensor([[r_in, t]], dtype=torch.float64)
    rng = torch.Generator().manual_seed(4)
    raw = torch.cat([torch.rand(10, 1, generator=rng) * 30 - 3, torch.randn(10, 1, generator=rng) * 4], 1).double()
    library = torch.stack(list(LVMyoTask().radii_mm(raw).values()), 1).numpy()
    cases = [
        Case("an ordinary ray", (one(20.0, 5.0), MIN_WALL_MM), np.array([[20.0, 25.0]]),
             "Inner radius 20 mm and a 5 mm wall: the epicardium is at r_in + r_myo = 25 mm.",
             known_wrong=((np.array([[20.0, 5.0]]), "the second column is the epicardial radius r_in + "
                                                     "thickness, not the thickness."),
                          (np.array([[25.0, 20.0]]), "the columns are swapped: endocardium first."))),
        Case("a negative thickness output", (one(18.0, -4.0), MIN_WALL_MM), np.array([[18.0, 22.0]]),
             "The thickness is |raw| = 4 mm, so the epicardium is at 22 mm.",
             known_wrong=((np.array([[18.0, 18.0]]), "clamping the thickness at 0 turns -4 into no wall; the "
                                                     "task keeps it non-negative with |raw|, so the output "
                                                     "can cross 0 without the wall vanishing."),
                          (np.array([[18.0, 14.0]]), "a negative raw thickness put the epicardium inside the "
                                                     "endocardium; the thickness is |raw|."))),
        Case("a negative inner radius", (one(-2.0, 3.0), MIN_WALL_MM), np.array([[0.0, 3.0]]),
             "A radius is never negative: r_in = max(raw, 0) = 0, and the 3 mm wall starts there.",
             known_wrong=((np.array([[-2.0, 1.0]]), "clamp the inner radius at 0 before adding the wall: a "
                                                    "negative radius points the vertex backwards."),
                          (np.array([[2.0, 5.0]]), "the inner radius is max(raw, 0), not |raw|: a seed on "
                                                   "the cavity's edge gives 0, not a mirrored radius."))),
        Case("a wall thinner than min_wall_mm", (one(25.0, 0.5), MIN_WALL_MM), np.array([[25.0, 25.0]]),
             "A 0.5 mm wall is below min_wall_mm = 1: a valve ray, where the epicardium meets the "
             "endocardium (no myocardium is drawn there).",
             known_wrong=((np.array([[25.0, 25.5]]), "walls thinner than min_wall_mm are dropped (thickness 0): "
                                                     "they are the valve rays."),)),
        Case("ten random rays", (raw, MIN_WALL_MM), library,
             "r_in = max(raw_0, 0); t = |raw_1|, set to 0 where below min_wall_mm; return [r_in, r_in + t]."),
    ]

    checked = on_copies(fn, ("raw", "min_wall_mm"))

    def as_array(r, m):
        out = checked(r, m)
        if isinstance(out, (tuple, list)):
            out = torch.stack([torch.as_tensor(o, dtype=torch.float64) for o in out], 1)
        return out

    return run_cases("nested_radii", as_array, cases)
