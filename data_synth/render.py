"""Turn a phantom into subjects: a heart scan at about 0.9 mm, or a coronary patch at about 0.35 mm.

Chapter "Synthetic CCTA". World mm, RAS+. The scan's pose (rotation, axis flips), spacing, blur,
noise and the landmark jitter are drawn from the subject's own generator, so one integer seed
gives the same bytes every time. Masks are the exact inside tests of the phantom's implicit
shapes at the voxel centres; the image has partial volume, blur and noise on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_synth import ct, shapes
from data_synth.coronary import Vessel
from data_synth.phantom import AIR_HU, Phantom, calcium_shape
from data_synth.shapes import Difference, Ellipsoid, Intersection, Offset, Union
from wof_teach import io

HEART_MARGIN_MM = 12.0                 # field of view beyond the sac on every side
PATCH_MARGIN_MM = 6.0
PATCH_MIN_WIDTH_MM = 18.0
PATCH_LENGTH_MM = (45.0, 60.0)
CENTERLINE_STEP = 5                    # every 5th dense point: 0.5 mm apart
LANDMARK_JITTER_MM = 2.0               # standard deviation per axis
LANDMARK_JITTER_MAX_MM = 5.0
MIN_CENTERLINE_MM = 4.0
BODY_LENGTH_MM = 1.0e4                 # the body is an elliptic cylinder along z


@dataclass(frozen=True)
class ScanParams:
    """How a subject was scanned (stored in truth/phantom.json beside the anatomy)."""

    kind: str                     # "heart" or "coronary"
    spacing_mm: np.ndarray        # (3,)
    rotation: np.ndarray          # (3, 3) columns = voxel axes in the world
    flips: np.ndarray             # (3,) +-1
    fwhm_mm: float
    noise_hu: float
    noise_correlation_mm: float
    vessel: str = ""              # coronary patches: the vessel the patch follows


def draw_scan(kind: str, rng: np.random.Generator, spacing_mm: np.ndarray | None = None) -> ScanParams:
    """Pose, spacing, blur and noise of one scan. `spacing_mm` (3,) overrides the drawn spacing."""
    if kind == "heart":
        in_plane = rng.uniform(0.8, 1.0)
        spacing = np.array([in_plane, in_plane, min(in_plane * rng.uniform(1.0, 1.4), 1.25)])
        rotation = _rotation_zyx(rng.uniform(-20, 20), rng.uniform(-8, 8), rng.uniform(-8, 8))
        flip = 1.0 if rng.random() < 0.5 else -1.0
        flips = np.array([flip, flip, 1.0])
    elif kind == "coronary":
        in_plane = rng.uniform(0.3, 0.4)
        spacing = np.array([in_plane, in_plane, in_plane * rng.uniform(1.0, 1.25)])
        rotation = np.eye(3)                       # replaced by the vessel's own axes
        flips = np.array([1.0, 1.0, 1.0])
    else:
        raise ValueError(f"kind {kind!r}: expected 'heart' or 'coronary'")
    if spacing_mm is not None:
        spacing = np.asarray(spacing_mm, dtype=np.float64).reshape(3)
        if np.any(spacing <= 0):
            raise ValueError(f"spacing_mm must be positive, got {spacing}")
    return ScanParams(kind, spacing, rotation, flips, fwhm_mm=rng.uniform(0.6, 1.0),
                      noise_hu=rng.uniform(15.0, 40.0), noise_correlation_mm=rng.uniform(0.4, 0.8))


def _rotation_zyx(z_deg: float, y_deg: float, x_deg: float) -> np.ndarray:
    def rot(axis: int, deg: float) -> np.ndarray:
        c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
        i, j = [k for k in range(3) if k != axis]
        m = np.eye(3)
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m
    return rot(2, z_deg) @ rot(1, y_deg) @ rot(0, x_deg)


def tissue_layers(ph: Phantom) -> list[ct.Layer]:
    """Every tissue of the phantom, in painting order (later layers cover earlier ones)."""
    h, t, th = ph.build_heart(), ph.tissues, ph.thorax
    sac = ph.sac()
    heart_box = ph.sac_bounds_mm(margin_mm=4.0)
    body = Ellipsoid(th.body_center_mm, np.eye(3), np.array([*th.body_semi_axes_mm, BODY_LENGTH_MM]))
    inner = Offset(body, -th.chest_wall_mm)
    mediastinum = Ellipsoid(th.mediastinum_center_mm, th.mediastinum_rotation, th.mediastinum_semi_axes_mm)
    lungs = Intersection((Union(tuple(Ellipsoid(c, np.eye(3), a) for c, a in
                                      zip(th.lung_centers_mm, th.lung_semi_axes_mm))),
                          inner, Difference(inner, mediastinum)))
    wall = ph.heart.vessel_wall_mm
    layers = [
        ct.Layer("body", body, t.fat, rings=((-0.4 * th.chest_wall_mm, t.muscle), (-th.chest_wall_mm, t.fat))),
        ct.Layer("lungs", lungs, t.lung),
        ct.Layer("sac", sac, t.fat, heart_box, rings=((ph.heart.pericardium_mm, t.pericardium),)),
        ct.Layer("aorta", h.aorta_blood, t.lv_blood, rings=((wall, t.muscle),)),
        ct.Layer("pulmonary", h.pulmonary_blood, t.rv_blood, rings=((wall, t.muscle),)),
        ct.Layer("la", h.la_blood, t.lv_blood, rings=((ph.heart.atrial_wall_mm, t.myocardium),)),
        ct.Layer("ra", h.ra_blood, t.rv_blood, rings=((ph.heart.atrial_wall_mm, t.myocardium),)),
        ct.Layer("rv_wall", h.rv_outer, t.myocardium),
        ct.Layer("rv", h.rv_cavity, t.rv_blood),
        ct.Layer("lv_outer", h.lv_outer, t.myocardium),
        ct.Layer("lv_cavity", h.lv_cavity, t.lv_blood),
    ]
    for v in ph.vessels:
        box = _tube_box(v)
        layers.append(ct.Layer(f"wall:{v.name}", v.outer(), t.vessel_wall, box))
        for k, st in enumerate(s for s in ph.stenoses if s.vessel == v.name):
            i = int(np.argmin(np.abs(v.arc_mm - st.center_mm)))
            around = Ellipsoid(v.points_mm[i], np.eye(3), np.full(3, st.length_mm / 2 + 1.0))
            layers.append(ct.Layer(f"plaque:{v.name}:{k}", Intersection((v.plaque(), around)), st.plaque_hu, box))
        layers.append(ct.Layer(f"lumen:{v.name}", v.lumen(), t.lv_blood, box))
    lumen = Union(tuple(v.lumen() for v in ph.vessels))
    for k, spot in enumerate(ph.calcium):
        sphere = calcium_shape(spot)
        box = (spot.center_mm - spot.radius_mm - 1.0, spot.center_mm + spot.radius_mm + 1.0)
        layers.append(ct.Layer(f"calcium:{k}", Difference(sphere, lumen), spot.hu, box))
    return layers


def _tube_box(v: Vessel, margin_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    pad = float(v.healthy_radii_mm.max()) + margin_mm
    return v.points_mm.min(axis=0) - pad, v.points_mm.max(axis=0) + pad


def heart_grid(ph: Phantom, scan: ScanParams, rng: np.random.Generator) -> ct.Grid:
    """A field of view around the whole sac, in the scan's rotated frame."""
    surface = ph.sac_surface_mm() @ scan.rotation                                # (n, 3) scan frame
    lo, hi = surface.min(axis=0) - HEART_MARGIN_MM, surface.max(axis=0) + HEART_MARGIN_MM
    center = scan.rotation @ (0.5 * (lo + hi)) + rng.normal(0.0, 3.0, 3)
    return ct.make_grid(center, hi - lo, scan.spacing_mm, scan.rotation, scan.flips)


def patch_grid(points_mm: np.ndarray, scan: ScanParams) -> tuple[ct.Grid, np.ndarray]:
    """A box along the vessel segment's principal axes. Returns the grid and its rotation."""
    center = points_mm.mean(axis=0)
    _, _, vt = np.linalg.svd(points_mm - center, full_matrices=False)
    rotation = vt.T                                                               # columns: principal axes
    if np.linalg.det(rotation) < 0:
        rotation[:, 2] *= -1.0
    local = (points_mm - center) @ rotation
    lo, hi = local.min(axis=0) - PATCH_MARGIN_MM, local.max(axis=0) + PATCH_MARGIN_MM
    width = np.maximum(hi - lo, PATCH_MIN_WIDTH_MM)
    mid = center + rotation @ (0.5 * (lo + hi))
    return ct.make_grid(mid, width, scan.spacing_mm, rotation, scan.flips), rotation


def render(ph: Phantom, grid: ct.Grid, scan: ScanParams, rng: np.random.Generator,
           structures: tuple[str, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The CT image (int16 HU) and the exact masks of `structures` on `grid`."""
    layers = tissue_layers(ph)
    keep = frozenset({"sac", "lv_outer", "lv_cavity"} | {f"lumen:{v.name}" for v in ph.vessels})
    clean, painted = ct.paint(grid, layers, AIR_HU, keep=keep)
    image = ct.blur(clean, grid.spacing_mm, scan.fwhm_mm)
    image += ct.correlated_noise(grid.shape, grid.spacing_mm, scan.noise_hu, scan.noise_correlation_mm, rng)
    lumen = np.any([painted[f"lumen:{v.name}"] for v in ph.vessels], axis=0)
    # Lumen is painted last, so where a coronary's lead brushes the myocardium the lumen wins.
    exact = {
        "pericardium": painted["sac"],
        "lv_cavity": painted["lv_cavity"],
        "lv_myocardium": painted["lv_outer"] & ~painted["lv_cavity"] & ~lumen,
        "lumen": lumen,
    }
    return ct.to_hu_int16(image), {name: exact[name] for name in structures if exact[name].any()}


def draw_landmarks(ph: Phantom, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The seeds a person would click: the sac and LV centres, each off by a few mm.

    The offset is Gaussian (LANDMARK_JITTER_MM per axis) and at most LANDMARK_JITTER_MAX_MM long.
    """
    return {"pericardium_center": ph.sac_center_mm + _jitter(rng),
            "lv_center": ph.heart.lv_center_mm + _jitter(rng)}


def _jitter(rng: np.random.Generator) -> np.ndarray:
    offset = rng.normal(0.0, LANDMARK_JITTER_MM, 3)
    norm = np.linalg.norm(offset)
    return offset * min(1.0, LANDMARK_JITTER_MAX_MM / max(norm, 1e-12))


def _clip_centerlines(vessels: tuple[Vessel, ...], grid: ct.Grid) -> tuple[io.Centerline, ...]:
    """Each vessel's longest run of points inside the grid, 0.5 mm apart, with lumen radii."""
    out = []
    for v in vessels:
        pts, radii = v.points_mm[::CENTERLINE_STEP], v.lumen_radii_mm[::CENTERLINE_STEP]
        ijk = io.world_to_voxel(grid.affine, pts)
        inside = np.all((ijk >= 0) & (ijk <= np.array(grid.shape) - 1), axis=1)
        best, start = (0, 0), None
        for i, flag in enumerate(np.append(inside, False)):
            if flag and start is None:
                start = i
            elif not flag and start is not None:
                best = max(best, (start, i), key=lambda r: r[1] - r[0])
                start = None
        a, b = best
        if (b - a) * CENTERLINE_STEP * 0.1 >= MIN_CENTERLINE_MM:
            out.append(io.Centerline(v.name, pts[a:b].copy(), radii[a:b].copy()))
    return tuple(out)


def heart_subject(ph: Phantom, rng: np.random.Generator,
                  spacing_mm: np.ndarray | None = None) -> tuple[io.Subject, ScanParams]:
    """A whole-heart scan with all four masks, both landmarks and every centerline."""
    scan = draw_scan("heart", rng, spacing_mm)
    grid = heart_grid(ph, scan, rng)
    image, masks = render(ph, grid, scan, rng, ("pericardium", "lv_cavity", "lv_myocardium", "lumen"))
    landmarks = draw_landmarks(ph, rng)
    subject = io.Subject(image.astype(np.float32), grid.affine, masks, landmarks,
                         _clip_centerlines(ph.vessels, grid))
    return subject, scan


def coronary_subject(ph: Phantom, rng: np.random.Generator,
                     spacing_mm: np.ndarray | None = None) -> tuple[io.Subject, ScanParams]:
    """A high-resolution patch along the first 45-60 mm of one of LAD, LCx or RCA."""
    scan = draw_scan("coronary", rng, spacing_mm)
    vessel = ph.vessel(("LAD", "LCx", "RCA")[int(rng.integers(0, 3))])
    length = rng.uniform(*PATCH_LENGTH_MM)
    segment = vessel.points_mm[vessel.arc_mm <= length]
    grid, rotation = patch_grid(segment, scan)
    scan = ScanParams(scan.kind, scan.spacing_mm, rotation, scan.flips, scan.fwhm_mm, scan.noise_hu,
                      scan.noise_correlation_mm, vessel.name)
    image, masks = render(ph, grid, scan, rng, ("lumen",))
    subject = io.Subject(image.astype(np.float32), grid.affine, masks, {}, _clip_centerlines(ph.vessels, grid))
    return subject, scan


def exact_mask(ph: Phantom, structure: str, grid: ct.Grid) -> np.ndarray:
    """(I, J, K) bool: the phantom's exact inside test for `structure` at every voxel centre."""
    lo, hi = np.zeros(3, dtype=int), np.array(grid.shape)
    return ph.inside(structure, grid.centers_mm(lo, hi)).reshape(grid.shape)
