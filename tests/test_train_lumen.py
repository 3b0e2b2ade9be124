"""The lumen fit: views, prediction on every vessel, and bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from wof_teach import io
from wof_teach.io.subject import Centerline
from wof_teach.lesions import draw_lesions
from wof_teach.tasks.lumen import lumen_loss, lumen_targets_mm, vessel_rays
from wof_teach.train_lumen import (LumenFitConfig, build_lumen_model, draw_lumen_view, fit_lumen,
                                   predict_lumen, training_vessels, vessels_for_fit)

SPACING_MM = 0.3


def vessel_subject(radius_mm: float | tuple[float, float], bend: bool = False,
                   name: str = "LAD") -> io.Subject:
    """A 400 HU lumen in 40 HU tissue around a 24 mm centerline (straight, or on a 30 mm circle),
    0.3 mm voxels, with its exact mask and centerline; the radius is constant or tapers linearly
    from radius_mm[0] at the start to radius_mm[1] at the end."""
    shape = (64, 64, 100)
    affine = np.diag([SPACING_MM, SPACING_MM, SPACING_MM, 1.0])
    affine[:3, 3] = [-9.6, -9.6, -3.0]
    s = np.linspace(0.0, 24.0, 200)
    if bend:
        points = np.stack([30 * np.cos(s / 30) - 30, np.zeros_like(s), 30 * np.sin(s / 30)], 1)
    else:
        points = np.stack([np.zeros_like(s), np.zeros_like(s), s], 1)
    start, end = (radius_mm, radius_mm) if np.isscalar(radius_mm) else radius_mm
    radii = start + (end - start) * s / s[-1]                          # (200,)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    centres = ijk * SPACING_MM + affine[:3, 3]
    inside = np.zeros(len(centres), dtype=bool)
    for p, r in zip(points[::2], radii[::2]):     # a union of balls 0.24 mm apart along the line
        inside |= np.linalg.norm(centres - p, axis=1) <= r
    mask = inside.reshape(shape)
    image = np.where(mask, 400.0, 40.0).astype(np.float32)
    return io.Subject(image_hu=image, affine=affine, masks={"lumen": mask}, landmarks_mm={},
                      centerlines=(Centerline(name, points),))


@pytest.fixture(scope="module")
def straight_2mm():
    return vessel_subject(2.0)


def test_views_read_the_moved_rays(straight_2mm):
    """A view's targets are the lumen radius seen from its moved centerline: 2 mm on average
    (a jittered centre sees 2 +- offset), never beyond the zoomed ray."""
    config = LumenFitConfig(jitter_mm=0.0, scale_range=(1.0, 1.0))
    vessel = training_vessels(straight_2mm)[0]
    view = draw_lumen_view(vessel, config, torch.Generator().manual_seed(0), {})
    assert view.rays_hu.shape == (33 * 48, 32)
    assert abs(float(view.target_mm.mean()) - 2.0) < 0.05
    moved = draw_lumen_view(vessel, replace(config, jitter_mm=0.5), torch.Generator().manual_seed(1), {})
    spread = float(moved.target_mm.max() - moved.target_mm.min())
    assert 0.2 < spread <= 2 * 0.5 + 0.2          # offset d: radii from 2 - d to 2 + d
    zoomed = draw_lumen_view(vessel, replace(config, scale_range=(0.5, 0.5)),
                             torch.Generator().manual_seed(2), {})
    assert zoomed.length_mm == pytest.approx(3.2) and float(zoomed.target_mm.max()) <= 3.2


def test_cylinder_views_share_one_graph(straight_2mm):
    config = LumenFitConfig(prior="cylinder")
    vessel, kept, gen = training_vessels(straight_2mm)[0], {}, torch.Generator().manual_seed(0)
    a, b = (draw_lumen_view(vessel, config, gen, kept) for _ in range(2))
    assert a.graph is b.graph and len(kept) == 1


def test_fit_lumen_takes_steps_that_lower_the_loss(straight_2mm):
    """8 updates of 2 views: the squared error falls from the untrained model's (radius ~0, about
    4 mm^2) by more than half; the same seed gives the same losses."""
    config = LumenFitConfig(steps=8, batch_size=2, warmup_steps=1, t0_steps=8, t_mult=1, seed=3)
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        log = fit_lumen(build_lumen_model("gat"), training_vessels(straight_2mm), config)
        runs.append(log.losses)
    assert len(runs[0]) == 8 and np.mean(runs[0][-3:]) < 0.5 * np.mean(runs[0][:2])
    assert runs[0] == runs[1]


def test_evidence_weight_adds_the_evidence_loss_to_a_boundary_fit(straight_2mm):
    """A boundary-head fit with evidence_weight > 0 trains other weights than without it (same
    seed, same views, same reported squared errors at step 0); a linear read-out has no evidence
    to train; a negative weight is refused by name."""
    config = LumenFitConfig(steps=3, batch_size=2, warmup_steps=1, t0_steps=3, t_mult=1, seed=3)
    weights, logs = [], []
    for weight in (0.0, 0.5):
        torch.manual_seed(0)
        net = build_lumen_model("gat", encoder="conv-pos", head="boundary")
        logs.append(fit_lumen(net, training_vessels(straight_2mm), replace(config, evidence_weight=weight)))
        weights.append(net.head.local.layers[0].weight.detach().clone())
    assert logs[0].losses[0] == pytest.approx(logs[1].losses[0])
    assert not torch.allclose(weights[0], weights[1])
    with pytest.raises(ValueError, match="has no boundary evidence"):
        build_lumen_model("gat").evidence_loss(torch.zeros(2, 32), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="evidence_weight"):
        LumenFitConfig(evidence_weight=-0.1)


class ConstantGraph(torch.nn.Module):
    """A graph network that ignores its input: every ray gets `fraction` of the ray length."""

    def __init__(self, fraction: float) -> None:
        super().__init__()
        self.fraction = torch.nn.Parameter(torch.tensor(fraction))

    def forward(self, x, mesh):
        return self.fraction.expand(x.shape[0], 1) + 0 * x[:, :1]


def test_prediction_puts_radii_on_every_vessel_and_voxelises_them():
    """A model that answers 1.5 / 6.4 of the ray for every ray: 1.5 mm on every ray of every
    vessel, and the mask is the union of the two 1.5 mm tubes (trivial_lumen_mask, built apart)."""
    from wof_teach.tasks.lumen import trivial_lumen_mask, vessel_rays
    model = build_lumen_model("gat")
    model.graph = ConstantGraph(1.5 / 6.4)
    subject = vessel_subject(2.0)
    branch = Centerline("D1", np.stack([np.linspace(0, 6, 50), np.zeros(50), np.linspace(4, 16, 50)], 1))
    subject = replace(subject, centerlines=(*subject.centerlines, branch))
    prediction = predict_lumen(model, subject)
    assert sorted(prediction.radii_mm) == ["D1", "LAD"]
    for r in prediction.radii_mm.values():
        assert torch.allclose(r, torch.full_like(r, 1.5))
    expected = trivial_lumen_mask(1.5, [vessel_rays(c) for c in subject.centerlines], subject.affine,
                                  subject.image_hu.shape)
    assert np.array_equal(prediction.mask, expected) and expected.sum() > 0
    bad = replace(subject, image_hu=np.full_like(subject.image_hu, np.nan))
    with pytest.raises(ValueError, match="non-finite radii"):
        model.graph = build_lumen_model("gat").graph
        predict_lumen(model, bad)


def test_bad_input_names_the_problem(straight_2mm):
    no_mask = replace(straight_2mm, masks={})
    with pytest.raises(ValueError, match="no masks/lumen"):
        training_vessels(no_mask)
    with pytest.raises(ValueError, match="no centerlines"):
        training_vessels(replace(straight_2mm, centerlines=()))
    with pytest.raises(ValueError, match=r"no vessel named \['RCA'\]"):
        training_vessels(straight_2mm, ["RCA"])
    with pytest.raises(ValueError, match="crop_rings"):
        LumenFitConfig(crop_rings=30)
    with pytest.raises(ValueError, match="prior"):
        LumenFitConfig(prior="helix")
    short = training_vessels(straight_2mm)[0]
    short = short._replace(ring_origins_mm=short.ring_origins_mm[:8])        # 3.5 mm
    with pytest.raises(ValueError, match="vessel 'LAD' has 8 rings"):
        draw_lumen_view(short, LumenFitConfig(), torch.Generator(), {})
    # 20 rings (9.5 mm): used whole as 17 rings, the longest 1 + 8 k that fits
    shorter = short._replace(ring_origins_mm=training_vessels(straight_2mm)[0].ring_origins_mm[:20])
    view = draw_lumen_view(shorter, LumenFitConfig(), torch.Generator().manual_seed(0), {})
    assert view.rays_hu.shape == (17 * 48, 32)


def test_a_vessel_shorter_than_a_view_is_left_out_of_pat_and_refused_by_name(straight_2mm):
    """A 3 mm branch stub (what an image edge leaves of a side branch) cannot fill a 4 mm view:
    training on every vessel leaves it out with a warning naming it; naming it is an error."""
    stub = Centerline("D1", np.stack([np.linspace(0, 2, 20), np.zeros(20), np.linspace(4, 6.2, 20)], 1))
    subject = replace(straight_2mm, centerlines=(*straight_2mm.centerlines, stub))
    with pytest.warns(UserWarning, match=r"vessels \['D1'\] are shorter than 4 mm"):
        assert [v.name for v in training_vessels(subject)] == ["LAD"]
    with pytest.raises(ValueError, match="vessel 'D1' is 2.5 mm long"):
        training_vessels(subject, ["D1"])
    with pytest.raises(ValueError, match="no vessel is 4 mm long"):
        with pytest.warns(UserWarning):
            training_vessels(replace(subject, centerlines=(stub,)))


def test_painted_vessels_come_on_a_diseased_copy(straight_2mm):
    """paint_every_mm=8 on the 24 mm vessel: a second, painted copy whose first exits are narrower
    where a plaque was drawn (by that plaque's severity, within a voxel) and nowhere wider; the
    same seed paints the same copy; a fit from before painting reads back as unpainted."""
    plain, painted = training_vessels(straight_2mm, paint_every_mm=8.0, seed=1)
    assert not plain.painted and painted.painted and plain.name == painted.name
    rays = vessel_rays(straight_2mm.centerlines[0])
    before, after = (lumen_targets_mm(v.masks, rays) for v in (plain, painted))
    assert float((after - before).max()) <= 0.05
    drawn = draw_lesions([(plain.ring_origins_mm.shape[0] - 1) * 0.5], 8.0, np.random.default_rng(1))
    arc = rays.mesh.rings.arclength_mm.double()
    for lesion in (d for d in drawn if d.kind != "pool"):
        at = int(torch.argmin((arc - lesion.centre_mm).abs()))
        ring = rays.mesh.rings.ring == at
        narrowest = float(after[ring].min())                   # the side the plaque leans to
        assert narrowest == pytest.approx(2.0 * (1 - lesion.severity), abs=SPACING_MM)
    assert any(d.kind != "pool" for d in drawn)                  # seed 1 draws a plaque here
    again = training_vessels(straight_2mm, paint_every_mm=8.0, seed=1)[1]
    assert torch.equal(lumen_targets_mm(again.masks, rays), after)
    assert LumenFitConfig.from_record({k: v for k, v in LumenFitConfig().to_record().items()
                                       if k != "paint_every_mm"}).paint_every_mm == 0.0
    with pytest.raises(ValueError, match="paint_every_mm"):
        LumenFitConfig(paint_every_mm=-1.0)


def test_paint_copies_are_painted_apart(straight_2mm):
    """paint_copies=3: the vessel as annotated, then three painted copies; the first is the one
    paint_copies=1 makes, the others carry other lesions (another draw); a fit from before the
    option reads back with one copy; zero copies is an error naming the option."""
    vessels = training_vessels(straight_2mm, paint_every_mm=8.0, paint_copies=3, seed=1)
    assert [v.painted for v in vessels] == [False, True, True, True]
    rays = vessel_rays(straight_2mm.centerlines[0])
    targets = [lumen_targets_mm(v.masks, rays) for v in vessels]
    one = training_vessels(straight_2mm, paint_every_mm=8.0, seed=1)[1]
    assert torch.equal(targets[1], lumen_targets_mm(one.masks, rays)) and vessels[1].lesions == one.lesions
    assert vessels[2].lesions != vessels[1].lesions != vessels[3].lesions != vessels[2].lesions
    for a, b in ((1, 2), (1, 3), (2, 3)):                 # other lesions, other first exits
        assert float((targets[a] - targets[b]).abs().max()) > 0.1
    assert LumenFitConfig.from_record({k: v for k, v in LumenFitConfig().to_record().items()
                                       if k != "paint_copies"}).paint_copies == 1
    with pytest.raises(ValueError, match="paint_copies"):
        LumenFitConfig(paint_copies=0)
    with pytest.raises(ValueError, match="paint_max_severity"):
        LumenFitConfig(paint_max_severity=1.2)
    with pytest.raises(ValueError, match="paint_concentric"):
        LumenFitConfig(paint_concentric=-0.1)
    fitted = vessels_for_fit(straight_2mm, LumenFitConfig(paint_every_mm=8.0, paint_copies=2, seed=1,
                                                          paint_concentric=1.0))   # the config's painting
    assert [v.painted for v in fitted] == [False, True, True]
    plaques = [d for v in fitted for d in v.lesions if d.kind != "pool"]
    assert plaques and all(d.eccentricity == 0.0 for d in plaques)


def test_a_batched_step_is_the_step_of_its_views_one_by_one(straight_2mm):
    """fit_lumen runs a step's views as one graph; the same step written view by view (each
    view's squared error, its prior's and its evidence loss, each over the view's own rays, the
    mean over views) has the same gradient (what the fit's one update leaves on the weights).
    The views differ in ring count (a vessel shorter than a crop is used whole), so a mean over
    all rays would not agree, and in levels: 9 rings have no level 0 (fewer than two rings
    there), 33 have one, and the batch joins the levels both have."""
    config = LumenFitConfig(steps=1, batch_size=3, warmup_steps=1, t0_steps=1, t_mult=1, seed=5,
                            evidence_weight=0.3)
    long = training_vessels(straight_2mm)[0]
    short = training_vessels(vessel_subject(2.0, name="short"), None)[0]
    short = short._replace(ring_origins_mm=short.ring_origins_mm[:9])      # 9 rings, 4 mm
    vessels = [long, short]
    torch.manual_seed(0)
    batched = build_lumen_model("gem-unet", encoder="conv-pos", head="boundary")
    one_by_one = build_lumen_model("gem-unet", encoder="conv-pos", head="boundary")
    one_by_one.load_state_dict(batched.state_dict())
    fit_lumen(batched, vessels, config)

    gen = torch.Generator().manual_seed(config.seed)
    views = [draw_lumen_view(vessels[i % 2], config, gen, {}) for i in range(3)]
    assert sorted({v.rays_hu.shape[0] for v in views}) == [9 * 48, 33 * 48]
    assert sorted({v.graph.hierarchy.levels for v in views}) == [(0, 1, 2, 3, 4), (1, 2, 3, 4)]
    one_by_one.train()
    for v in views:
        out, prior = one_by_one.outputs_and_prior(v.rays_hu, v.graph)
        t = v.target_mm.float()
        loss = (lumen_loss(out[:, 0] * v.length_mm, t) + lumen_loss(prior[:, 0] * v.length_mm, t)
                + 0.3 * one_by_one.evidence_loss(v.rays_hu, (t / v.length_mm)[:, None]))
        (loss / 3).backward()
    for (name, a), b in zip(batched.named_parameters(), one_by_one.parameters()):
        scale = float(b.grad.abs().max())
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-5 * scale + 1e-9, msg=name)


def test_a_fit_with_edge_places_trains_them_and_its_checkpoint_rebuilds_it(straight_2mm, tmp_path):
    """Encoder conv-pos-edge: the graph reads EDGE_PLACES more channels per ray, a fit moves the
    edge-place CNN, and pipeline.load_fitted rebuilds the same network from the saved spec."""
    from wof_teach import pipeline
    from wof_teach.tasks.lumen import LUMEN
    from wof_teach.train_lumen import EDGE_PLACES

    torch.manual_seed(0)
    net = build_lumen_model("gat", encoder="conv-pos-edge", head="boundary")
    assert net.encoder.out_channels == 16 + EDGE_PLACES
    before = net.encoder.places.scores.layers[0].weight.detach().clone()
    config = LumenFitConfig(steps=2, batch_size=2, warmup_steps=1, t0_steps=2, t_mult=1, seed=3)
    log = fit_lumen(net, training_vessels(straight_2mm), config)
    assert not torch.allclose(before, net.encoder.places.scores.layers[0].weight)
    spec = {"graph": "gat", "encoder": "conv-pos-edge", "head": "boundary"}
    out = tmp_path / "edge.pt"
    pipeline.save_fit(out, LUMEN, spec, config.to_record(), net, [straight_2mm], log, None)
    loaded = pipeline.load_fitted(out).model
    rays = vessel_rays(straight_2mm.centerlines[0])
    hu = 300 * torch.randn(rays.origins_mm.shape[0], 32)                   # (V, 32)
    with torch.no_grad():
        torch.testing.assert_close(loaded(hu, rays.graph), net.eval()(hu, rays.graph))
