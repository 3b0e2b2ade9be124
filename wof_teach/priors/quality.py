"""Measure triangle quality per face: angles, aspect ratio and scaled Jacobian (VTK Verdict).

Chapter "Geometric priors" (triangulations) and chapter "Mesh quality". All measures are unitless
and invariant to scale; an equilateral triangle scores 60 degrees, 1 and 1."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .mesh import Mesh

SQRT3 = math.sqrt(3.0)


def triangle_angles_rad(mesh: Mesh) -> Tensor:
    """Interior angle at each corner of each face.

    Args:
        mesh: any triangle mesh.

    Returns:
        (F, 3) angles in rad; column i is the angle at vertex faces[:, i]; each row sums to pi.
    """
    corners = mesh.vertices[mesh.faces]               # (F, 3, 3) corner, xyz
    to_next = corners.roll(-1, dims=1) - corners      # (F, 3, 3) corner i -> corner i + 1
    to_prev = corners.roll(1, dims=1) - corners       # (F, 3, 3) corner i -> corner i - 1
    sin_part = torch.linalg.cross(to_next, to_prev, dim=2).norm(dim=2)  # (F, 3) |u||v| sin
    cos_part = (to_next * to_prev).sum(dim=2)                           # (F, 3) |u||v| cos
    return torch.atan2(sin_part, cos_part)  # atan2 stays accurate for angles near 0 and pi


def min_angle_deg(mesh: Mesh) -> Tensor:
    """(F,) smallest interior angle of each face, degrees (60 equilateral, 45 right isosceles)."""
    return torch.rad2deg(triangle_angles_rad(mesh).min(dim=1).values)


def aspect_ratio(mesh: Mesh) -> Tensor:
    """(F,) Verdict aspect ratio h_max (a + b + c) / (4 sqrt(3) area).

    h_max is the longest side. 1 for equilateral, (1 + sqrt(2)) / sqrt(3) = 1.3938 for a right
    isosceles triangle, inf for a degenerate one.
    """
    corners = mesh.vertices[mesh.faces]                                   # (F, 3, 3)
    sides = (corners.roll(-1, dims=1) - corners).norm(dim=2)              # (F, 3) a, b, c
    return sides.max(dim=1).values * sides.sum(dim=1) / (4 * SQRT3 * mesh.face_areas)


def scaled_jacobian(mesh: Mesh) -> Tensor:
    """(F,) Verdict scaled Jacobian (2 / sqrt(3)) min_i sin(angle_i), in [0, 1].

    1 for equilateral, sqrt(2/3) = 0.8165 for a right isosceles triangle, 0 for a degenerate one.
    """
    return (2 / SQRT3) * torch.sin(triangle_angles_rad(mesh)).min(dim=1).values
