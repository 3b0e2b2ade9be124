"""Geometric priors: icosphere, cylinder and tube templates and their hierarchy.

Chapter "Geometric priors". See each module: mesh (the container), hierarchy (coarse levels and
parent maps), icosphere, rings (the ring grid), cylinder, tube. Triangle quality lives in
wof_teach.metrics.quality (metrics may import priors, never the other way)."""

from .cylinder import cylinder, equilateral_ring_spacing_mm
from .hierarchy import Children, Hierarchy, join_hierarchies, start_offsets
from .icosphere import SphereCoords, icosphere, icosphere_counts, spherical_angles_rad, subdivide
from .mesh import Mesh, in_edge_table, join_meshes, side_keys, unique_edges
from .rings import TRIANGULATIONS, RingFrames, n_angles
from .tube import resample_centerline, rotation_minimizing_frames, tube

__all__ = [
    "Children", "Hierarchy", "Mesh", "RingFrames", "SphereCoords", "TRIANGULATIONS",
    "cylinder", "equilateral_ring_spacing_mm", "icosphere", "icosphere_counts", "in_edge_table",
    "join_hierarchies", "join_meshes",
    "n_angles", "resample_centerline", "rotation_minimizing_frames",
    "side_keys", "start_offsets", "spherical_angles_rad", "subdivide", "tube",
    "unique_edges",
]
