"""Check the lumen exercises: where a ray first leaves the lumen, and the percent stenosis.

Chapter "One-shot coronary lumen". Radii and arc lengths are mm."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, _scalar, checker, run_cases
from .inputs import on_copies
from .one_shot_pericardium import still_inside_case


@checker
def check_first_exit(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(values (S,), step_mm) -> radius mm``: where a ray, sampled at t = 0, step, ..
    (S - 1) step through a 0..1 lumen mask, *first* leaves it (value falls below 0.5), linearly
    interpolated; 0 when it is never inside, the ray's end (S - 1) step when it never leaves."""
    one = np.array([1.0, 1.0, 1.0, 0.75, 0.25, 0.0, 0.0])
    neighbour = np.array([1.0, 1.0, 0.6, 0.2, 0.0, 0.0, 1.0, 1.0, 0.0])
    never = np.zeros(5)
    cases = [
        Case("one crossing, 0.2 mm steps", (one, 0.2), np.array(0.7),
             "The value falls from 0.75 (t = 0.6 mm) to 0.25 (t = 0.8 mm): 0.5 is crossed half-way, at 0.7 mm.",
             known_wrong=((0.6, "0.6 mm is the last sample inside; the wall lies between it and the next "
                                "sample: interpolate to where the value crosses 0.5 (0.7 mm)."),
                          (0.8, "0.8 mm is the first sample outside; interpolate between it and the sample "
                                "before to where the value crosses 0.5 (0.7 mm)."))),
        Case("a second vessel beside this one", (neighbour, 0.5), np.array(1.125),
             "The ray leaves its lumen between 0.6 (t = 1.0 mm) and 0.2 (t = 1.5 mm), a quarter of the way: "
             "at 1.125 mm; then it crosses a neighbouring vessel at 3-3.5 mm. That one belongs to another tube.",
             known_wrong=((3.75, "that is where the ray leaves the *neighbouring* vessel: keep the first fall, "
                                 "not the last. A 6.4 mm ray beside a side branch or another artery can cross "
                                 "a second lumen, and the sphere tasks' last exit would follow it."),
                          (1.0, "1.0 mm is the last sample inside; interpolate to where the value crosses 0.5."),)),
        Case("never inside", (never, 0.2), np.array(0.0),
             "A ray that starts outside and never enters (a centerline point off the lumen) gets 0.",
             known_wrong=((0.8, "a ray that never enters gets 0, not the ray's length."),)),
        still_inside_case(),
    ]
    checked = on_copies(fn, ("values", "step_mm"))
    return run_cases("first_exit", lambda v, s: _scalar(checked(v, s)), cases)


@checker
def check_diameter_stenosis(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(ring_radii (R,), arclength_mm (R,), centre_mm, length_mm) -> percent``: 100 (1 -
    r_min / r_ref), r_min the smallest radius with |s - centre| <= length / 2, r_ref the mean of the
    median radii proximal and distal of the lesion, over the 5 mm beyond a 1 mm gap on each side
    (tasks.lumen.diameter_stenosis_pct)."""
    from wof_teach.tasks.lumen import diameter_stenosis_pct

    s = np.arange(0.0, 30.01, 0.5)                                         # (61,) rings 0.5 mm apart
    bump = lambda c, w, sev: 1 - sev * np.where(np.abs(s - c) < w / 2, np.cos(np.pi * (s - c) / w) ** 2, 0.0)
    plain = 2.0 * bump(15.0, 6.0, 0.5)
    taper = (2.6 - 0.04 * s) * bump(15.0, 6.0, 0.5)                        # healthy 2.0 mm at 15 mm
    second = 2.0 * np.minimum(bump(15.0, 6.0, 0.5), bump(27.0, 3.0, 0.8))  # another lesion at 27 mm
    branch = plain.copy()
    branch[s == 8.0] = 3.2                                                 # a side branch's ostium bulges
    cases = [
        Case("a 50 % lesion on a 2 mm vessel", (plain, s, 15.0, 6.0), np.array(50.0),
             "The narrowest ring (15 mm) has radius 1.0 mm, the healthy vessel 2.0 mm: 100 (1 - 1/2) = 50 %.",
             known_wrong=((0.5, "give the stenosis in percent (50), not as a fraction (0.5)."),
                          (75.0, "that is the area stenosis, 1 - (r_min / r_ref)^2; a diameter stenosis "
                                 "compares diameters (radii): 1 - r_min / r_ref."))),
        Case("a tapering vessel", (taper, s, 15.0, 6.0), np.array(diameter_stenosis_pct(taper, s, 15.0, 6.0)),
             "The healthy radius falls from 2.6 to 1.4 mm along the vessel. The reference interpolates it "
             "to the lesion: the mean of the median radius over 5 mm proximal (beyond a 1 mm gap) and over "
             "5 mm distal.",
             known_wrong=((diameter_stenosis_pct(taper[:31], s[:31], 15.0, 6.0),
                           "only the proximal side was used as the reference: on a tapering vessel that "
                           "overstates the stenosis; average the proximal and the distal medians."),)),
        Case("a second lesion further down", (second, s, 15.0, 6.0), np.array(diameter_stenosis_pct(second, s, 15.0, 6.0)),
             "An 80 % lesion at 27 mm lies outside the 6 mm lesion at 15 mm: take the minimum over the "
             "lesion's own rings (|s - 15| <= 3 mm) only.",
             known_wrong=((80.0, "that is the other lesion's grade: take the minimum radius within "
                                 "|s - centre| <= length / 2, not over the whole vessel."),)),
        Case("a side branch beside the lesion", (branch, s, 15.0, 6.0), np.array(50.0),
             "One proximal reference ring (8 mm) bulges to 3.2 mm where a side branch leaves; the median of "
             "each side ignores it and the grade stays 50 %.",
             known_wrong=((float(100 * (1 - 1.0 / np.mean([branch[(s < 11) & (s >= 6)].mean(), 2.0]))),
                           "the means of the reference sides were used: one bulging ring pulls a mean; "
                           "take each side's median, then average the two sides."),)),
    ]
    checked = on_copies(fn, ("ring_radii", "arclength_mm", "centre_mm", "length_mm"))
    return run_cases("diameter_stenosis", lambda r, a, c, w: _scalar(checked(r, a, c, w)), cases)
