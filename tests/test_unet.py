"""wof_teach.nn.pool and unet: transport pooling between levels, its gauge equivariance, and the
paper's GEM-UNet (size, gauge invariance, relabelling, priors with and without a hierarchy)."""

from __future__ import annotations

import dataclasses
import importlib
import math

import pytest
import torch
from torch import Tensor

from conftest import assert_close64
from wof_teach.nn import (GEMUNet, change_multires_gauges, multires_geometry, unet_levels,
                          with_turned_multires_gauges)
from wof_teach.nn.gem import GEM_N_SAMPLES
from wof_teach.nn.gem_kernel import rotate_features
from wof_teach.nn.geometry import gem_geometry
from wof_teach.nn.pool import change_pool_gauges, pool, pool_geometry, unpool
from wof_teach.priors import Mesh, cylinder, icosphere, tube

unet_module = importlib.import_module("wof_teach.nn.unet")
PAPER_GEM_UNET_PARAMS = 326_000  # appendix A.3
GEM_UNET_PARAMS = 338_289        # ours for 64 -> 1 (GEMUNet's docstring says why it differs)
TRAINING_STEPS = 20
RAY_EMBEDDING = 64


def _sphere_pool(fine_level: int = 3, coarse_level: int = 1):
    mesh = icosphere(fine_level, dtype=torch.float64)
    coarse = mesh.at_level(coarse_level)
    fine_geo, coarse_geo = gem_geometry(mesh), gem_geometry(coarse)
    return mesh, coarse, fine_geo, coarse_geo, pool_geometry(fine_geo, coarse_geo,
                                                             mesh.hierarchy.parent(coarse_level))


def _tangent_field(points: Tensor, normals: Tensor) -> Tensor:
    """(V, 3) a smooth tangent field: a fixed vector plus a rotation field, projected."""
    a = torch.tensor([0.3, -1.0, 0.6], dtype=points.dtype)
    w = a + torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0], dtype=points.dtype).expand_as(points),
                               points, dim=1)
    return w - (w * normals).sum(1, keepdim=True) * normals


def _in_gauge(w: Tensor, geometry) -> Tensor:
    """(V, 1, 3) order-0..1 features (0, w . x, w . y) of tangent vectors w in each gauge."""
    comp = torch.stack([(w * geometry.gauge_x).sum(1), (w * geometry.gauge_y).sum(1)], dim=1)
    return torch.cat([torch.zeros(len(w), 1, dtype=w.dtype), comp], dim=1)[:, None]


# ------------------------------------------------------------------------------ pooling


def test_pool_then_unpool_returns_a_field_constant_in_a_consistent_frame():
    _, coarse, _, _, geo = _sphere_pool()
    # One vector per coarse vertex, carried into each child's gauge: constant seen from the parent.
    v = torch.randn(coarse.n_vertices, 4, 5, dtype=torch.float64)
    field = unpool(v, geo)
    assert_close64(pool(field, geo), v)
    assert_close64(unpool(pool(field, geo), geo), field)


def test_pool_averages_the_children_by_hand():
    parent = torch.tensor([0, 0, 1, 0, 1])
    geo = dataclasses.replace(
        pool_geometry(*_tiny_geometries(5, 2), parent),
        transport_rad=torch.tensor([0.0, math.pi / 2, 0.0, math.pi, 0.0], dtype=torch.float64))
    x = torch.tensor([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0], [3.0, 0.0, 1.0], [4.0, 1.0, 0.0],
                      [5.0, 0.0, 1.0]], dtype=torch.float64)[:, None]        # (5, 1, 3)
    # Vertex 1's (1, 0) turns a quarter to (0, 1); vertex 3's turns half to (-1, 0).
    expected = torch.tensor([[7 / 3, 0.0, 1 / 3], [4.0, 0.0, 1.0]], dtype=torch.float64)[:, None]
    assert_close64(pool(x, geo), expected)


def _tiny_geometries(n_fine: int, n_coarse: int):
    """Two placeholder geometries with flat frames (only normals and gauges are read)."""
    def flat(n):
        mesh = icosphere(0, dtype=torch.float64)
        return dataclasses.replace(gem_geometry(mesh), normals=torch.eye(3, dtype=torch.float64)[[2] * n],
                                   gauge_x=torch.eye(3, dtype=torch.float64)[[0] * n])
    return flat(n_fine), flat(n_coarse)


def test_pooled_tangent_field_matches_the_field_at_the_coarse_vertex():
    mesh, coarse, fine_geo, coarse_geo, geo = _sphere_pool(4, 2)
    fine_field = _in_gauge(_tangent_field(mesh.vertices, fine_geo.normals), fine_geo)
    at_coarse = _in_gauge(_tangent_field(coarse.vertices, coarse_geo.normals), coarse_geo)
    scale = at_coarse.norm()
    right = (pool(fine_field, geo) - at_coarse).norm() / scale
    wrong = (pool(fine_field, dataclasses.replace(geo, transport_rad=-geo.transport_rad))
             - at_coarse).norm() / scale
    # Averaging over a patch a few fine edges wide: small, and far smaller than with the
    # transport turned the wrong way.
    assert right < 0.05 and wrong > 5 * right


@pytest.mark.parametrize("order", [1, 2])
def test_pool_and_unpool_are_gauge_equivariant(order):
    mesh, coarse, _, _, geo = _sphere_pool()
    g = 2 * math.pi * torch.rand(mesh.n_vertices, dtype=torch.float64)
    h = 2 * math.pi * torch.rand(coarse.n_vertices, dtype=torch.float64)
    turned = change_pool_gauges(geo, g, h)
    x = torch.randn(mesh.n_vertices, 3, 2 * order + 1, dtype=torch.float64)
    y = torch.randn(coarse.n_vertices, 3, 2 * order + 1, dtype=torch.float64)
    assert_close64(pool(rotate_features(x, -g), turned), rotate_features(pool(x, geo), -h))
    assert_close64(unpool(rotate_features(y, -h), turned), rotate_features(unpool(y, geo), -g))
    # Scalars (rho_0) do not see gauges at all.
    assert_close64(pool(rotate_features(x, -g), turned)[..., 0], pool(x, geo)[..., 0])


def test_pool_geometry_checks_the_parent_map():
    _, _, fine_geo, coarse_geo, _ = _sphere_pool()
    with pytest.raises(ValueError, match="parent must index the 42 coarse vertices"):
        pool_geometry(fine_geo, coarse_geo, torch.full((fine_geo.n_vertices,), 42))
    with pytest.raises(ValueError, match=r"parent must be a \(642,\) int64"):
        pool_geometry(fine_geo, coarse_geo, torch.zeros(5, dtype=torch.int64))


# ------------------------------------------------------------------------------ GEM-UNet


def test_gem_unet_defaults_match_the_paper_size():
    n = sum(p.numel() for p in GEMUNet(RAY_EMBEDDING, 1).parameters())
    assert abs(n - PAPER_GEM_UNET_PARAMS) <= 0.10 * PAPER_GEM_UNET_PARAMS, n
    assert n == GEM_UNET_PARAMS


def test_unet_levels_are_the_papers():
    line = torch.stack([torch.zeros(200), torch.zeros(200), torch.linspace(0, 50, 200)], dim=1)
    assert unet_levels(icosphere(4)) == (4, 2, 0)
    assert unet_levels(tube(line.double(), 4, radius_mm=2.0)) == (4, 2, 1)
    assert unet_levels(cylinder(4)) == (4, 2, 1)
    assert unet_levels(icosphere(3)) == (3, 1, 0)     # clipped at the coarsest level
    assert unet_levels(icosphere(2)) == (2, 1, 0)     # clipping would repeat 0: the finest three
    assert unet_levels(icosphere(4), depth=2) == (4, 3)
    with pytest.raises(ValueError, match="needs 3 levels, but the prior has only levels"):
        unet_levels(icosphere(1))


def test_gem_unet_on_scalars_is_invariant_to_the_gauges():
    mesh = icosphere(3, dtype=torch.float64)
    levels = (3, 2, 1)
    model = GEMUNet(3, 2, levels=levels).double()
    geo = multires_geometry(mesh, levels)
    # Gauge turns by whole steps of the nonlinearity's sample grid commute with it exactly, so
    # the network's scalar output must not move at all (the layers' own equivariance is exact).
    gauges = [2 * math.pi / GEM_N_SAMPLES * torch.randint(0, GEM_N_SAMPLES, (g.n_vertices,)).double()
              for g in geo.geometries]
    turned = with_turned_multires_gauges(mesh, levels, gauges)
    x = torch.randn(mesh.n_vertices, 3, dtype=torch.float64)
    with torch.no_grad():
        assert_close64(model(x, turned), model(x, mesh))
        # Any other turn only meets the 7-sample nonlinearity's approximation.
        free = [2 * math.pi * torch.rand(g.n_vertices, dtype=torch.float64) for g in geo.geometries]
        turned = with_turned_multires_gauges(mesh, levels, free)
        y = model(x, mesh)
        assert (model(x, turned) - y).norm() < 0.1 * y.norm()


def test_turned_multires_gauges_are_the_changed_geometry():
    mesh, levels = icosphere(2, dtype=torch.float64), (2, 1, 0)
    geo = multires_geometry(mesh, levels)
    g_rad = [torch.rand(g.n_vertices, dtype=torch.float64) for g in geo.geometries]
    expected = change_multires_gauges(geo, g_rad)
    turned = multires_geometry(with_turned_multires_gauges(mesh, levels, g_rad), levels)
    for a, b in zip(turned.geometries, expected.geometries):
        assert_close64(a.theta_rad, b.theta_rad)
    for a, b in zip(turned.pools, expected.pools):
        assert_close64(a.transport_rad, b.transport_rad)


def test_a_training_loop_on_one_template_computes_the_levels_once(monkeypatch):
    calls = {"multires": 0, "geometry": 0}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(unet_module, "compute_multires_geometry",
                        counted("multires", unet_module.compute_multires_geometry))
    monkeypatch.setattr(unet_module, "compute_gem_geometry",
                        counted("geometry", unet_module.compute_gem_geometry))
    template = icosphere(4)
    model = GEMUNet(4, 1, blocks=(4,))
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3)
    for _ in range(TRAINING_STEPS):
        loss = model(torch.randn(template.n_vertices, 4), template).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert calls["multires"] == 1
    assert calls["geometry"] == 2                      # the coarse levels; the fine one is the mesh's


def test_change_multires_gauges_needs_one_angle_tensor_per_level():
    geo = multires_geometry(icosphere(2), (2, 1, 0))
    with pytest.raises(ValueError, match=r"one angle tensor per level \(2, 1, 0\), got 2"):
        change_multires_gauges(geo, [torch.zeros(162), torch.zeros(42)])


def test_gem_unet_output_shape_on_every_prior():
    line = torch.stack([torch.zeros(200), torch.zeros(200), torch.linspace(0, 50, 200)], dim=1)
    model = GEMUNet(5, 2)
    for mesh in (icosphere(4), cylinder(4), tube(line, 4, radius_mm=2.0)):
        with torch.no_grad():
            assert model(torch.randn(mesh.n_vertices, 5), mesh).shape == (mesh.n_vertices, 2)


def test_gem_unet_reaches_further_than_gem_cnn():
    """One output vertex's receptive field: the input vertices its gradient reaches."""
    from wof_teach.nn import GEMCNN
    mesh = icosphere(4)
    reach = {}
    for name, model in (("cnn", GEMCNN(1, 1)), ("unet", GEMUNet(1, 1))):
        x = torch.randn(mesh.n_vertices, 1, requires_grad=True)
        model(x, mesh)[0, 0].backward()
        reach[name] = int((x.grad.abs() > 0).sum())
    assert reach["unet"] > 4 * reach["cnn"], reach


def test_gem_unet_needs_a_hierarchy():
    sphere = icosphere(2)
    bare = Mesh(sphere.vertices, sphere.faces)
    with pytest.raises(ValueError, match="carries its subdivision hierarchy"):
        GEMUNet(3, 1)(torch.randn(bare.n_vertices, 3), bare)


def test_gem_unet_rejects_features_of_the_wrong_size():
    mesh = icosphere(2)
    with pytest.raises(ValueError, match=r"x must be \(V, C\) = \(162, 64\)"):
        GEMUNet(64, 1)(torch.randn(mesh.n_vertices, 63), mesh)
