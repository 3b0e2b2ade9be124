"""Check the "Your own data" exercises: label codes to masks, an NRRD voxel index to world mm.

Chapter "Your own data". Label maps are (I, J, K) codes (MM-WHS: 500 LV blood pool, 205 LV
myocardium); world positions are mm in RAS+, NRRD headers state theirs (LPS in ASOCA)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies

LV_CODES = {"lv_cavity": 500, "lv_myocardium": 205}
LPS_FLIP = np.array([-1.0, -1.0, 1.0])  # LPS <-> RAS: x and y change sign, z stays


@checker
def check_labels_to_masks(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(labels (I, J, K), codes {name: code}) -> {name: (I, J, K) bool}``: True where the
    label, rounded to the nearest whole number, is the name's code (io.mmwhs_masks does this)."""
    from wof_teach.io import label_codes

    labels = np.zeros((3, 2, 2), dtype=np.int16)
    labels[0] = 205                                   # myocardium
    labels[1, 0] = 500                                # cavity
    labels[1, 1] = 820                                # aorta: a higher code, neither structure
    labels[2, 0, 0] = 600                             # RV blood pool
    names = list(LV_CODES)
    stack = lambda masks: np.stack([np.asarray(masks[n]) for n in names]).astype(float)
    exact = lambda values, codes: np.stack([values == codes[n] for n in names]).astype(float)
    float_labels = labels.astype(np.float32) + np.float32(3e-5) * np.sign(labels)   # 205.00003 ...
    rng = np.random.default_rng(15)
    drawn = rng.choice([0, 205, 420, 500, 550, 600, 820, 850], size=(6, 5, 4)).astype(np.float64)
    drawn += rng.uniform(-1e-4, 1e-4, drawn.shape)        # as a float label map with a scale factor
    reference = lambda values, codes: np.stack([label_codes(values, "x") == codes[n] for n in names]).astype(float)
    cases = [
        Case("codes 0, 205, 500, 600 and 820", (labels, LV_CODES), exact(labels, LV_CODES),
             "lv_cavity is labels == 500 and lv_myocardium labels == 205; every other code is another "
             "structure.",
             known_wrong=((np.stack([labels > 0] * 2).astype(float),
                           "that is every labelled voxel: each structure is the voxels of its own code."),
                          (np.stack([labels >= LV_CODES[n] for n in names]).astype(float),
                           "codes are names, not an order: 820 (the aorta) is not 'more than' the LV "
                           "cavity. Compare with ==."),
                          (np.stack([np.where(labels == LV_CODES[n], labels, 0) for n in names]).astype(float),
                           "return True/False masks, not the label values (500 where inside)."),
                          (exact(labels, {"lv_cavity": 205, "lv_myocardium": 500}),
                           "the codes are swapped: 500 is the LV blood pool (lv_cavity), 205 the LV "
                           "myocardium."))),
        Case("a float label map, codes a hair off (205.00003)", (float_labels, LV_CODES),
             exact(labels, LV_CODES),
             "A label map stored as floats with a scale factor holds 205.00003 for 205: round to the "
             "nearest whole number before comparing.",
             known_wrong=((exact(float_labels, LV_CODES),
                           "no voxel equals 205.0 exactly in a float label map: round the labels "
                           "(np.round) before comparing with the code."),)),
        Case("a random label map", (drawn, LV_CODES), reference(drawn, LV_CODES),
             "Round, then compare with each code."),
    ]
    checked = on_copies(fn, ("labels", "codes"))
    return run_cases("labels_to_masks", lambda l, c: stack(checked(l, c)), cases)


@checker
def check_voxel_to_ras(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(ijk (N, 3), directions (3, 3), origin (3,), space) -> (N, 3) RAS mm``: the world
    position of voxel indices from an NRRD header, `directions` row n the header's n-th vector,
    `space` "left-posterior-superior" or "right-anterior-superior" (io.nrrd_affine)."""
    from wof_teach.io import nrrd_affine, voxel_to_world

    lps, ras = "left-posterior-superior", "right-anterior-superior"
    aligned = np.diag([0.5, 0.5, 2.0])
    turned = np.array([[0.0, 0.8, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 1.5]])   # axis 0 runs along y
    origin_a, origin_t = np.array([-100.0, -120.0, 30.0]), np.array([10.0, 20.0, -30.0])
    ijk_a = np.array([[0.0, 0, 0], [10, 20, 3]])
    ijk_t = np.array([[1.0, 0, 0], [0, 1, 0], [3, 2, 1]])

    def header_mm(ijk, d, o, transpose=False, with_origin=True):     # (N, 3) in the header's space
        return ijk @ (d.T if transpose else d) + (o if with_origin else 0.0)

    no_flip = "these are the header's LPS positions; RAS+ (the project's world) negates x and y."
    cases = [
        Case("axis-aligned LPS grid", (ijk_a, aligned, origin_a, lps), np.array([[100.0, 120, 30], [95, 110, 36]]),
             "LPS: origin + i d0 + j d1 + k d2 = (-100, -120, 30) and (-95, -110, 36); then x and y "
             "change sign for RAS.",
             known_wrong=((header_mm(ijk_a, aligned, origin_a), no_flip),
                          (-header_mm(ijk_a, aligned, origin_a),
                           "LPS and RAS share the superior axis: negate x and y only, not z."),
                          (LPS_FLIP * header_mm(ijk_a, aligned, origin_a, with_origin=False),
                           "add the 'space origin': it is the position of voxel (0, 0, 0)."))),
        Case("turned LPS grid", (ijk_t, turned, origin_t, lps), voxel_to_world(nrrd_affine(turned, origin_t, lps), ijk_t),
             "Row n of `directions` is where one step along voxel axis n goes: voxel (1, 0, 0) sits at "
             "origin + (0, 0.8, 0) in LPS, i.e. RAS (-10, -20.8, -30).",
             known_wrong=((LPS_FLIP * header_mm(ijk_t, turned, origin_t, transpose=True),
                           "each vector in 'space directions' is one voxel axis's step: x = origin + "
                           "ijk @ directions (rows), not directions @ ijk (that treats them as columns)."),
                          (header_mm(ijk_t, turned, origin_t), no_flip),
                          (LPS_FLIP * header_mm(ijk_t, turned, origin_t, with_origin=False) + origin_t,
                           "flip the origin too: the whole LPS position (origin included) changes "
                           "frame, not only the steps."))),
        Case("turned RAS grid", (ijk_t, turned, origin_t, ras), header_mm(ijk_t, turned, origin_t),
             "A header whose space is right-anterior-superior is already in RAS+: no sign change.",
             known_wrong=((LPS_FLIP * header_mm(ijk_t, turned, origin_t),
                           "this header's space is RAS already: negate x and y only for LPS."),
                          (header_mm(ijk_t, turned, origin_t, transpose=True),
                           "x = origin + ijk @ directions: each row is one voxel axis's step."))),
    ]
    return run_cases("voxel_to_ras", on_copies(fn, ("ijk", "directions", "origin", "space")), cases)
