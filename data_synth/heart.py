"""The heart of a phantom: chambers, great vessels and the pericardial sac as implicit shapes.

Chapter "Synthetic CCTA". World mm, RAS+ (x to the patient's left is negative: +x right,
+y anterior, +z superior). Every size is drawn from one `numpy.random.Generator`, within the
ranges of the literature cited on each parameter, so one integer seed fixes the anatomy.

The left ventricle is built in its own frame: e1 runs along the long axis from base to apex,
e2 points across the septum towards the right ventricle, e3 = e1 x e2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_synth import shapes
from data_synth.shapes import Capsule, Difference, Ellipsoid, HalfSpace, Intersection, Offset, StarShape

# Typical LV long axis in RAS+: towards the patient's left, anterior and inferior.
LV_AXIS_RAS = np.array([-0.55, 0.55, -0.6])
SEPTUM_HINT_RAS = np.array([0.7, 0.55, 0.2])      # the RV lies right-anterior of the LV
AORTA_UP_RAS = np.array([0.25, 0.05, 1.0])
PULMONARY_UP_RAS = np.array([-0.3, -0.35, 1.0])
SAC_DEGREE = 6                                     # monomial degree of the sac's radius function
SAC_FIT_DIRECTIONS = 2000
SAC_RIDGE = 1e-4
SAC_ENVELOPE_ITERATIONS = 30
SAC_MIN_FAT_MM = 1.5
GREAT_VESSEL_INSIDE_SAC_MM = 10.0                  # aorta/pulmonary trunk inside the sac before they leave it


@dataclass(frozen=True)
class HeartParams:
    """Every drawn number that fixes a heart (world mm, RAS+)."""

    lv_center_mm: np.ndarray        # (3,) centre of the LV cavity ellipsoid
    lv_frame: np.ndarray            # (3, 3) columns e1 (base -> apex), e2 (towards RV), e3
    lv_cavity_length_mm: float      # base plane to apex, 70-90 mm (Lang et al., JASE 2015)
    lv_cavity_diameter_mm: float    # widest short axis, 40-55 mm (Lang et al. 2015; HUNT 2016)
    base_fraction: float            # base plane at -base_fraction * semi-long axis from the centre
    myo_thickness_mm: float         # LV wall, 8-12 mm (Lang et al. 2015: 6-10 mm, diseased thicker)
    apex_thinning: float            # apical wall = thinning * wall, 0.6-0.85
    rv_scale: float                 # RV size relative to the LV, 0.9-1.15
    rv_wall_mm: float               # RV free wall 3-5 mm
    atrium_radius_mm: float         # LA/RA semi-axes scale, 18-24 mm
    atrial_wall_mm: float           # 1.5-2.5 mm
    aorta_radius_mm: float          # ascending aorta 13-17 mm
    pulmonary_radius_mm: float      # pulmonary trunk 11-14 mm
    vessel_wall_mm: float           # aortic / pulmonary wall 1.5-2.5 mm
    fat_margin_mm: float            # fat target per ray, 2-5 mm: median fat 4-8 mm, grooves thicker
                                    # (epicardial fat 4-10 mm, Eroglu et al. 2009)
    pericardium_mm: float           # pericardium line, 1.8 +- 0.5 mm (Delille et al. 1999)


def draw_heart_params(rng: np.random.Generator, center_mm: np.ndarray | None = None) -> HeartParams:
    """Draw a heart. `center_mm` (3,) places the LV centre; default the origin plus jitter."""
    center = np.zeros(3) if center_mm is None else np.asarray(center_mm, dtype=np.float64)
    axis = LV_AXIS_RAS / np.linalg.norm(LV_AXIS_RAS) + rng.normal(0.0, 0.12, 3)
    frame = shapes.rotation_from_axis(axis)
    e1 = frame[:, 0]
    hint = SEPTUM_HINT_RAS - (SEPTUM_HINT_RAS @ e1) * e1
    e2 = hint / np.linalg.norm(hint)
    roll = rng.uniform(-0.2, 0.2)
    e3 = np.cross(e1, e2)
    e2, e3 = np.cos(roll) * e2 + np.sin(roll) * e3, -np.sin(roll) * e2 + np.cos(roll) * e3
    return HeartParams(
        lv_center_mm=center + rng.normal(0.0, 3.0, 3),
        lv_frame=np.stack([e1, e2, e3], axis=1),
        lv_cavity_length_mm=rng.uniform(70.0, 90.0),
        lv_cavity_diameter_mm=rng.uniform(40.0, 55.0),
        base_fraction=rng.uniform(0.55, 0.7),
        myo_thickness_mm=rng.uniform(8.0, 12.0),
        apex_thinning=rng.uniform(0.6, 0.85),
        rv_scale=rng.uniform(0.9, 1.15),
        rv_wall_mm=rng.uniform(3.0, 5.0),
        atrium_radius_mm=rng.uniform(18.0, 24.0),
        atrial_wall_mm=rng.uniform(1.5, 2.5),
        aorta_radius_mm=rng.uniform(13.0, 17.0),
        pulmonary_radius_mm=rng.uniform(11.0, 14.0),
        vessel_wall_mm=rng.uniform(1.5, 2.5),
        fat_margin_mm=rng.uniform(2.0, 5.0),
        pericardium_mm=float(np.clip(rng.normal(1.8, 0.5), 1.0, 2.8)),
    )


@dataclass(frozen=True)
class Heart:
    """The heart's shapes, each an implicit function of world mm (see data_synth.shapes)."""

    params: HeartParams
    lv_cavity: shapes.Shape
    lv_outer: shapes.Shape          # epicardial surface of the LV (cavity + myocardium)
    base_plane: HalfSpace           # the mitral/aortic valve plane; the ventricles lie on its apex side
    rv_cavity: shapes.Shape
    rv_outer: shapes.Shape
    la_blood: shapes.Shape
    la_outer: shapes.Shape
    ra_blood: shapes.Shape
    ra_outer: shapes.Shape
    aorta_blood: shapes.Shape
    aorta_outer: shapes.Shape
    pulmonary_blood: shapes.Shape
    pulmonary_outer: shapes.Shape
    rv_ellipsoid: Ellipsoid         # the RV's blood ellipsoid before the LV is cut out of it
    aortic_root_mm: np.ndarray      # (3,) centre of the aortic valve, where the coronaries start
    aorta_up: np.ndarray            # (3,) unit direction of the ascending aorta
    pulmonary_root_mm: np.ndarray
    pulmonary_up: np.ndarray

    @property
    def lv_semi_long_mm(self) -> float:
        p = self.params
        return p.lv_cavity_length_mm / (1.0 + p.base_fraction)

    def solids(self) -> tuple[shapes.Shape, ...]:
        """Every solid part (walls included): coronaries stay outside them."""
        return (self.lv_outer, self.rv_outer, self.la_outer, self.ra_outer,
                self.aorta_outer, self.pulmonary_outer)

    def intrapericardial_solids(self) -> tuple[shapes.Shape, ...]:
        """The parts the sac encloses: the great vessels only up to where they leave the sac."""
        ao_cut = HalfSpace(self.aortic_root_mm + GREAT_VESSEL_INSIDE_SAC_MM * self.aorta_up, self.aorta_up)
        pa_cut = HalfSpace(self.pulmonary_root_mm + GREAT_VESSEL_INSIDE_SAC_MM * self.pulmonary_up,
                           self.pulmonary_up)
        return (self.lv_outer, self.rv_outer, self.la_outer, self.ra_outer,
                Intersection((self.aorta_outer, ao_cut)), Intersection((self.pulmonary_outer, pa_cut)))


def build_heart(p: HeartParams) -> Heart:
    """Chambers and great vessels from the drawn numbers."""
    e1, e2, e3 = p.lv_frame.T
    o = p.lv_center_mm
    a = p.lv_cavity_length_mm / (1.0 + p.base_fraction)      # semi-long axis of the cavity ellipsoid
    b = p.lv_cavity_diameter_mm / 2.0
    w = p.myo_thickness_mm
    base_point = o - p.base_fraction * a * e1
    base_plane = HalfSpace(base_point, -e1)                  # inside = apex side of the valve plane

    lv_cavity = Intersection((Ellipsoid(o, p.lv_frame, np.array([a, b, b])), base_plane))
    lv_outer = Intersection((Ellipsoid(o, p.lv_frame, np.array([a + p.apex_thinning * w, b + w, b + w])),
                             base_plane))

    # RV: an ellipsoid wrapped around the septal side, minus the LV: a crescent in short-axis cuts.
    rv_center = o + (0.75 * b + w) * e2 - 0.15 * a * e1 + 0.1 * b * e3
    rv_axes = p.rv_scale * np.array([0.85 * a, 0.95 * b + 4.0, 1.35 * b])
    rv_base = HalfSpace(base_point - 4.0 * e1, -e1)
    rv_ellipsoid = Ellipsoid(rv_center, p.lv_frame, rv_axes)
    rv_cavity = Difference(Intersection((rv_ellipsoid, rv_base)), Offset(lv_outer, 0.0))
    rv_outer = Difference(Intersection((Offset(rv_ellipsoid, p.rv_wall_mm), rv_base)), lv_outer)

    # Atria sit beyond the valve plane: the LA behind the LV, the RA to the right of it.
    r_at = p.atrium_radius_mm
    la_center = base_point - (0.55 * r_at) * e1 - 0.25 * b * e2 - 0.3 * b * e3
    ra_center = base_point - (0.55 * r_at) * e1 + (1.1 * b + 18.0) * e2 - 0.1 * b * e3
    la_blood = Ellipsoid(la_center, p.lv_frame, np.array([0.8, 1.1, 0.9]) * r_at)
    ra_blood = Ellipsoid(ra_center, p.lv_frame, np.array([0.8, 0.9, 1.05]) * r_at)
    la_outer = Offset(la_blood, p.atrial_wall_mm)
    ra_outer = Offset(ra_blood, p.atrial_wall_mm)

    # Great vessels: capsules from their valves upwards; they leave the sac superiorly.
    aortic_root = base_point + 0.35 * b * e2 + 0.45 * b * e3 + 2.0 * e1
    up_ao = AORTA_UP_RAS / np.linalg.norm(AORTA_UP_RAS)
    aorta_blood = Capsule(aortic_root, aortic_root + 90.0 * up_ao, p.aorta_radius_mm)
    aorta_outer = Capsule(aortic_root, aortic_root + 90.0 * up_ao, p.aorta_radius_mm + p.vessel_wall_mm)
    pulmonary_root = rv_center - 0.6 * a * e1 + 0.9 * b * e3
    up_pa = PULMONARY_UP_RAS / np.linalg.norm(PULMONARY_UP_RAS)
    pulmonary_blood = Capsule(pulmonary_root, pulmonary_root + 70.0 * up_pa, p.pulmonary_radius_mm)
    pulmonary_outer = Capsule(pulmonary_root, pulmonary_root + 70.0 * up_pa,
                              p.pulmonary_radius_mm + p.vessel_wall_mm)
    return Heart(p, lv_cavity, lv_outer, base_plane, rv_cavity, rv_outer, la_blood, la_outer,
                 ra_blood, ra_outer, aorta_blood, aorta_outer, pulmonary_blood, pulmonary_outer,
                 rv_ellipsoid, aortic_root, up_ao, pulmonary_root, up_pa)


def fit_sac(solids: tuple[shapes.Shape, ...], center_mm: np.ndarray, margin_mm: float) -> StarShape:
    """The pericardial sac: a smooth star shape around `center_mm` that holds every solid.

    Along each of SAC_FIT_DIRECTIONS rays the farthest solid point (the extent) is found. The
    sac's radius function (monomials up to SAC_DEGREE, ridge least squares) is fitted to the
    extent plus `margin_mm`; wherever the fit comes closer than SAC_MIN_FAT_MM to the heart, that
    ray's target is raised and the fit repeated, so the sac hugs the heart from outside. The fat
    is thickest where the sac bridges a groove between chambers.

    Args:
        solids: shapes the sac must enclose.
        center_mm: (3,) the sac's star centre.
        margin_mm: wanted fat beyond the heart surface along each ray.
    """
    directions = _fibonacci_sphere(SAC_FIT_DIRECTIONS)                       # (R, 3)
    t_mm = np.arange(2.0, 120.0, 0.5)                                         # (S,)
    pts = center_mm + t_mm[None, :, None] * directions[:, None]              # (R, S, 3)
    flat = pts.reshape(-1, 3)
    solid = np.min([s.sdf(flat) for s in solids], axis=0) < 0.0              # (R*S,)
    solid = solid.reshape(len(directions), len(t_mm))
    if not solid.any(axis=1).all():
        raise ValueError("sac centre is outside the heart along some rays; cannot fit a sac")
    extent_mm = t_mm[len(t_mm) - 1 - np.argmax(solid[:, ::-1], axis=1)]      # (R,) farthest solid point
    basis = shapes.monomials(directions, SAC_DEGREE)                          # (R, K)
    lhs = basis.T @ basis + SAC_RIDGE * len(directions) * np.eye(basis.shape[1])
    target = extent_mm + margin_mm
    for _ in range(SAC_ENVELOPE_ITERATIONS):
        coeffs = np.linalg.solve(lhs, basis.T @ target)
        target = target + np.maximum(extent_mm + SAC_MIN_FAT_MM - basis @ coeffs, 0.0)
    coeffs = np.linalg.solve(lhs, basis.T @ target)
    shortfall = np.max(extent_mm + SAC_MIN_FAT_MM - basis @ coeffs)
    if shortfall > 0.0:
        coeffs[0] += shortfall                                               # monomial 0 is the constant
    return StarShape(np.asarray(center_mm, dtype=np.float64), coeffs, SAC_DEGREE)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    rho = np.sqrt(1.0 - z**2)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
