"""Meshes to masks, Dice, and the first one-shot fit: hand cases and reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from data_synth import cohort
from wof_teach import baselines, metrics, priors, raycast
from wof_teach.surfaces import mesh_from_radii, voxelize
from wof_teach.nn import GAT, RayEncoder
from wof_teach.train import FitConfig, SphereModel, fit_sphere, predict_sphere, random_rotation


def test_dice_of_hand_made_masks():
    a = np.zeros((4, 4, 4), bool)
    b = np.zeros((4, 4, 4), bool)
    a[0, 0, :2] = True                      # 2 voxels
    b[0, 0, 1:4] = True                     # 3 voxels, 1 shared
    assert metrics.dice(a, b) == pytest.approx(2 * 1 / 5)
    assert metrics.dice(a, a) == 1.0


def test_dice_rejects_masks_on_different_grids():
    with pytest.raises(ValueError, match="must share a grid"):
        metrics.dice(np.zeros((3, 3, 3), bool), np.zeros((4, 4, 4), bool))


def test_voxelized_sphere_mesh_matches_the_ball_on_a_flipped_anisotropic_grid():
    ico = priors.icosphere(4, dtype=torch.float64)
    affine = np.diag([0.8, -0.8, 1.2, 1.0])
    affine[:3, 3] = [20.0, 30.0, -25.0]
    shape = (60, 70, 45)
    center = affine[:3, :3] @ np.array([30.0, 35.0, 22.0]) + affine[:3, 3]
    origins, dirs = raycast.template_rays(ico, torch.tensor(center))
    mesh = mesh_from_radii(ico, origins, dirs, torch.full((ico.n_vertices,), 15.0, dtype=torch.float64))
    mask = voxelize(mesh, affine, shape)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    exact = (np.linalg.norm(ijk @ affine[:3, :3].T + affine[:3, 3] - center, axis=1) < 15.0).reshape(shape)
    assert metrics.dice(mask, exact) > 0.99


def test_mesh_from_radii_keeps_the_template_faces_and_the_radii():
    ico = priors.icosphere(2, dtype=torch.float64)
    seed = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    origins, dirs = raycast.template_rays(ico, seed)
    radii = torch.linspace(10, 20, ico.n_vertices, dtype=torch.float64)
    mesh = mesh_from_radii(ico, origins, dirs, radii)
    assert torch.equal(mesh.faces, ico.faces)
    torch.testing.assert_close(raycast.radii_from_vertices(origins, dirs, mesh.vertices), radii)


def test_random_rotations_are_proper_rotations():
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        r = random_rotation(gen)
        torch.testing.assert_close(r @ r.T, torch.eye(3, dtype=torch.float64), atol=1e-12, rtol=0)
        assert float(torch.det(r)) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def small_subject():
    return cohort.make_subject("heart", 41, spacing_mm=np.array([2.0, 2.0, 2.0]))[0]


def _fit(subject, steps=12, seed=0):
    torch.manual_seed(seed)
    model = SphereModel(RayEncoder(), GAT(64, 1, head_channels=8))
    log = fit_sphere(model, subject, "pericardium", "pericardium_center",
                     FitConfig(steps=steps, level=2, learning_rate=3e-3, seed=seed))
    return model, log


def test_fitting_lowers_the_radius_error(small_subject):
    _, log = _fit(small_subject, steps=25)
    assert np.mean(log.losses[-5:]) < 0.5 * np.mean(log.losses[:3])


def test_the_same_seed_gives_the_same_fit(small_subject):
    _, a = _fit(small_subject, steps=4)
    _, b = _fit(small_subject, steps=4)
    assert a.losses == b.losses


def test_prediction_is_the_predicted_mesh_as_a_mask_on_the_subjects_grid(small_subject):
    model, _ = _fit(small_subject, steps=2)
    mesh, mask = predict_sphere(model, small_subject, "pericardium_center", FitConfig(level=2))
    assert mask.shape == small_subject.shape and mask.dtype == bool
    assert mesh.n_vertices == priors.icosphere(2).n_vertices
    # Independently of voxelize: the mask holds the mesh's enclosed volume (divergence theorem) ...
    affine = small_subject.affine
    v, f = mesh.vertices.detach().double().numpy(), mesh.faces.numpy()
    voxel_mm3 = abs(np.linalg.det(affine[:3, :3]))
    assert mask.sum() * voxel_mm3 == pytest.approx(baselines.signed_volume_mm3(v, f), rel=0.01)
    # ... where the mesh is: 4 mm (over a voxel diagonal, 3.5 mm) in from every vertex along its
    # ray lies inside, 4 mm out outside.
    origin = small_subject.landmarks_mm["pericardium_center"]
    radii = np.linalg.norm(v - origin, axis=1, keepdims=True)
    for offset_mm, inside in ((-4.0, True), (4.0, False)):
        world = origin + (1 + offset_mm / radii) * (v - origin)
        ijk = np.rint(np.linalg.solve(affine[:3, :3], (world - affine[:3, 3]).T).T).astype(int)
        on_grid = np.all((ijk >= 0) & (ijk < np.array(mask.shape)), axis=1)
        assert on_grid.sum() > 0.5 * len(v) and np.all(mask[tuple(ijk[on_grid].T)] == inside)


def test_fit_names_a_missing_mask(small_subject):
    model = SphereModel(RayEncoder(), GAT(64, 1))
    with pytest.raises(ValueError, match="no mask 'lumen'"):
        from dataclasses import replace
        fit_sphere(model, replace(small_subject, masks={}), "lumen", "pericardium_center")


def test_a_boundary_fit_trains_its_prior_on_the_task_loss_too(small_subject):
    """FitConfig.prior_weight adds the task's loss on the prior alone: it changes the graph's
    step, not the local evidence network's (the prior does not depend on it), and the logged
    loss stays the outputs' own."""
    from wof_teach.model import ModelSpec, build_model

    fits = {}
    for weight in (0.0, 1.0):
        torch.manual_seed(0)
        model = build_model(ModelSpec("gat", "conv", 1, 2, head="boundary"))
        log = fit_sphere(model, small_subject, "pericardium", "pericardium_center",
                         FitConfig(steps=1, level=2, learning_rate=3e-3, prior_weight=weight))
        fits[weight] = (model, log.losses[0])
    (without, loss0), (with_prior, loss1) = fits[0.0], fits[1.0]
    assert loss0 == loss1
    local = [torch.equal(a, b) for a, b in zip(without.head.parameters(), with_prior.head.parameters())]
    graph = [torch.equal(a, b) for a, b in zip(without.graph.parameters(), with_prior.graph.parameters())]
    assert all(local) and not all(graph)


def test_a_batched_step_is_the_step_of_its_views_one_by_one(small_subject):
    """train.fit runs a step's views as one graph (copies of the template joined); the same step
    written view by view (each view's LV loss and its prior's, the mean over views) leaves the
    same gradient. The LV loss is not a mean over rays (its myocardium term is balanced over the
    rays that cross the wall), so a loss over all the batch's rays at once would not agree; the
    MAE encodes each view on its own (a transformer over one view's rays)."""
    from wof_teach import augment
    from wof_teach.model import ModelSpec, build_model
    from wof_teach.tasks import get_task
    from wof_teach.train import fit, training_scan, view_batch

    task = get_task("lv-myo")
    config = FitConfig(steps=1, batch_size=3, level=2, learning_rate=3e-3, seed=4, shift_mm=5.0)
    spec = ModelSpec("gem-unet", "mae", 2, 2, head="boundary")
    torch.manual_seed(0)
    batched, one_by_one = build_model(spec), build_model(spec)
    one_by_one.load_state_dict(batched.state_dict())
    scan = training_scan(small_subject, task)
    log = fit(batched, task, [scan], config)

    gen = torch.Generator().manual_seed(config.seed)
    template = priors.icosphere(2)
    directions = priors.icosphere(2, dtype=torch.float64).sphere.directions
    one_by_one.train()
    reported = 0.0
    for _ in range(3):
        rays, target, length_mm = view_batch(scan, task, directions, augment.draw_view(config.views, gen),
                                             config, gen)
        out, prior = one_by_one.outputs_and_prior(rays, template)
        target = target.float()
        loss = task.loss(out * length_mm, target)
        reported += loss.item() / 3
        ((loss + task.loss(prior * length_mm, target)) / 3).backward()
    assert log.losses[0] == pytest.approx(reported, rel=1e-5)          # the outputs' loss, mm
    trained = [(n, p) for n, p in batched.named_parameters() if p.requires_grad]
    assert trained and all(p.grad is None for p in batched.encoder.parameters())
    for (name, a), b in zip(trained, [p for p in one_by_one.parameters() if p.requires_grad]):
        scale = float(b.grad.abs().max())       # the last evidence bias's is ~1e-6 (a softmax shift)
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-5 * scale + 1e-7, msg=name)
