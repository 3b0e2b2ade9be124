"""Paint synthetic lesions into a copy of a training scan: plaque that narrows the lumen, a blood
pool just beyond the vessel wall.

Chapter "One-shot coronary lumen". World mm (the scan's affine). A one-shot lumen fit learns from
one patient; when that patient's vessels are healthy the network never meets a stenosis, a bright
calcified plaque blooming into the lumen, or a ventricle a millimetre beyond the wall, and it
reads all three as lumen. This module is the augmentation the lumen fit states (the paper leaves
augmentation open): every `every_mm` of each training vessel it paints one lesion into a copy of
the scan and of its lumen mask, so the targets of the painted copy are those of a diseased vessel.

The scan is treated as objects blurred by the scanner. A region R given a new intensity h changes
the image by G_sigma * ((h - h_before) 1_R): the blur G_sigma (a Gaussian of `blur_mm`, drawn per
lesion) makes calcium bloom into the lumen as on CT, and the scan's own noise stays where it was.

- plaque (calcified 650-1200 HU or soft 30-130 HU, the ranges of Pohle et al. 2007 and of
  calcium scoring): the lumen radius at arc length s and angle phi becomes
  r(s) (1 - severity * cos^2(pi (s - s0) / L) * w(phi)), w(phi) = 1 - e (1 - cos phi) / 2 for an
  eccentricity e (0 concentric, 1 all of it on one side); the lumen voxels beyond that radius
  become plaque (h_before = the lumen's median HU) and leave the mask;
- pool: a slab of blood (the lumen's median HU, +-10 %) beyond a flat face `gap_mm` past the lumen
  wall on one side (h_before = the scan smoothed over 1 mm); the mask is unchanged, so the targets
  teach the first exit, not the pool.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from wof_teach.io.coords import voxel_to_world, world_to_voxel

KINDS = ("calcified", "soft", "pool")
KIND_SHARES = (0.35, 0.35, 0.30)
CALCIFIED_HU = (650.0, 1200.0)
SOFT_HU = (30.0, 130.0)
POOL_SHARE = (0.9, 1.1)          # a pool's HU as a multiple of the lumen's median
SEVERITY = (0.25, 0.85)          # diameter reduction at a plaque's centre (before eccentricity); the
                                 # upper end is draw_lesions' max_severity
LENGTH_MM = (3.0, 9.0)
GAP_MM = (0.3, 1.2)              # fat between the lumen wall and a painted pool
POOL_DEPTH_MM, POOL_HALF_WIDTH_MM = 6.0, 5.0
BLUR_MM = (0.25, 0.55)           # Gaussian sigma of the painted change
DENSE_STEP_MM = 0.1              # the centerline is densified to this for nearest-point queries
END_MARGIN_MM = 1.0              # no lesion reaches closer than this to a vessel's ends


@dataclass(frozen=True)
class PaintedLesion:
    """One lesion to paint on one vessel; arc lengths along its ring origins, mm."""

    vessel: int                  # index into the vessels given to paint_lesions
    kind: str                    # "calcified", "soft" or "pool"
    centre_mm: float
    length_mm: float
    severity: float              # plaque: diameter reduction at the centre, 0..1 (pool: 0)
    eccentricity: float          # plaque: 0 concentric .. 1 on one side
    hu: float                    # plaque: its HU; pool: its HU as a multiple of the lumen's median
    gap_mm: float                # pool: fat between the lumen wall and the pool, mm
    side: tuple[float, float, float]   # a unit vector, world frame: where eccentric plaque or the pool sits
    blur_mm: float


def check_plaque_draws(max_severity: float, concentric_share: float,
                       names: tuple[str, str] = ("max_severity", "concentric_share")) -> None:
    """Raise ValueError, naming the settings as `names`, unless SEVERITY[0] <= max_severity < 1
    and 0 <= concentric_share <= 1 (`draw_lesions`' bounds)."""
    if not (SEVERITY[0] <= max_severity < 1 and 0 <= concentric_share <= 1):
        raise ValueError(f"{names[0]} must be in [{SEVERITY[0]}, 1) and {names[1]} in [0, 1], "
                         f"got {max_severity}, {concentric_share}")


def draw_lesions(arc_lengths_mm: Sequence[float], every_mm: float, rng: np.random.Generator, *,
                 max_severity: float = SEVERITY[1], concentric_share: float = 0.0) -> list[PaintedLesion]:
    """Lesions every `every_mm` along vessels of the given lengths (mm), drawn from `rng`.

    Lesion k of a vessel is centred at (k + 1/2) every_mm +- 1 mm and is shorter than every_mm - 2
    mm, so neighbours never touch; none comes within END_MARGIN_MM of an end. A plaque's severity
    is uniform in SEVERITY[0]..max_severity; its eccentricity uniform in 0..1, or 0 (concentric)
    for a share `concentric_share` of the plaques (drawn only when that share is above 0, so the
    defaults repeat the draws of fits made before these two settings).
    """
    if not every_mm > 0:
        raise ValueError(f"every_mm must be above 0, got {every_mm}")
    check_plaque_draws(max_severity, concentric_share)
    lesions = []
    for v, arc_mm in enumerate(arc_lengths_mm):
        for k in range(int(arc_mm // every_mm)):
            length = rng.uniform(LENGTH_MM[0], min(LENGTH_MM[1], max(LENGTH_MM[0], every_mm - 2.0)))
            centre = (k + 0.5) * every_mm + rng.uniform(-1.0, 1.0)
            kind = KINDS[int(rng.choice(len(KINDS), p=KIND_SHARES))]
            side = rng.normal(size=3)
            hu = rng.uniform(*{"calcified": CALCIFIED_HU, "soft": SOFT_HU, "pool": POOL_SHARE}[kind])
            lesion = PaintedLesion(v, kind, float(centre), float(length),
                                   0.0 if kind == "pool" else float(rng.uniform(SEVERITY[0], max_severity)),
                                   float(rng.uniform(0.0, 1.0)), float(hu), float(rng.uniform(*GAP_MM)),
                                   tuple(float(x) for x in side / np.linalg.norm(side)),
                                   float(rng.uniform(*BLUR_MM)))
            if concentric_share > 0 and kind != "pool" and rng.random() < concentric_share:
                lesion = replace(lesion, eccentricity=0.0)
            if END_MARGIN_MM <= centre - length / 2 and centre + length / 2 <= arc_mm - END_MARGIN_MM:
                lesions.append(lesion)
    return lesions


def paint_lesions(image_hu: np.ndarray, lumen: np.ndarray, affine: np.ndarray,
                  centerlines_mm: Sequence[np.ndarray], radii_mm: Sequence[np.ndarray],
                  lesions: Sequence[PaintedLesion]) -> tuple[np.ndarray, np.ndarray]:
    """A copy of the scan and of its lumen mask with `lesions` painted in (module docstring).

    Args:
        image_hu: (I, J, K) the scan, HU.
        lumen: (I, J, K) bool its lumen mask.
        affine: (4, 4) voxel index -> world mm.
        centerlines_mm: per vessel (R, 3) points along its centerline, world mm (e.g. rings 0.5 mm apart).
        radii_mm: per vessel (R,) the lumen radius at each point, mm (e.g. ring_radii_mm of the targets).
        lesions: what to paint (draw_lesions), `vessel` indexing the two lists.

    Returns:
        (I, J, K) float32 painted scan, HU, and (I, J, K) bool painted lumen mask.
    """
    if image_hu.shape != lumen.shape:
        raise ValueError(f"image {image_hu.shape} and lumen mask {lumen.shape} differ in shape")
    image = np.array(image_hu, dtype=np.float32)
    mask = np.array(lumen, dtype=bool)
    if not mask.any():
        raise ValueError("the lumen mask is empty: nothing to paint lesions into")
    lumen_hu = float(np.median(image[mask]))
    affine = np.asarray(affine, dtype=np.float64)
    spacing_mm = np.linalg.norm(affine[:3, :3], axis=0)                          # (3,)
    for lesion in lesions:
        _paint_one(image, mask, affine, spacing_mm, np.asarray(centerlines_mm[lesion.vessel], np.float64),
                   np.asarray(radii_mm[lesion.vessel], np.float64), lesion, lumen_hu)
    return image, mask


def _paint_one(image: np.ndarray, mask: np.ndarray, affine: np.ndarray, spacing_mm: np.ndarray,
               points_mm: np.ndarray, radii_mm: np.ndarray, lesion: PaintedLesion, lumen_hu: float) -> None:
    """Paint one lesion into `image` and `mask` in place."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])  # (R,)
    lo_mm, hi_mm = lesion.centre_mm - lesion.length_mm / 2, lesion.centre_mm + lesion.length_mm / 2
    dense_arc = np.arange(max(lo_mm - 2.0, 0.0), min(hi_mm + 2.0, arc[-1]) + 1e-9, DENSE_STEP_MM)  # (D,)
    dense = np.stack([np.interp(dense_arc, arc, points_mm[:, a]) for a in range(3)], axis=1)   # (D, 3)
    dense_r = np.interp(dense_arc, arc, radii_mm)                                             # (D,)
    tangent = np.gradient(dense, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)                                  # (D, 3)
    side = np.asarray(lesion.side) - (tangent @ np.asarray(lesion.side))[:, None] * tangent
    side /= np.linalg.norm(side, axis=1, keepdims=True)                                        # (D, 3) in each ring's plane

    reach_mm = float(dense_r.max()) + lesion.gap_mm + POOL_DEPTH_MM + 4 * lesion.blur_mm
    box = _voxel_box(affine, image.shape, dense.min(0) - reach_mm, dense.max(0) + reach_mm)
    if box is None:
        return
    ijk = np.stack(np.meshgrid(*[np.arange(s.start, s.stop) for s in box], indexing="ij"), -1)  # (a, b, c, 3)
    world = voxel_to_world(affine, ijk.reshape(-1, 3).astype(np.float64))                   # (N, 3)
    _, nearest = cKDTree(dense).query(world)                                                 # (N,)
    offset = world - dense[nearest]                                                          # (N, 3)
    rho = np.linalg.norm(offset, axis=1)                                                     # (N,)
    s = dense_arc[nearest]
    inside = (s >= lo_mm) & (s <= hi_mm)
    r_here = dense_r[nearest]
    along_side = np.einsum("nk,nk->n", offset, side[nearest])                                # (N,) mm
    box_mask = mask[box].reshape(-1)
    change = np.zeros(len(world), dtype=np.float32)                                         # HU, before blur
    if lesion.kind == "pool":
        lateral = np.linalg.norm(offset - along_side[:, None] * side[nearest], axis=1)
        face_mm = r_here + lesion.gap_mm
        near_lumen = ndimage.binary_dilation(mask[box], iterations=2).reshape(-1)
        region = (inside & (along_side > face_mm) & (along_side < face_mm + POOL_DEPTH_MM)
                  & (lateral < POOL_HALF_WIDTH_MM) & ~near_lumen)
        before = ndimage.gaussian_filter(image[box], sigma=1.0 / spacing_mm).reshape(-1)
        change[region] = lesion.hu * lumen_hu - before[region]
    else:
        cos_phi = along_side / np.maximum(rho, 1e-9)
        weight = 1.0 - lesion.eccentricity * (1.0 - cos_phi) / 2.0
        bump = np.cos(np.pi * (s - lesion.centre_mm) / lesion.length_mm) ** 2
        r_new = r_here * (1.0 - lesion.severity * bump * weight)
        region = inside & box_mask & (rho > r_new) & (rho <= r_here + 0.6)
        change[region] = lesion.hu - lumen_hu
        mask[box] = (box_mask & ~region).reshape(mask[box].shape)
    if region.any():
        sigma_vox = lesion.blur_mm / spacing_mm
        image[box] += ndimage.gaussian_filter(change.reshape(image[box].shape), sigma=sigma_vox,
                                              mode="constant")


def _voxel_box(affine: np.ndarray, shape: tuple[int, ...], lo_mm: np.ndarray,
               hi_mm: np.ndarray) -> tuple[slice, slice, slice] | None:
    """The voxel index box (clipped to the image) holding the world box [lo_mm, hi_mm]; None if empty."""
    corners = np.array([[x, y, z] for x in (lo_mm[0], hi_mm[0]) for y in (lo_mm[1], hi_mm[1])
                        for z in (lo_mm[2], hi_mm[2])])                                      # (8, 3)
    ijk = world_to_voxel(affine, corners)                                                    # (8, 3)
    lo = np.clip(np.floor(ijk.min(0)).astype(int), 0, np.asarray(shape))
    hi = np.clip(np.ceil(ijk.max(0)).astype(int) + 1, 0, np.asarray(shape))
    if np.any(hi <= lo):
        return None
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
