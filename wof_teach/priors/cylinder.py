"""Build the cylinder prior: rings of equally spaced vertices along a straight axis, ends open.

Chapter "Geometric priors". Positions in mm; the axis is +z from the origin, angle 0 on +x."""

from __future__ import annotations

import math

import torch

from .mesh import Mesh
from .rings import TRIANGULATIONS, RingFrames, n_angles, ring_layout

DEFAULT_LENGTH_MM = 16.0  # 33 rings at 0.5 mm: every level down to 0 keeps whole rings
RING_COUNT_TOL = 1e-9     # so that a length of exactly 16 mm at 0.5 mm gives 33 rings, not 32


def equilateral_ring_spacing_mm(level: int, radius_mm: float = 1.0) -> float:
    """The ring spacing at which the "equilateral" scheme's triangles are (nearly) equilateral.

    A triangle has one side on a ring, the chord c = 2 radius sin(pi / n) between neighbouring
    angles, and its apex on the next ring, turned by half a step: it is equilateral when the rings
    are the triangle's height apart, c * sqrt(3) / 2 (up to the chord's small sagitta).
    e.g. level 4, radius 1 mm: c = 0.1308 mm -> 0.1133 mm, much denser than the paper's 0.5 mm.
    """
    chord_mm = 2 * radius_mm * math.sin(math.pi / n_angles(level))
    return chord_mm * math.sqrt(3) / 2


def n_rings_for(length_mm: float, ring_spacing_mm: float) -> int:
    """Rings at 0, spacing, 2 spacing, ... up to length_mm: floor(length / spacing) + 1."""
    return math.floor(length_mm / ring_spacing_mm + RING_COUNT_TOL) + 1


def check_ring_options(level: int, radius_mm: float, ring_spacing_mm: float,
                       triangulation: str) -> None:
    """Raise ValueError for options no ring prior can use (shared with tube)."""
    if isinstance(level, bool) or not isinstance(level, int) or level < 0:
        raise ValueError(f"level must be an int >= 0, got {level!r}")
    for name, value in (("radius_mm", radius_mm), ("ring_spacing_mm", ring_spacing_mm)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of mm, got {value!r}")
    if triangulation not in TRIANGULATIONS:
        raise ValueError(f"triangulation must be one of {TRIANGULATIONS}, got {triangulation!r}")


def cylinder(level: int, *, length_mm: float = DEFAULT_LENGTH_MM, radius_mm: float = 1.0,
             ring_spacing_mm: float = 0.5, triangulation: str = "right",
             dtype: torch.dtype = torch.float32) -> Mesh:
    """An open cylinder (no caps: the tube prior before it is bent) along +z.

    Ring r is the circle of radius_mm at z = r * ring_spacing_mm, with 3 * 2^level vertices at
    angles (j + s / 2) * 2 pi / n, j = 0..n-1, where s = 1 on odd rings of the "equilateral" scheme
    and 0 otherwise; no angle is repeated at the seam. "right" splits each quad between rings into
    two right-angled triangles (minimum angle at most 45 degrees); "equilateral" staggers the rings
    so triangles approach equilateral when ring_spacing_mm is near equilateral_ring_spacing_mm.

    The hierarchy holds the coarser levels k < level that keep at least two rings: every
    2^(level - k)-th ring and angle, i.e.
    `cylinder(k, ring_spacing_mm=ring_spacing_mm * 2^(level - k))`, whose vertices are the first
    ones of this mesh.

    Args:
        level: subdivision level, >= 0 (the paper's tube GEM-UNet uses 4, 2 and 1: 48, 12 and 6
            angles).
        length_mm: axial extent; rings are placed up to it, >= ring_spacing_mm.
        radius_mm: cylinder radius, mm.
        ring_spacing_mm: distance between rings at this level, mm (the paper: 0.5 mm at level 4).
        triangulation: "right" or "equilateral".
        dtype: float dtype of the positions.

    Returns:
        Mesh with vertices (R * n, 3) mm, outward faces (2 (R - 1) n, 3), `rings` (origins
        (0, 0, z), tangents +z, normals +x, binormals +y) and `hierarchy`.
    """
    check_ring_options(level, radius_mm, ring_spacing_mm, triangulation)
    if not (math.isfinite(length_mm) and length_mm >= ring_spacing_mm):
        raise ValueError(f"length_mm must be at least one ring spacing ({ring_spacing_mm} mm) "
                         f"so the cylinder has two rings, got {length_mm!r}")
    n_rings = n_rings_for(length_mm, ring_spacing_mm)
    layout = ring_layout(n_rings, level, triangulation=triangulation, radius_mm=radius_mm,
                         ring_spacing_mm=ring_spacing_mm)
    arclength_mm = ring_spacing_mm * torch.arange(n_rings, dtype=torch.float64)  # (R,)
    axes = torch.eye(3, dtype=torch.float64)
    origins_mm = arclength_mm[:, None] * axes[2]          # (R, 3) on the z axis
    frames = RingFrames(ring=layout.ring, angle_rad=layout.angle_rad,
                        arclength_mm=arclength_mm, origins_mm=origins_mm,
                        tangents=axes[2].repeat(n_rings, 1), normals=axes[0].repeat(n_rings, 1),
                        binormals=axes[1].repeat(n_rings, 1))
    vertices = frames.origins_mm[frames.ring] + radius_mm * frames.directions  # (V, 3)
    return Mesh(vertices=vertices.to(dtype), faces=layout.faces, hierarchy=layout.hierarchy,
                rings=frames.to(dtype))

