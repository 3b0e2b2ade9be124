"""Ray encoders and graph attention: the paper's sizes, shapes, the encoder's reach, and the
permutation equivariance of every graph model."""

from __future__ import annotations

import pytest
import torch

from conftest import assert_close64
from wof_teach import priors
from wof_teach.nn import GAT, GCN, GEMCNN, GEMUNet, SPHERE_BLOCKS, TUBE_BLOCKS, RayEncoder

RAY_ENCODER_PARAMS = {SPHERE_BLOCKS: 56_168, TUBE_BLOCKS: 3_160}  # RayEncoder's docstring: why


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("blocks, samples, paper", [(None, 256, 55_000), (TUBE_BLOCKS, 32, 3_000)])
def test_ray_encoder_parameters_match_appendix_a1(blocks, samples, paper):
    encoder = RayEncoder() if blocks is None else RayEncoder(blocks)
    assert abs(_n_params(encoder) - paper) / paper < 0.10, _n_params(encoder)
    assert _n_params(encoder) == RAY_ENCODER_PARAMS[blocks or SPHERE_BLOCKS]
    assert encoder(torch.randn(3, samples)).shape == (3, encoder.out_channels)


def test_each_block_halves_the_ray():
    encoder = RayEncoder()
    x = torch.randn(2, 1, 256)
    for block in encoder.blocks:
        x = block(x)
    assert x.shape == (2, 64, 2)                       # 256 / 2^7


def _half_width(n_blocks: int) -> int:
    """By hand: output j of a block reads its input j' in [2j - 3, 2j + 3] (conv1 and conv2, kernel
    3, each add 1 on either side; the stride-2 conv reads positions 2j - 1..2j + 1 of conv2's
    output; the skip's pool 2j, 2j + 1 lies inside). So after n blocks output j reads the samples
    2^n j - h_n..2^n j + h_n with h_1 = 3, h_n = 2 h_(n-1) + 3."""
    half = 0
    for _ in range(n_blocks):
        half = 2 * half + 3
    return half


def test_receptive_field_covers_the_whole_ray():
    assert RayEncoder().receptive_field() >= 256
    assert RayEncoder(TUBE_BLOCKS).receptive_field() >= 32


@pytest.mark.parametrize("blocks", [SPHERE_BLOCKS, TUBE_BLOCKS, (4,), (4, 4)])
def test_receptive_field_is_the_hand_computed_one(blocks):
    # e.g. one block: 7 samples; two: 19; the paper's seven: 763.
    assert RayEncoder(blocks).receptive_field() == 2 * _half_width(len(blocks)) + 1


@pytest.mark.parametrize("blocks, samples", [(TUBE_BLOCKS, 32), ((4, 4), 24)])
def test_an_output_position_reads_exactly_its_window(blocks, samples):
    # With positive weights and inputs every ReLU passes, so the gradient is non-zero exactly
    # where an input can reach the output: the window of _half_width, cut at the ray's ends.
    encoder = RayEncoder(blocks).double()
    with torch.no_grad():
        for p in encoder.parameters():
            p.copy_(p.abs() + 0.01)
    n, half = len(blocks), _half_width(len(blocks))
    for j in range(samples // 2 ** n):
        rays = (torch.rand(1, samples, dtype=torch.float64) + 0.1).requires_grad_()
        encoder.blocks(rays[:, None, :])[0, :, j].sum().backward()       # output position j
        reached = (rays.grad[0] != 0).nonzero()[:, 0]
        expected = torch.arange(max(0, 2 ** n * j - half), min(samples, 2 ** n * j + half + 1))
        assert torch.equal(reached, expected), (j, reached.tolist())


def test_ray_encoder_rejects_a_batch_of_images():
    with pytest.raises(ValueError, match=r"rays must be \(R, S\)"):
        RayEncoder()(torch.zeros(2, 1, 256))


def test_gat_parameters_match_appendix_a3():
    assert abs(_n_params(GAT(64, 1)) - 84_600) / 84_600 < 0.10


def test_gat_output_shape_on_the_icosphere():
    mesh = priors.icosphere(2)
    out = GAT(64, 2)(torch.randn(mesh.n_vertices, 64), mesh)
    assert out.shape == (mesh.n_vertices, 2)


@pytest.mark.parametrize("model_cls", [GAT, GCN, GEMCNN, GEMUNet])
def test_relabelling_vertices_relabels_the_output(model_cls):
    # GEM-CNN and GEM-UNet pick their gauges from the mesh's shape, not from the labels, and the
    # hierarchy's parents relabel with the vertices, so relabelling is exact for all four.
    mesh = priors.icosphere(3, dtype=torch.float64)
    model = model_cls(8, 3).double().eval()
    x = torch.randn(mesh.n_vertices, 8, dtype=torch.float64)
    perm = torch.randperm(mesh.n_vertices)
    with torch.no_grad():
        out = model(x, mesh)
        out_perm = model(x[perm], mesh.permute(perm))
    assert_close64(out_perm, out[perm])


def test_gcn_cannot_tell_a_pattern_from_its_mirror_image():
    """An isotropic operator sees a vertex's neighbours as a set: reversing their order is invisible."""
    mesh = priors.icosphere(1, dtype=torch.float64)
    center = 0
    nbrs = mesh.edge_index[1][mesh.edge_index[0] == center]          # the 5 neighbours of vertex 0
    x_a = torch.zeros(mesh.n_vertices, 1, dtype=torch.float64)
    x_b = torch.zeros_like(x_a)
    x_a[nbrs, 0] = torch.arange(1.0, 6.0, dtype=torch.float64)          # values 1..5 one way round
    x_b[nbrs.flip(0), 0] = torch.arange(1.0, 6.0, dtype=torch.float64)  # ... and the other way round
    model = GCN(1, 1, layers=1).double()
    assert torch.allclose(model(x_a, mesh)[center], model(x_b, mesh)[center])


def test_graph_models_reject_features_of_the_wrong_length():
    mesh = priors.icosphere(1)
    with pytest.raises(ValueError, match="V = 42 mesh vertices"):
        GAT(4, 1)(torch.zeros(10, 4), mesh)


def test_the_position_channel_holds_each_samples_place_along_the_ray():
    from wof_teach.nn import RayEncoder

    encoder = RayEncoder(position=True)
    seen = []
    encoder.blocks[0].conv1.register_forward_hook(lambda module, args, out: seen.append(args[0]))
    rays = torch.randn(3, 256)
    encoder(rays)
    assert seen[0].shape == (3, 2, 256)
    torch.testing.assert_close(seen[0][:, 0], rays)
    torch.testing.assert_close(seen[0][1, 1], torch.arange(1, 257, dtype=torch.float32) / 256)
    # one more input channel for conv1 (8 outputs x kernel 3) and for the 1x1 skip (8 outputs)
    assert sum(p.numel() for p in encoder.parameters()) == 56_168 + 8 * 3 + 8


def test_soft_argmax_places_by_hand():
    from wof_teach.nn import soft_argmax_places

    s = 8
    one = torch.full((s,), -50.0)
    one[2] = 50.0                                    # sample 3 of 8 dominates: place 3 / 8
    two = torch.full((s,), -50.0)
    two[[1, 5]] = 50.0                               # samples 2 and 6 tie: half way, 4 / 8
    places = soft_argmax_places(torch.stack([one, two, torch.zeros(s)]))
    torch.testing.assert_close(places, torch.tensor([3 / 8, 4 / 8, (s + 1) / (2 * s)]))


def test_edge_places_join_the_embedding_and_move_with_the_ray():
    from wof_teach.nn import RayEncoder, soft_argmax_places

    torch.manual_seed(0)
    encoder = RayEncoder(TUBE_BLOCKS, position=True, places=2).double()
    # the position channel's 24 + 8 weights (see above); EdgePlaces: conv 2 -> 8 (kernel 5),
    # two 8 -> 8 (kernel 5, dilations 1 and 2), 1x1 8 -> 2, each with biases
    assert sum(p.numel() for p in encoder.parameters()) == 3_160 + 32 + 88 + 2 * 328 + 18
    rays = torch.zeros(2, 32, dtype=torch.float64)
    rays[0, 10:14] = torch.tensor([0.3, 1.0, -0.5, 0.8], dtype=torch.float64)
    rays[1, 14:18] = rays[0, 10:14]                                  # the same pattern, 4 samples out
    out = encoder(rays)
    assert out.shape == (2, 16 + 2) and encoder.out_channels == 18
    place = torch.arange(1, 33, dtype=torch.float64) / 32
    x = torch.stack([rays, place.expand(2, 32)], dim=1)              # (2, 2, 32) what the encoder sees
    scores = encoder.places.scores(x)                                # (2, 2, 32)
    torch.testing.assert_close(out[:, 16:], soft_argmax_places(scores))
    assert (out[:, 16:] >= 1 / 32).all() and (out[:, 16:] <= 1).all()
    # the scores see the position channel too, so a shift is not exact; on the ray channel alone
    # (position weights zeroed) the score profile moves with the pattern, 8 samples from the ends
    with torch.no_grad():
        encoder.places.scores.layers[0].weight[:, 1] = 0
    scores = encoder.places.scores(x)
    torch.testing.assert_close(scores[1, :, 12:24], scores[0, :, 8:20])
