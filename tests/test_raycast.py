"""wof_teach.raycast: trilinear sampling in world mm on any affine, and radii along rays."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import map_coordinates

from wof_teach import raycast


def _random_affine(rng: np.random.Generator, flip: bool = True) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))                     # a random rotation (or reflection)
    spacing = rng.uniform(0.3, 1.5, size=3)
    if flip:
        spacing *= rng.choice([-1.0, 1.0], size=3)
    affine = np.eye(4)
    affine[:3, :3] = q * spacing
    affine[:3, 3] = rng.uniform(-50, 50, size=3)
    return affine


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_ray_peaks_at_the_one_bright_voxel():
    volume = torch.zeros(5, 5, 5)
    volume[2, 2, 2] = 1000.0
    samples = raycast.sample_rays(volume, torch.eye(4), torch.tensor([[2.0, 2.0, 0.0]]),
                                  torch.tensor([[0.0, 0.0, 1.0]]), n_samples=4, step_mm=1.0, fill=0.0)
    np.testing.assert_allclose(samples.numpy(), [[0.0, 1000.0, 0.0, 0.0]], atol=1e-4)


def test_half_way_between_voxels_is_the_average():
    volume = torch.zeros(5, 5, 5)
    volume[2, 2, 2] = 1000.0
    samples = raycast.sample_rays(volume, torch.eye(4), torch.tensor([[2.0, 2.0, 0.0]]),
                                  torch.tensor([[0.0, 0.0, 1.0]]), n_samples=3, step_mm=0.75, fill=0.0)
    # z = 0.75, 1.5, 2.25: nothing yet, half-way to the bright voxel, a quarter past it
    np.testing.assert_allclose(samples.numpy(), [[0.0, 500.0, 750.0]], atol=1e-3)


@pytest.mark.parametrize("seed", range(5))
def test_equals_map_coordinates_on_rotated_anisotropic_flipped_affines(seed):
    rng = np.random.default_rng(seed)
    volume = rng.normal(0.0, 300.0, size=(23, 19, 17))
    affine = _random_affine(rng)
    center_mm = affine[:3, :3] @ (np.array(volume.shape) / 2) + affine[:3, 3]
    origins = center_mm + rng.normal(0, 3, size=(40, 3))
    directions = _unit(rng, 40)
    got = raycast.sample_rays(torch.tensor(volume), torch.tensor(affine), torch.tensor(origins),
                              torch.tensor(directions), n_samples=30, step_mm=0.7, fill=-1024.0)
    t = 0.7 * np.arange(1, 31)
    pts = origins[:, None] + t[None, :, None] * directions[:, None]                # (R, S, 3)
    ijk = np.linalg.solve(affine[:3, :3], (pts.reshape(-1, 3) - affine[:3, 3]).T)  # (3, R*S)
    ref = map_coordinates(volume, ijk, order=1, mode="grid-constant", cval=-1024.0, prefilter=False)
    np.testing.assert_allclose(got.numpy().ravel(), ref, atol=1e-3)


def test_float32_matches_the_float64_reference_closely():
    rng = np.random.default_rng(9)
    volume = rng.normal(0.0, 300.0, size=(30, 30, 30))
    affine = _random_affine(rng)
    center = affine[:3, :3] @ np.full(3, 15.0) + affine[:3, 3]
    args = (torch.tensor(center[None]).repeat(64, 1), torch.tensor(_unit(rng, 64)), 40, 0.5)
    f64 = raycast.sample_rays(torch.tensor(volume), torch.tensor(affine), *args)
    f32 = raycast.sample_rays(torch.tensor(volume, dtype=torch.float32), torch.tensor(affine), *args)
    assert f32.dtype == torch.float32
    np.testing.assert_allclose(f32.numpy(), f64.numpy(), atol=0.05)


def test_outside_the_volume_reads_the_fill_value():
    samples = raycast.sample_rays(torch.ones(4, 4, 4), torch.eye(4), torch.tensor([[10.0, 10.0, 10.0]]),
                                  torch.tensor([[1.0, 0.0, 0.0]]), n_samples=5, step_mm=1.0)
    assert torch.all(samples == raycast.AIR_HU)


def test_batched_subjects_equal_one_by_one():
    rng = np.random.default_rng(3)
    vols = torch.tensor(rng.normal(size=(2, 12, 11, 10)))
    affs = torch.tensor(np.stack([_random_affine(rng), _random_affine(rng)]))
    origins = torch.tensor(rng.normal(0, 2, size=(2, 7, 3)))
    dirs = torch.tensor(np.stack([_unit(rng, 7), _unit(rng, 7)]))
    both = raycast.RayCaster(vols, affs).sample(origins, dirs, 9, 0.4)
    for b in range(2):
        one = raycast.sample_rays(vols[b], affs[b], origins[b], dirs[b], 9, 0.4)
        torch.testing.assert_close(both[b], one, atol=1e-10, rtol=0)


def test_sampling_is_differentiable_with_respect_to_the_image():
    rng = np.random.default_rng(4)
    volume = torch.tensor(rng.normal(size=(6, 6, 6)), requires_grad=True)
    origins = torch.full((3, 3), 2.5, dtype=torch.float64)
    dirs = torch.tensor(_unit(rng, 3))
    assert torch.autograd.gradcheck(
        lambda v: raycast.sample_rays(v, torch.eye(4, dtype=torch.float64), origins, dirs, 4, 0.6),
        (volume,), atol=1e-8)


def test_rays_split_over_threads_give_the_same_samples():
    rng = np.random.default_rng(5)
    volume = torch.tensor(rng.normal(size=(20, 20, 20)))
    origins = torch.full((101, 3), 10.0, dtype=torch.float64)            # an odd ray count
    dirs = torch.tensor(_unit(rng, 101))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        single = raycast.sample_rays(volume, torch.eye(4), origins, dirs, 12, 0.5)
        torch.set_num_threads(3)
        split = raycast.sample_rays(volume, torch.eye(4), origins, dirs, 12, 0.5)
    finally:
        torch.set_num_threads(threads)
    torch.testing.assert_close(split, single, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kwargs, message", [
    ({"directions": torch.tensor([[2.0, 0.0, 0.0]])}, "unit vectors"),
    ({"directions": torch.tensor([[1.0, 0.0]])}, r"must both be \(R, 3\)"),
    ({"n_samples": 0}, "n_samples must be at least 1"),
    ({"step_mm": 0.0}, "step_mm must be positive"),
    ({"affine": torch.zeros(4, 4)}, "affine is singular"),
    ({"volume": torch.zeros(4, 4)}, r"volume must be \(I, J, K\)"),
])
def test_bad_arguments_are_named(kwargs, message):
    args = {"volume": torch.zeros(4, 4, 4), "affine": torch.eye(4), "origins": torch.zeros(1, 3),
            "directions": torch.tensor([[1.0, 0.0, 0.0]]), "n_samples": 3, "step_mm": 1.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        raycast.sample_rays(**args)


def test_normalize_hu_maps_the_window_to_minus_one_one():
    out = raycast.normalize_hu(torch.tensor([-2000.0, -1000.0, 0.0, 1000.0, 5000.0]), (-1000.0, 1000.0))
    torch.testing.assert_close(out, torch.tensor([-1.0, -1.0, 0.0, 1.0, 1.0]))


def test_radii_to_vertices_and_back_is_exact():
    rng = np.random.default_rng(6)
    origins = torch.tensor(rng.normal(size=(50, 3)))
    dirs = torch.tensor(_unit(rng, 50))
    radii = torch.tensor(rng.uniform(1, 80, size=50))
    back = raycast.radii_from_vertices(origins, dirs, raycast.vertices_from_radii(origins, dirs, radii))
    torch.testing.assert_close(back, radii, atol=1e-12, rtol=0)


def test_implicit_radii_of_an_off_centre_sphere_are_exact():
    center, r = np.array([1.0, -2.0, 0.5]), 20.0
    seed = np.array([4.0, 0.0, 0.0])
    dirs = _unit(np.random.default_rng(7), 200)
    got = raycast.radii_from_implicit(lambda p: np.linalg.norm(p - center, axis=1) - r, seed, dirs, 60.0)
    off = seed - center
    b = dirs @ off
    np.testing.assert_allclose(got, -b + np.sqrt(b**2 - off @ off + r**2), atol=1e-9)


def test_implicit_radii_need_the_origin_inside():
    with pytest.raises(ValueError, match="1 ray origins are outside"):
        raycast.radii_from_implicit(lambda p: np.linalg.norm(p, axis=1) - 1.0, np.array([5.0, 0, 0]),
                                    np.array([[1.0, 0.0, 0.0]]), 10.0)


def _ball_rays(spacing_mm: float, radius_mm: float, n_rays: int = 500):
    """A ball in a rotated anisotropic phantom grid, and rays from a point off its centre."""
    from data_synth import ct, shapes

    rng = np.random.default_rng(8)
    center = np.array([3.0, -2.0, 1.0])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    grid = ct.make_grid(center, np.full(3, 2 * radius_mm + 8), np.array([1.0, 1.0, 1.3]) * spacing_mm,
                        q, np.array([1.0, -1.0, 1.0]))
    ball = shapes.Ellipsoid(center, np.eye(3), np.full(3, radius_mm))
    occupancy, masks = ct.paint(grid, [ct.Layer("ball", ball, 1.0)], 0.0, keep=frozenset({"ball"}))
    seed = center + np.array([2.0, 1.0, -1.5])
    dirs = _unit(rng, n_rays)
    offset = seed - center
    b = dirs @ offset
    exact = -b + np.sqrt(b**2 - offset @ offset + radius_mm**2)
    return grid, occupancy, masks["ball"], seed, dirs, exact


def test_a_partial_volume_ball_gives_its_radius_within_a_tenth_of_a_voxel():
    grid, occupancy, _, seed, dirs, exact = _ball_rays(spacing_mm=1.0, radius_mm=20.0)
    got = raycast.radii_from_mask(torch.tensor(occupancy, dtype=torch.float64), torch.tensor(grid.affine),
                                  torch.tensor(seed).repeat(len(dirs), 1), torch.tensor(dirs), max_mm=40.0)
    err_vox = np.abs(got.radii_mm.numpy() - exact) / grid.spacing_mm.max()
    assert err_vox.max() < 0.1, f"worst ray off by {err_vox.max():.3f} voxel"


def test_a_binary_ball_mask_gives_its_radius_within_half_a_voxel():
    grid, _, mask, seed, dirs, exact = _ball_rays(spacing_mm=1.0, radius_mm=20.0)
    got = raycast.radii_from_mask(torch.tensor(mask), torch.tensor(grid.affine),
                                  torch.tensor(seed).repeat(len(dirs), 1), torch.tensor(dirs), max_mm=40.0)
    err_vox = np.abs(got.radii_mm.numpy() - exact) / grid.spacing_mm.max()
    assert err_vox.max() < 0.5, f"worst ray off by {err_vox.max():.3f} voxel"


def test_mask_radii_need_the_origin_inside():
    with pytest.raises(ValueError, match="ray origins lie outside the mask"):
        raycast.radii_from_mask(torch.zeros(5, 5, 5, dtype=torch.bool), torch.eye(4),
                                torch.full((1, 3), 2.0), torch.tensor([[1.0, 0.0, 0.0]]), max_mm=3.0)


@pytest.fixture(scope="module")
def heart_subject():
    from data_synth import cohort

    subject, truth = cohort.make_subject("heart", 31, spacing_mm=np.array([1.2, 1.2, 1.5]))
    from data_synth.phantom import Phantom

    return subject, Phantom.from_dict(truth["phantom"])


def test_mask_radii_agree_with_exact_radii_on_a_phantom(heart_subject):
    subject, phantom = heart_subject
    seed = subject.landmarks_mm["pericardium_center"]
    dirs = _unit(np.random.default_rng(10), 800)
    exact = raycast.radii_from_implicit(phantom.structure("pericardium").sdf, seed, dirs, 150.0)
    got = raycast.radii_from_mask(torch.tensor(subject.masks["pericardium"]), torch.tensor(subject.affine),
                                  torch.tensor(seed).repeat(len(dirs), 1), torch.tensor(dirs), max_mm=150.0)
    err_vox = np.abs(got.radii_mm.numpy() - exact) / subject.spacing_mm.max()
    # A mask is off the surface by up to half a voxel across it; a ray that meets the surface
    # obliquely stretches that by 1 / cos(angle), so allow the odd grazing ray a little more.
    assert np.percentile(err_vox, 99) < 0.5, f"1 % of rays off by more than {np.percentile(err_vox, 99):.2f} voxel"
    assert err_vox.max() < 0.75, f"worst ray off by {err_vox.max():.2f} voxel"


def test_nested_lv_radii_have_zero_thickness_through_the_valve_plane(heart_subject):
    subject, phantom = heart_subject
    seed = subject.landmarks_mm["lv_center"]
    dirs = _unit(np.random.default_rng(11), 800)
    h = phantom.build_heart()
    inner = raycast.radii_from_implicit(h.lv_cavity.sdf, seed, dirs, 120.0)
    outer = raycast.radii_from_implicit(h.lv_outer.sdf, seed, dirs, 120.0)
    through_base = h.base_plane.sdf(seed + inner[:, None] * dirs) > -1e-6
    assert through_base.sum() > 20
    np.testing.assert_allclose(outer[through_base], inner[through_base], atol=1e-6)
    # the same from the masks: cavity, and cavity + myocardium
    solid = subject.masks["lv_cavity"] | subject.masks["lv_myocardium"]
    m_inner = raycast.radii_from_mask(torch.tensor(subject.masks["lv_cavity"]), torch.tensor(subject.affine),
                                      torch.tensor(seed).repeat(len(dirs), 1), torch.tensor(dirs), 120.0)
    m_outer = raycast.radii_from_mask(torch.tensor(solid), torch.tensor(subject.affine),
                                      torch.tensor(seed).repeat(len(dirs), 1), torch.tensor(dirs), 120.0)
    half_voxel = 0.5 * subject.spacing_mm.max()
    assert np.abs(m_inner.radii_mm.numpy() - inner).max() < half_voxel
    apical = ~through_base & (dirs @ phantom.heart.lv_frame[:, 0] > 0.3)
    assert np.abs(m_outer.radii_mm.numpy()[apical] - outer[apical]).max() < half_voxel


def _sine_warp_numpy(pts: np.ndarray, axis: np.ndarray, amplitude: float, wavelength: float,
                     phase: float) -> np.ndarray:
    """The warp written out in numpy: x + A sin(2 pi (a . x) / L + phi) a."""
    return pts + amplitude * np.sin(2 * np.pi * (pts @ axis) / wavelength + phase)[..., None] * axis


@pytest.mark.parametrize("seed", range(3))
def test_warped_samples_equal_map_coordinates_at_the_warped_points(seed):
    """RayCaster.sample(..., warp) reads the image at warp(point), checked against scipy at the
    same points (computed here in numpy), on rotated anisotropic affines."""
    from wof_teach.augment import SineWarp

    rng = np.random.default_rng(seed)
    volume = rng.normal(0.0, 300.0, size=(23, 19, 17))
    affine = _random_affine(rng)
    center_mm = affine[:3, :3] @ (np.array(volume.shape) / 2) + affine[:3, 3]
    origins, directions = center_mm + rng.normal(0, 3, size=(40, 3)), _unit(rng, 40)
    axis = _unit(rng, 1)[0]
    warp = SineWarp(torch.tensor(axis), 2.5, 20.0, 0.7)
    caster = raycast.RayCaster(torch.tensor(volume), torch.tensor(affine), fill=-1024.0)
    got = caster.sample(torch.tensor(origins), torch.tensor(directions), 30, 0.7, warp)
    pts = origins[:, None] + 0.7 * np.arange(1, 31)[None, :, None] * directions[:, None]  # (R, S, 3)
    moved = _sine_warp_numpy(pts, axis, 2.5, 20.0, 0.7).reshape(-1, 3)
    ijk = np.linalg.solve(affine[:3, :3], (moved - affine[:3, 3]).T)
    ref = map_coordinates(volume, ijk, order=1, mode="grid-constant", cval=-1024.0, prefilter=False)
    np.testing.assert_allclose(got.numpy().ravel(), ref, atol=1e-3)
    assert not np.allclose(got.numpy(), caster.sample(torch.tensor(origins), torch.tensor(directions),
                                                      30, 0.7).numpy(), atol=1.0)      # it did move


def test_exit_through_a_warp_is_where_the_warped_ray_leaves_the_ball():
    """A ball of radius 20 mm at the origin, a warp along x: the ray along +x leaves where
    x + A sin(2 pi x / L + phi) = 20, solved here by bisection (closed form has none)."""
    from scipy.optimize import brentq

    from wof_teach.augment import SineWarp

    ijk = np.stack(np.meshgrid(*[np.arange(81.0)] * 3, indexing="ij"), axis=-1)
    affine = np.diag([0.5, 0.5, 0.5, 1.0])
    affine[:3, 3] = -20.0                                             # voxel 40 at the origin
    ball = (np.linalg.norm(ijk * 0.5 - 20.0, axis=-1) <= 20.0).astype(np.float32)
    mask = raycast.RayCaster(torch.tensor(ball), torch.tensor(affine), fill=0.0)
    amplitude, wavelength, phase = 3.0, 60.0, 0.4
    warp = SineWarp(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), amplitude, wavelength, phase)
    origin, direction = torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    got = float(raycast.exit_radii(mask, origin, direction, 40.0, 0.125, warp=warp)[0])
    exact = brentq(lambda x: x + amplitude * np.sin(2 * np.pi * x / wavelength + phase) - 20.0, 5.0, 35.0)
    plain = float(raycast.exit_radii(mask, origin, direction, 40.0, 0.125)[0])
    # half a 0.5 mm voxel of the binary ball, stretched by the warp's slope (up to 1 / (1 - 0.31))
    assert got == pytest.approx(exact, abs=0.4) and plain == pytest.approx(20.0, abs=0.3)
    assert abs(exact - 20.0) > 2.0                                    # the case tells the two apart


def test_a_warped_lv_view_reads_its_targets_where_the_exact_warped_cavity_ends(heart_subject):
    """train.view_batch with a SineWarp: the LV task's r_in, read off the voxel masks through the
    warp, equals the exact exit of the phantom's implicit cavity composed with the same warp
    (written here in numpy), ray by ray; and the warp moved the answers by millimetres."""
    from wof_teach import augment, train
    from wof_teach.priors import icosphere
    from wof_teach.tasks import get_task

    subject, phantom = heart_subject
    task = get_task("lv-myo")
    scan = train.training_scan(subject, task)
    axis = phantom.heart.lv_frame[:, 0]                               # along the LV's long axis
    warp = augment.SineWarp(torch.tensor(axis), 6.0, 90.0, 1.1)
    view = augment.IDENTITY_VIEW._replace(warp=warp)
    config = train.FitConfig(level=3)
    directions = icosphere(3, dtype=torch.float64).vertices
    _, target, _ = train.view_batch(scan, task, directions, view, config, torch.Generator())
    _, plain, _ = train.view_batch(scan, task, directions, augment.IDENTITY_VIEW, config, torch.Generator())
    cavity = phantom.build_heart().lv_cavity.sdf
    seed = subject.landmarks_mm["lv_center"]
    exact = raycast.radii_from_implicit(lambda p: cavity(_sine_warp_numpy(p, axis, 6.0, 90.0, 1.1)), seed,
                                        directions.numpy(), 120.0)
    err_vox = np.abs(target[:, 0].numpy() - exact) / subject.spacing_mm.max()
    # half a voxel across the surface, stretched by the warp's slope (2 pi 6 / 90 = 0.42) and
    # by grazing rays
    assert np.percentile(err_vox, 99) < 1.0 and np.median(err_vox) < 0.3, np.percentile(err_vox, [50, 99])
    assert np.abs(plain[:, 0].numpy() - target[:, 0].numpy()).max() > 3.0
