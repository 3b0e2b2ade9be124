"""Ray encoders and graph attention: the paper's sizes, shapes, and permutation equivariance."""

from __future__ import annotations

import pytest
import torch

from wof_teach import priors
from wof_teach.nn import GAT, GCN, TUBE_BLOCKS, RayEncoder


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("blocks, samples, paper", [(None, 256, 55_000), (TUBE_BLOCKS, 32, 3_000)])
def test_ray_encoder_parameters_match_appendix_a1(blocks, samples, paper):
    encoder = RayEncoder() if blocks is None else RayEncoder(blocks)
    assert abs(_n_params(encoder) - paper) / paper < 0.10, _n_params(encoder)
    assert encoder(torch.randn(3, samples)).shape == (3, encoder.out_channels)


def test_each_block_halves_the_ray():
    encoder = RayEncoder()
    x = torch.randn(2, 1, 256)
    for block in encoder.blocks:
        x = block(x)
    assert x.shape == (2, 64, 2)                       # 256 / 2^7


def test_receptive_field_covers_the_whole_ray():
    assert RayEncoder().receptive_field() >= 256
    assert RayEncoder(TUBE_BLOCKS).receptive_field() >= 32


def test_a_bright_step_changes_the_embedding_where_it_is():
    encoder = RayEncoder().double()
    ray = torch.zeros(2, 256, dtype=torch.float64)
    ray[0, 100:] = 1.0                                  # boundary at sample 100
    ray[1, 150:] = 1.0                                  # boundary at sample 150
    e = encoder(ray)
    assert not torch.allclose(e[0], e[1])


def test_ray_encoder_rejects_a_batch_of_images():
    with pytest.raises(ValueError, match=r"rays must be \(R, S\)"):
        RayEncoder()(torch.zeros(2, 1, 256))


def test_gat_parameters_match_appendix_a3():
    assert abs(_n_params(GAT(64, 1)) - 84_600) / 84_600 < 0.10


def test_gat_output_shape_on_the_icosphere():
    mesh = priors.icosphere(2)
    out = GAT(64, 2)(torch.randn(mesh.n_vertices, 64), mesh)
    assert out.shape == (mesh.n_vertices, 2)


@pytest.mark.parametrize("model_cls", [GAT, GCN])
def test_relabelling_vertices_relabels_the_output(model_cls):
    mesh = priors.icosphere(2, dtype=torch.float64)
    model = model_cls(8, 3).double().eval()
    x = torch.randn(mesh.n_vertices, 8, dtype=torch.float64)
    perm = torch.randperm(mesh.n_vertices)
    out = model(x, mesh)
    out_perm = model(x[perm], mesh.permute(perm))
    torch.testing.assert_close(out_perm, out[perm], atol=1e-10, rtol=0)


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
