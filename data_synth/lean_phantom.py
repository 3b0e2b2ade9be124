"""A lean-style phantom: the lean heart, its sac, a slim thorax and a diluted-contrast HU table.

Chapter "Synthetic CCTA". World mm, RAS+. The second phantom style (data_synth.styles): fat lies
only inside the sac (epicardial fat over the heart, thickest in the grooves); outside it the sac
meets lung, mediastinal soft tissue, the diaphragm, and the descending aorta close behind it.
`LeanPhantom.draw(seed)` fixes everything; `structure(name)` gives the exact implicit shape of a
mask structure, as data_synth.phantom.Phantom does; `to_dict`/`from_dict` round-trip exactly.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from data_synth import lean_heart, shapes
from data_synth.convex import SmoothPolytope, exit_radius_mm
from data_synth.heart import _fibonacci_sphere
from data_synth.lean_heart import LeanHeart, LeanHeartParams
from data_synth.phantom import _build, _centroid, to_plain

STYLE = "lean"
FORMAT_VERSION = 1
ANATOMY_STREAM = 1                   # default_rng([seed, 1]): independent of the fatty style's stream
MASK_STRUCTURES = ("pericardium", "lv_cavity", "lv_myocardium")
BODY_GROW = 1.03
SAC_MARGIN_IN_BODY_MM = 4.0          # soft tissue at least this thick between the sac and the chest wall
DESCENDING_AORTA_DIRECTION = np.array([-0.35, -1.0, 0.0])   # left-posterior of the sac
SPINE_DIRECTION = np.array([0.0, -1.0, 0.0])
SEARCH_STEP_MM = 1.0
LINE_SAMPLES = 41
LINE_HALF_LENGTH_MM = 90.0

# field of LeanTissues -> (what it is, low, high, source). Drawn uniformly, in this order.
TISSUE_RANGES: dict[str, tuple[str, float, float, str]] = {
    "lv_blood": ("contrast blood, left heart and aorta, diluted protocol (HU)", 320.0, 380.0,
                 "Arcadi et al., Acta Biomed: diluted protocol 346 +- 24 HU"),
    "rv_offset": ("right heart blood minus left heart blood (HU)", -70.0, 10.0,
                  "saline-chaser mixing: the right heart a little darker or level"),
    "myocardium": ("myocardium under diluted contrast (HU)", 70.0, 110.0, "CT perfusion studies: 80-105"),
    "valve": ("fibrous valve plane, above the myocardium (HU)", 0.0, 25.0, "dense collagen"),
    "fat": ("epicardial fat (HU)", -100.0, -60.0, "Monti et al., J Clin Med 2021 (median about -80)"),
    "fluid": ("pericardial fluid (HU)", 0.0, 20.0, "serous fluid; 15-50 ml in health"),
    "pericardium": ("pericardium (HU)", 25.0, 55.0, "Delille et al., Eur Radiol 1999"),
    "soft_tissue": ("mediastinal soft tissue, chest wall, diaphragm (HU)", 35.0, 60.0, "muscle"),
    "liver": ("liver and upper abdomen, arterial phase (HU)", 55.0, 80.0, "arterial-phase parenchyma"),
    "lung": ("lung (HU)", -900.0, -780.0, "J Comput Assist Tomogr 1979 (-700 to -860)"),
    "subcutaneous_fat": ("subcutaneous fat (HU)", -115.0, -90.0, "adipose tissue"),
    "bone": ("vertebral cancellous bone (HU)", 180.0, 300.0, "trabecular bone"),
    "cortical_bone": ("vertebral cortex (HU)", 600.0, 900.0, "cortical bone"),
}


@dataclass(frozen=True)
class LeanTissues:
    """HU of every tissue in one lean phantom (ranges and sources in TISSUE_RANGES)."""

    lv_blood: float
    rv_blood: float
    myocardium: float
    valve: float
    fat: float
    fluid: float
    pericardium: float
    soft_tissue: float
    liver: float
    lung: float
    subcutaneous_fat: float
    bone: float
    cortical_bone: float


@dataclass(frozen=True)
class LeanSac:
    """The sac's drawn numbers: a smooth polytope and its wall."""

    center_mm: np.ndarray        # (3,) centroid of the heart: the pericardium landmark's truth
    normals: np.ndarray          # (F + 1, 3) unit; the last is the diaphragm's
    offsets_mm: np.ndarray       # (F + 1,)
    rounding_mm: float           # 2-4 mm
    pericardium_mm: float        # 1.2-2.4 mm (Delille et al. 1999: 1.8 +- 0.5)
    fluid_mm: float              # fluid film inside the pericardium, 0.3-1.5 mm


@dataclass(frozen=True)
class LeanThorax:
    """A slim chest around the heart, world mm."""

    body_center_mm: np.ndarray       # (3,)
    body_semi_axes_mm: np.ndarray    # (2,) x, y half-widths (grown until the sac fits)
    subcutaneous_mm: float           # 3-10 mm: a lean patient
    muscle_mm: float                 # 8-15 mm
    lung_centers_mm: np.ndarray      # (2, 3) right, left
    lung_semi_axes_mm: np.ndarray    # (2, 3)
    lung_gap_mm: float               # soft tissue between lung and pericardium, 0-1.5 mm
    diaphragm_point_mm: np.ndarray   # (3,) on the diaphragm's upper surface
    diaphragm_normal: np.ndarray     # (3,) unit, pointing down into the abdomen
    diaphragm_mm: float              # 3-5 mm
    aorta_center_mm: np.ndarray      # (3,) descending aorta, a vertical capsule's midpoint
    aorta_radius_mm: float           # 10-13 mm
    spine_center_mm: np.ndarray      # (3,) vertebral body, an elliptic cylinder along z
    spine_semi_axes_mm: np.ndarray   # (2,)


@dataclass(frozen=True)
class LeanPhantom:
    """Everything one seed draws for the lean style. Nothing here is random."""

    seed: int
    heart: LeanHeartParams
    sac_params: LeanSac
    thorax: LeanThorax
    tissues: LeanTissues
    style = STYLE                # a class constant, not a field

    @staticmethod
    def draw(seed: int) -> "LeanPhantom":
        """Draw a lean phantom from an integer seed (same seed, same phantom, bit for bit)."""
        rng = np.random.default_rng([seed, ANATOMY_STREAM])
        params = lean_heart.draw_lean_heart_params(rng)
        h = lean_heart.build_lean_heart(params)
        solids = h.intrapericardial_solids()
        center = _centroid(solids, params.lv_center_mm, rng, half_mm=100.0)
        sac = _draw_sac(solids, center, rng)
        thorax = _draw_thorax(sac, rng)
        drawn = {name: rng.uniform(lo, hi) for name, (_, lo, hi, _) in TISSUE_RANGES.items()}
        drawn["rv_blood"] = drawn["lv_blood"] + drawn.pop("rv_offset")
        drawn["valve"] = drawn["myocardium"] + drawn["valve"]
        return LeanPhantom(seed, params, sac, thorax, LeanTissues(**drawn))

    # --- shapes ----------------------------------------------------------------------------
    @property
    def sac_center_mm(self) -> np.ndarray:
        return self.sac_params.center_mm

    def build_heart(self) -> LeanHeart:
        return lean_heart.build_lean_heart(self.heart)

    def sac(self) -> SmoothPolytope:
        s = self.sac_params
        return SmoothPolytope(s.center_mm, s.normals, s.offsets_mm, s.rounding_mm)

    def structure(self, name: str) -> shapes.Shape:
        """The exact implicit shape of a mask structure (see MASK_STRUCTURES)."""
        if name not in MASK_STRUCTURES:
            raise ValueError(f"structure {name!r}: the lean style has only {MASK_STRUCTURES} "
                             f"(no coronaries)")
        if name == "pericardium":
            return self.sac()
        h = self.build_heart()
        return h.lv_cavity if name == "lv_cavity" else shapes.Difference(h.lv_outer, h.lv_cavity)

    def inside(self, name: str, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N,) bool, exactly inside structure `name`."""
        return self.structure(name).sdf(np.asarray(points_mm, dtype=np.float64)) < 0.0

    @property
    def vessels(self) -> tuple:
        """No coronaries in this style (heart scans only)."""
        return ()

    def vessel(self, name: str):
        raise ValueError(f"no vessel {name!r}: the lean style has no coronaries")

    def sac_surface_mm(self, n: int = 4000) -> np.ndarray:
        """(n, 3) points on the sac surface (to ~1e-15 mm), nearly uniform in direction."""
        d = _fibonacci_sphere(n)
        return self.sac_center_mm + exit_radius_mm(self.sac().sdf, self.sac_center_mm, d, 200.0)[:, None] * d

    def sac_bounds_mm(self, margin_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        surface = self.sac_surface_mm()
        return surface.min(axis=0) - margin_mm, surface.max(axis=0) + margin_mm

    # --- storage ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain JSON-ready numbers; floats keep full precision, so from_dict rebuilds it exactly."""
        return {"format": FORMAT_VERSION, "style": STYLE, "seed": self.seed,
                "heart": to_plain(asdict(self.heart)), "sac": to_plain(asdict(self.sac_params)),
                "thorax": to_plain(asdict(self.thorax)), "tissues": to_plain(asdict(self.tissues))}

    @staticmethod
    def from_dict(d: dict) -> "LeanPhantom":
        if d.get("style") != STYLE or d.get("format") != FORMAT_VERSION:
            raise ValueError(f"phantom style {d.get('style')!r} format {d.get('format')!r}: "
                             f"LeanPhantom reads style {STYLE!r} format {FORMAT_VERSION}")
        return LeanPhantom(int(d["seed"]), _build(LeanHeartParams, d["heart"]), _build(LeanSac, d["sac"]),
                           _build(LeanThorax, d["thorax"]), LeanTissues(**d["tissues"]))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random (3, 3) rotation (a normalised Gaussian quaternion)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _draw_sac(solids: tuple[shapes.Shape, ...], center_mm: np.ndarray, rng: np.random.Generator) -> LeanSac:
    """Plane normals in a random orientation, a fat layer that varies smoothly over them."""
    normals = lean_heart.sphere_directions(lean_heart.SAC_PLANES, random_rotation(rng))   # (F, 3)
    down = np.array([0.0, rng.uniform(0.1, 0.3), -1.0]) + rng.normal(0.0, 0.08, 3)     # inferior, tilted forward
    normals = np.concatenate([normals, (down / np.linalg.norm(down))[None]])           # (F + 1, 3)
    # Fat: a sum of von Mises bumps over the sphere (grooves and the AV ring hold more).
    bump_mm = rng.uniform(1.0, 4.0)
    centers = lean_heart.sphere_directions(6, random_rotation(rng))[: int(rng.integers(3, 7))]
    heights = rng.uniform(0.0, bump_mm, len(centers))
    width = rng.uniform(0.35, 0.6)
    fat_mm = (heights * np.exp((normals @ centers.T - 1.0) / width**2)).sum(axis=1)    # (F + 1,)
    rays = _fibonacci_sphere(lean_heart.SAC_RAYS)
    extent = center_mm + lean_heart.heart_extent_mm(solids, center_mm, rays)[:, None] * rays
    sac = lean_heart.fit_sac_polytope(extent, center_mm, normals, fat_mm, rounding_mm=rng.uniform(2.0, 4.0),
                                      clearance_mm=rng.uniform(0.6, 1.5),
                                      diaphragm_push_mm=rng.uniform(4.0, 10.0))
    return LeanSac(sac.center_mm, sac.normals, sac.offsets_mm, sac.rounding_mm,
                   pericardium_mm=rng.uniform(1.2, 2.4), fluid_mm=rng.uniform(0.3, 1.5))


def _clear_of(sdf, start_mm: np.ndarray, direction: np.ndarray, clearance_mm: float) -> np.ndarray:
    """The first point start + k * SEARCH_STEP_MM * direction whose vertical line keeps `clearance_mm`.

    The sac's value is 1-Lipschitz (|grad| <= 1), so value >= clearance means at least that far.
    """
    z = np.linspace(-LINE_HALF_LENGTH_MM, LINE_HALF_LENGTH_MM, LINE_SAMPLES)
    for k in range(400):
        point = start_mm + k * SEARCH_STEP_MM * direction
        line = point + z[:, None] * np.array([0.0, 0.0, 1.0])
        if sdf(line).min() >= clearance_mm:
            return point
    raise ValueError("no clear place for a vertical structure beside the sac")


def _draw_thorax(sac: LeanSac, rng: np.random.Generator) -> LeanThorax:
    """Body, lungs pressed against the sac, diaphragm below it, descending aorta and spine behind."""
    poly = SmoothPolytope(sac.center_mm, sac.normals, sac.offsets_mm, sac.rounding_mm)
    c = sac.center_mm
    d = _fibonacci_sphere(2000)
    surface = c + exit_radius_mm(poly.sdf, c, d, 200.0)[:, None] * d                 # (n, 3)
    down = sac.normals[-1]
    diaphragm_point = c + down * (surface - c).dot(down).max() + down * (sac.pericardium_mm + rng.uniform(0.0, 2.0))

    da_dir = DESCENDING_AORTA_DIRECTION / np.linalg.norm(DESCENDING_AORTA_DIRECTION)
    aorta_radius = rng.uniform(10.0, 13.0)
    aorta_center = _clear_of(poly.sdf, c, da_dir, aorta_radius + sac.pericardium_mm + rng.uniform(2.0, 6.0))
    spine_axes = np.array([rng.uniform(17.0, 22.0), rng.uniform(14.0, 18.0)])
    # The vertebral body lies right of and behind the descending aorta.
    spine_start = aorta_center + np.array([aorta_radius + spine_axes[0] + rng.uniform(2.0, 6.0),
                                           -rng.uniform(5.0, 15.0), 0.0])
    spine_center = _clear_of(poly.sdf, spine_start, SPINE_DIRECTION, spine_axes.max() + rng.uniform(3.0, 8.0))

    subcutaneous, muscle = rng.uniform(3.0, 10.0), rng.uniform(8.0, 15.0)
    body_center = np.array([c[0] + rng.uniform(-10.0, 10.0), spine_center[1] + rng.uniform(45.0, 65.0), c[2]])
    body_axes = np.array([rng.uniform(125.0, 150.0), rng.uniform(85.0, 105.0)])
    points = np.concatenate([surface[:, :2], [spine_center[:2] - [0.0, spine_axes[1] + 10.0]]])
    while True:                                 # grow the chest until the sac sits inside it
        scaled = (points - body_center[:2]) / (body_axes - subcutaneous - muscle - SAC_MARGIN_IN_BODY_MM)
        if np.all((scaled**2).sum(axis=1) < 1.0):
            break
        body_axes = body_axes * BODY_GROW
    lung_x = rng.uniform(75.0, 90.0)
    lungs = np.array([c + [lung_x, -25.0, 20.0], c + [-lung_x, -25.0, 20.0]])
    lung_axes = np.array([[70.0, 88.0, 125.0], [66.0, 88.0, 120.0]]) * rng.uniform(0.92, 1.08)
    return LeanThorax(body_center, body_axes, subcutaneous, muscle, lungs, lung_axes, rng.uniform(0.0, 1.5),
                      diaphragm_point, down, rng.uniform(3.0, 5.0), aorta_center, aorta_radius,
                      spine_center, spine_axes)


TISSUE_TABLE = tuple(TISSUE_RANGES.values())    # (what, low, high, source) for every drawn intensity
