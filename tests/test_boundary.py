"""nn.boundary: the boundary read-out, checked against sums worked out with numpy and by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from wof_teach.model import ModelSpec, build_model
from wof_teach.nn import BoundaryHead, LocalEvidence
from wof_teach.nn.boundary import PRIOR_CENTRE, PRIOR_WIDTH
from wof_teach.priors import icosphere

S = 64


class FixedLogits(nn.Module):
    """Stands in for LocalEvidence: given logits, the real positions."""

    def __init__(self, logits: torch.Tensor) -> None:
        super().__init__()
        self.logits, self.real = logits, LocalEvidence(logits.shape[1])

    def forward(self, rays: torch.Tensor) -> torch.Tensor:
        return self.logits

    def positions(self, n_samples: int, like: torch.Tensor) -> torch.Tensor:
        return self.real.positions(n_samples, like)


def _head_with(logits: torch.Tensor, nested: bool = False,
               prior_width: float = PRIOR_WIDTH) -> BoundaryHead:
    head = BoundaryHead(logits.shape[1], nested=nested, prior_width=prior_width)
    head.local = FixedLogits(logits)
    return head


@pytest.mark.parametrize("stride", [2, 1])
def test_logit_j_sits_on_sample_stride_j_plus_1(stride):
    """An impulse at sample stride j + 1 (of 1..S; raycast puts sample k at k * step) peaks at
    logit j, and `positions` puts logit j at (stride j + 1) / S of the ray: every other sample
    by default, every sample with stride 1 (S logits)."""
    local = LocalEvidence(1, width=1, dilations=(), stride=stride)
    with torch.no_grad():
        local.layers[0].weight[:] = torch.tensor([1.0, 2.0, 3.0, 2.0, 1.0])
        local.layers[0].bias.zero_()
        local.layers[-1].weight.fill_(1.0)
        local.layers[-1].bias.zero_()
    for j in (0, 5, S // stride - 1):
        rays = torch.zeros(1, S)
        rays[0, stride * j] = 1.0                              # 0-based index: sample stride j + 1
        with torch.no_grad():
            out = local(rays)[0, 0]
        assert out.shape == (S // stride,)
        assert int(out.argmax()) == j and float(out[j]) == 3.0
        assert float(local.positions(S, out)[j]) == pytest.approx((stride * j + 1) / S)
    with pytest.raises(ValueError, match="stride must be 1"):
        LocalEvidence(1, stride=3)


def test_flat_evidence_gives_the_discrete_gaussian_mean():
    """Zero logits: the output is the prior's Gaussian mean over the logits' places (numpy)."""
    centre_shift = np.array([0.13, -0.2])
    prior = torch.tensor(centre_shift[:, None])                                 # (2, 1): B = 1
    t = (2 * np.arange(S // 2) + 1) / S
    for sigma in (PRIOR_WIDTH, 0.15):
        head = _head_with(torch.zeros(2, 1, S // 2, dtype=torch.float64), prior_width=sigma)
        got = head(torch.zeros(2, S, dtype=torch.float64), prior)[:, 0].numpy()
        for r in range(2):
            w = np.exp(-0.5 * ((t - PRIOR_CENTRE - centre_shift[r]) / sigma) ** 2)
            np.testing.assert_allclose(got[r], (w * t).sum() / w.sum(), rtol=1e-12)


def test_sharp_evidence_wins_over_a_wide_prior():
    """A logit far above the others picks its sample, whatever the prior's centre."""
    logits = torch.zeros(3, 1, S // 2, dtype=torch.float64)
    for r, j in enumerate((2, 11, 30)):
        logits[r, 0, j] = 60.0
    prior = torch.tensor([[0.3], [-0.3], [0.0]], dtype=torch.float64)
    head = _head_with(logits, prior_width=2.0)
    got = head(torch.zeros(3, S, dtype=torch.float64), prior)[:, 0]
    np.testing.assert_allclose(got.numpy(), [5 / S, 23 / S, 61 / S], atol=1e-9)


def test_the_prior_keeps_an_edge_far_from_its_centre_out():
    """Two equal edges, at 9/S and 41/S: the posterior takes the one near the prior's centre.
    By hand: with sigma = 0.04 and the centre on 9/S, the far edge's weight is
    exp(-0.5 (32/64 / 0.04)^2) = exp(-78), nothing."""
    logits = torch.full((1, 1, S // 2), -30.0, dtype=torch.float64)
    logits[0, 0, 4] = logits[0, 0, 20] = 20.0
    rays = torch.zeros(1, S, dtype=torch.float64)
    for near in (9 / S, 41 / S):
        prior = torch.tensor([[near - PRIOR_CENTRE]], dtype=torch.float64)
        got = float(_head_with(logits, prior_width=0.04)(rays, prior)[0, 0])
        assert got == pytest.approx(near, abs=1e-9)


def test_prior_outputs_are_the_centres_in_the_outputs_form():
    prior = torch.tensor([[0.1, 0.3], [-0.2, 0.0]], dtype=torch.float64)
    centres = PRIOR_CENTRE + prior.numpy()
    np.testing.assert_allclose(BoundaryHead(2).prior_outputs(prior).numpy(), centres)
    nested = BoundaryHead(2, nested=True).prior_outputs(prior).numpy()
    np.testing.assert_allclose(nested, np.stack([centres[:, 0], centres[:, 1] - centres[:, 0]], 1))


def test_nested_outputs_are_the_first_boundary_then_the_gaps():
    logits = torch.full((1, 2, S // 2), -30.0, dtype=torch.float64)
    logits[0, 0, 4], logits[0, 1, 10] = 30.0, 30.0                   # places 9/S and 21/S
    prior = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    rays = torch.zeros(1, S, dtype=torch.float64)
    wide = _head_with(logits, prior_width=2.0)
    np.testing.assert_allclose(wide(rays, prior)[0].numpy(), [9 / S, 21 / S], atol=1e-9)
    np.testing.assert_allclose(_head_with(logits, nested=True, prior_width=2.0)(rays, prior)[0].numpy(),
                               [9 / S, 12 / S], atol=1e-9)


def test_gradients_reach_the_prior_and_the_local_network():
    torch.manual_seed(0)
    head = BoundaryHead(1)
    prior = torch.zeros(5, 1, requires_grad=True)
    head(torch.randn(5, S), prior).sum().backward()
    assert prior.grad[:, 0].abs().min() > 0                          # the centre moves the output
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def test_bad_shapes_name_what_was_expected():
    head = BoundaryHead(2)
    with pytest.raises(ValueError, match=r"prior \(R, 2\)"):
        head(torch.zeros(3, S), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="at least 1"):
        BoundaryHead(0)
    with pytest.raises(ValueError, match="prior_width must be positive"):
        BoundaryHead(1, prior_width=0.0)


def test_model_spec_builds_the_head_and_refuses_unknown_ones():
    spec = ModelSpec("gat", "conv", n_outputs=2, level=1, head="boundary")
    model = build_model(spec)
    assert model.head is not None and model.head.nested
    assert model.graph.head.out_features == 2                        # a centre each
    mesh = icosphere(1)
    out = model(torch.full((mesh.n_vertices, 256), 40.0), mesh)
    assert out.shape == (mesh.n_vertices, 2) and torch.isfinite(out).all()
    terms = model.boundary_terms(torch.full((mesh.n_vertices, 256), 40.0), mesh)
    first = (terms.weights * terms.places).sum(-1)[:, 0]
    torch.testing.assert_close(first, out[:, 0])                     # the sum the output is
    torch.testing.assert_close(terms.weights.sum(-1), torch.ones(mesh.n_vertices, 2))
    linear = build_model(ModelSpec("gat", "conv", 1, 1))
    assert linear.head is None                                        # "linear": the paper's
    with pytest.raises(ValueError, match="no boundary terms"):
        linear.boundary_terms(torch.zeros(mesh.n_vertices, 256), mesh)
    record = ModelSpec("gat", "conv", 1, 1).to_record()
    record.pop("head")                                                # a checkpoint from before
    record.pop("prior_width")
    assert ModelSpec(**record).head == "linear" and ModelSpec(**record).prior_width == PRIOR_WIDTH
    narrow = build_model(ModelSpec("gat", "conv", 1, 1, head="boundary", prior_width=0.02))
    assert narrow.head.prior_width == 0.02                            # the spec's, not the default
    with pytest.raises(ValueError, match="head 'argmax'"):
        ModelSpec(head="argmax")


def test_evidence_loss_is_the_cross_entropy_of_the_split_target():
    """Given logits, the loss is -log softmax at a target that sits on a place, the mean of the
    two neighbours' -log softmax at a target halfway between them (numpy), and a target beyond
    the last place counts as that place."""
    logits = torch.tensor([[[0.3, -1.0, 2.0, 0.5] + [0.0] * (S // 2 - 4)]], dtype=torch.float64)
    head = _head_with(logits)
    t = head.local.positions(S, logits)
    log_p = logits[0, 0].numpy() - np.log(np.exp(logits[0, 0].numpy()).sum())
    rays = torch.zeros(1, S, dtype=torch.float64)
    for target, expected in ((t[2], -log_p[2]), ((t[1] + t[2]) / 2, -(log_p[1] + log_p[2]) / 2),
                             (torch.tensor(2.0), -log_p[-1]), (t[1] * 0.75 + t[2] * 0.25,
                                                               -(0.75 * log_p[1] + 0.25 * log_p[2]))):
        loss = head.evidence_loss(rays, torch.as_tensor(target, dtype=torch.float64).reshape(1, 1))
        assert float(loss) == pytest.approx(float(expected), abs=1e-12)
    with pytest.raises(ValueError, match=r"target must be \(R, B\) = \(1, 1\)"):
        head.evidence_loss(rays, torch.zeros(1, 2, dtype=torch.float64))


def test_ray_weights_sum_the_rays_losses_with_those_weights():
    """Two rays with their own targets: weights (1, 0) give the first ray's loss alone, (1/2,
    1/2) the mean (the default), (0.25, 0.75) the weighted sum; weights of another shape are
    refused."""
    logits = torch.randn(2, 1, S // 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    head = _head_with(logits)
    rays = torch.zeros(2, S, dtype=torch.float64)
    target = torch.tensor([[0.3], [0.7]], dtype=torch.float64)
    each = [float(_head_with(logits[i:i + 1]).evidence_loss(rays[:1], target[i:i + 1])) for i in range(2)]
    for weights, expected in (((1.0, 0.0), each[0]), ((0.5, 0.5), (each[0] + each[1]) / 2),
                              ((0.25, 0.75), 0.25 * each[0] + 0.75 * each[1])):
        loss = head.evidence_loss(rays, target, torch.tensor(weights, dtype=torch.float64))
        assert float(loss) == pytest.approx(expected, abs=1e-12)
    assert float(head.evidence_loss(rays, target)) == pytest.approx((each[0] + each[1]) / 2, abs=1e-12)
    with pytest.raises(ValueError, match=r"ray_weights must be \(R,\) = \(2,\)"):
        head.evidence_loss(rays, target, torch.ones(3, dtype=torch.float64))


def test_evidence_loss_teaches_an_edge_the_prior_sits_far_from():
    """Rays that step from 0.5 down to -0.5 at a random place: the soft argmax with a narrow
    prior held at the far end leaves the local network blind to the edge, the evidence loss
    teaches it (the argmax of the logits lands within one place of the edge on new rays)."""
    gen = torch.Generator().manual_seed(0)

    def rays(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        edge = torch.randint(4, S - 4, (n,), generator=gen)
        k = torch.arange(1, S + 1)
        return torch.where(k[None] <= edge[:, None], 0.5, -0.5), (edge.double() + 0.5) / S

    errors = {}
    for use_evidence in (False, True):
        torch.manual_seed(0)
        head = BoundaryHead(1, prior_width=0.02)
        far = torch.full((64, 1), 0.95 - PRIOR_CENTRE)               # the prior, at the ray's end
        optimiser = torch.optim.Adam(head.parameters(), lr=0.01)
        for _ in range(150):
            x, target = rays(64)
            loss = ((head(x, far) - target[:, None]) ** 2).mean()
            if use_evidence:
                loss = loss + 0.1 * head.evidence_loss(x, target[:, None])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        x, target = rays(200)
        with torch.no_grad():
            places = head.local.positions(S, x)[head.local(x)[:, 0].argmax(dim=1)]
        errors[use_evidence] = float(((places - target) * S / 2).abs().max())   # in places
    assert errors[True] <= 1.0 < errors[False]
