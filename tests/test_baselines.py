"""Marching cubes (and remeshed) baselines: surfaces in world mm, closed and outward on any affine."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from wof_teach import baselines
from wof_teach.metrics import min_angle_deg
from wof_teach.priors import Mesh


def _ball(shape=(24, 22, 20), center=(11.5, 10.0, 9.5), radius_vox=7.0) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return np.linalg.norm(ijk - np.array(center), axis=-1) < radius_vox


def _rotated_anisotropic_affine() -> np.ndarray:
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("xyz", [20.0, -35.0, 60.0], degrees=True).as_matrix() @ np.diag([0.5, -0.4, 0.7])
    affine[:3, 3] = [10.0, -5.0, 3.0]
    return affine


def _analytic_ball(affine: np.ndarray, shape=(70, 80, 60), radius_mm=11.0) -> tuple[np.ndarray, np.ndarray]:
    """A mask of the world ball of radius_mm about the grid centre, and that centre in mm."""
    center_mm = affine[:3, :3] @ ((np.array(shape) - 1) / 2) + affine[:3, 3]
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return np.linalg.norm(ijk @ affine[:3, :3].T + affine[:3, 3] - center_mm, axis=-1) < radius_mm, center_mm


def test_vertices_lie_within_half_a_voxel_of_the_analytic_sphere_on_a_rotated_anisotropic_grid():
    affine = _rotated_anisotropic_affine()
    mask, center_mm = _analytic_ball(affine)
    vertices, _ = baselines.marching_cubes(mask, affine)
    half_voxel_mm = 0.5 * np.abs(np.diag([0.5, -0.4, 0.7])).max()
    assert np.abs(np.linalg.norm(vertices - center_mm, axis=1) - 11.0).max() < half_voxel_mm


def test_enclosed_volume_matches_the_analytic_ball_on_a_rotated_anisotropic_grid():
    affine = _rotated_anisotropic_affine()
    mask, _ = _analytic_ball(affine)
    vertices, faces = baselines.marching_cubes(mask, affine)
    assert baselines.signed_volume_mm3(vertices, faces) == pytest.approx(4 / 3 * np.pi * 11.0 ** 3, rel=0.02)


def test_remeshing_reaches_the_vertex_count_and_stays_on_the_sphere():
    affine = _rotated_anisotropic_affine()
    mask, center_mm = _analytic_ball(affine)
    vertices, faces = baselines.remeshed_marching_cubes(mask, affine, 2000)
    mesh = Mesh(torch.from_numpy(vertices), torch.from_numpy(faces))
    assert abs(len(vertices) - 2000) <= baselines.VERTEX_COUNT_RTOL * 2000
    assert np.abs(np.linalg.norm(vertices - center_mm, axis=1) - 11.0).max() < 0.35   # half a voxel
    assert baselines.signed_volume_mm3(vertices, faces) > 0
    assert float(min_angle_deg(mesh).mean()) > 45.0           # MC alone: about 40 degrees


def test_remeshing_rejects_a_vertex_count_below_a_tetrahedron():
    with pytest.raises(ValueError, match="n_vertices must be at least 4"):
        baselines.remeshed_marching_cubes(_ball(), np.eye(4), 3)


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


# --- the trivial predictor -----------------------------------------------------------------------

def test_equivalent_radius_of_a_box_on_an_anisotropic_rotated_grid_is_worked_by_hand():
    # 1000 voxels of 0.5 x 1 x 2 mm = 1000 mm^3, whatever the rotation: r = (3000 / 4 pi)^(1/3)
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("xyz", [30, -50, 70], degrees=True).as_matrix() @ np.diag([0.5, 1.0, 2.0])
    mask = np.zeros((20, 20, 20), bool)
    mask[2:12, 5:15, 8:18] = True
    assert baselines.equivalent_radius_mm(mask, affine) == pytest.approx((3000 / (4 * np.pi)) ** (1 / 3), rel=1e-12)


def test_ball_mask_holds_the_voxels_within_the_radius_in_world_mm():
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix() @ np.diag([1.0, 1.0, 2.0])
    affine[:3, 3] = [-10.0, 3.0, -20.0]
    center, radius = affine[:3, :3] @ np.array([12.3, 11.8, 10.2]) + affine[:3, 3], 6.0   # inside the grid
    mask = baselines.ball_mask(center, radius, affine, (25, 25, 20))
    for ijk in [(0, 0, 0), (12, 5, 7), (24, 24, 19)] + [tuple(v) for v in np.argwhere(mask)[:5]]:
        xyz = affine[:3, :3] @ np.array(ijk, float) + affine[:3, 3]
        assert mask[ijk] == (np.linalg.norm(xyz - center) <= radius)
    # the ball's volume: voxel count x 2 mm^3 close to 4/3 pi r^3 (within 5 %)
    assert mask.sum() * 2.0 == pytest.approx(4 / 3 * np.pi * radius**3, rel=0.05)


def test_marching_cubes_in_voxel_space_is_the_same_mesh_and_free_of_self_intersections():
    from wof_teach.metrics import self_intersections

    affine = _rotated_anisotropic_affine()
    mask, _ = _analytic_ball(affine)
    world, faces = baselines.marching_cubes(mask, affine)
    voxels, same_faces = baselines.marching_cubes(mask, affine, in_voxels=True)
    np.testing.assert_array_equal(faces, same_faces)
    np.testing.assert_allclose(voxels @ affine[:3, :3].T + affine[:3, 3], world, atol=1e-9)
    # a mesh that is not the ball's surface fails here, before the (then huge) crossing count
    assert abs(baselines.signed_volume_mm3(voxels, faces)) == pytest.approx(mask.sum(), rel=0.05)  # voxels^3
    mesh = Mesh(torch.as_tensor(voxels), torch.as_tensor(faces))
    assert len(self_intersections(mesh).pairs) == 0
