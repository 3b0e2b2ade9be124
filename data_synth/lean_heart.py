"""The heart of the lean phantom style: a tapered LV with valve openings, and a sac of planes.

Chapter "Synthetic CCTA". World mm, RAS+ (+x right, +y anterior, +z superior). A second anatomy,
written apart from data_synth.heart so that a method tuned on one is tested on the other:

- LV cavity and epicardium are tapered bodies (data_synth.convex.TaperedBody): an elliptic
  cross-section scaled by a concave profile, widest in the basal third, blunt or pointed at the
  apex, cut flat at the valve plane; the wall varies by region (septum thicker, apex thinner,
  base thicker); the valve plane is closed by a fibrous lid with a mitral and an aortic opening
  (painted in the image only; the masks end at the plane, as annotators close the cavity).
- The pericardial sac is a smooth polytope (data_synth.convex.SmoothPolytope): support planes of
  the heart pushed out by a fat layer that varies over the sphere, with a flat diaphragmatic face.
- The heart stands more upright (the long axis closer to craniocaudal, as in slim chests).

The LV frame: e1 runs along the long axis from base to apex, e2 across the septum towards the
right ventricle, e3 = e1 x e2. Sizes are drawn within the ranges cited on each field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_synth import shapes
from data_synth.convex import SmoothPolytope, TaperedBody
from data_synth.heart import _fibonacci_sphere
from data_synth.shapes import Capsule, Difference, Ellipsoid, HalfSpace, Intersection, Offset, Union

# A slim chest holds the heart more vertically than data_synth.heart's LV_AXIS_RAS.
LV_AXIS_RAS = np.array([-0.45, 0.45, -0.77])
SEPTUM_HINT_RAS = np.array([0.75, 0.45, 0.1])
AORTA_UP_RAS = np.array([0.2, 0.15, 1.0])
PULMONARY_UP_RAS = np.array([-0.35, -0.25, 1.0])
LV_CENTER_FRACTION = 0.42          # the LV landmark's truth sits this far from base to apex
VALVE_RIM_MM = 1.0                 # tissue between an opening and the base section's edge
GREAT_VESSEL_INSIDE_SAC_MM = 12.0
SAC_PLANES = 48                    # support planes around the heart (plus the diaphragm's)
SAC_RAYS = 2500
SAC_MAX_MM = 140.0
SAC_STEP_MM = 1.0
SAC_BISECTIONS = 30
SAC_ENVELOPE_ITERATIONS = 12
DIAPHRAGM_CONE_COS = np.cos(np.deg2rad(50.0))   # planes this close to the diaphragm's give way to it


@dataclass(frozen=True)
class LeanHeartParams:
    """Every drawn number that fixes a lean-style heart (world mm, RAS+)."""

    lv_center_mm: np.ndarray     # (3,) the LV landmark's truth, on the long axis
    lv_frame: np.ndarray         # (3, 3) columns e1 (base -> apex), e2 (towards RV), e3
    lv_diameter_mm: float        # widest cavity diameter along e2, N(48, 3.5) in [38, 58]
                                 # (Lang et al., JASE 2015: 42-58 men, 38-52 women)
    lv_axis_ratio: float         # cavity length / diameter, N(1.55, 0.08) in [1.4, 1.75], tied to the
                                 # diameter (the fatty style draws length and diameter apart)
    lv_ellipticity: float        # cross-section e3 / e2 semi-axis, 0.85-1.0
    widest_fraction: float       # widest section this far from the base, 0.2-0.4 of the length
    base_ratio: float            # cavity section at the valve plane / widest, 0.78-0.9
    tip_exponent: float          # apex superellipse exponent, 1.6 (pointed) - 2.6 (blunt)
    wall_mm: float               # mid-ventricular wall, 6-10 mm (Lang et al. 2015)
    septal_shift_mm: float       # septum this much thicker, lateral wall this much thinner, 0-2
    outer_base_ratio: float      # epicardial section at the valve plane / widest (> base_ratio)
    apex_wall_mm: float          # wall at the apex, 0.45-0.7 of wall_mm
    valve_lid_mm: float          # fibrous valve plane, 1.5-3 mm
    valve_angle_rad: float       # direction mitral -> aortic opening in the base plane, about e2 + e3
    mitral_radius_mm: float      # 10-13 mm, at most 0.58 of the base section
    aortic_radius_mm: float      # 8.5-11 mm (annulus 20-26 mm), at most 0.4 of the base section
    rv_scale: float              # RV section relative to the LV, 0.95-1.2
    rv_length_fraction: float    # RV length / LV length, 0.7-0.85 (the RV stops short of the apex)
    rv_wall_mm: float            # 2.5-4.5 mm
    la_radius_mm: float          # 20-25 mm: 26-52 ml (LA 30-60 ml at end-diastole)
    ra_radius_mm: float          # 20-25 mm
    atrial_wall_mm: float        # 1.5-2.5 mm
    aorta_radius_mm: float       # ascending aorta 12-16 mm
    sinus_ratio: float           # sinus of Valsalva / aortic radius, 1.2-1.4
    pulmonary_radius_mm: float   # 11-14 mm
    vessel_wall_mm: float        # 1.5-2.5 mm

    @property
    def lv_length_mm(self) -> float:
        return self.lv_axis_ratio * self.lv_diameter_mm

    @property
    def base_mm(self) -> np.ndarray:
        """(3,) centre of the valve plane section."""
        return self.lv_center_mm - LV_CENTER_FRACTION * self.lv_length_mm * self.lv_frame[:, 0]


def draw_lean_heart_params(rng: np.random.Generator) -> LeanHeartParams:
    """Draw a lean-style heart around the origin (the LV centre within a few mm of it)."""
    axis = LV_AXIS_RAS / np.linalg.norm(LV_AXIS_RAS) + rng.normal(0.0, 0.1, 3)
    e1 = axis / np.linalg.norm(axis)
    hint = SEPTUM_HINT_RAS - (SEPTUM_HINT_RAS @ e1) * e1
    e2 = hint / np.linalg.norm(hint)
    roll = rng.uniform(-0.3, 0.3)
    e3 = np.cross(e1, e2)
    e2, e3 = np.cos(roll) * e2 + np.sin(roll) * e3, -np.sin(roll) * e2 + np.cos(roll) * e3
    base_ratio = rng.uniform(0.78, 0.9)
    wall = rng.uniform(6.0, 10.0)
    return LeanHeartParams(
        lv_center_mm=rng.uniform(-4.0, 4.0, 3),
        lv_frame=np.stack([e1, e2, e3], axis=1),
        lv_diameter_mm=float(np.clip(rng.normal(48.0, 3.5), 38.0, 58.0)),
        lv_axis_ratio=float(np.clip(rng.normal(1.55, 0.08), 1.4, 1.75)),
        lv_ellipticity=rng.uniform(0.85, 1.0),
        widest_fraction=rng.uniform(0.2, 0.4),
        base_ratio=base_ratio,
        tip_exponent=rng.uniform(1.6, 2.6),
        wall_mm=wall,
        septal_shift_mm=rng.uniform(0.0, 2.0),
        outer_base_ratio=base_ratio + (1.0 - base_ratio) * rng.uniform(0.3, 0.7),
        apex_wall_mm=wall * rng.uniform(0.45, 0.7),
        valve_lid_mm=rng.uniform(1.5, 3.0),
        valve_angle_rad=np.pi / 4 + rng.uniform(-0.4, 0.4),
        mitral_radius_mm=rng.uniform(10.0, 13.0),
        aortic_radius_mm=rng.uniform(8.5, 11.0),
        rv_scale=rng.uniform(0.95, 1.2),
        rv_length_fraction=rng.uniform(0.7, 0.85),
        rv_wall_mm=rng.uniform(2.5, 4.5),
        la_radius_mm=rng.uniform(20.0, 25.0),
        ra_radius_mm=rng.uniform(20.0, 25.0),
        atrial_wall_mm=rng.uniform(1.5, 2.5),
        aorta_radius_mm=rng.uniform(12.0, 16.0),
        sinus_ratio=rng.uniform(1.2, 1.4),
        pulmonary_radius_mm=rng.uniform(11.0, 14.0),
        vessel_wall_mm=rng.uniform(1.5, 2.5),
    )


@dataclass(frozen=True)
class LeanHeart:
    """The lean heart's shapes, each an implicit function of world mm."""

    params: LeanHeartParams
    lv_cavity: TaperedBody
    lv_outer: TaperedBody          # epicardium: cavity + myocardium, cut at the same valve plane
    base_plane: HalfSpace          # the valve plane; the ventricle lies on its apex side
    valve_lid: shapes.Shape        # fibrous plate on the atrial side, minus the two openings
    valve_openings: tuple          # (mitral, aortic) blood plugs through the lid
    rv_body: TaperedBody           # the RV's blood body before the LV is cut out of it
    rv_cavity: shapes.Shape
    rv_outer: shapes.Shape
    la_blood: Ellipsoid
    ra_blood: Ellipsoid
    aorta_blood: shapes.Shape      # sinus of Valsalva + ascending aorta
    pulmonary_blood: Capsule
    aortic_root_mm: np.ndarray     # (3,) centre of the aortic opening
    aorta_up: np.ndarray           # (3,) unit
    pulmonary_root_mm: np.ndarray
    pulmonary_up: np.ndarray

    def intrapericardial_solids(self) -> tuple[shapes.Shape, ...]:
        """What the sac encloses: chambers with walls, the great vessels only near their roots."""
        p = self.params
        wall = p.vessel_wall_mm
        ao_cut = HalfSpace(self.aortic_root_mm + GREAT_VESSEL_INSIDE_SAC_MM * self.aorta_up, self.aorta_up)
        pa_cut = HalfSpace(self.pulmonary_root_mm + GREAT_VESSEL_INSIDE_SAC_MM * self.pulmonary_up,
                           self.pulmonary_up)
        return (self.lv_outer, self.rv_outer, Offset(self.la_blood, p.atrial_wall_mm),
                Offset(self.ra_blood, p.atrial_wall_mm), self.valve_lid,
                Intersection((Offset(self.aorta_blood, wall), ao_cut)),
                Intersection((Offset(self.pulmonary_blood, wall), pa_cut)))


def valve_openings_mm(p: LeanHeartParams) -> tuple[np.ndarray, float, np.ndarray, float]:
    """Centres (3,) and radii of the mitral and aortic openings in the valve plane.

    Both discs lie inside the circle inscribed in the cavity's base section, VALVE_RIM_MM from
    its edge, on opposite sides of its centre along valve_angle_rad.
    """
    _, e2, e3 = p.lv_frame.T
    inscribed = p.base_ratio * 0.5 * p.lv_diameter_mm * min(1.0, p.lv_ellipticity)
    r_mv = min(p.mitral_radius_mm, 0.58 * inscribed)
    r_av = min(p.aortic_radius_mm, 0.4 * inscribed)
    u = np.cos(p.valve_angle_rad) * e2 + np.sin(p.valve_angle_rad) * e3
    base = p.base_mm
    mitral = base - (inscribed - VALVE_RIM_MM - r_mv) * u
    aortic = base + (inscribed - VALVE_RIM_MM - r_av) * u
    return mitral, r_mv, aortic, r_av


def build_lean_heart(p: LeanHeartParams) -> LeanHeart:
    """Chambers, valve plane and great vessels from the drawn numbers."""
    e1, e2, e3 = p.lv_frame.T
    length = p.lv_length_mm
    a2 = 0.5 * p.lv_diameter_mm
    a3 = p.lv_ellipticity * a2
    base = p.base_mm
    cavity = TaperedBody(base, p.lv_frame, length, np.array([a2, a3]), np.zeros(2),
                         p.widest_fraction, p.base_ratio, p.tip_exponent)
    outer_length = length + p.apex_wall_mm
    # Same widest section position as the cavity; shifted towards the septum (+e2).
    outer = TaperedBody(base, p.lv_frame, outer_length, np.array([a2 + p.wall_mm, a3 + p.wall_mm]),
                        np.array([p.septal_shift_mm, 0.0]), p.widest_fraction * length / outer_length,
                        p.outer_base_ratio, p.tip_exponent)
    base_plane = HalfSpace(base, -e1)

    mitral, r_mv, aortic, r_av = valve_openings_mm(p)
    lid_slab = (HalfSpace(base, e1), HalfSpace(base - p.valve_lid_mm * e1, -e1))
    rim = Ellipsoid(base, p.lv_frame, np.array([1.0e3, p.outer_base_ratio * (a2 + p.wall_mm),
                                                p.outer_base_ratio * (a3 + p.wall_mm)]))
    holes = tuple(Capsule(c - 40.0 * e1, c + 40.0 * e1, r) for c, r in ((mitral, r_mv), (aortic, r_av)))
    valve_lid = Difference(Intersection((*lid_slab, rim)), Union(holes))
    plug_slab = (HalfSpace(base + 0.5 * e1, e1), HalfSpace(base - (p.valve_lid_mm + 0.5) * e1, -e1))
    openings = tuple(Intersection((hole, *plug_slab)) for hole in holes)

    # RV: a shorter, pointed tapered body on the septal side, minus the LV: a crescent.
    rv_base = base + (0.8 * a2 + p.wall_mm) * e2 + 0.1 * a3 * e3 - 3.0 * e1
    rv_body = TaperedBody(rv_base, p.lv_frame, p.rv_length_fraction * length,
                          p.rv_scale * np.array([0.95 * a2 + 4.0, 1.35 * a3]), np.zeros(2),
                          0.35, 0.85, 1.5)
    rv_cavity = Difference(rv_body, outer)
    rv_outer = Difference(Offset(rv_body, p.rv_wall_mm), outer)

    # Atria beyond the valve plane: the LA over the mitral opening, the RA to the right.
    r_la, r_ra = p.la_radius_mm, p.ra_radius_mm
    la_center = mitral - (p.valve_lid_mm + 0.68 * r_la) * e1 - 0.2 * a3 * e3
    la_blood = Ellipsoid(la_center, p.lv_frame, np.array([0.8, 1.1, 0.9]) * r_la)
    ra_center = rv_base - 0.6 * r_ra * e1 + (0.5 * a2 + 10.0) * e2 - 0.15 * a3 * e3
    ra_blood = Ellipsoid(ra_center, p.lv_frame, np.array([0.85, 0.9, 1.05]) * r_ra)

    # Aorta: sinus of Valsalva over the aortic opening, then the ascending aorta.
    up_ao = AORTA_UP_RAS / np.linalg.norm(AORTA_UP_RAS)
    r_sinus = p.sinus_ratio * p.aorta_radius_mm
    sinus_center = aortic - (p.valve_lid_mm + 0.7 * r_sinus) * e1
    aorta_blood = Union((Ellipsoid(sinus_center, np.eye(3), np.full(3, r_sinus)),
                         Capsule(sinus_center, sinus_center + 85.0 * up_ao, p.aorta_radius_mm)))
    up_pa = PULMONARY_UP_RAS / np.linalg.norm(PULMONARY_UP_RAS)
    pulmonary_root = rv_base + 0.9 * p.rv_scale * 1.35 * a3 * e3 + 6.0 * e1
    pulmonary_blood = Capsule(pulmonary_root, pulmonary_root + 65.0 * up_pa, p.pulmonary_radius_mm)
    return LeanHeart(p, cavity, outer, base_plane, valve_lid, openings, rv_body, rv_cavity, rv_outer,
                     la_blood, ra_blood, aorta_blood, pulmonary_blood, aortic, up_ao,
                     pulmonary_root, up_pa)


def heart_extent_mm(solids: tuple[shapes.Shape, ...], center_mm: np.ndarray,
                    directions: np.ndarray) -> np.ndarray:
    """(R,) distance from `center_mm` to the farthest solid point along each ray, to ~1e-8 mm.

    Marched in SAC_STEP_MM steps, then the last inside -> outside step bisected.
    """
    union = Union(solids)
    t_mm = np.arange(SAC_STEP_MM, SAC_MAX_MM, SAC_STEP_MM)                             # (S,)
    pts = center_mm + t_mm[None, :, None] * directions[:, None]                       # (R, S, 3)
    solid = (union.sdf(pts.reshape(-1, 3)) < 0.0).reshape(len(directions), len(t_mm))
    if not solid.any(axis=1).all():
        raise ValueError("the sac centre sees no heart along some rays; cannot fit a sac")
    last = len(t_mm) - 1 - np.argmax(solid[:, ::-1], axis=1)                          # (R,)
    lo, hi = t_mm[last], t_mm[last] + SAC_STEP_MM
    for _ in range(SAC_BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = union.sdf(center_mm + mid[:, None] * directions) < 0.0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return hi


def fit_sac_polytope(extent_points_mm: np.ndarray, center_mm: np.ndarray, normals: np.ndarray,
                     fat_mm: np.ndarray, rounding_mm: float, clearance_mm: float,
                     diaphragm_push_mm: float) -> SmoothPolytope:
    """The lean sac: support planes of the heart, pushed out by fat, with a flat inferior face.

    Args:
        extent_points_mm: (P, 3) the heart's outermost points seen from `center_mm`.
        center_mm: (3,) inside the heart; the sac's offsets are measured from it.
        normals: (F, 3) unit plane normals; the last one is the diaphragm's (pointing down).
        fat_mm: (F,) fat wanted beyond the heart's support plane along each normal.
        rounding_mm: edge rounding of the smooth polytope.
        clearance_mm: the thinnest fat anywhere. The log-sum-exp rounds the body inwards, so the
            plane that bounds a point left short is moved out by the shortfall (a few rounds),
            then the whole body shifted so the heart's outermost points lie exactly this deep.
        diaphragm_push_mm: planes within 50 degrees of the diaphragm's move this far out, so
            that the diaphragm's plane alone bounds the sac from below (a flat face).
    """
    rel = extent_points_mm - center_mm                                                 # (P, 3)
    support = (rel[:, None, :] * normals[None]).sum(axis=2).max(axis=0)               # (F,)
    offsets = support + fat_mm
    near_diaphragm = normals[:-1] @ normals[-1] > DIAPHRAGM_CONE_COS
    offsets[:-1] += np.where(near_diaphragm, diaphragm_push_mm, 0.0)
    center_mm = np.asarray(center_mm, dtype=np.float64)
    plane_mm = (rel[:, None, :] * normals[None]).sum(axis=2)                        # (P, F)
    for _ in range(SAC_ENVELOPE_ITERATIONS):
        # Where the rounding cut into the fat, move out the plane that bounds that point.
        deficit = SmoothPolytope(center_mm, normals, offsets, rounding_mm).sdf(extent_points_mm) + clearance_mm
        short = deficit > 0.0
        if not short.any():
            break
        owner = np.argmax(plane_mm[short] - offsets, axis=1)                           # (P',) plane index
        raise_mm = np.zeros(len(normals))
        np.maximum.at(raise_mm, owner, deficit[short])
        offsets = offsets + raise_mm
    sac = SmoothPolytope(center_mm, normals, offsets, rounding_mm)
    shift = float(sac.sdf(extent_points_mm).max()) + clearance_mm                   # what is left, if any
    return SmoothPolytope(center_mm, normals, offsets + shift, rounding_mm)


def sphere_directions(n: int, rotation: np.ndarray) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors (golden spiral) turned by `rotation` (3, 3)."""
    return _fibonacci_sphere(n) @ rotation.T
