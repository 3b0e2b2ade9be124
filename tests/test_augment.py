"""The view draws shared by training and pretraining: ranges, uniform rotations, intensities."""

from __future__ import annotations

import math

import pytest
import torch

from wof_teach import augment


def test_views_stay_within_their_ranges():
    ranges = augment.ViewRanges(shift_mm=5.0, scale_range=(0.8, 1.2))
    gen = torch.Generator().manual_seed(0)
    views = [augment.draw_view(ranges, gen) for _ in range(200)]
    shifts = torch.stack([v.shift_mm for v in views])
    scales = torch.tensor([v.scale for v in views])
    assert shifts.abs().max() <= 5.0 and shifts.abs().max() > 4.5          # fills the box
    assert scales.min() >= 0.8 and scales.max() <= 1.2
    assert all(v.gain == 1.0 and v.offset_hu == 0.0 and v.noise_hu == 0.0 for v in views)


def test_random_rotations_are_uniform_on_so3():
    # Haar measure: E[R] = 0 and E[R_ij^2] = 1/3; a rotation about a fixed axis would fail both
    gen = torch.Generator().manual_seed(1)
    rs = torch.stack([augment.random_rotation(gen) for _ in range(4000)])    # (N, 3, 3)
    torch.testing.assert_close(rs.mean(0), torch.zeros(3, 3, dtype=torch.float64), atol=0.04, rtol=0)
    torch.testing.assert_close((rs ** 2).mean(0), torch.full((3, 3), 1 / 3, dtype=torch.float64), atol=0.03, rtol=0)
    assert torch.allclose(torch.linalg.det(rs), torch.ones(len(rs), dtype=torch.float64))


def test_the_same_seed_draws_the_same_views():
    ranges = augment.ViewRanges(gain_range=(0.9, 1.1), offset_hu=30.0, noise_hu=10.0)
    a = augment.draw_view(ranges, torch.Generator().manual_seed(3))
    b = augment.draw_view(ranges, torch.Generator().manual_seed(3))
    assert torch.equal(a.rotation, b.rotation) and a.gain == b.gain and a.noise_hu == b.noise_hu


def test_intensity_draws_come_after_the_geometry_draws():
    # turning intensity augmentation on must not change the geometry of the views
    plain = augment.draw_view(augment.ViewRanges(), torch.Generator().manual_seed(4))
    bright = augment.draw_view(augment.ViewRanges(gain_range=(0.5, 2.0)), torch.Generator().manual_seed(4))
    assert torch.equal(plain.rotation, bright.rotation) and plain.scale == bright.scale


def test_view_intensities_apply_gain_offset_and_noise():
    view = augment.View(torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64), 1.0,
                        gain=2.0, offset_hu=-10.0, noise_hu=0.0)
    rays = torch.tensor([[0.0, 100.0, -1000.0]])
    torch.testing.assert_close(augment.view_intensities(view, rays, torch.Generator()),
                               torch.tensor([[-10.0, 190.0, -2010.0]]))
    noisy = view._replace(gain=1.0, offset_hu=0.0, noise_hu=20.0)
    out = augment.view_intensities(noisy, torch.zeros(200, 500), torch.Generator().manual_seed(0))
    assert float(out.std()) == pytest.approx(20.0, rel=0.02)


def test_view_rays_turn_directions_and_move_the_seed():
    view = augment.View(torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64),
                        torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64), 1.0)
    origins, world = augment.view_rays(view, torch.tensor([[1.0, 0, 0]]), torch.tensor([10.0, 0, 0]))
    torch.testing.assert_close(world, torch.tensor([[0.0, 1, 0]], dtype=torch.float64))     # x -> y
    torch.testing.assert_close(origins, torch.tensor([[11.0, 2, 3]], dtype=torch.float64))


@pytest.mark.parametrize("kwargs, message", [({"shift_mm": -1.0}, "shift_mm"), ({"scale_range": (1.2, 0.8)}, "scale_range"),
                                             ({"gain_range": (0.0, 1.0)}, "gain_range")])
def test_bad_ranges_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        augment.ViewRanges(**kwargs)


def test_sine_warp_moves_points_along_its_axis_by_hand():
    warp = augment.SineWarp(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 5.0, 100.0, math.pi / 2)
    points = torch.tensor([[3.0, 4.0, 0.0], [3.0, 4.0, 25.0], [0.0, 0.0, 50.0]], dtype=torch.float64)
    # z = 0: sin(pi/2) = 1 -> +5; z = 25: sin(pi) = 0; z = 50: sin(3 pi/2) = -1 -> -5; x, y kept
    torch.testing.assert_close(warp(points), torch.tensor([[3.0, 4.0, 5.0], [3.0, 4.0, 25.0], [0.0, 0.0, 45.0]],
                                                          dtype=torch.float64))


def test_warp_draws_come_last_and_stay_within_their_ranges():
    plain = augment.ViewRanges(gain_range=(0.8, 1.2), offset_hu=10.0)
    warped = augment.ViewRanges(gain_range=(0.8, 1.2), offset_hu=10.0, warp_mm=6.0, warp_wavelength_mm=(80.0, 160.0))
    gen_a, gen_b = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    for _ in range(50):
        a, b = augment.draw_view(plain, gen_a), augment.draw_view(warped, gen_b)
        assert a.warp is None and b.warp is not None
        assert torch.equal(a.rotation, b.rotation) and a.scale == b.scale and a.gain == b.gain
        assert 0 <= b.warp.amplitude_mm <= 6.0 and 80.0 <= b.warp.wavelength_mm <= 160.0
        assert float(b.warp.axis.norm()) == pytest.approx(1.0)
        gen_a = torch.Generator().manual_seed(int(torch.randint(0, 2**31, (1,), generator=gen_b)))
        gen_b = torch.Generator().manual_seed(int(gen_a.initial_seed()))


def test_a_warp_that_would_fold_space_is_refused():
    with pytest.raises(ValueError, match="folds space"):
        augment.ViewRanges(warp_mm=10.0, warp_wavelength_mm=(40.0, 80.0))    # slope 2 pi 10 / 40 = 1.57
    augment.ViewRanges(warp_mm=6.0, warp_wavelength_mm=(80.0, 160.0))        # 0.47: allowed
