"""The coronary lumen: a tube of in-plane rays along each centerline, one radius per ray.

Chapter "One-shot coronary lumen" (paper "Coronary lumen segmentation", Table 4). Every vessel of
centerlines.json becomes a ring every RING_SPACING_MM of arc length with 48 rays per ring (the
tube prior at level 4), each cast in its ring's plane from the centerline: 32 samples of 0.2 mm,
6.4 mm. The network regresses each ray's radius with the mean squared error,
L_lumen = 1/K sum_v (r_v - r^_v)^2 (mm^2). Two priors share the same rays:

- tube: the network's graph is the template bent along the centerline, so it sees the curvature;
- cylinder: the graph is the straight cylinder with the same rings and angles, so the network is
  blind to the bends (and equivariant to turns about the axis).

The template's rings have the paper's radius, 6.4 mm (the ray length), not the lumen's, so the
GEM geometry and the mesh quality are those of the paper's prior; predicted radii move each vertex
along its ray as for the sphere tasks.

The target of a ray is where it *first* leaves the lumen, not the last: a 6.4 mm ray near a
bifurcation or beside another vessel can enter a second lumen, which belongs to another tube.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from wof_teach import raycast
from wof_teach.io.coords import outside_image, world_to_voxel
from wof_teach.io.subject import Centerline, Subject
from wof_teach.priors import Mesh, cylinder, tube
from wof_teach.surfaces import mesh_from_radii, voxelize
from wof_teach.tasks.base import MaskRays

LUMEN = "lumen"                 # the mask it trains on and writes
LEVEL = 4                       # 3 * 2^4 = 48 rays per ring (paper)
RING_SPACING_MM = 0.5           # arc length between rings (paper)
N_SAMPLES, STEP_MM = 32, 0.2    # samples per ray and their spacing, mm (paper)
RAY_LENGTH_MM = N_SAMPLES * STEP_MM
TEMPLATE_RADIUS_MM = RAY_LENGTH_MM   # the prior's ring radius (paper: 6.4 mm)
TANGENT_SIGMA_MM = 2.0          # the ring planes' smoothing along the vessel (priors.tube), mm
TARGET_STEP_MM = 0.05           # sampling step of the mask when reading targets (a sixth of 0.3 mm voxels)
PRIORS = ("tube", "cylinder")


@dataclass(frozen=True)
class VesselRays:
    """One vessel's template, the graph the network convolves on, and the rays of its vertices."""

    name: str             # the vessel's name in centerlines.json
    mesh: Mesh            # the tube prior along the centerline, world mm, with its RingFrames
    graph: Mesh           # `mesh` itself (tube prior) or the straight cylinder of its rings
    origins_mm: Tensor    # (V, 3) float64 each vertex's ring centre, world mm
    directions: Tensor    # (V, 3) float64 unit ray directions, in the ring planes

    @property
    def n_rings(self) -> int:
        return self.mesh.rings.origins_mm.shape[0]


def vessel_rays(centerline: Centerline, prior: str = "tube", *, level: int = LEVEL,
                ring_spacing_mm: float = RING_SPACING_MM, triangulation: str = "right") -> VesselRays:
    """The rays of one vessel: rings every ring_spacing_mm along its centerline, in-plane rays.

    Args:
        centerline: the vessel (points ordered from the ostium, world mm; radii not used).
        prior: "tube" or "cylinder" (see the module docstring).
        level: rays per ring 3 * 2^level.
        ring_spacing_mm: arc length between rings, mm.
        triangulation: "right" or "equilateral" (priors.cylinder).

    Raises:
        ValueError: an unknown prior, or a centerline the tube prior refuses (fewer than two
            points, repeated points, shorter than two ring spacings), naming the vessel.
    """
    if prior not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
    points = torch.as_tensor(np.asarray(centerline.points_mm, dtype=np.float64))
    try:
        mesh = tube(points, level, radius_mm=TEMPLATE_RADIUS_MM, ring_spacing_mm=ring_spacing_mm,
                    triangulation=triangulation, ray_length_mm=RAY_LENGTH_MM,
                    tangent_sigma_mm=TANGENT_SIGMA_MM)
    except ValueError as err:
        raise ValueError(f"vessel '{centerline.name}': {err}") from None
    rings = mesh.rings
    graph = mesh
    if prior == "cylinder":
        length_mm = (rings.origins_mm.shape[0] - 1) * ring_spacing_mm
        graph = cylinder(level, length_mm=length_mm, radius_mm=TEMPLATE_RADIUS_MM,
                         ring_spacing_mm=ring_spacing_mm, triangulation=triangulation,
                         dtype=mesh.vertices.dtype)
    return VesselRays(centerline.name, mesh, graph, rings.origins_mm[rings.ring].double(),
                      rings.directions.double())


def check_centerlines_inside(subject: Subject) -> None:
    """Raise ValueError naming the subject and the first vessel with a point outside the image
    (rays from such a point read air: a centerline in the wrong frame, or of another scan)."""
    shape = subject.image_hu.shape
    for line in subject.centerlines:
        outside = outside_image(subject.affine, shape, np.asarray(line.points_mm, dtype=np.float64))  # (N,)
        if outside.any():
            k = int(np.argmax(outside))
            ijk = world_to_voxel(subject.affine, np.asarray(line.points_mm[k], dtype=np.float64))
            raise ValueError(f"{subject.path or 'subject'}: vessel '{line.name}': {int(outside.sum())} of "
                             f"{len(outside)} centerline points lie outside the image {tuple(shape)} "
                             f"(point {k} maps to voxel {np.round(ijk, 1).tolist()}); are the "
                             f"centerlines in the image's world frame (mm, RAS)?")


def lumen_targets_mm(masks: MaskRays, rays: VesselRays, max_mm: float = RAY_LENGTH_MM,
                     step_mm: float = TARGET_STEP_MM) -> Tensor:
    """(V,) float64 where each ray first leaves the lumen mask, mm, clipped to [0, max_mm]."""
    return raycast.exit_radii(masks.casters[LUMEN], rays.origins_mm, rays.directions, max_mm,
                              step_mm, which="first")


def lumen_loss(prediction_mm: Tensor, target_mm: Tensor) -> Tensor:
    """Mean squared error of predicted radii (V,) against targets (V,), mm^2 (the paper's loss)."""
    return ((prediction_mm - target_mm) ** 2).mean()


def lumen_surface(rays: VesselRays, radii_mm: Tensor) -> Mesh:
    """The vessel's lumen surface: each template vertex moved to its radius (V,) on its ray, world
    mm. The ends are open; `voxelize` caps them."""
    r = torch.as_tensor(radii_mm, dtype=torch.float64).clamp(min=0.0)
    return mesh_from_radii(rays.mesh, rays.origins_mm, rays.directions, r)


def lumen_mask(surfaces: Sequence[Mesh], affine: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) bool: the union of the vessels' (capped) surfaces on the grid of `affine`; a
    bifurcation, where two tubes overlap, is counted once."""
    mask = np.zeros(tuple(int(n) for n in shape), dtype=bool)
    for surface in surfaces:
        mask |= voxelize(surface, affine, shape)
    return mask


def trivial_lumen_mask(train_radius_mm: float, vessels: Sequence[VesselRays], affine: np.ndarray,
                       shape: tuple[int, int, int]) -> np.ndarray:
    """The trivial predictor: a tube of the training lumen's mean radius around every test
    centerline (`mean_radius_mm` of the training rays), as a mask on the test grid."""
    surfaces = [lumen_surface(v, torch.full((v.origins_mm.shape[0],), float(train_radius_mm)))
                for v in vessels]
    return lumen_mask(surfaces, affine, shape)


def mean_radius_mm(targets_mm: Sequence[Tensor]) -> float:
    """The mean of the training rays' target radii (each (V,) mm) over all vessels, mm."""
    parts = [torch.as_tensor(t, dtype=torch.float64).flatten() for t in targets_mm]
    every = torch.cat(parts) if parts else torch.zeros(0, dtype=torch.float64)
    if every.numel() == 0:
        raise ValueError("no training rays: name at least one vessel")
    return float(every.mean())


# The clinical read-out: percent diameter stenosis from a radius profile (as quantitative coronary
# angiography reads it): 100 (1 - d_min / d_ref), d_min the narrowest diameter within the lesion,
# d_ref the reference diameter of the healthy vessel there: the mean of the median diameters over
# REFERENCE_MM of vessel proximal and distal of the lesion (skipping REFERENCE_GAP_MM next to it),
# so a tapering vessel's reference is interpolated to the lesion; one side where the other is cut.
REFERENCE_MM = 5.0
REFERENCE_GAP_MM = 1.0


def ring_radii_mm(rays: VesselRays, radii_mm: Tensor) -> Tensor:
    """(R,) float64 each ring's equivalent radius, sqrt(mean r^2) over its rays (the radius of
    the circle with the ring polygon's area, up to the polygon factor), mm, from radii (V,)."""
    r = torch.as_tensor(radii_mm, dtype=torch.float64)
    ring = rays.mesh.rings.ring
    sums = torch.zeros(rays.n_rings, dtype=torch.float64).index_add_(0, ring, r ** 2)
    counts = torch.bincount(ring, minlength=rays.n_rings).to(torch.float64)
    return (sums / counts).sqrt()


def diameter_stenosis_pct(ring_radii: Tensor, arclength_mm: Tensor, centre_mm: float,
                          length_mm: float) -> float:
    """Percent diameter stenosis of the lesion centred at arc length `centre_mm` (mm along the
    rings) and `length_mm` long: 100 (1 - min radius in the lesion / reference radius).

    Args:
        ring_radii: (R,) radius of each ring, mm (ring_radii_mm).
        arclength_mm: (R,) arc length of each ring, mm.
        centre_mm, length_mm: the lesion, mm along the same arc length.

    Raises:
        ValueError: the lesion has no ring, or no ring of reference on either side of it.
    """
    r = torch.as_tensor(ring_radii, dtype=torch.float64)
    s = torch.as_tensor(arclength_mm, dtype=torch.float64) - centre_mm                 # (R,)
    half = length_mm / 2
    lesion = s.abs() <= half
    near, far = half + REFERENCE_GAP_MM, half + REFERENCE_GAP_MM + REFERENCE_MM
    sides = [r[(s < -near) & (s >= -far)], r[(s > near) & (s <= far)]]       # proximal, distal
    sides = [side for side in sides if side.numel()]
    if not lesion.any() or not sides:
        raise ValueError(f"lesion at {centre_mm:.1f} mm ({length_mm:.1f} mm long): "
                         f"{'no ring inside it' if not lesion.any() else 'no reference ring beside it'} "
                         f"(rings cover {float(arclength_mm[0]):.1f}-{float(arclength_mm[-1]):.1f} mm)")
    # quantile 0.5 is numpy's median (the mean of the two middle values; torch.median takes the lower)
    reference = torch.stack([side.quantile(0.5) for side in sides]).mean()  # interpolated across a taper
    return float(100.0 * (1.0 - r[lesion].min() / reference))


@dataclass(frozen=True)
class Lesion:
    """A stenosis to grade: the vessel it is on, its narrowest point and its length."""

    vessel: str              # the vessel's name in centerlines.json
    centre_mm: np.ndarray    # (3,) world position of the narrowest point, mm
    length_mm: float         # the narrowing's length along the vessel, mm


def lesion_grade(rays: VesselRays, radii_mm: Tensor, lesion: Lesion, max_gap_mm: float = 1.0) -> float | None:
    """Percent diameter stenosis of `lesion` read off the radii (V,) on one vessel's rays: the
    lesion sits at the ring nearest its centre. None when no ring lies within max_gap_mm of the
    centre (the lesion is outside this part of the vessel) or a reference is missing (a lesion
    cut by the image's edge)."""
    rings = rays.mesh.rings
    gaps = (rings.origins_mm.double() - torch.as_tensor(lesion.centre_mm, dtype=torch.float64)).norm(dim=1)
    at = int(gaps.argmin())
    if float(gaps[at]) > max_gap_mm:
        return None
    arc = rings.arclength_mm.double()
    try:
        return diameter_stenosis_pct(ring_radii_mm(rays, radii_mm), arc, float(arc[at]), lesion.length_mm)
    except ValueError:
        return None
