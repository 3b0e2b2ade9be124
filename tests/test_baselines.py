"""Marching cubes baseline: surfaces in world mm, closed and outward on any affine."""

from __future__ import annotations

import numpy as np
import pytest
from skimage import measure

from wof_teach import baselines


def _ball(shape=(24, 22, 20), center=(11.5, 10.0, 9.5), radius_vox=7.0) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return np.linalg.norm(ijk - np.array(center), axis=-1) < radius_vox


def test_same_surface_as_scikit_image_in_voxel_space():
    mask = _ball()
    vertices, faces = baselines.marching_cubes(mask, np.eye(4))
    ref_v, ref_f, _, _ = measure.marching_cubes(np.pad(mask.astype(np.float32), 1), 0.5)
    assert len(vertices) == len(ref_v) and len(faces) == len(ref_f)
    np.testing.assert_allclose(np.sort(vertices, axis=0), np.sort(ref_v - 1.0, axis=0), atol=1e-6)


@pytest.mark.parametrize("flip", [1.0, -1.0])
def test_faces_point_outward_and_volume_matches_on_a_flipped_anisotropic_affine(flip):
    mask = _ball()
    affine = np.diag([0.5 * flip, 0.4, 1.2, 1.0])
    affine[:3, 3] = [10.0, -5.0, 3.0]
    vertices, faces = baselines.marching_cubes(mask, affine)
    volume = baselines.signed_volume_mm3(vertices, faces)
    voxel_volume = mask.sum() * 0.5 * 0.4 * 1.2
    assert volume > 0
    assert volume == pytest.approx(voxel_volume, rel=0.05)


def test_vertices_land_in_world_mm():
    mask = _ball()
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    vertices, _ = baselines.marching_cubes(mask, affine)
    center_mm = 2.0 * np.array([11.5, 10.0, 9.5])
    radii = np.linalg.norm(vertices - center_mm, axis=1)
    assert abs(np.median(radii) - 14.0) < 1.0            # 7 voxels of 2 mm


def test_signed_volume_of_a_unit_tetrahedron():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert baselines.signed_volume_mm3(v, f) == pytest.approx(1 / 6)


def test_empty_mask_is_a_clear_error():
    with pytest.raises(ValueError, match="mask is empty"):
        baselines.marching_cubes(np.zeros((4, 4, 4), bool), np.eye(4))
