"""Turn a lean phantom into a heart scan: an oblique, anisotropic grid with a wide, off-centre view.

Chapter "Synthetic CCTA". World mm, RAS+. Where data_synth.render scans at about 0.9 mm with a
12 mm margin, tilts the grid a little and keeps the axis order, this style reconstructs thin
in-plane voxels and thick slices (0.5-0.7 mm in-plane, slices 1.6-2.2 times that, before the voxel budget),
tilts the grid 10-45 degrees about a random axis, permutes and flips the voxel axes, and places
the heart off-centre with 6-30 mm margins drawn per side. The point-spread function is wider
across slices than in-plane, the noise has a band-pass (filtered back-projection) texture, and
the landmarks are 1-5 mm off the true centres. Masks are the exact inside tests at voxel centres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from data_synth import ct, shapes
from data_synth.convex import EllipticCylinder
from data_synth.lean_phantom import LeanPhantom, random_rotation
from data_synth.phantom import AIR_HU
from data_synth.shapes import Capsule, Difference, Ellipsoid, HalfSpace, Intersection, Offset
from wof_teach import io

MAX_VOXELS = 4_200_000             # coarsen the drawn spacing until the grid fits (time and disk)
BUDGET_GROW = 1.02
TILT_DEG = (10.0, 45.0)
IN_PLANE_MM = (0.5, 0.7)
SLICE_RATIO = (1.6, 2.2)           # slice spacing / in-plane spacing
MARGIN_MM = (6.0, 30.0)            # field of view beyond the sac, drawn per side and axis
FWHM_IN_PLANE_MM = (0.9, 1.3)      # a soft reconstruction kernel
FWHM_SLICE_MM = (1.2, 2.0)         # slice sensitivity profile
NOISE_HU = (30.0, 55.0)            # thin slices, low dose
NOISE_FINE_MM = (0.25, 0.45)
NOISE_BAND = (2.0, 3.0)            # coarse / fine scale of the band-pass noise
LANDMARK_OFFSET_MM = (1.0, 5.0)
BODY_LENGTH_MM = 1.0e4
DESCENDING_AORTA_HALF_MM = 90.0
CORTEX_MM = 1.5


@dataclass(frozen=True)
class LeanScanParams:
    """How a lean-style subject was scanned (stored in truth/phantom.json beside the anatomy)."""

    kind: str                     # "heart"
    spacing_mm: np.ndarray        # (3,) per voxel axis, after the voxel budget
    rotation: np.ndarray          # (3, 3) columns = voxel axes in the world (tilted, permuted)
    flips: np.ndarray             # (3,) +-1
    fwhm_mm: np.ndarray           # (3,) point-spread FWHM per voxel axis
    noise_hu: float
    noise_fine_mm: float
    noise_coarse_mm: float
    margin_lo_mm: np.ndarray      # (3,) field of view below the sac along each voxel axis
    margin_hi_mm: np.ndarray      # (3,) and above it


def _axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by `angle_rad` about the unit `axis` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


def draw_scan(ph: LeanPhantom, rng: np.random.Generator, spacing_mm: np.ndarray | None = None) -> LeanScanParams:
    """Pose, spacing, field of view, blur and noise. `spacing_mm` (3,) overrides spacing and budget."""
    axis = rng.normal(size=3)
    tilt = _axis_angle(axis / np.linalg.norm(axis), np.deg2rad(rng.uniform(*TILT_DEG)))
    order = rng.permutation(3)                                 # voxel axis k runs along world axis order[k]
    rotation = tilt[:, order]
    flips = rng.choice(np.array([-1.0, 1.0]), size=3)
    slice_axis = int(np.argmax(order == 2))                    # the voxel axis closest to craniocaudal
    in_plane = rng.uniform(*IN_PLANE_MM)
    spacing = np.full(3, in_plane)
    spacing[slice_axis] = in_plane * rng.uniform(*SLICE_RATIO)
    fwhm = np.full(3, rng.uniform(*FWHM_IN_PLANE_MM))
    fwhm[slice_axis] = rng.uniform(*FWHM_SLICE_MM)
    margin_lo, margin_hi = rng.uniform(*MARGIN_MM, 3), rng.uniform(*MARGIN_MM, 3)
    fine = rng.uniform(*NOISE_FINE_MM)
    noise = dict(noise_hu=rng.uniform(*NOISE_HU), noise_fine_mm=fine, noise_coarse_mm=fine * rng.uniform(*NOISE_BAND))
    if spacing_mm is not None:
        spacing = np.asarray(spacing_mm, dtype=np.float64).reshape(3)
        if np.any(spacing <= 0):
            raise ValueError(f"spacing_mm must be positive, got {spacing}")
    else:
        extent = _extent_mm(ph, rotation, margin_lo, margin_hi)
        while np.prod(np.ceil(extent / spacing) + 1) > MAX_VOXELS:
            spacing = spacing * BUDGET_GROW
    return LeanScanParams("heart", spacing, rotation, flips, fwhm, **noise, margin_lo_mm=margin_lo,
                          margin_hi_mm=margin_hi)


def _sac_box(ph: LeanPhantom, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    surface = ph.sac_surface_mm() @ rotation                               # (n, 3) in the voxel-axis frame
    return surface.min(axis=0), surface.max(axis=0)


def _extent_mm(ph: LeanPhantom, rotation: np.ndarray, margin_lo: np.ndarray, margin_hi: np.ndarray) -> np.ndarray:
    lo, hi = _sac_box(ph, rotation)
    return hi - lo + margin_lo + margin_hi


def lean_grid(ph: LeanPhantom, scan: LeanScanParams) -> ct.Grid:
    """The field of view: the sac's box in the scan frame plus the drawn margins."""
    lo, hi = _sac_box(ph, scan.rotation)
    lo, hi = lo - scan.margin_lo_mm, hi + scan.margin_hi_mm
    return ct.make_grid(scan.rotation @ (0.5 * (lo + hi)), hi - lo, scan.spacing_mm, scan.rotation, scan.flips)


@dataclass(frozen=True)
class LastValue:
    """A shape that remembers its value on the last points it saw (the painter reuses one array
    of voxel centres for every layer with the same box, so the body, lungs and ventricles that
    several layers share are evaluated once per box)."""

    shape: object
    _last: dict = field(default_factory=dict, repr=False, compare=False)

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        key = (id(points_mm), points_mm.shape, points_mm[:1].tobytes(), points_mm[-1:].tobytes())
        if key not in self._last:
            self._last.clear()
            self._last[key] = self.shape.sdf(points_mm)
        return self._last[key]

    def bounds_mm(self):
        return shapes.bounds_of(self.shape)


def tissue_layers(ph: LeanPhantom) -> list[ct.Layer]:
    """Every tissue of the lean phantom, in painting order (later layers cover earlier ones)."""
    h, t, th, hp = ph.build_heart(), ph.tissues, ph.thorax, ph.heart
    lv_outer, rv_body = LastValue(h.lv_outer), LastValue(h.rv_body)
    rv_box = shapes.bounds_of(Offset(h.rv_body, hp.rv_wall_mm))           # one box for wall and blood
    sac, sp = ph.sac(), ph.sac_params
    body = LastValue(EllipticCylinder(th.body_center_mm, th.body_semi_axes_mm))
    ribs = Offset(body, -(th.subcutaneous_mm + th.muscle_mm))                # inside the chest wall
    down = th.diaphragm_normal
    liver = Intersection((HalfSpace(th.diaphragm_point_mm + th.diaphragm_mm * down, -down), ribs))
    # The sac layer repaints everything inside it and a soft-tissue film just outside, so the
    # lungs need no cut of their own around the heart: they meet the pericardium there.
    above = HalfSpace(th.diaphragm_point_mm, down)
    lungs = [Intersection((Ellipsoid(c, np.eye(3), a), ribs, above))           # one box each
             for c, a in zip(th.lung_centers_mm, th.lung_semi_axes_mm)]
    z = np.array([0.0, 0.0, DESCENDING_AORTA_HALF_MM])
    descending = Capsule(th.aorta_center_mm - z, th.aorta_center_mm + z, th.aorta_radius_mm)
    spine = EllipticCylinder(th.spine_center_mm, th.spine_semi_axes_mm)
    spine_box = (th.spine_center_mm - [*th.spine_semi_axes_mm + 2 * CORTEX_MM, BODY_LENGTH_MM],
                 th.spine_center_mm + [*th.spine_semi_axes_mm + 2 * CORTEX_MM, BODY_LENGTH_MM])
    wall = hp.vessel_wall_mm
    valve_box = _valve_box(h)
    layers = [
        ct.Layer("body", body, t.subcutaneous_fat, rings=((-th.subcutaneous_mm, t.soft_tissue),)),
        ct.Layer("liver", liver, t.liver),
        ct.Layer("right_lung", lungs[0], t.lung),
        ct.Layer("left_lung", lungs[1], t.lung),
        ct.Layer("descending_aorta", descending, t.lv_blood, rings=((wall, t.soft_tissue),)),
        ct.Layer("spine", spine, t.bone, spine_box, rings=((CORTEX_MM, t.cortical_bone),)),
        # outside in: a soft-tissue film, the pericardium line, a film of fluid, epicardial fat
        ct.Layer("sac", sac, t.fluid, None, rings=((sp.pericardium_mm + th.lung_gap_mm, t.soft_tissue),
                                                      (sp.pericardium_mm, t.pericardium), (-sp.fluid_mm, t.fat))),
        ct.Layer("aorta", h.aorta_blood, t.lv_blood, rings=((wall, t.soft_tissue),)),
        ct.Layer("pulmonary", h.pulmonary_blood, t.rv_blood, rings=((wall, t.soft_tissue),)),
        ct.Layer("la", h.la_blood, t.lv_blood, rings=((hp.atrial_wall_mm, t.myocardium),)),
        ct.Layer("ra", h.ra_blood, t.rv_blood, rings=((hp.atrial_wall_mm, t.myocardium),)),
        ct.Layer("rv_wall", Difference(Offset(rv_body, hp.rv_wall_mm), lv_outer), t.myocardium, rv_box),
        ct.Layer("rv", Difference(rv_body, lv_outer), t.rv_blood, rv_box),
        ct.Layer("lv_outer", h.lv_outer, t.myocardium),
        ct.Layer("valve_lid", h.valve_lid, t.valve, valve_box),
        ct.Layer("lv_cavity", h.lv_cavity, t.lv_blood),
    ]
    for name, plug in zip(("mitral", "aortic"), h.valve_openings):
        layers.append(ct.Layer(name, plug, t.lv_blood, valve_box))
    return layers


def _valve_box(h) -> tuple[np.ndarray, np.ndarray]:
    """A world box around the valve lid and its openings: the outer base section, 1 mm each side."""
    p = h.params
    e1, e2, e3 = p.lv_frame.T
    r2, r3 = p.outer_base_ratio * (h.lv_outer.semi_axes_mm + np.abs(h.lv_outer.shift_mm)) + 1.0
    half = np.sqrt((r2 * e2) ** 2 + (r3 * e3) ** 2) + np.abs(e1) * (0.5 * p.valve_lid_mm + 1.0)
    middle = p.base_mm - 0.5 * p.valve_lid_mm * e1
    return middle - half, middle + half


def render(ph: LeanPhantom, grid: ct.Grid, scan: LeanScanParams,
           rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The CT image (int16 HU) and the exact masks of pericardium, lv_cavity, lv_myocardium."""
    clean, painted = ct.paint(grid, tissue_layers(ph), AIR_HU, keep=frozenset({"sac", "lv_outer", "lv_cavity"}))
    image = ct.blur(clean, grid.spacing_mm, scan.fwhm_mm)
    image += ct.bandpass_noise(grid.shape, grid.spacing_mm, scan.noise_hu, scan.noise_fine_mm,
                               scan.noise_coarse_mm, rng)
    masks = {"pericardium": painted["sac"], "lv_cavity": painted["lv_cavity"],
             "lv_myocardium": painted["lv_outer"] & ~painted["lv_cavity"]}
    return ct.to_hu_int16(image), masks


def draw_landmarks(ph: LeanPhantom, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The sac and LV centres, each moved 1-5 mm (uniform) in a uniformly random direction."""
    out = {}
    for name, truth in (("pericardium_center", ph.sac_center_mm), ("lv_center", ph.heart.lv_center_mm)):
        direction = random_rotation(rng)[:, 0]
        out[name] = truth + rng.uniform(*LANDMARK_OFFSET_MM) * direction
    return out


def lean_heart_subject(ph: LeanPhantom, rng: np.random.Generator,
                       spacing_mm: np.ndarray | None = None) -> tuple[io.Subject, LeanScanParams]:
    """A whole-heart scan with the three heart masks and both landmarks (no coronaries)."""
    scan = draw_scan(ph, rng, spacing_mm)
    grid = lean_grid(ph, scan)
    image, masks = render(ph, grid, scan, rng)
    subject = io.Subject(image.astype(np.float32), grid.affine, masks, draw_landmarks(ph, rng), ())
    return subject, scan
