"""Coronary arteries of a phantom: smooth centerlines on the epicardium, tapering lumens, plaque.

Chapter "Synthetic CCTA". World mm, RAS+. Each vessel is a dense polyline (0.1 mm steps) that
*is* the exact centerline; the lumen is the tube of data_synth.shapes.Tube around it. Radii
taper from proximal to distal (Dodge et al., Circulation 1992: LM 4.5 mm diameter, proximal
LAD 3.7, distal LAD 1.9, proximal RCA 3.9, LCx 3.4 mm). A stenosis narrows the lumen diameter
by 30-90 % over 4-10 mm (CAD-RADS grades, Cury et al. 2016) and the space it takes from the
lumen is plaque: calcified (650-1200 HU; Agatston's threshold is 130 HU, true density higher)
or non-calcified (30-130 HU; Pohle et al. 2007: 58 +- 43 lipid-rich to 121 +- 34 fibrous).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import interpolate, ndimage

from data_synth import shapes
from data_synth.heart import Heart

STEP_MM = 0.1                 # spacing of the dense centerline polyline
CLEARANCE_MM = 1.2            # fat between the vessel wall and the nearest chamber wall
VESSEL_WALL_MM = 0.5
DISTAL_RADIUS_MM = 0.8
STENOSIS_ATTEMPTS = 20
CALCIFIED_PLAQUE_HU = (650.0, 1200.0)
SOFT_PLAQUE_HU = (30.0, 130.0)
PUSH_MAX_MM = 30.0
PUSH_STEP_MM = 0.25
PUSH_WINDOW = 15            # guide points (about 1 mm apart) over which a push is spread
PUSH_SIGMA = 4.0
GUIDE_STEP_MM = 1.0
GUIDE_SMOOTHING_POINTS = 11
GUIDE_SMOOTHING_ROUNDS = 3


@dataclass(frozen=True)
class Stenosis:
    """A narrowing of one vessel. Positions are arc lengths from the vessel's start, mm."""

    vessel: str
    center_mm: float
    length_mm: float
    severity: float          # diameter reduction, 0.3-0.9
    calcified: bool
    plaque_hu: float


@dataclass(frozen=True)
class Vessel:
    """One artery: the exact centerline and its radii at every polyline point."""

    name: str
    points_mm: np.ndarray        # (N, 3) dense polyline, STEP_MM apart
    healthy_radii_mm: np.ndarray # (N,) lumen radius without disease
    lumen_radii_mm: np.ndarray   # (N,) lumen radius with the stenoses applied

    @property
    def arc_mm(self) -> np.ndarray:
        """(N,) arc length from the first point, mm."""
        seg = np.linalg.norm(np.diff(self.points_mm, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    def lumen(self) -> shapes.Tube:
        return shapes.Tube(self.points_mm, self.lumen_radii_mm)

    def outer(self) -> shapes.Tube:
        """Lumen plus wall and plaque: the healthy radius plus the wall."""
        return shapes.Tube(self.points_mm, self.healthy_radii_mm + VESSEL_WALL_MM)

    def plaque(self) -> shapes.Shape:
        """Where disease took lumen away: inside the healthy lumen, outside the narrowed one."""
        return shapes.Difference(shapes.Tube(self.points_mm, self.healthy_radii_mm), self.lumen())


def _resample(points_mm: np.ndarray, step_mm: float = STEP_MM) -> np.ndarray:
    """(M, 3) polyline -> (N, 3) points `step_mm` apart along it (first and last kept)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])
    n = max(int(np.floor(arc[-1] / step_mm)), 1)
    s = np.linspace(0.0, arc[-1], n + 1)
    return np.stack([np.interp(s, arc, points_mm[:, k]) for k in range(3)], axis=1)


def _smooth(points_mm: np.ndarray, window: int) -> np.ndarray:
    """Moving average along the polyline with the ends held fixed."""
    if window < 3:
        return points_mm
    kernel = np.ones(window) / window
    pad = window // 2
    padded = np.concatenate([np.repeat(points_mm[:1], pad, 0), points_mm, np.repeat(points_mm[-1:], pad, 0)])
    out = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(3)], axis=1)
    return out[: len(points_mm)]


def _distance_to_solids(points_mm: np.ndarray, solids: tuple[shapes.Shape, ...]) -> np.ndarray:
    return np.min([s.sdf(points_mm) for s in solids], axis=0)


def push_distance_mm(points_mm: np.ndarray, normals: np.ndarray, solids: tuple[shapes.Shape, ...],
                     clearance_mm: np.ndarray) -> np.ndarray:
    """How far each point must move outward along its normal to be `clearance_mm` from every solid.

    Args:
        points_mm: (M, 3) start positions.
        normals: (M, 3) unit directions to move along.
        solids: shapes to keep clear of.
        clearance_mm: (M,) wanted distance to the nearest solid, mm.

    Returns:
        (M,) distances, mm, in PUSH_STEP_MM steps (PUSH_MAX_MM where no step is clear).
    """
    c_mm = np.arange(0.0, PUSH_MAX_MM, PUSH_STEP_MM)                                  # (C,)
    trial = points_mm[:, None] + c_mm[None, :, None] * normals[:, None]               # (M, C, 3)
    gap = _distance_to_solids(trial.reshape(-1, 3), solids).reshape(len(points_mm), -1)
    ok = gap >= clearance_mm[:, None]
    k = np.where(ok.any(axis=1), np.argmax(ok, axis=1), len(c_mm) - 1)               # first clear step
    return c_mm[k]


def smooth_push_mm(needed_mm: np.ndarray) -> np.ndarray:
    """A smooth push profile close to what each point needs.

    A running maximum widens every bump and a Gaussian rounds it off, so the curve bends gently
    where a neighbouring chamber bulges towards it instead of kinking. At the top of a narrow
    bump the push can fall a little short of the need, which eats into CLEARANCE_MM of fat but
    keeps the lumen outside the chamber.
    """
    wide = ndimage.maximum_filter1d(needed_mm, size=PUSH_WINDOW, mode="nearest")
    return ndimage.gaussian_filter1d(wide, sigma=PUSH_SIGMA, mode="nearest")


def _spline_resample(points_mm: np.ndarray, step_mm: float = STEP_MM) -> np.ndarray:
    """Points `step_mm` apart along a cubic spline through the guide points (no kinks at them)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(arc) > 1e-9])                        # drop repeated points
    spline = interpolate.make_interp_spline(arc[keep], points_mm[keep], k=3)
    coarse = spline(np.linspace(0.0, arc[keep][-1], 10 * len(points_mm)))
    return _resample(coarse, step_mm)


def _on_ellipsoid(center_mm: np.ndarray, frame: np.ndarray, semi_axes_mm: np.ndarray,
                  s_mm: np.ndarray, phi_rad: np.ndarray, lift_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points `lift_mm` outside an ellipsoid along its normal, at long-axis position s and azimuth phi.

    The ellipsoid has semi-axes (a, b, c) along the columns of `frame`; s runs along the first.

    Returns:
        (M, 3) points and (M, 3) unit outward normals, world mm.
    """
    a, b, c = semi_axes_mm
    ring = np.sqrt(np.clip(1.0 - (s_mm / a) ** 2, 1e-4, 1.0))                         # (M,)
    local = np.stack([s_mm, b * ring * np.cos(phi_rad), c * ring * np.sin(phi_rad)], axis=1)   # (M, 3)
    normal_local = local / semi_axes_mm**2
    normal_local /= np.linalg.norm(normal_local, axis=1, keepdims=True)
    surface = center_mm + local @ frame.T
    normals = normal_local @ frame.T
    return surface + lift_mm[:, None] * normals, normals


def _finish(name: str, points_mm: np.ndarray, normals: np.ndarray, heart: Heart,
            r0_mm: float, r1_mm: float, pin_start: bool = False) -> Vessel:
    """Lift the guide clear of every chamber with a smooth push, spline it, taper r0 -> r1.

    With `pin_start` the first point stays where it is (where the vessel leaves its parent).
    """
    # even 1 mm spacing first, so the smoothing window means the same length everywhere
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])
    s_mm = np.linspace(0.0, arc[-1], max(int(arc[-1] / GUIDE_STEP_MM), 2) + 1)
    start = points_mm[0].copy()
    points_mm = np.stack([np.interp(s_mm, arc, points_mm[:, k]) for k in range(3)], axis=1)
    normals = np.stack([np.interp(s_mm, arc, normals[:, k]) for k in range(3)], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    t = s_mm / arc[-1]
    clear = r0_mm + (r1_mm - r0_mm) * t + VESSEL_WALL_MM + CLEARANCE_MM
    guide = points_mm
    for _ in range(GUIDE_SMOOTHING_ROUNDS):          # round off the turn where a branch begins
        guide = _smooth(guide, GUIDE_SMOOTHING_POINTS)
        normals = _smooth(normals, GUIDE_SMOOTHING_POINTS)   # pushes must not fold the curve back
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        if pin_start:
            guide[0] = start
    push = smooth_push_mm(push_distance_mm(guide, normals, heart.solids(), clear))
    if pin_start:
        push[0] = 0.0
    dense = _spline_resample(guide + push[:, None] * normals)
    healthy = np.linspace(r0_mm, r1_mm, len(dense))
    return Vessel(name, dense, healthy, healthy.copy())


def _ostium(heart: Heart, toward_mm: np.ndarray, clearance_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Where a coronary leaves the aorta: on the aortic wall facing `toward_mm`, at the lowest
    height above the valve where the other chambers are `clearance_mm` away.

    Returns:
        (3,) the ostium, world mm, and (3,) the unit direction from the aortic axis to it.
    """
    to = toward_mm - heart.aortic_root_mm
    side = to - (to @ heart.aorta_up) * heart.aorta_up
    side /= np.linalg.norm(side)
    wall_mm = heart.params.aorta_radius_mm + heart.params.vessel_wall_mm
    heights = np.arange(2.0, 60.0, 0.5)                                            # (H,)
    on_wall = heart.aortic_root_mm + heights[:, None] * heart.aorta_up + wall_mm * side
    others = tuple(x for x in heart.solids() if x is not heart.aorta_outer)
    ok = _distance_to_solids(on_wall + clearance_mm * side, others) >= clearance_mm
    k = int(np.argmax(ok)) if ok.any() else len(heights) - 1
    return on_wall[k], side


def build_vessels(heart: Heart, rng: np.random.Generator) -> tuple[Vessel, ...]:
    """LM, LAD, LCx and RCA as smooth curves in the epicardial fat, starting at the aortic root.

    LAD and LCx lie just outside the LV's epicardial ellipsoid (the LAD down the anterior
    interventricular groove, the LCx round the left atrioventricular groove), the RCA outside
    the RV round the right atrioventricular groove, next to the right atrium's blood pool.
    Wherever another chamber is closer than the clearance, the curve is pushed outward.
    """
    p = heart.params
    e1, e2, e3 = p.lv_frame.T
    a = heart.lv_semi_long_mm
    b = p.lv_cavity_diameter_mm / 2
    w = p.myo_thickness_mm
    lv_axes = np.array([a + p.apex_thinning * w, b + w, b + w])
    s_base = -p.base_fraction * a
    anterior = np.array([0.0, 1.0, 0.0]) - e1[1] * e1
    phi_ant = np.arctan2(anterior @ e3, anterior @ e2)
    turn = 1.0 if phi_ant >= 0 else -1.0
    phi_lad = turn * np.deg2rad(rng.uniform(50.0, 65.0))     # between the RV (phi = 0) and anterior

    r_lm = rng.uniform(2.05, 2.3)
    r_lad, r_lcx, r_rca = r_lm * rng.uniform(0.82, 0.9), r_lm * rng.uniform(0.72, 0.8), rng.uniform(1.85, 2.1)
    lift = VESSEL_WALL_MM + CLEARANCE_MM

    n_lad = 90
    s_lad = np.linspace(s_base + 4.0, 0.96 * lv_axes[0], n_lad)
    wiggle = 0.1 * np.sin(2 * np.pi * (s_lad - s_lad[0]) / rng.uniform(40.0, 70.0))
    lad_pts, lad_n = _on_ellipsoid(p.lv_center_mm, p.lv_frame, lv_axes, s_lad, phi_lad + wiggle,
                                   np.linspace(r_lad, DISTAL_RADIUS_MM, n_lad) + lift)

    n_cx = 80
    phi_cx = phi_lad + turn * np.deg2rad(np.linspace(8.0, rng.uniform(140.0, 170.0), n_cx))
    cx_pts, cx_n = _on_ellipsoid(p.lv_center_mm, p.lv_frame, lv_axes, np.full(n_cx, s_base + 5.0), phi_cx,
                                 np.linspace(r_lcx, DISTAL_RADIUS_MM, n_cx) + lift)

    # LM: a short straight trunk from the left side of the aortic root towards the LAD's start;
    # LAD and LCx then run from its end onto the LV surface.
    ostium_l, side = _ostium(heart, lad_pts[0], r_lm + lift)
    lm_dir = lad_pts[0] - ostium_l
    lm_end = ostium_l + min(rng.uniform(9.0, 13.0), 0.6 * np.linalg.norm(lm_dir)) * lm_dir / np.linalg.norm(lm_dir)
    lm_guide = _resample(np.stack([ostium_l, lm_end]), 1.0)
    lm_guide[1:] += side * push_distance_mm(lm_guide[1:], np.repeat(side[None], len(lm_guide) - 1, 0),
                                            heart.solids(), np.full(len(lm_guide) - 1, r_lm + lift))[:, None]
    lm_points = _resample(lm_guide)
    lm_radii = np.linspace(r_lm, r_lad, len(lm_points))
    lm = Vessel("LM", lm_points, lm_radii, lm_radii.copy())
    lm_end = lm_points[-1]
    lad = _finish("LAD", np.vstack([lm_end, lad_pts]), np.vstack([side, lad_n]), heart, r_lad,
                  DISTAL_RADIUS_MM, pin_start=True)
    lcx = _finish("LCx", np.vstack([lm_end, cx_pts]), np.vstack([side, cx_n]), heart, r_lcx,
                  DISTAL_RADIUS_MM, pin_start=True)

    # RCA: round the RV's epicardial ellipsoid near its base, from the front to the back.
    rv = heart.rv_ellipsoid
    rv_axes = rv.semi_axes_mm + p.rv_wall_mm
    n_rca = 90
    s_rca = np.full(n_rca, -p.base_fraction * a + 3.0 - (rv.center_mm - p.lv_center_mm) @ e1)
    phi_rca = turn * np.deg2rad(np.linspace(rng.uniform(70.0, 90.0), rng.uniform(-80.0, -60.0), n_rca))
    rca_pts, rca_n = _on_ellipsoid(rv.center_mm, p.lv_frame, rv_axes, s_rca, phi_rca,
                                   np.linspace(r_rca, 0.9, n_rca) + lift)
    ostium_r, side_r = _ostium(heart, rca_pts[0], r_rca + lift)
    rca_lead = _resample(np.stack([ostium_r, rca_pts[0]]), 2.0)[:-1]
    rca = _finish("RCA", np.vstack([rca_lead, rca_pts]),
                  np.vstack([np.repeat(side_r[None], len(rca_lead), 0), rca_n]), heart, r_rca, 0.9,
                  pin_start=True)
    return (lm, lad, lcx, rca)


def draw_stenoses(vessels: tuple[Vessel, ...], rng: np.random.Generator) -> tuple[Stenosis, ...]:
    """One to three separate stenoses on LAD, LCx or RCA, away from the ends and each other."""
    out: list[Stenosis] = []
    for _ in range(int(rng.integers(1, 4))):
        for _attempt in range(STENOSIS_ATTEMPTS):
            vessel = vessels[int(rng.integers(1, len(vessels)))]    # not the short LM
            length = rng.uniform(4.0, 10.0)
            arc = vessel.arc_mm[-1]
            center = rng.uniform(0.15 * arc + length, 0.7 * arc)
            clash = any(st.vessel == vessel.name and abs(st.center_mm - center) < (st.length_mm + length) / 2 + 2.0
                        for st in out)
            if not clash:
                break
        else:
            continue
        calcified = bool(rng.random() < 0.5)
        hu = rng.uniform(*CALCIFIED_PLAQUE_HU) if calcified else rng.uniform(*SOFT_PLAQUE_HU)
        out.append(Stenosis(vessel.name, float(center), float(length), float(rng.uniform(0.3, 0.9)),
                            calcified, float(hu)))
    return tuple(out)


def stenosis_profile(arc_mm: np.ndarray, center_mm: float, length_mm: float, severity: float) -> np.ndarray:
    """Lumen radius factor along a vessel for one stenosis: 1 - severity * cos^2 bump.

    Args:
        arc_mm: (N,) arc length of each centerline point from the vessel's start, mm.
        center_mm: arc length of the narrowest point, mm.
        length_mm: total length of the narrowing, mm (the factor is 1 outside it).
        severity: diameter reduction at the centre, 0..1 (0.7 = a 70 % stenosis).

    Returns:
        (N,) factors in [1 - severity, 1].
    """
    u = (np.asarray(arc_mm) - center_mm) / (length_mm / 2)                  # (N,) -1..1 inside
    bump = np.where(np.abs(u) < 1.0, np.cos(0.5 * np.pi * u) ** 2, 0.0)
    return 1.0 - severity * bump


def apply_stenoses(vessels: tuple[Vessel, ...], stenoses: tuple[Stenosis, ...]) -> tuple[Vessel, ...]:
    """Narrow each vessel's lumen by the stenosis_profile of every stenosis on it."""
    out = []
    for v in vessels:
        factor = np.ones(len(v.points_mm))
        for st in stenoses:
            if st.vessel == v.name:
                factor = np.minimum(factor, stenosis_profile(v.arc_mm, st.center_mm, st.length_mm, st.severity))
        out.append(Vessel(v.name, v.points_mm, v.healthy_radii_mm, v.healthy_radii_mm * factor))
    return tuple(out)
