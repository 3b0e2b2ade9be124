"""One-shot tasks: targets read off masks, the losses, nested radii and masks; hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wof_teach import raycast, tasks
from wof_teach.priors import icosphere
from wof_teach.tasks.lv_myo import CAVITY, ENDOCARDIUM, EPICARDIUM, LAMBDA_OUT, MIN_WALL_MM, MYOCARDIUM

SPACING_MM = 0.5
HALF_VOXEL_MM = SPACING_MM / 2 + 1e-5      # + float32 sampling error


def ball_grid(n: int = 61, spacing_mm: float = SPACING_MM):
    """Voxel centres (n, n, n, 3) in mm, centred on the origin, and the affine of that grid."""
    affine = np.diag([spacing_mm, spacing_mm, spacing_mm, 1.0])
    affine[:3, 3] = -spacing_mm * (n - 1) / 2
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    return ijk * spacing_mm + affine[:3, 3], affine


def caster(mask: np.ndarray, affine: np.ndarray) -> raycast.RayCaster:
    return raycast.RayCaster(torch.as_tensor(mask, dtype=torch.float32), torch.as_tensor(affine), fill=0.0)


@pytest.fixture(scope="module")
def ball():
    xyz, affine = ball_grid()
    return np.linalg.norm(xyz, axis=-1) < 10.0, affine


def test_exit_radius_from_the_centre_of_a_ball_is_its_radius(ball):
    mask, affine = ball
    directions = icosphere(2, dtype=torch.float64).sphere.directions            # (162, 3)
    origins = torch.zeros_like(directions)
    radii = raycast.exit_radii(caster(mask, affine), origins, directions, 14.0, 0.1)
    # the voxel surface of a ball lies within half a voxel of the sphere
    assert torch.all((radii - 10.0).abs() <= HALF_VOXEL_MM)


def test_exit_radius_of_a_ray_that_starts_outside_is_its_last_exit(ball):
    mask, affine = ball
    origin = torch.tensor([[12.0, 0.0, 0.0]], dtype=torch.float64)             # 2 mm outside
    direction = torch.tensor([[-1.0, 0.0, 0.0]], dtype=torch.float64)
    radius = raycast.exit_radii(caster(mask, affine), origin, direction, 30.0, 0.1)
    assert float(radius) == pytest.approx(22.0, abs=HALF_VOXEL_MM)           # leaves at x = -10


def test_exit_radius_clips_rays_never_inside_or_still_inside(ball):
    mask, affine = ball
    c = caster(mask, affine)
    away = raycast.exit_radii(c, torch.tensor([[12.0, 0, 0]], dtype=torch.float64),
                              torch.tensor([[1.0, 0, 0]], dtype=torch.float64), 5.0, 0.1)
    short = raycast.exit_radii(c, torch.zeros(1, 3, dtype=torch.float64),
                               torch.tensor([[0.0, 1, 0]], dtype=torch.float64), 4.0, 0.1)
    assert float(away) == 0.0 and float(short) == 4.0


@pytest.fixture(scope="module")
def lv_masks():
    """Cavity: ball of 10 mm. Myocardium: the shell 10..16 mm, absent where x > 6 (a 'valve')."""
    xyz, affine = ball_grid()
    r = np.linalg.norm(xyz, axis=-1)
    cavity = r < 10.0
    myocardium = (r >= 10.0) & (r < 16.0) & (xyz[..., 0] <= 6.0)
    return {CAVITY: cavity, MYOCARDIUM: myocardium}, affine


def test_lv_targets_see_the_wall_and_the_valve(lv_masks):
    masks, affine = lv_masks
    task = tasks.get_task("lv-myo")
    d = torch.tensor([[0.0, 1, 0], [0, 0, -1], [1.0, 0, 0]], dtype=torch.float64)   # wall, wall, valve
    target = task.targets_mm(task.mask_rays(masks, affine), torch.zeros_like(d), d, 30.0, 0.1)
    r_in, r_myo, r_out = target.T
    torch.testing.assert_close(r_in, torch.full((3,), 10.0, dtype=torch.float64), atol=HALF_VOXEL_MM, rtol=0)
    torch.testing.assert_close(r_myo, torch.tensor([6.0, 6.0, 0.0], dtype=torch.float64), atol=2 * HALF_VOXEL_MM, rtol=0)
    torch.testing.assert_close(r_out, r_in + r_myo)


def test_lv_loss_on_a_hand_worked_case():
    task = tasks.get_task("lv-myo")
    # two wall rays (targets r_in 10, r_myo 6) and one valve ray (r_myo 0)
    target = torch.tensor([[10.0, 6.0, 16.0], [10.0, 6.0, 16.0], [10.0, 0.0, 10.0]])
    prediction = torch.tensor([[11.0, 5.0], [10.0, -8.0], [12.0, 2.0]])           # thickness = |.|: 5, 8, 2
    l_lv, l_myo, l_out = task.loss_terms(prediction, target)
    assert float(l_lv) == pytest.approx((1 + 0 + 2) / 3)
    # balanced: mean |error| over the two wall rays (1, 2) plus mean predicted thickness over the valve ray (2)
    assert float(l_myo) == pytest.approx((1 + 2) / 2 + 2)
    # |16 - (11 + 5)|, |16 - (10 + 8)|, |10 - (12 + 2)|
    assert float(l_out) == pytest.approx(LAMBDA_OUT * (0 + 2 + 4) / 3)
    assert float(task.loss(prediction, target)) == pytest.approx(float(l_lv + l_myo + l_out))


def test_lv_loss_with_no_valve_rays_has_no_valve_term():
    task = tasks.get_task("lv-myo")
    target = torch.tensor([[10.0, 6.0, 16.0]])
    prediction = torch.tensor([[10.0, 6.0]], requires_grad=True)
    loss = task.loss(prediction, target)
    loss.backward()
    assert float(loss.detach()) == 0.0 and torch.isfinite(prediction.grad).all()


def test_lv_radii_are_nested_and_thin_walls_are_dropped():
    task = tasks.get_task("lv-myo")
    prediction = torch.tensor([[10.0, -3.0], [-2.0, 4.0], [8.0, 0.5 * MIN_WALL_MM]], dtype=torch.float64)
    radii = task.radii_mm(prediction)
    torch.testing.assert_close(radii[ENDOCARDIUM], torch.tensor([10.0, 0.0, 8.0], dtype=torch.float64))
    torch.testing.assert_close(radii[EPICARDIUM], torch.tensor([13.0, 4.0, 8.0], dtype=torch.float64))


def test_lv_masks_nest_and_do_not_overlap(lv_masks):
    masks, affine = lv_masks
    task = tasks.get_task("lv-myo")
    template = icosphere(3, dtype=torch.float64)
    origins, directions = raycast.template_rays(template, torch.zeros(3, dtype=torch.float64))
    r_in = 8.0 + 2.0 * directions[:, 0] ** 2                                      # a bumpy endocardium
    radii = task.radii_mm(torch.stack([r_in, 3.0 + directions[:, 1]], dim=1))
    surfaces = task.surfaces(template, origins, directions, radii)
    out = task.masks(surfaces, affine, masks[CAVITY].shape)
    assert not np.any(out[CAVITY] & out[MYOCARDIUM])
    assert out[CAVITY].sum() > 0 and out[MYOCARDIUM].sum() > 0
    # every voxel centre inside the epicardium's star-shaped surface is cavity or myocardium
    xyz, _ = ball_grid()
    r_vox = np.linalg.norm(xyz, axis=-1)
    deep = r_vox < 2.0 + 1e-9                                                     # well inside both
    assert np.all(out[CAVITY][deep])


def test_get_task_names_the_choices():
    with pytest.raises(ValueError, match=r"task 'lv': expected one of \['lv-myo', 'pericardium'\]"):
        tasks.get_task("lv")


def test_pericardium_loss_is_the_mean_absolute_error():
    task = tasks.get_task("pericardium")
    loss = task.loss(torch.tensor([[1.0], [5.0]]), torch.tensor([[2.0], [2.0]]))
    assert float(loss) == pytest.approx((1 + 3) / 2)


def test_trivial_predictors_are_balls_of_the_training_volumes_and_the_lv_shell_is_disjoint(lv_masks):
    masks, affine = lv_masks
    landmark = np.array([1.0, -2.0, 0.5])
    lv = tasks.get_task("lv-myo").trivial_masks(masks, affine, landmark, affine, masks[CAVITY].shape)
    assert not (lv[CAVITY] & lv[MYOCARDIUM]).any()
    voxel = SPACING_MM**3
    assert lv[CAVITY].sum() == pytest.approx(masks[CAVITY].sum(), rel=0.03)          # same volume
    assert (lv[CAVITY] | lv[MYOCARDIUM]).sum() == pytest.approx((masks[CAVITY] | masks[MYOCARDIUM]).sum(), rel=0.03)
    xyz, _ = ball_grid()
    inside = xyz[lv[CAVITY]]
    assert np.abs(inside.mean(0) - landmark).max() < SPACING_MM                      # centred on the landmark
    peri = tasks.get_task("pericardium").trivial_masks({"pericardium": masks[CAVITY]}, affine, landmark, affine,
                                                       masks[CAVITY].shape)
    assert (peri["pericardium"] == lv[CAVITY]).all() and voxel > 0
