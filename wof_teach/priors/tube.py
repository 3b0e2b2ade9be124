"""Bend the cylinder prior along a vessel centerline with rotation-minimizing ring frames.

Chapter "Geometric priors". Positions are world mm; each ring lies in the plane through its
centerline point orthogonal to the local tangent, where its rays are cast."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .cylinder import check_ring_options, n_rings_for
from .mesh import Mesh
from .rings import RingFrames, ring_layout

DEFAULT_RAY_LENGTH_MM = 6.4  # 32 samples * 0.2 mm
MIN_SEGMENT_MM = 1e-6        # consecutive centerline points closer than this are duplicates
MIN_REFLECTION = 1e-24       # squared length below which the second reflection is the identity


def _check_centerline(centerline_mm: Tensor, ring_spacing_mm: float) -> Tensor:
    """(N, 3) float64 copy of a usable centerline; ValueError naming the first bad point."""
    if centerline_mm.ndim != 2 or centerline_mm.shape[1] != 3 or centerline_mm.shape[0] < 2:
        raise ValueError(f"centerline_mm must be (N, 3) points with N >= 2, got shape "
                         f"{tuple(centerline_mm.shape)}")
    points = centerline_mm.detach().to(torch.float64)
    finite = torch.isfinite(points).all(dim=1)                # (N,)
    if not finite.all():
        i = int((~finite).nonzero()[0])
        raise ValueError(f"centerline point {i} is {points[i].tolist()}: expected finite mm values")
    segment_mm = (points[1:] - points[:-1]).norm(dim=1)       # (N - 1,)
    if (segment_mm < MIN_SEGMENT_MM).any():
        i = int((segment_mm < MIN_SEGMENT_MM).nonzero()[0])
        raise ValueError(f"centerline points {i} and {i + 1} coincide "
                         f"({float(segment_mm[i]):.2g} mm apart): expected distinct consecutive "
                         f"points; drop duplicates first")
    if float(segment_mm.sum()) < 2 * ring_spacing_mm:
        raise ValueError(f"centerline is {float(segment_mm.sum()):.3g} mm long: expected at least "
                         f"two ring spacings ({2 * ring_spacing_mm:.3g} mm) for a tube of 3 rings")
    return points


def _warn_sharp_kinks(points_mm: Tensor, ray_length_mm: float) -> None:
    """Warn where the centerline bends more tightly than rays of length ray_length_mm allow.

    The radius of curvature at interior point i is estimated as the mean length of its two
    segments over the angle they turn by; rays longer than it, cast from neighbouring rings on the
    inside of the bend, cross each other.
    """
    into = points_mm[1:-1] - points_mm[:-2]   # (N - 2, 3) segment arriving at points 1..N-2
    out = points_mm[2:] - points_mm[1:-1]     # (N - 2, 3) segment leaving them
    turn_rad = torch.atan2(torch.linalg.cross(into, out, dim=1).norm(dim=1),
                           (into * out).sum(dim=1))                        # (N - 2,)
    radius_mm = (into.norm(dim=1) + out.norm(dim=1)) / 2 / turn_rad  # (N - 2,) inf where straight
    _warn_below(radius_mm, ray_length_mm, lambda i: f"centerline point {i + 1} bends", "points",
                "smooth the centerline or shorten the rays")


def resample_centerline(points_mm: Tensor, ring_spacing_mm: float) -> tuple[Tensor, Tensor]:
    """Points every ring_spacing_mm of arc length along the polyline through `points_mm`.

    Args:
        points_mm: (N, 3) centerline, world mm, no duplicate consecutive points.
        ring_spacing_mm: arc length between output points, mm.

    Returns:
        origins_mm (R, 3) on the polyline at arc lengths 0, s, 2 s, ... (a last piece shorter
        than s is dropped), and those arc lengths (R,) mm.
    """
    segment_mm = (points_mm[1:] - points_mm[:-1]).norm(dim=1)                  # (N - 1,)
    cumulative_mm = torch.cat([segment_mm.new_zeros(1), segment_mm.cumsum(0)])  # (N,) at each point
    n_rings = n_rings_for(float(cumulative_mm[-1]), ring_spacing_mm)
    arclength_mm = ring_spacing_mm * torch.arange(n_rings, dtype=points_mm.dtype)  # (R,)
    # Segment holding each ring: e.g. cumulative = [0, 1, 3], arclength 2 -> segment 1, weight 0.5.
    segment = torch.searchsorted(cumulative_mm, arclength_mm, right=True) - 1          # (R,)
    segment = segment.clamp(0, len(segment_mm) - 1)  # the last ring may sit on the last point
    weight = ((arclength_mm - cumulative_mm[segment]) / segment_mm[segment])[:, None]  # (R, 1)
    origins_mm = (1 - weight) * points_mm[segment] + weight * points_mm[segment + 1]   # (R, 3)
    return origins_mm, arclength_mm


def _tangents(origins_mm: Tensor) -> Tensor:
    """(R, 3) unit tangents: central differences of the ring origins, second-order one-sided
    differences (-3 o_0 + 4 o_1 - o_2) at the two ends; R >= 3."""
    first = -3 * origins_mm[:1] + 4 * origins_mm[1:2] - origins_mm[2:3]     # (1, 3)
    last = 3 * origins_mm[-1:] - 4 * origins_mm[-2:-1] + origins_mm[-3:-2]  # (1, 3)
    chord_mm = torch.cat([first, origins_mm[2:] - origins_mm[:-2], last])  # (R, 3)
    if (chord_mm.norm(dim=1) < MIN_SEGMENT_MM).any():
        r = int((chord_mm.norm(dim=1) < MIN_SEGMENT_MM).nonzero()[0])
        raise ValueError(f"centerline folds back on itself near ring {r}: expected a curve that "
                         f"keeps moving forward, so every ring has a tangent")
    return F.normalize(chord_mm, dim=1)


def smooth_tangents(tangents: Tensor, sigma_rings: float) -> Tensor:
    """(R, 3) unit tangents smoothed along the rings by a Gaussian of `sigma_rings` rings (cut at
    3 sigma; the end tangents repeated beyond the ends) and normalised again."""
    half = int(math.ceil(3 * sigma_rings))
    offsets = torch.arange(-half, half + 1)                                     # (K,)
    kernel = torch.exp(-0.5 * (offsets.to(tangents.dtype) / sigma_rings) ** 2)  # (K,)
    index = (torch.arange(tangents.shape[0])[:, None] + offsets).clamp(0, tangents.shape[0] - 1)  # (R, K)
    return F.normalize((tangents[index] * kernel[:, None]).sum(dim=1), dim=1)   # (R, 3)


def _warn_sharp_turns(tangents: Tensor, ring_spacing_mm: float, ray_length_mm: float) -> None:
    """Warn where the ring planes turn more sharply than rays of length ray_length_mm allow: the
    radius of curvature between rings i and i + 1 is ring_spacing_mm over their tangents' angle."""
    turn_rad = torch.atan2(torch.linalg.cross(tangents[:-1], tangents[1:], dim=1).norm(dim=1),
                           (tangents[:-1] * tangents[1:]).sum(dim=1))          # (R - 1,)
    radius_mm = ring_spacing_mm / turn_rad                                       # inf where straight
    _warn_below(radius_mm, ray_length_mm, lambda i: f"ring {i} turns after tangent smoothing",
                "rings", "smooth the centerline more or shorten the rays")


def _warn_below(radius_mm: Tensor, ray_length_mm: float, where: Callable[[int], str], unit: str,
                remedy: str) -> None:
    """One warning for the sharpest of the radii of curvature (n,) below the ray length, if any."""
    sharp = radius_mm < ray_length_mm
    if sharp.any():
        i = int(radius_mm.argmin())
        warnings.warn(f"{where(i)} with a radius of curvature of {float(radius_mm[i]):.3g} mm, less "
                      f"than ray_length_mm={ray_length_mm} mm ({int(sharp.sum())} such {unit}): rays "
                      f"of adjacent rings would cross; {remedy}", stacklevel=4)


def _first_normal(tangent: Tensor) -> Tensor:
    """(3,) a unit vector orthogonal to `tangent`: the world axis least aligned with it, projected.
    For a tangent along +z this is +x, so a straight tube along z is exactly `cylinder`."""
    axis = torch.zeros_like(tangent)
    axis[int(tangent.abs().argmin())] = 1.0
    return F.normalize(axis - (axis @ tangent) * tangent, dim=0)


def rotation_minimizing_frames(origins_mm: Tensor, tangents: Tensor) -> Tensor:
    """Ring normals that turn as little as possible about the tangent: the double reflection method.

    Wang, Juettler, Zheng, Liu (2008), "Computation of rotation minimizing frames", ACM TOG 27(1),
    algorithm "double reflection". Frame i + 1 is frame i reflected in the plane bisecting origins i
    and i + 1 (which carries the frame along the chord), then in the plane that sends the reflected
    tangent onto tangent i + 1. The result approximates the exact rotation-minimizing frame to
    fourth order in the ring spacing h, at the cost of two reflections per ring.

    Args:
        origins_mm: (R, 3) ring centres, world mm.
        tangents: (R, 3) unit tangents, world frame.

    Returns:
        (R, 3) unit normals, orthogonal to the tangents; the first is `_first_normal(tangents[0])`.
    """
    normals = torch.empty_like(tangents)
    normals[0] = _first_normal(tangents[0])
    for i in range(len(origins_mm) - 1):
        v1 = origins_mm[i + 1] - origins_mm[i]                              # (3,)
        normal_l = normals[i] - (2 / (v1 @ v1)) * (v1 @ normals[i]) * v1    # reflect in plane 1
        tangent_l = tangents[i] - (2 / (v1 @ v1)) * (v1 @ tangents[i]) * v1
        v2 = tangents[i + 1] - tangent_l                                     # (3,)
        c2 = v2 @ v2
        if c2 > MIN_REFLECTION:                                              # reflect in plane 2
            normals[i + 1] = normal_l - (2 / c2) * (v2 @ normal_l) * v2
        else:  # the first reflection already brought the tangent onto tangent i + 1
            normals[i + 1] = normal_l
    # Reflections keep lengths and angles; re-project only to remove rounding.
    normals = normals - (normals * tangents).sum(dim=1, keepdim=True) * tangents
    return F.normalize(normals, dim=1)


def tube(centerline_mm: Tensor | np.ndarray, level: int, *, radius_mm: float = 1.0,
         ring_spacing_mm: float = 0.5, triangulation: str = "right",
         ray_length_mm: float = DEFAULT_RAY_LENGTH_MM, tangent_sigma_mm: float = 0.0) -> Mesh:
    """The cylinder prior bent along a centerline: one ring per ring_spacing_mm of arc length.

    The centerline is resampled along its polyline, tangents are central differences of the ring
    origins, and ring frames are rotation-minimizing (double reflection), so the vertex at angle a
    does not spiral around the vessel. Topology, vertex order and hierarchy equal those of
    `cylinder` with the same number of rings (the hierarchy's nearness is measured on that
    straight cylinder). Bends sharper than the rays can represent only warn: the mesh is built.

    Args:
        centerline_mm: (N, 3) points, world mm, ordered from the ostium outwards; its float dtype
            is the mesh's (float32 for integer input).
        level: subdivision level, >= 0 (48 angles per ring at 4).
        radius_mm: distance of the vertices from the centerline, mm.
        ring_spacing_mm: arc length between rings, mm; a last piece shorter than that is dropped.
        triangulation: "right" or "equilateral" (see `cylinder`).
        ray_length_mm: length of the rays to be cast from each ring; a radius of curvature below it
            gives a warning naming the point.
        tangent_sigma_mm: when > 0, the ring tangents are smoothed by a Gaussian of this standard
            deviation in arc length (mm) and renormalised: the ring planes then turn gradually
            through a kink of a noisy centerline while the ring origins stay on it; the warning
            then judges the turn of the smoothed tangents from ring to ring.

    Returns:
        Mesh with vertices (R * n, 3) mm, outward faces, `rings` (ring origins, tangents, normals,
        binormals (R, 3) and arclength_mm (R,)) and `hierarchy`.
    """
    centerline_mm = torch.as_tensor(centerline_mm)
    dtype = centerline_mm.dtype if centerline_mm.is_floating_point() else torch.get_default_dtype()
    check_ring_options(level, radius_mm, ring_spacing_mm, triangulation)
    if not ray_length_mm > 0:
        raise ValueError(f"ray_length_mm must be a positive number of mm, got {ray_length_mm!r}")
    if not tangent_sigma_mm >= 0:
        raise ValueError(f"tangent_sigma_mm must be >= 0 mm, got {tangent_sigma_mm!r}")
    points_mm = _check_centerline(centerline_mm, ring_spacing_mm)      # (N, 3) float64
    if tangent_sigma_mm == 0:
        _warn_sharp_kinks(points_mm, ray_length_mm)
    origins_mm, arclength_mm = resample_centerline(points_mm, ring_spacing_mm)  # (R, 3), (R,)
    tangents = _tangents(origins_mm)                                    # (R, 3)
    if tangent_sigma_mm > 0:
        tangents = smooth_tangents(tangents, tangent_sigma_mm / ring_spacing_mm)
        _warn_sharp_turns(tangents, ring_spacing_mm, ray_length_mm)
    normals = rotation_minimizing_frames(origins_mm, tangents)          # (R, 3)
    layout = ring_layout(len(origins_mm), level, triangulation=triangulation, radius_mm=radius_mm,
                         ring_spacing_mm=ring_spacing_mm)
    frames = RingFrames(ring=layout.ring, angle_rad=layout.angle_rad, arclength_mm=arclength_mm,
                        origins_mm=origins_mm, tangents=tangents, normals=normals,
                        binormals=torch.linalg.cross(tangents, normals, dim=1))
    vertices = frames.origins_mm[frames.ring] + radius_mm * frames.directions  # (V, 3)
    return Mesh(vertices=vertices.to(dtype), faces=layout.faces, hierarchy=layout.hierarchy,
                rings=frames.to(dtype))
