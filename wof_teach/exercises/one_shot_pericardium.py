"""Check the pericardium exercises: a ray's target radius, the equivalent ball, the boundary read-out.

Chapter "One-shot pericardium". Distances along a ray are mm; a mask's volume is mm^3 through
the affine's voxel volume."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, _scalar, checker, run_cases
from .inputs import on_copies


def still_inside_case() -> Case:
    """The exit checkers' ray that never leaves (shared with the lumen's first exit)."""
    return Case("still inside at the end", (np.ones(4), 2.0), np.array(6.0),
                "A ray that never leaves is clipped at its end: the last sample, t = (S - 1) x step = 6 mm.",
                known_wrong=((0.0, "this ray is inside all the way: it has not left, so clip it at its end, "
                                   "(S - 1) x step = 6 mm, rather than calling it empty (0)."),
                             (8.0, "the last sample is at (S - 1) x step = 6 mm (the first is at t = 0), "
                                   "not S x step = 8 mm.")))


@checker
def check_last_exit(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(values (S,), step_mm) -> radius mm``: where a ray, sampled at t = 0, step, ..
    (S - 1) step through a 0..1 mask, last leaves it (value falls below 0.5), linearly
    interpolated; 0 when it is never inside, the ray's end (S - 1) step when still inside there."""
    one = np.array([1.0, 1.0, 1.0, 0.75, 0.25, 0.0, 0.0])
    twice = np.array([1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    enters = np.array([0.0, 0.0, 1.0, 1.0, 0.6, 0.2])
    never = np.zeros(5)
    first_fall = "keep the last fall, not the first: "
    cases = [
        Case("one crossing, 0.5 mm steps", (one, 0.5), np.array(1.75),
             "The value falls from 0.75 (t = 1.5 mm) to 0.25 (t = 2.0 mm): 0.5 is crossed half-way, at 1.75 mm.",
             known_wrong=((1.5, "1.5 mm is the last sample inside; the boundary lies between it and the next "
                                "sample: interpolate to where the value crosses 0.5 (1.75 mm)."),
                          (2.0, "2.0 mm is the first sample outside; interpolate between it and the sample "
                                "before to where the value crosses 0.5 (1.75 mm)."))),
        Case("leaves, comes back, leaves", (twice, 1.0), np.array(5.5),
             "The ray leaves at 1.5 mm, re-enters and leaves for good at 5.5 mm; the target is where it "
             "leaves for good.",
             known_wrong=((5.0, "5 mm is the last sample inside; interpolate to where the value crosses 0.5."),
                          (1.5, first_fall + "a seed moved by augmentation, or a sac that folds around the "
                                "great vessels, is crossed more than once, and the surface is where the "
                                "ray leaves the structure for good (5.5 mm)."),)),
        Case("starts outside", (enters, 1.0), np.array(4.25),
             "The seed is outside (values 0 at first); the ray enters at 2 mm and leaves between 0.6 "
             "(4 mm) and 0.2 (5 mm): at 4.25 mm.",
             known_wrong=((0.0, "a ray whose first sample is outside can still cross the structure later: "
                                "look for the last fall over the whole ray, not only from t = 0."),
                          (4.0, "4 mm is the last sample inside; interpolate to where the value crosses 0.5."),
                          (1.5, "that is where the ray enters (0 -> 1 between 1 and 2 mm); the target is "
                                "where it leaves."))),
        Case("never inside", (never, 1.0), np.array(0.0),
             "A ray that never enters the structure (a seed moved outside it, looking away) gets 0.",
             known_wrong=((4.0, "a ray that never enters gets 0, not the ray's length."),)),
        still_inside_case(),
    ]
    checked = on_copies(fn, ("values", "step_mm"))
    return run_cases("last_exit", lambda v, s: _scalar(checked(v, s)), cases)


@checker
def check_equivalent_radius(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(mask (I, J, K) bool, affine (4, 4)) -> mm``: the radius of the ball with the
    mask's volume, (3 V / (4 pi))^(1/3) with V in mm^3 (baselines.equivalent_radius_mm)."""
    from wof_teach.baselines import equivalent_radius_mm

    box = np.zeros((14, 14, 14), bool)
    box[2:12, 2:12, 2:12] = True                                  # 1000 voxels
    iso = np.eye(4)
    aniso = np.diag([0.5, 1.0, 3.0, 1.0])                         # 1.5 mm^3 voxels
    c, s = np.cos(0.6), np.sin(0.6)
    turned = np.eye(4)
    turned[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag([0.5, 1.0, 3.0])
    ball = lambda volume: (3 * volume / (4 * np.pi)) ** (1 / 3)
    counted = "you counted voxels, not mm^3: multiply the count by the voxel volume |det A[:3, :3]|."
    cases = [
        Case("1000 voxels of 1 mm", (box, iso), np.array(ball(1000.0)),
             "V = 1000 mm^3 and 4/3 pi r^3 = V gives r = (3 V / (4 pi))^(1/3) = 6.20 mm.",
             known_wrong=((10.0, "10 mm is the cube root of V, the side of a cube of that volume; a ball "
                                 "of volume V has r = (3 V / (4 pi))^(1/3)."),
                          (2 * ball(1000.0), "that is the diameter; the radius is half of it."),
                          (np.sqrt(3 * 1000 / (4 * np.pi)), "a volume needs the cube root, not the square root."))),
        Case("anisotropic 0.5 x 1 x 3 mm voxels", (box, aniso), np.array(ball(1500.0)),
             "Each voxel holds 0.5 x 1 x 3 = 1.5 mm^3, so V = 1500 mm^3.",
             known_wrong=((ball(1000.0), counted),
                          (ball(1000.0 * 1.5**3), "the mean spacing cubed (1.5^3 = 3.4 mm^3) is not the "
                                                  "voxel volume of a 0.5 x 1 x 3 mm voxel (1.5 mm^3)."))),
        Case("the same grid, turned", (box, turned), np.array(equivalent_radius_mm(box, turned)),
             "Turning the grid changes no volume: the voxel volume is |det A[:3, :3]| = 1.5 mm^3.",
             known_wrong=((ball(1000.0), counted),
                          (ball(1000.0 * abs(np.prod(np.diag(turned)[:3]))),
                           "the diagonal of a turned affine is not the voxel size: use |det A[:3, :3]| "
                           "(or the lengths of its columns)."))),
    ]
    checked = on_copies(fn, ("mask", "affine"))
    return run_cases("equivalent_radius", lambda m, a: _scalar(checked(m, a)), cases)


def _posterior_mean(evidence: np.ndarray, places: np.ndarray, centre: float, width: float,
                    sign: float = -1.0, power: int = 2) -> float:
    """sum_k w_k t_k, w = softmax(evidence + sign * |t - centre|^power / (2 width^power))."""
    logits = evidence + sign * 0.5 * (np.abs(places - centre) / width) ** power
    w = np.exp(logits - logits.max())
    return float((w * places).sum() / w.sum())


@checker
def check_boundary_position(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(evidence (K,), places (K,), centre, width) -> position``: the boundary head's
    read-out on one ray (nn.BoundaryHead), sum_k w_k t_k with
    w = softmax(evidence - (t - centre)^2 / (2 width^2)); places, centre, width in ray lengths."""
    places = (2 * np.arange(16) + 1) / 32.0                       # 1/32, 3/32, .. 31/32
    flat = np.zeros(16)
    edge = np.zeros(16)
    edge[12] = 40.0                                               # a sharp edge at 25/32
    soft = 1.5 * np.exp(-0.5 * ((places - 0.6) / 0.08) ** 2)     # a faint edge near 0.6
    cases = [
        Case("no evidence, prior near the ray's end", (flat, places, 0.9, 0.1),
             np.array(_posterior_mean(flat, places, 0.9, 0.1)),
             "With flat evidence the answer is the prior's mean over the places on the ray; near the end "
             "the Gaussian is cut off, so it lies below the centre 0.9.",
             known_wrong=((0.9, "the centre itself is the mean of a Gaussian on an endless line; the posterior "
                                "lives on the ray's places only, and past 31/32 there are none: average "
                                "sum_k w_k t_k over the places."),
                          (float(places.mean()), "flat evidence does not mean a flat posterior: the prior "
                                                 "still weighs each place by exp(-(t - centre)^2 / (2 width^2))."))),
        Case("a sharp edge, a wide prior", (edge, places, 0.3, 2.0), np.array(_posterior_mean(edge, places, 0.3, 2.0)),
             "Evidence 40 at place 25/32 outweighs a prior of width 2: the answer is (almost exactly) 25/32.",
             known_wrong=((0.3, "you returned the prior's centre: the evidence along the ray is left out; add it "
                                "to the log-prior before the softmax."),)),
        Case("a faint edge against the prior", (soft, places, 0.4, 0.15), np.array(_posterior_mean(soft, places, 0.4, 0.15)),
             "Evidence and prior pull apart (edge near 0.6, prior at 0.4): the answer is the posterior's "
             "mean, between them.",
             known_wrong=((float(places[np.argmax(soft - 0.5 * ((places - 0.4) / 0.15) ** 2)]),
                           "that is the posterior's argmax, a single place; take the expectation "
                           "sum_k w_k t_k, which moves smoothly (and has a gradient) as the logits change."),
                          (_posterior_mean(soft, places, 0.4, 0.15, sign=1.0),
                           "the log-prior must be subtracted: -(t - centre)^2 / (2 width^2) is largest at the "
                           "centre; with + the prior pushes the boundary away from where the graph put it."),
                          (_posterior_mean(soft, places, 0.4, 0.15, power=1),
                           "the Gaussian's exponent is the squared distance over width squared, "
                           "(t - centre)^2 / (2 width^2), not |t - centre| / (2 width)."),
                          (_posterior_mean(soft, places, 0.0, 1e9),
                           "you left the prior out: the evidence alone gives softmax(evidence); add "
                           "-(t - centre)^2 / (2 width^2) to it first."),
                          (float((np.exp(soft - 0.5 * ((places - 0.4) / 0.15) ** 2) * places).sum()),
                           "the weights must sum to 1: divide exp(logits) by its sum (a softmax) before "
                           "weighting the places."))),
    ]
    checked = on_copies(fn, ("evidence", "places", "centre", "width"))
    return run_cases("boundary_position", lambda e, t, c, w: _scalar(checked(e, t, c, w)), cases)
