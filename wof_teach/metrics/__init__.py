"""Measure segmentations and meshes: overlap, surface distances, mesh quality.

Chapter "Measuring a segmentation". See each module: overlap (Dice), surface (ASSD and HD95 between
masks in world mm, DeepMind or MONAI convention), mesh_distance (the same between meshes, or a mesh
and a mask, without voxelising), quality (triangle measures and the paper's Table 5 columns),
intersections (self-intersecting face pairs)."""

from .intersections import SelfIntersections, self_intersecting_faces, self_intersections
from .mesh_distance import mesh_to_mask_distances, mesh_to_mesh_distances, sample_surface
from .overlap import dice
from .quality import (MeshQuality, aspect_ratio, mesh_quality, mesh_quality_of_parts, min_angle_deg,
                      normal_consistency, scaled_jacobian, scaled_jacobian_emd, triangle_angles_rad)
from .surface import CONVENTIONS, SurfaceDistances, SurfacePoints, surface_distances, surface_points

__all__ = [
    "CONVENTIONS", "MeshQuality", "SelfIntersections", "SurfaceDistances", "SurfacePoints",
    "aspect_ratio", "dice", "mesh_quality", "mesh_quality_of_parts", "mesh_to_mask_distances",
    "mesh_to_mesh_distances", "min_angle_deg", "normal_consistency", "sample_surface", "scaled_jacobian",
    "scaled_jacobian_emd", "self_intersecting_faces", "self_intersections", "surface_distances",
    "surface_points", "triangle_angles_rad",
]
