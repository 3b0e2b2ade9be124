"""Dice, ASSD and HD95 on masks and meshes: closed forms, other libraries, any affine."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import ndimage
from scipy.spatial.transform import Rotation

from wof_teach import metrics, priors

R_SMALL_MM, R_LARGE_MM, OFFSET_MM = 10.0, 11.0, 2.0   # two balls, centres OFFSET_MM apart along x
# the reference packages warn about their own deprecated imports; not ours to fix
pytestmark = [pytest.mark.filterwarnings("ignore::DeprecationWarning"),
              pytest.mark.filterwarnings("ignore::FutureWarning")]
SPACING_MM = np.array([0.5, 0.4, 0.4])
SKEWED_SPACING_MM = np.array([0.5, -0.4, 0.6])         # flipped j, anisotropic


def _grid_affine(linear: np.ndarray, shape) -> np.ndarray:
    """Affine with the given linear part whose grid centre sits at the world origin."""
    affine = np.eye(4)
    affine[:3, :3] = linear
    affine[:3, 3] = -linear @ ((np.array(shape) - 1) / 2)
    return affine


def _two_balls(affine: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    xyz = ijk @ affine[:3, :3].T + affine[:3, 3]                          # (I, J, K, 3) mm
    small = np.linalg.norm(xyz, axis=-1) < R_SMALL_MM
    large = np.linalg.norm(xyz - [OFFSET_MM, 0.0, 0.0], axis=-1) < R_LARGE_MM
    return small, large


def _closed_form() -> dict[str, float]:
    """DSC (lens volume) and the sphere-to-sphere distance distributions (Archimedes: the x
    coordinate of an area-uniform point on a sphere is uniform), integrated on a fine grid."""
    d, r1, r2 = OFFSET_MM, R_SMALL_MM, R_LARGE_MM
    lens = math.pi * (r1 + r2 - d) ** 2 * (d ** 2 + 2 * d * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12 * d)
    dice = 2 * lens / (4 / 3 * math.pi * (r1 ** 3 + r2 ** 3))
    t = np.linspace(-1.0, 1.0, 2_000_001)
    small_to_large = np.abs(np.sqrt(r1 ** 2 + d ** 2 - 2 * r1 * d * t) - r2)
    large_to_small = np.abs(np.sqrt(r2 ** 2 + d ** 2 + 2 * r2 * d * t) - r1)
    a1, a2 = r1 ** 2, r2 ** 2                                             # areas up to 4 pi
    return {"dice": dice,
            "assd_mm": (a1 * small_to_large.mean() + a2 * large_to_small.mean()) / (a1 + a2),
            "hd95_mm": max(np.percentile(small_to_large, 95), np.percentile(large_to_small, 95))}


# ---------------------------------------------------------------- Dice


def test_dice_of_two_empty_masks_is_one():
    empty = np.zeros((3, 3, 3), bool)
    assert metrics.dice(empty, empty) == 1.0


def test_dice_of_an_empty_and_a_full_mask_is_zero():
    full = np.zeros((3, 3, 3), bool)
    full[1, 1, 1] = True
    assert metrics.dice(np.zeros_like(full), full) == 0.0


# ---------------------------------------------------------------- surface distances on masks


@pytest.mark.parametrize("convention", ["deepmind", "monai"])
def test_offset_balls_match_the_closed_form_within_half_a_voxel(convention):
    shape = (64, 64, 64)
    affine = _grid_affine(np.diag(SPACING_MM), shape)
    small, large = _two_balls(affine, shape)
    expected = _closed_form()
    got = metrics.surface_distances(small, large, affine, convention=convention)
    half_voxel = SPACING_MM.max() / 2
    assert metrics.dice(small, large) == pytest.approx(expected["dice"], abs=0.01)
    assert got.assd_mm == pytest.approx(expected["assd_mm"], abs=half_voxel)
    assert got.hd95_mm == pytest.approx(expected["hd95_mm"], abs=half_voxel)


@pytest.mark.parametrize("convention", ["deepmind", "monai"])
def test_rotated_flipped_anisotropic_grid_gives_the_same_mm_within_one_voxel(convention):
    shape = (64, 72, 52)
    plain = _grid_affine(np.diag(SPACING_MM), (64, 64, 64))
    rotation = Rotation.from_euler("xyz", [25.0, -40.0, 70.0], degrees=True).as_matrix()
    skewed = _grid_affine(rotation @ np.diag(SKEWED_SPACING_MM), shape)
    ref = metrics.surface_distances(*_two_balls(plain, (64, 64, 64)), plain, convention=convention)
    got = metrics.surface_distances(*_two_balls(skewed, shape), skewed, convention=convention)
    one_voxel = np.abs(SKEWED_SPACING_MM).max()
    assert got.assd_mm == pytest.approx(ref.assd_mm, abs=one_voxel)
    assert got.hd95_mm == pytest.approx(ref.hd95_mm, abs=one_voxel)


def _random_masks(seed: int, shape=(22, 20, 18)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return tuple(ndimage.gaussian_filter(rng.random(shape), 2.0) > 0.5 for _ in range(2))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_monai_convention_equals_monai(seed):
    from monai.metrics import compute_average_surface_distance, compute_hausdorff_distance

    pred, ref = _random_masks(seed)
    spacing = tuple(SPACING_MM)
    got = metrics.surface_distances(pred, ref, np.diag([*spacing, 1.0]), convention="monai")
    as_tensor = lambda m: torch.from_numpy(m[None, None].astype(np.float32))  # noqa: E731 (B, C, ...)
    hd95 = compute_hausdorff_distance(as_tensor(pred), as_tensor(ref), percentile=95, spacing=spacing)
    assd = compute_average_surface_distance(as_tensor(pred), as_tensor(ref), symmetric=True,
                                            spacing=spacing)
    # the 1e-6: the percentile is taken as MONAI takes it (torch.quantile in float32)
    assert got.hd95_mm == pytest.approx(float(hd95), abs=1e-6)
    assert got.assd_mm == pytest.approx(float(assd), abs=1e-6)


@pytest.mark.parametrize("seed, spacing", [(0, (1.0, 1.0, 1.0)), (1, (0.5, 0.4, 1.2)), (2, (2.0, 0.7, 0.9))])
def test_deepmind_convention_equals_the_surface_distance_package(seed, spacing):
    import surface_distance

    pred, ref = _random_masks(seed)
    got = metrics.surface_distances(pred, ref, np.diag([*spacing, 1.0]))
    theirs = surface_distance.compute_surface_distances(ref, pred, spacing)  # (gt, pred)
    ref_to_pred, pred_to_ref = surface_distance.compute_average_surface_distance(theirs)
    assert got.hd95_mm == pytest.approx(surface_distance.compute_robust_hausdorff(theirs, 95), abs=1e-9)
    assert got.mean_pred_to_ref_mm == pytest.approx(pred_to_ref, abs=1e-9)
    assert got.mean_ref_to_pred_mm == pytest.approx(ref_to_pred, abs=1e-9)


def test_one_voxel_has_the_surface_area_of_its_marching_cubes_octahedron():
    # A single voxel's surfels are 8 corner triangles of side sqrt(2)/2 (one octahedron): area
    # 2 sqrt(3) (sqrt(2)/2)^2 = sqrt(3) voxel faces; on a 2 x 2 x 2 mm grid, 4 sqrt(3) mm^2.
    mask = np.zeros((3, 3, 3), bool)
    mask[1, 1, 1] = True
    points = metrics.surface_points(mask, np.diag([2.0, 2.0, 2.0, 1.0]))
    assert len(points.points_mm) == 8
    assert points.weights.sum() == pytest.approx(4 * math.sqrt(3))


def test_identical_masks_are_zero_apart():
    pred, _ = _random_masks(0)
    got = metrics.surface_distances(pred, pred, np.eye(4))
    assert got.assd_mm == got.hd95_mm == got.hd_mm == 0.0


@pytest.mark.parametrize("which", ["prediction", "reference"])
def test_an_empty_mask_is_a_clear_error(which):
    full, empty = _random_masks(0)[0], np.zeros((22, 20, 18), bool)
    pair = (empty, full) if which == "prediction" else (full, empty)
    with pytest.raises(ValueError, match=f"{which} mask is empty"):
        metrics.surface_distances(*pair, np.eye(4))


def test_unknown_convention_is_a_clear_error():
    pred, ref = _random_masks(0)
    with pytest.raises(ValueError, match="convention must be one of"):
        metrics.surface_distances(pred, ref, np.eye(4), convention="itk")


# ---------------------------------------------------------------- meshes


def _sphere(radius_mm: float, center_mm=(0.0, 0.0, 0.0), level: int = 5) -> priors.Mesh:
    ico = priors.icosphere(level, dtype=torch.float64)
    return priors.Mesh(ico.vertices * radius_mm + torch.tensor(center_mm, dtype=torch.float64), ico.faces)


def test_mesh_to_mesh_distances_of_offset_spheres_match_the_closed_form():
    small = _sphere(R_SMALL_MM)
    large = _sphere(R_LARGE_MM, (OFFSET_MM, 0.0, 0.0))
    got = metrics.mesh_to_mesh_distances(small, large, generator=torch.Generator().manual_seed(0))
    expected = _closed_form()
    assert got.assd_mm == pytest.approx(expected["assd_mm"], abs=0.02)
    assert got.hd95_mm == pytest.approx(expected["hd95_mm"], abs=0.02)


def test_surface_samples_lie_on_the_mesh_and_repeat_with_the_seed():
    sphere = _sphere(R_SMALL_MM, level=2)
    a = metrics.sample_surface(sphere, 500, generator=torch.Generator().manual_seed(3))
    b = metrics.sample_surface(sphere, 500, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert float(a.norm(dim=1).max()) <= R_SMALL_MM + 1e-9          # inside the circumsphere
    assert float(a.norm(dim=1).min()) > R_SMALL_MM * 0.95           # and on the faces


def test_mesh_to_mask_distance_of_a_sphere_to_its_own_ball_is_under_half_a_voxel():
    shape = (64, 64, 64)
    affine = _grid_affine(np.diag(SPACING_MM), shape)
    ball, _ = _two_balls(affine, shape)
    got = metrics.mesh_to_mask_distances(_sphere(R_SMALL_MM), ball, affine,
                                         generator=torch.Generator().manual_seed(0))
    assert got.hd95_mm < SPACING_MM.max() / 2
