"""The spherical MAE: harmonic positions, masking, what the encoder sees, the loss, sizes, checkpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from e3nn import o3
from scipy.special import sph_harm_y

from wof_teach import mae
from wof_teach.priors import icosphere
from wof_teach.augment import random_rotation
from wof_teach.model import SphereModel

TINY = mae.MAEConfig("tiny", n_samples=16, width=32, depth=2, heads=2, head_width=16,
                     decoder_width=16, decoder_depth=1, decoder_heads=2, decoder_head_width=8)


def unit_directions(n: int, dtype=torch.float64) -> torch.Tensor:
    x = torch.randn(n, 3, dtype=dtype)
    return x / x.norm(dim=1, keepdim=True)


def textbook_real_sh(l: int, xyz: np.ndarray) -> np.ndarray:
    """Orthonormal real harmonics from scipy's complex ones, polar axis z; (N, 2l + 1), m = -l..l."""
    theta, phi = np.arccos(np.clip(xyz[:, 2], -1, 1)), np.arctan2(xyz[:, 1], xyz[:, 0])
    cols = []
    for m in range(-l, l + 1):
        y = sph_harm_y(l, abs(m), theta, phi)
        # the (-1)^m cancels scipy's Condon-Shortley sign, as real harmonics usually do
        cols.append(y.real if m == 0 else math.sqrt(2) * (-1) ** m * (y.real if m > 0 else y.imag))
    return np.stack(cols, axis=1)


# --- spherical harmonics -----------------------------------------------------------------------

def test_sh_of_the_z_axis_by_hand():
    # degree 1 is sqrt(3) * (y, z, x) in the textbook order m = -1, 0, 1 ("component" norm)
    y = mae.sph_harm(torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64))
    assert y.shape == (2, mae.N_SH) and mae.N_SH == 80
    torch.testing.assert_close(y[:, :3], math.sqrt(3) * torch.tensor([[0.0, 1, 0], [0, 0, 1]],
                                                                       dtype=torch.float64))


def test_sh_equal_scipy_closed_form_textbook_axes():
    x = unit_directions(50)
    ours = mae.sph_harm(x).numpy()
    ref = np.concatenate([textbook_real_sh(l, x.numpy()) for l in mae.SH_DEGREES], axis=1)
    np.testing.assert_allclose(ours, math.sqrt(4 * math.pi) * ref, atol=1e-10)


def test_sh_equal_e3nn_with_its_y_as_the_polar_axis():
    x = unit_directions(50)
    e3nn = o3.spherical_harmonics(list(mae.SH_DEGREES), x[:, [1, 2, 0]], normalize=True, normalization="component")
    torch.testing.assert_close(mae.sph_harm(x), e3nn, atol=1e-12, rtol=0)
    # fed unpermuted, e3nn is a different (rotated) basis: the permutation matters
    plain = o3.spherical_harmonics(list(mae.SH_DEGREES), x, normalize=True, normalization="component")
    assert (mae.sph_harm(x) - plain).abs().max() > 0.1


def test_sh_are_normalised_per_component_and_ignore_length():
    x = unit_directions(20)
    y = mae.sph_harm(x)
    start = 0
    for l in mae.SH_DEGREES:                                # sum over m of Y_lm^2 = 2l + 1 everywhere
        torch.testing.assert_close(y[:, start:start + 2 * l + 1].square().sum(1),
                                   torch.full((20,), 2.0 * l + 1, dtype=torch.float64))
        start += 2 * l + 1
    torch.testing.assert_close(mae.sph_harm(3.7 * x), y)


@pytest.fixture
def float64_default():
    """e3nn builds Wigner D matrices in the default dtype; float64 for a 1e-10 check."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def test_sh_are_rotation_equivariant(float64_default):
    x = unit_directions(30)
    rot = random_rotation(torch.Generator().manual_seed(3))                     # (3, 3), world frame
    irreps = o3.Irreps([(1, (l, (-1) ** l)) for l in mae.SH_DEGREES])
    perm = torch.eye(3, dtype=torch.float64)[[1, 2, 0]]                         # textbook -> e3nn axes
    d = irreps.D_from_matrix(perm @ rot @ perm.T)                               # (80, 80)
    torch.testing.assert_close(mae.sph_harm(x @ rot.T), mae.sph_harm(x) @ d.T, atol=1e-10, rtol=0)


# --- masking ------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_tokens, ratio, kept", [(2562, 0.95, 128), (2562, 0.98, 51), (642, 0.95, 32),
                                                   (20, 0.95, 1), (10, 0.25, 8), (4, 0.5, 2)])
def test_n_visible_by_hand(n_tokens, ratio, kept):
    assert mae.n_visible(n_tokens, ratio) == kept


@pytest.mark.parametrize("ratio", [0.0, 1.0, -0.1, 1.5])
def test_mask_ratio_outside_open_interval_is_an_error(ratio):
    with pytest.raises(ValueError, match="mask_ratio must be in"):
        mae.n_visible(100, ratio)


def test_masking_keeps_exactly_the_implied_count_per_sample():
    m = mae.random_masking(6, 2562, 0.95, torch.Generator().manual_seed(0))
    assert m.visible_ids.shape == (6, 128) and m.hidden.dtype == torch.bool
    assert (~m.hidden).sum(1).tolist() == [128] * 6
    assert torch.all(m.visible_ids.diff(dim=1) > 0)                      # ascending, no repeats
    assert not m.hidden.gather(1, m.visible_ids).any()                   # visible ids are exactly the unhidden
    assert not torch.equal(m.visible_ids[0], m.visible_ids[1])           # each sample its own set


def test_masking_is_reproducible_per_seed():
    a, b, c = (mae.random_masking(2, 642, 0.95, torch.Generator().manual_seed(s)) for s in (5, 5, 6))
    assert torch.equal(a.visible_ids, b.visible_ids) and torch.equal(a.hidden, b.hidden)
    assert not torch.equal(a.visible_ids, c.visible_ids)


def test_masked_rays_never_reach_the_model():
    model = mae.SphereMAE(TINY).eval()
    d = icosphere(2).sphere.directions                                   # (162, 3)
    rays = torch.randn(2, 162, 16)
    m = mae.random_masking(2, 162, 0.9, torch.Generator().manual_seed(1))
    changed = torch.where(m.hidden[..., None], torch.randn_like(rays) * 10, rays)
    with torch.no_grad():
        torch.testing.assert_close(model(changed, d, m.visible_ids), model(rays, d, m.visible_ids), atol=0, rtol=0)
        moved = rays.clone()
        moved[0, m.visible_ids[0, 0]] += 1.0                             # a visible ray does matter
        assert not torch.allclose(model(moved, d, m.visible_ids), model(rays, d, m.visible_ids))


# --- the loss -----------------------------------------------------------------------------------

def test_masked_mse_by_hand():
    pred = torch.tensor([[[0.0, 0.0], [1.0, 3.0]]])                      # (1, 2, 2)
    target = torch.zeros(1, 2, 2)
    hidden = torch.tensor([[False, True]])
    assert mae.masked_mse(pred, target, hidden).item() == pytest.approx(5.0)   # (1 + 9) / 2
    with pytest.raises(ValueError, match="no withheld ray"):
        mae.masked_mse(pred, target, torch.zeros(1, 2, dtype=torch.bool))


def test_loss_ignores_visible_rays():
    target = torch.randn(2, 42, 16)
    m = mae.random_masking(2, 42, 0.75, torch.Generator().manual_seed(2))
    pred = torch.randn(2, 42, 16, requires_grad=True)
    loss = mae.masked_mse(pred, target, m.hidden)
    loss.backward()
    assert torch.all(pred.grad[~m.hidden] == 0) and torch.all(pred.grad[m.hidden].abs().sum(1) > 0)
    moved = torch.where(m.hidden[..., None], pred.detach(), pred.detach() + 5.0)
    assert mae.masked_mse(moved, target, m.hidden).item() == pytest.approx(loss.item(), abs=0)


# --- sizes and the encoder at fine-tuning time --------------------------------------------------

def test_paper_config_has_the_papers_parameter_counts():
    with torch.device("meta"):
        model = mae.SphereMAE(mae.get_config("paper"))
    encoder = sum(p.numel() for p in model.encoder.parameters())
    decoder_blocks = sum(p.numel() for p in model.decoder.blocks.parameters())
    assert abs(encoder - 21.4e6) < 0.1 * 21.4e6, encoder                 # appendix A.2: 21.4M
    assert abs(decoder_blocks - 527e3) < 0.1 * 527e3, decoder_blocks     # appendix A.2: 527K


def test_unknown_config_names_the_choices():
    with pytest.raises(ValueError, match="expected one of \\['paper', 'teach'\\]"):
        mae.get_config("huge")


def test_embed_is_the_encoder_on_every_ray():
    model = mae.SphereMAE(TINY).eval()
    d = icosphere(1).sphere.directions
    rays = torch.randn(42, 16)
    with torch.no_grad():
        e = model.embed(rays, d)
        ref = model.encoder(rays[None], mae.sph_harm(d))[0]
    assert e.shape == (42, 32)
    torch.testing.assert_close(e, ref)
    with pytest.raises(ValueError, match=r"rays must be \(B, R, 16\)"):
        model.embed(torch.randn(42, 15), d)


def test_frozen_encoder_drops_in_for_the_ray_encoder():
    from wof_teach.nn import GCN

    model = mae.SphereMAE(TINY)
    template = icosphere(1)
    encoder = mae.FrozenMAEEncoder(model, template.sphere.directions)
    net = SphereModel(encoder, GCN(encoder.out_channels, 1))
    rays_hu = torch.randn(42, 16) * 500
    out = net(rays_hu, template)
    assert out.shape == (42, 1)
    out.sum().backward()
    assert all(p.grad is None for p in encoder.parameters())             # frozen
    assert any(p.grad is not None for p in net.graph.parameters())
    with pytest.raises(ValueError, match="one per template vertex"):
        encoder(torch.randn(40, 16))


def test_frozen_encoder_encodes_stacked_views_each_on_its_own():
    """Two views of the template stacked (a batch of views run as one graph) give each view's
    own embeddings: the transformer attends within a view, never across; rows that are not a
    whole number of views are refused."""
    model = mae.SphereMAE(TINY)
    encoder = mae.FrozenMAEEncoder(model, icosphere(1).sphere.directions)
    a, b = torch.randn(42, 16), torch.randn(42, 16)
    both = encoder(torch.cat([a, b]))
    assert both.shape == (84, TINY.width)
    torch.testing.assert_close(both[:42], encoder(a))
    torch.testing.assert_close(both[42:], encoder(b))
    assert not torch.allclose(encoder(a), encoder(torch.cat([a[:21], b[21:]]))[:42])   # rays matter
    for rows in (0, 41, 43, 85):
        with pytest.raises(ValueError, match=r"n views of them stacked"):
            encoder(torch.randn(rows, 16))


# --- checkpoints --------------------------------------------------------------------------------

def test_checkpoint_round_trip_with_weights_only(tmp_path):
    model = mae.SphereMAE(TINY)
    torch.save(mae.model_record(model), tmp_path / "m.pt")
    loaded = mae.load_mae(tmp_path / "m.pt")
    assert loaded.config == TINY
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)


def test_checkpoint_of_another_config_names_file_and_field(tmp_path):
    path = tmp_path / "tiny.pt"
    torch.save(mae.model_record(mae.SphereMAE(TINY)), path)
    with pytest.raises(ValueError) as err:
        mae.load_mae(path, "teach")
    message = str(err.value)
    assert message.startswith(f"{path}: checkpoint config 'tiny' does not match")
    assert "width=32 in the file, 128 in config 'teach'" in message and "\n" not in message


def test_foreign_file_is_a_clear_error(tmp_path):
    (tmp_path / "x.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="x.pt: not a readable torch checkpoint"):
        mae.load_mae(tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        mae.load_mae(tmp_path / "missing.pt")


def test_shipped_checkpoint_is_small_and_loads_weights_only():
    path = mae.pretrained_path("teach")
    assert path.stat().st_size < 8e6
    record = torch.load(path, weights_only=True)
    assert record["config_name"] == "teach" and record["mean_ray"].shape == (256,)
    model = mae.load_pretrained("teach")
    assert not model.training and model.config == mae.get_config("teach")
