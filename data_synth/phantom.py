"""A whole synthetic CCTA phantom: anatomy drawn from one seed, named implicit structures, HU table.

Chapter "Synthetic CCTA". World mm, RAS+. `Phantom.draw(seed)` fixes everything; `structure(name)`
returns the exact implicit shape of a structure, so masks and reference radii can be computed at
any resolution; `to_dict`/`from_dict` store exactly what is needed to rebuild it (truth/phantom.json).

Intensities (Hounsfield units) are drawn per phantom within TISSUE_RANGES, each with its source.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from data_synth import coronary, heart, shapes
from data_synth.coronary import Stenosis, Vessel
from data_synth.heart import HeartParams
from data_synth.shapes import Ellipsoid, Shape

AIR_HU = -1000.0

# field of Tissues -> (what it is, low, high, source). Drawn uniformly, in this order.
TISSUE_RANGES: dict[str, tuple[str, float, float, str]] = {
    "lv_blood": ("contrast blood, left heart, aorta and coronaries (HU)", 300.0, 500.0,
                 "Arcadi et al., Acta Biomed; Kawaguchi et al., Circ J 2014 (aorta 458, LAD 444)"),
    "rv_fraction": ("right heart blood, as a fraction of the left", 0.55, 0.9,
                    "saline-chaser protocols dilute the right heart"),
    "myocardium": ("myocardium (HU)", 80.0, 150.0, "320-slice CT perfusion studies (80-105)"),
    "fat": ("epicardial and mediastinal fat (HU)", -110.0, -80.0, "Monti et al., J Clin Med 2021"),
    "pericardium": ("pericardium, 1.8 +- 0.5 mm thick (HU)", 20.0, 60.0, "Delille et al., Eur Radiol 1999"),
    "lung": ("lung (HU)", -870.0, -820.0, "J Comput Assist Tomogr 1979 (-700 to -860)"),
    "muscle": ("chest wall muscle, vessel walls (HU)", 40.0, 60.0, "soft tissue"),
    "vessel_wall": ("coronary wall (HU)", 30.0, 60.0, "soft tissue"),
}
MASK_STRUCTURES = ("pericardium", "lv_cavity", "lv_myocardium", "lumen")
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Tissues:
    """HU of every tissue in one phantom (ranges and sources in TISSUE_RANGES)."""

    lv_blood: float
    rv_blood: float
    myocardium: float
    fat: float
    pericardium: float
    lung: float
    muscle: float
    vessel_wall: float


@dataclass(frozen=True)
class Thorax:
    """Body outline (an elliptic cylinder along z) and two lungs, world mm."""

    body_center_mm: np.ndarray      # (3,)
    body_semi_axes_mm: np.ndarray   # (2,) x, y half-widths
    chest_wall_mm: float            # subcutaneous fat + muscle
    lung_centers_mm: np.ndarray     # (2, 3) right, left
    lung_semi_axes_mm: np.ndarray   # (2, 3)
    mediastinum_center_mm: np.ndarray    # (3,) an ellipsoid the lungs stay out of: the sac + margin
    mediastinum_rotation: np.ndarray     # (3, 3)
    mediastinum_semi_axes_mm: np.ndarray # (3,)


@dataclass(frozen=True)
class CalciumSpot:
    center_mm: np.ndarray
    radius_mm: float
    hu: float


@dataclass(frozen=True)
class Phantom:
    """Everything one seed draws. Build shapes with `structure(name)`; nothing here is random."""

    seed: int
    heart: HeartParams
    sac_center_mm: np.ndarray
    sac_coeffs_mm: np.ndarray
    vessels: tuple[Vessel, ...]
    stenoses: tuple[Stenosis, ...]
    calcium: tuple[CalciumSpot, ...]
    thorax: Thorax
    tissues: Tissues

    @staticmethod
    def draw(seed: int) -> "Phantom":
        """Draw a phantom from an integer seed (same seed, same phantom, bit for bit)."""
        rng = np.random.default_rng(seed)
        params = heart.draw_heart_params(rng)
        h = heart.build_heart(params)
        vessels = coronary.build_vessels(h, rng)
        stenoses = coronary.draw_stenoses(vessels, rng)
        vessels = coronary.apply_stenoses(vessels, stenoses)
        solids = h.intrapericardial_solids() + tuple(v.outer() for v in vessels)
        sac_center = _centroid(h.intrapericardial_solids(), params.lv_center_mm, rng)
        sac = heart.fit_sac(solids, sac_center, params.fat_margin_mm)
        calcium = _draw_calcium(vessels, rng)
        drawn = {name: rng.uniform(lo, hi) for name, (_, lo, hi, _) in TISSUE_RANGES.items()}
        drawn["rv_blood"] = drawn["lv_blood"] * drawn.pop("rv_fraction")
        tissues = Tissues(**drawn)
        thorax = _draw_thorax(sac, rng)
        return Phantom(seed, params, sac.center_mm, sac.coeffs_mm, vessels, stenoses, calcium,
                       thorax, tissues)

    # --- shapes ----------------------------------------------------------------------------
    def build_heart(self) -> heart.Heart:
        return heart.build_heart(self.heart)

    def sac(self) -> shapes.StarShape:
        return shapes.StarShape(self.sac_center_mm, self.sac_coeffs_mm, heart.SAC_DEGREE)

    def structure(self, name: str) -> Shape:
        """The exact implicit shape of a mask structure (see MASK_STRUCTURES)."""
        if name not in MASK_STRUCTURES:
            raise ValueError(f"unknown structure {name!r}; expected one of {MASK_STRUCTURES}")
        if name == "pericardium":
            return self.sac()
        lumen = shapes.Union(tuple(v.lumen() for v in self.vessels))
        if name == "lumen":
            return lumen
        h = self.build_heart()
        if name == "lv_cavity":
            return h.lv_cavity
        # lv_myocardium: where a coronary brushes the epicardium the lumen wins (it is painted last)
        return shapes.Difference(shapes.Difference(h.lv_outer, h.lv_cavity), lumen)

    def inside(self, name: str, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N,) bool, exactly inside structure `name`."""
        return self.structure(name).sdf(np.asarray(points_mm, dtype=np.float64)) < 0.0

    def vessel(self, name: str) -> Vessel:
        for v in self.vessels:
            if v.name == name:
                return v
        raise ValueError(f"no vessel {name!r}; this phantom has {[v.name for v in self.vessels]}")

    def sac_bounds_mm(self, margin_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned world box (lo, hi) around the sac."""
        surface = self.sac_surface_mm()
        return surface.min(axis=0) - margin_mm, surface.max(axis=0) + margin_mm

    def sac_surface_mm(self, n: int = 4000) -> np.ndarray:
        """(n, 3) points exactly on the sac surface, nearly uniform in direction."""
        d = heart._fibonacci_sphere(n)
        return self.sac_center_mm + self.sac().radius_mm(d)[:, None] * d

    # --- storage ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain JSON-ready numbers; floats keep full precision, so from_dict rebuilds it exactly."""
        return {"format": FORMAT_VERSION, "seed": self.seed, "heart": to_plain(asdict(self.heart)),
                "sac_center_mm": to_plain(self.sac_center_mm), "sac_coeffs_mm": to_plain(self.sac_coeffs_mm),
                "vessels": [to_plain(asdict(v)) for v in self.vessels],
                "stenoses": [to_plain(asdict(s)) for s in self.stenoses],
                "calcium": [to_plain(asdict(c)) for c in self.calcium],
                "thorax": to_plain(asdict(self.thorax)), "tissues": to_plain(asdict(self.tissues))}

    @staticmethod
    def from_dict(d: dict) -> "Phantom":
        if d.get("style", "fatty") != "fatty":
            raise ValueError(f"phantom style {d['style']!r}: Phantom reads the fatty style only; "
                             f"use data_synth.styles.phantom_from_dict (or cohort.load_truth)")
        if d.get("format") != FORMAT_VERSION:
            raise ValueError(f"phantom format {d.get('format')!r}, this data_synth reads {FORMAT_VERSION}")
        return Phantom(
            seed=int(d["seed"]), heart=_build(HeartParams, d["heart"]),
            sac_center_mm=np.array(d["sac_center_mm"]), sac_coeffs_mm=np.array(d["sac_coeffs_mm"]),
            vessels=tuple(_build(Vessel, v) for v in d["vessels"]),
            stenoses=tuple(Stenosis(**s) for s in d["stenoses"]),
            calcium=tuple(_build(CalciumSpot, c) for c in d["calcium"]),
            thorax=_build(Thorax, d["thorax"]), tissues=Tissues(**d["tissues"]))


def to_plain(x):
    """Numpy arrays and scalars inside dicts/lists -> plain Python numbers, ready for json."""
    if isinstance(x, dict):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def _build(cls, d: dict):
    """Rebuild a dataclass from plain numbers: lists become float arrays where the field is an array."""
    kwargs = {}
    for f in fields(cls):
        value = d[f.name]
        kwargs[f.name] = np.array(value, dtype=np.float64) if isinstance(value, list) else value
    return cls(**kwargs)


def _centroid(solids: tuple[Shape, ...], near_mm: np.ndarray, rng: np.random.Generator,
              n: int = 60_000, half_mm: float = 110.0) -> np.ndarray:
    """Monte-Carlo centroid of the union of `solids`, searched in a cube around `near_mm`."""
    pts = near_mm + rng.uniform(-half_mm, half_mm, size=(n, 3))
    inside = np.min([s.sdf(pts) for s in solids], axis=0) < 0.0
    return pts[inside].mean(axis=0)


def _draw_calcium(vessels: tuple[Vessel, ...], rng: np.random.Generator) -> tuple[CalciumSpot, ...]:
    """Zero to three calcium nodules in vessel walls, away from the lumen centre."""
    spots = []
    for _ in range(int(rng.integers(0, 4))):
        v = vessels[int(rng.integers(0, len(vessels)))]
        i = int(rng.integers(len(v.points_mm) // 10, len(v.points_mm) * 8 // 10))
        tangent = v.points_mm[min(i + 1, len(v.points_mm) - 1)] - v.points_mm[max(i - 1, 0)]
        side = np.cross(tangent, rng.normal(size=3))
        side /= np.linalg.norm(side)
        r = rng.uniform(0.5, 1.2)
        center = v.points_mm[i] + (v.healthy_radii_mm[i] + 0.3) * side
        spots.append(CalciumSpot(center, float(r), float(rng.uniform(650.0, 1200.0))))
    return tuple(spots)


MEDIASTINUM_MARGIN_MM = 5.0


def _draw_thorax(sac: shapes.StarShape, rng: np.random.Generator) -> Thorax:
    """Body and lungs placed around the heart: the heart sits anterior, between the lungs.

    The lungs are cut away by an ellipsoid that holds the sac plus a margin (fitted to the sac's
    surface along its principal axes, then scaled until every surface point is inside), so the
    sac's expensive radius function is never needed outside its own box.
    """
    c = sac.center_mm
    d = heart._fibonacci_sphere(4000)
    surface = c + sac.radius_mm(d)[:, None] * d                                  # (n, 3)
    _, _, vt = np.linalg.svd(surface - c, full_matrices=False)
    rotation = vt.T
    local = (surface - c) @ rotation                                             # (n, 3)
    axes = np.abs(local).max(axis=0)
    axes = axes * np.linalg.norm(local / axes, axis=1).max() + MEDIASTINUM_MARGIN_MM
    body_center = c + np.array([rng.uniform(-15.0, 5.0), rng.uniform(-60.0, -45.0), 0.0])
    body_axes = np.array([rng.uniform(140.0, 170.0), rng.uniform(105.0, 125.0)])
    lungs = np.array([c + [95.0, -35.0, 25.0], c + [-95.0, -35.0, 25.0]])
    lung_axes = np.array([[62.0, 85.0, 120.0], [58.0, 85.0, 115.0]]) * rng.uniform(0.9, 1.1)
    return Thorax(body_center, body_axes, rng.uniform(15.0, 30.0), lungs, lung_axes, c, rotation, axes)


def calcium_shape(spot: CalciumSpot) -> Ellipsoid:
    return Ellipsoid(spot.center_mm, np.eye(3), np.full(3, spot.radius_mm))


def _tissue_table() -> tuple[tuple[str, float, float, str], ...]:
    plaque = (("calcified plaque (HU)", *coronary.CALCIFIED_PLAQUE_HU, "Agatston 1990: >= 130; true density higher"),
              ("non-calcified plaque (HU)", *coronary.SOFT_PLAQUE_HU, "Pohle et al., Atherosclerosis 2007"))
    return tuple(TISSUE_RANGES.values()) + plaque


TISSUE_TABLE = _tissue_table()     # (what, low, high, source) for every drawn intensity
