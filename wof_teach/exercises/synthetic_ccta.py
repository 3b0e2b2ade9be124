"""Check the Synthetic CCTA exercises: partial volume at a tissue's edge, a stenosis's profile.

Chapter "Synthetic CCTA". Signed distances and arc lengths are mm, intensities HU; a stenosis's
answer is a radius factor (no unit)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies

BACKGROUND_HU = -1000.0     # air before any layer (the chapter paints with background_hu=-1000.0)


def _paint(image_hu: np.ndarray, sdf_mm: np.ndarray, voxel_mm: float, tissue_hu: float,
           cover: np.ndarray | None = None) -> np.ndarray:
    """image blended towards tissue_hu by the coverage alpha = clip(1/2 - f/h, 0, 1) (or `cover`)."""
    alpha = np.clip(0.5 - sdf_mm / voxel_mm, 0.0, 1.0) if cover is None else cover
    return (1 - alpha) * image_hu + alpha * tissue_hu


def _paint_mistakes(image_hu: np.ndarray, sdf_mm: np.ndarray, voxel_mm: float,
                    tissue_hu: float) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of paint_layer on these inputs."""
    alpha = np.clip(0.5 - sdf_mm / voxel_mm, 0.0, 1.0)
    return (
        (_paint(image_hu, sdf_mm, voxel_mm, tissue_hu, np.clip(0.5 + sdf_mm / voxel_mm, 0.0, 1.0)),
         "the weights are the wrong way round: alpha = clip(1/2 - f/h, 0, 1) is the tissue's share "
         "(f < 0 inside, so a centre inside is more than half covered), 1 - alpha the old value's."),
        (_paint(image_hu, sdf_mm, voxel_mm, tissue_hu, np.clip(-sdf_mm / voxel_mm, 0.0, 1.0)),
         "a voxel whose centre lies on the surface (f = 0) is half covered: alpha = 1/2 - f/h, "
         "the 1/2 is missing."),
        (_paint(image_hu, sdf_mm, voxel_mm, tissue_hu, 0.5 - sdf_mm / voxel_mm),
         "clip alpha to [0, 1]: deep inside, the tissue replaces the old value, it does not "
         "overshoot it (and far outside the old value stays)."),
        (_paint(image_hu, sdf_mm, voxel_mm, tissue_hu, np.clip(0.5 - sdf_mm * voxel_mm, 0.0, 1.0)),
         "divide the signed distance by the voxel size (f / h, no unit), don't multiply."),
        (alpha * tissue_hu, "the old value's share (1 - alpha) I is missing: I <- (1 - alpha) I + "
                            "alpha HU_tissue."),
        (_paint(np.full_like(image_hu, BACKGROUND_HU), sdf_mm, voxel_mm, tissue_hu),
         "you blended with air (-1000 HU), not with the image painted so far: a later tissue "
         "covers the earlier ones."),
    )


@checker
def check_paint_layer(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(image_hu, sdf_mm, voxel_mm, tissue_hu) -> image_hu`` (arrays of one shape, any shape):
    one tissue painted over the image with partial volume, alpha = clip(1/2 - f/h, 0, 1) and
    I <- (1 - alpha) I + alpha HU_tissue, as data_synth.ct.paint does (written out here: the
    library does not import the phantom generator). The inputs must come back unchanged.
    """
    rng = np.random.default_rng(0)
    patch_hu = rng.uniform(-1000.0, 400.0, size=(4, 5, 6))
    patch_sdf = rng.uniform(-1.5, 1.5, size=(4, 5, 6))
    air2, ramp = np.full(2, BACKGROUND_HU), np.linspace(-2.0, 2.0, 9)

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_paint_mistakes(*args))

    cases = [
        case("deep inside and far outside", (air2, np.array([-3.0, 3.0]), 1.0, 40.0),
             np.array([40.0, BACKGROUND_HU]),
             "A voxel whose centre is more than h/2 inside is all tissue (40 HU); more than h/2 "
             "outside it keeps its value."),
        case("a centre on the surface", (np.array([BACKGROUND_HU]), np.array([0.0]), 1.0, 40.0),
             np.array([-480.0]),
             "f = 0: the voxel is half covered, so it reads half-way, (-1000 + 40) / 2 = -480 HU."),
        case("a quarter voxel in and out", (air2, np.array([-0.25, 0.25]), 1.0, 40.0),
             np.array([-220.0, -740.0]),
             "alpha = 1/2 - f/h = 0.75 and 0.25: -1000 + 0.75 x 1040 = -220 and -1000 + 0.25 x 1040 = -740 HU."),
        case("the voxel size sets the ramp", (air2, np.array([-0.25, 0.25]), 2.0, 40.0),
             np.array([BACKGROUND_HU + 0.625 * 1040.0, BACKGROUND_HU + 0.375 * 1040.0]),
             "With h = 2 mm the same distances cover less: alpha = 0.5 + 0.125 and 0.5 - 0.125."),
        case("a ramp across the edge", (np.full(9, BACKGROUND_HU), ramp, 1.0, 40.0),
             _paint(np.full(9, BACKGROUND_HU), ramp, 1.0, 40.0),
             "Between f = -h/2 and +h/2 the value falls linearly from the tissue's to the old one; "
             "clip alpha outside that band."),
        case("painting over an earlier tissue", (np.array([300.0, 300.0, BACKGROUND_HU]),
                                                 np.array([-1.0, 0.0, 0.0]), 1.0, 40.0),
             np.array([40.0, 170.0, -480.0]),
             "The new tissue blends with the value already there: half-way between 300 HU of blood "
             "and 40 HU is 170 HU."),
        case("a 3D patch", (patch_hu, patch_sdf, 0.7, 60.0), _paint(patch_hu, patch_sdf, 0.7, 60.0),
             "Work elementwise on arrays of any shape; return an array of the image's shape."),
    ]
    return run_cases("paint_layer", on_copies(fn, ("image_hu", "sdf_mm")), cases)


def _narrowing(arc_mm: np.ndarray, center_mm: float, half_mm: float, severity: float,
               power: int = 2, bounded: bool = True) -> np.ndarray:
    """severity * cos^power(pi u / 2), u = (arc - center) / half_mm: the radius lost (0 outside
    |u| < 1 when `bounded`); the keywords make the plausible mistakes."""
    u = (np.asarray(arc_mm, dtype=float) - center_mm) / half_mm
    bump = np.cos(np.pi * u / 2) ** power
    return severity * (np.where(np.abs(u) < 1, bump, 0.0) if bounded else bump)


def _stenosis_mistakes(arc_mm: np.ndarray, center_mm: float, length_mm: float,
                       severity: float) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of stenosis_profile on these inputs."""
    half = length_mm / 2
    return (
        (1 - _narrowing(arc_mm, center_mm, length_mm, severity),
         "the narrowing came out twice as long: u = (a - a0) / (L / 2) reaches +-1 at the ends, "
         "L / 2 from the centre (you divided by L)."),
        (_narrowing(arc_mm, center_mm, half, severity),
         "you returned the part of the radius that is lost, s cos^2(pi u / 2); the factor is what "
         "remains, 1 - s cos^2(pi u / 2) (1 far away)."),
        (1 - _narrowing(arc_mm, center_mm, half, severity, power=1),
         "square the cosine: 1 - s cos^2(pi u / 2), so half-way up the shoulder cos^2(pi / 4) = 0.5 "
         "of the severity remains."),
        (1 - _narrowing(arc_mm, center_mm, half, severity, bounded=False),
         "outside the narrowing (|u| >= 1) the factor is 1, but cos^2 repeats: keep the bump to "
         "|u| < 1 with np.where."),
    )


@checker
def check_stenosis_profile(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(arc_mm (N,), center_mm, length_mm, severity) -> (N,) radius factor``.

    The reference is the closed form data_synth.coronary.stenosis_profile implements (written out
    here: the library does not import the phantom generator): 1 - severity * cos^2(pi u / 2) with
    u = (arc - center) / (length / 2) inside the narrowing and 1 outside.
    """
    arc = np.linspace(0.0, 40.0, 401)                                    # 0.1 mm steps

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_stenosis_mistakes(*args))

    cases = [
        case("no narrowing far away", (np.array([0.0, 5.0, 35.0]), 20.0, 8.0, 0.7), np.ones(3),
             "Outside center +- length / 2 the lumen keeps its full radius (factor 1)."),
        case("70 % at the centre", (np.array([20.0]), 20.0, 8.0, 0.7), np.array([0.3]),
             "A 70 % diameter stenosis leaves 1 - 0.7 = 0.3 of the radius at its narrowest point."),
        case("half-way up the shoulder", (np.array([18.0, 22.0]), 20.0, 8.0, 0.7),
             np.array([1 - 0.7 * 0.5, 1 - 0.7 * 0.5]),
             "Half-way between the centre and the end, cos^2(pi/4) = 0.5 of the severity remains."),
        case("whole vessel", (arc, 12.5, 6.0, 0.55), 1 - _narrowing(arc, 12.5, 3.0, 0.55),
             "Work on the whole (N,) array at once; use np.where for inside/outside."),
    ]
    checked = on_copies(fn, ("arc_mm", "center_mm", "length_mm", "severity"))
    return run_cases("stenosis_profile", checked, cases)
