"""Check the measuring exercises: Dice with empty masks, the quality of one triangle.

Chapter "Measuring a segmentation". Masks are bool on one grid (no geometry); triangle corners
are (3,) positions in mm, angles in degrees."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, _scalar, checker, run_cases
from .inputs import on_copies


@checker
def check_dice(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(prediction, reference) -> float`` on bool masks: 2 |A n B| / (|A| + |B|), 1.0 when
    both are empty and 0.0 when only one is (metrics.dice)."""
    a = np.zeros((4, 4, 4), bool)
    b = np.zeros((4, 4, 4), bool)
    a[0, :2, :] = True                  # 8 voxels
    b[0, 1:3, :] = True                 # 8 voxels, 4 shared
    empty = np.zeros((4, 4, 4), bool)
    ints = a.astype(np.uint8), (b * 255).astype(np.uint8)       # 0/1 and 0/255 masks
    cases = [
        Case("8 and 8 voxels sharing 4", (a, b), np.array(0.5),
             "2 x 4 / (8 + 8) = 0.5.",
             known_wrong=((1 / 3, "4 / 12 is |A n B| / |A u B|, the Jaccard index (IoU), not Dice."),
                          (0.25, "4 / 16 forgot the factor 2: Dice is 2 |A n B| / (|A| + |B|)."))),
        Case("both empty", (empty, empty), np.array(1.0),
             "Both masks say the structure is absent: they agree, and DSC is defined as 1 (0 / 0 "
             "otherwise).",
             known_wrong=((0.0, "two empty masks agree perfectly; scoring them 0 would punish a correct "
                                "'not there'. Return 1 when |A| + |B| = 0."),)),
        Case("prediction empty", (empty, b), np.array(0.0),
             "Nothing predicted where there is a structure: no overlap, DSC 0."),
        Case("0/1 and 0/255 masks", ints, np.array(0.5),
             "Treat any non-zero voxel as inside (convert to bool first): sums of 0/255 values are not "
             "voxel counts.",
             known_wrong=((2 * 4 * 255 / (8 + 8 * 255), "you summed the mask values, not the voxels: "
                                                         "convert to bool first."),)),
    ]
    checked = on_copies(fn, ("prediction", "reference"))
    return run_cases("dice", lambda p, r: _scalar(checked(p, r)), cases)


@checker
def check_triangle_quality(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(a, b, c) -> (min_angle_deg, aspect_ratio)`` for one triangle's corners (3,):
    the smallest interior angle in degrees and Verdict's aspect ratio
    l_max (l_a + l_b + l_c) / (4 sqrt(3) area) (metrics.min_angle_deg, metrics.aspect_ratio)."""
    import torch

    from wof_teach.metrics import aspect_ratio, min_angle_deg
    from wof_teach.priors import Mesh

    def library(*corners):
        mesh = Mesh(torch.tensor(np.array(corners), dtype=torch.float64), torch.tensor([[0, 1, 2]]))
        return np.array([float(min_angle_deg(mesh)[0]), float(aspect_ratio(mesh)[0])])

    equilateral = (np.zeros(3), np.array([2.0, 0, 0]), np.array([1.0, np.sqrt(3), 0]))
    right = (np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    flat = (np.zeros(3), np.array([4.0, 0, 0]), np.array([3.0, 0.5, 1.0]))
    right_ar = (1 + np.sqrt(2)) / np.sqrt(3)
    cases = [
        Case("equilateral", equilateral, np.array([60.0, 1.0]),
             "Every angle is 60 degrees, and the aspect ratio is 1 for the best triangle there is.",
             known_wrong=((np.array([np.pi / 3, 1.0]), "the angle is in radians; return degrees."),)),
        Case("right isosceles", right, np.array([45.0, right_ar]),
             "Angles 90, 45, 45. Longest side sqrt 2, perimeter 2 + sqrt 2, area 1/2: "
             "sqrt 2 (2 + sqrt 2) / (4 sqrt 3 / 2) = 1.3938.",
             known_wrong=((np.array([np.pi / 4, right_ar]), "the angle is in radians; return degrees."),
                          (np.array([90.0, right_ar]), "90 degrees is the largest angle; the quality "
                                                       "measure is the smallest."),
                          (np.array([45.0, right_ar / np.sqrt(2)]), "use the longest side, not the "
                                                                    "shortest, in the aspect ratio."),
                          (np.array([45.0, np.sqrt(2)]), "that is longest / shortest side; Verdict's "
                                                         "aspect ratio is l_max (l_a + l_b + l_c) / "
                                                         "(4 sqrt(3) area)."))),
        Case("a flat, tilted triangle in 3D", flat, library(*flat),
             "Work in 3D: the angle at a corner is atan2(|u x v|, u . v) of its two edge vectors, the "
             "area is half |u x v|."),
    ]
    checked = on_copies(fn, ("a", "b", "c"))

    def answer(a, b, c):
        out = checked(a, b, c)
        return None if out is None else np.array([float(v) for v in out])

    return run_cases("triangle_quality", answer, cases)
