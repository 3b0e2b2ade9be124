"""Geometric priors: icosphere, cylinder and tube templates, their hierarchy and triangle quality.

Chapter "Geometric priors". See each module: mesh (the container), hierarchy (coarse levels and
parent maps), icosphere, rings (the ring grid), cylinder, tube, quality."""

from .cylinder import cylinder, equilateral_ring_spacing_mm
from .hierarchy import Children, Hierarchy
from .icosphere import SphereCoords, icosphere, icosphere_counts, spherical_angles_rad, subdivide
from .mesh import Mesh, unique_edges
from .quality import aspect_ratio, min_angle_deg, scaled_jacobian, triangle_angles_rad
from .rings import TRIANGULATIONS, RingFrames, n_angles
from .tube import resample_centerline, rotation_minimizing_frames, tube

__all__ = [
    "Children", "Hierarchy", "Mesh", "RingFrames", "SphereCoords", "TRIANGULATIONS",
    "aspect_ratio", "cylinder", "equilateral_ring_spacing_mm", "icosphere", "icosphere_counts",
    "min_angle_deg", "n_angles", "resample_centerline", "rotation_minimizing_frames",
    "scaled_jacobian", "spherical_angles_rad", "subdivide", "triangle_angles_rad", "tube",
    "unique_edges",
]
