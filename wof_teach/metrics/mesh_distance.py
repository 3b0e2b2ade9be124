"""Surface distances between meshes (or a mesh and a mask) without voxelising the mesh.

Chapter "Measuring a segmentation". Positions are world mm. A predicted mesh can be compared with
the phantom's exact surface in `truth/`, or with a reference mask's marching-cubes surface, at the
mesh's own resolution instead of the image grid's.

Points are drawn uniformly by area on each surface (so every sample stands for the same area, the
continuous limit of the area-weighted "deepmind" convention of surface.py), and each point's
distance to the other surface is the exact point-to-triangle distance (libigl's AABB tree), not the
distance to the other surface's samples.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from wof_teach.baselines import marching_cubes
from wof_teach.priors import Mesh

from .surface import SurfaceDistances, _weighted_percentile

DEFAULT_POINTS = 50_000  # per surface: HD95 of two 15 mm spheres to ~0.01 mm (tests)


def sample_surface(mesh: Mesh, n_points: int, *, generator: torch.Generator) -> Tensor:
    """Points drawn uniformly by area on a triangle mesh.

    A face is drawn with probability area / total area, then a point uniformly inside it from two
    uniforms u, v: with s = sqrt(u), p = (1 - s) a + s (1 - v) b + s v c.

    Args:
        mesh: triangle mesh with positive total area, world mm.
        n_points: how many points.
        generator: the torch generator that makes the draw reproducible.

    Returns:
        (n_points, 3) points on the surface, the mesh's dtype, world mm.
    """
    areas = mesh.face_areas.detach()                                          # (F,)
    if n_points < 1 or not float(areas.sum()) > 0:
        raise ValueError(f"need n_points >= 1 and a mesh of positive area, got n_points="
                         f"{n_points} and area {float(areas.sum())}")
    face = torch.multinomial(areas / areas.sum(), n_points, replacement=True,
                             generator=generator)                             # (N,)
    u, v = torch.rand(2, n_points, 1, generator=generator, dtype=mesh.vertices.dtype)  # (N, 1) each
    s = u.sqrt()
    a, b, c = mesh.vertices.detach()[mesh.faces[face]].unbind(dim=1)           # (N, 3) each
    return (1 - s) * a + s * (1 - v) * b + s * v * c                           # (N, 3)


def mesh_to_mesh_distances(prediction: Mesh, reference: Mesh, *, generator: torch.Generator,
                           n_points: int = DEFAULT_POINTS) -> SurfaceDistances:
    """ASSD, HD95 and HD between two triangle surfaces, world mm.

    Directed distances run from `n_points` area-uniform samples on one surface to the exact nearest
    point of the other. ASSD pools both directions weighted by surface area; HD95 is the max of the
    two directed 95th percentiles; HD is the largest sampled distance (a lower bound of the true
    Hausdorff distance, reached as n_points grows).

    Args:
        prediction: triangle mesh, world mm.
        reference: triangle mesh, world mm (e.g. the exact surface of a phantom).
        generator: seeds the samples.
        n_points: samples per surface.

    Returns:
        SurfaceDistances in mm.
    """
    import igl  # the exact point-to-triangle distances

    directed, areas = [], []
    for source, target in ((prediction, reference), (reference, prediction)):
        points = sample_surface(source, n_points, generator=generator).double().numpy()  # (N, 3)
        sq_mm2 = igl.point_mesh_squared_distance(
            points, target.vertices.detach().double().numpy(), target.faces.numpy())[0]
        directed.append(np.sqrt(np.maximum(sq_mm2, 0.0)))                     # (N,) mm
        areas.append(float(source.face_areas.detach().sum()))
    d_pr, d_rp = directed
    weights = np.ones(n_points)
    return SurfaceDistances(
        assd_mm=(areas[0] * d_pr.mean() + areas[1] * d_rp.mean()) / (areas[0] + areas[1]),
        hd95_mm=max(_weighted_percentile(d_pr, weights), _weighted_percentile(d_rp, weights)),
        hd_mm=float(max(d_pr.max(), d_rp.max())),
        mean_pred_to_ref_mm=float(d_pr.mean()),
        mean_ref_to_pred_mm=float(d_rp.mean()),
    )


def mesh_to_mask_distances(prediction: Mesh, reference: np.ndarray, affine: np.ndarray, *,
                           generator: torch.Generator,
                           n_points: int = DEFAULT_POINTS) -> SurfaceDistances:
    """Surface distances between a mesh and a mask's surface (its marching cubes at level 0.5).

    Args:
        prediction: triangle mesh, world mm.
        reference: (I, J, K) bool mask, True = inside; not empty.
        affine: (4, 4) voxel index -> world mm of the mask.
        generator: seeds the samples.
        n_points: samples per surface.

    Returns:
        SurfaceDistances in mm (`mesh_to_mesh_distances` against the mask's surface).
    """
    vertices, faces = marching_cubes(reference, affine)                       # world mm
    surface = Mesh(torch.from_numpy(vertices), torch.from_numpy(faces))
    return mesh_to_mesh_distances(prediction, surface, generator=generator, n_points=n_points)
