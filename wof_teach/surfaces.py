"""Meshes from radii, and meshes back to voxel masks on an image grid.

Chapter "Message passing" (first end-to-end fit). Positions are world mm; voxelisation works in
the image's voxel index space, reached through the affine, so any rotated, anisotropic or
flipped grid gives the mask that lies under the mesh.
"""

from __future__ import annotations

import numpy as np
import pyvista as pv
import torch
from torch import Tensor

from wof_teach import raycast
from wof_teach.priors import Mesh


def mesh_from_radii(template: Mesh, origins_mm: Tensor, directions: Tensor, radii_mm: Tensor) -> Mesh:
    """The template with vertex v moved to origin_v + r_v * direction_v (connectivity unchanged).

    Args:
        template: the prior (icosphere, cylinder, tube) whose faces the result keeps.
        origins_mm: (V, 3) ray starts, world mm.
        directions: (V, 3) unit ray directions.
        radii_mm: (V,) distance along each ray, mm.
    """
    vertices = raycast.vertices_from_radii(origins_mm, directions, radii_mm)          # (V, 3)
    return Mesh(vertices.to(template.vertices.dtype), template.faces)


def voxelize(mesh: Mesh, affine: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) bool: the voxel centres inside a closed mesh, on the grid `affine` describes.

    Uses VTK's polygon-to-stencil filter (through pyvista) on the mesh carried into voxel index
    coordinates.

    Args:
        mesh: closed triangle mesh, world mm.
        affine: (4, 4) voxel index -> world mm of the target image.
        shape: (I, J, K) of the target image.
    """
    affine = np.asarray(affine, dtype=np.float64)
    vertices = mesh.vertices.detach().cpu().double().numpy()
    ijk = np.linalg.solve(affine[:3, :3], (vertices - affine[:3, 3]).T).T              # (V, 3) voxel coords
    faces = mesh.faces.cpu().numpy()
    cells = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    surface = pv.PolyData(ijk, cells)
    grid = pv.ImageData(dimensions=tuple(int(n) for n in shape), spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0))
    stencil = surface.voxelize_binary_mask(reference_volume=grid)
    values = np.asarray(stencil.point_data[stencil.point_data.keys()[0]])
    return values.reshape(tuple(shape)[::-1]).transpose(2, 1, 0).astype(bool)        # VTK is x-fastest
