"""Mesh quality: triangle measures against VTK/Verdict, normals, EMD, self-intersections."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import wasserstein_distance

from wof_teach import metrics, priors

VERDICT_ATOL = 1e-4


def _random_mesh(seed: int = 0) -> priors.Mesh:
    """An icosphere-2 with every vertex moved by up to 30 % of the radius: uneven triangles."""
    ico = priors.icosphere(2, dtype=torch.float64)
    gen = torch.Generator().manual_seed(seed)
    jitter = 0.3 * (torch.rand(ico.vertices.shape, generator=gen, dtype=torch.float64) - 0.5)
    return priors.Mesh(10.0 * (ico.vertices + jitter), ico.faces)


def _sphere(radius_mm: float, level: int = 3, shift_mm=(0.0, 0.0, 0.0)) -> priors.Mesh:
    ico = priors.icosphere(level, dtype=torch.float64)
    return priors.Mesh(radius_mm * ico.vertices + torch.tensor(shift_mm, dtype=torch.float64), ico.faces)


@pytest.mark.parametrize("ours, vtk_name", [(metrics.min_angle_deg, "min_angle"),
                                            (metrics.aspect_ratio, "aspect_ratio"),
                                            (metrics.scaled_jacobian, "scaled_jacobian")])
def test_triangle_measures_equal_vtk_verdict_on_a_random_mesh(ours, vtk_name):
    pv = pytest.importorskip("pyvista")
    mesh = _random_mesh()
    faces = np.hstack([np.full((mesh.n_faces, 1), 3), mesh.faces.numpy()]).ravel()
    poly = pv.PolyData(mesh.vertices.numpy(), faces)
    expected = np.asarray(poly.cell_quality(vtk_name).cell_data[vtk_name])
    np.testing.assert_allclose(ours(mesh).numpy(), expected, atol=VERDICT_ATOL, rtol=0)


def test_dihedral_normal_consistency_of_a_right_angled_fold_is_zero():
    # Two triangles sharing edge 0-1: one in the xy plane (normal +z), one in the xz plane.
    vertices = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [1, 0, 3]])
    cos = metrics.normal_consistency(priors.Mesh(vertices, faces))
    torch.testing.assert_close(cos, torch.zeros(1, dtype=torch.float64), atol=1e-12, rtol=0)


def test_dihedral_normal_consistency_of_an_icosphere_4_is_near_one():
    # Adjacent face normals of icosphere-4 differ by about the edge's arc, ~4.4 degrees.
    cos = metrics.normal_consistency(priors.icosphere(4, dtype=torch.float64))
    assert len(cos) == 7680                                   # E = 3F / 2, all interior
    assert float(cos.min()) > math.cos(math.radians(5.0))


def test_vertex_agreement_counts_edges_whose_vertex_normals_agree():
    flat = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float64)
    mesh = priors.Mesh(flat, torch.tensor([[0, 1, 2], [1, 3, 2]]))
    agree = metrics.normal_consistency(mesh, method="vertex_agreement")
    assert torch.equal(agree, torch.ones(5, dtype=torch.float64))


def test_sj_emd_is_scipys_wasserstein_distance_to_all_ones():
    mesh = _random_mesh()
    sj = metrics.scaled_jacobian(mesh).numpy()
    assert metrics.scaled_jacobian_emd(mesh) == pytest.approx(wasserstein_distance(sj, np.ones_like(sj)))
    assert metrics.scaled_jacobian_emd(mesh, method="signed_range") == pytest.approx(
        wasserstein_distance(2 * sj - 1, np.ones_like(sj)))


def test_mesh_quality_of_icosphere_4():
    q = metrics.mesh_quality(priors.icosphere(4, dtype=torch.float64))
    assert (q.n_vertices, q.n_faces) == (2562, 5120)
    assert 54.0 < q.min_angle_min_deg <= q.min_angle_mean_deg < 60.0
    assert 1.0 < q.aspect_ratio_mean <= q.aspect_ratio_max < 1.2
    assert q.sj_emd == pytest.approx(0.046, abs=0.001)        # the measured figure
    assert q.self_intersecting_pairs == q.self_intersecting_faces == 0


def test_unknown_method_is_a_clear_error():
    with pytest.raises(ValueError, match="method must be one of"):
        metrics.normal_consistency(_random_mesh(), method="pca")


# ---------------------------------------------------------------- self-intersections


def _two_overlapping_spheres() -> priors.Mesh:
    a, b = _sphere(10.0), _sphere(10.0, shift_mm=(8.0, 1.0, 0.5))
    return priors.Mesh(torch.cat([a.vertices, b.vertices]), torch.cat([a.faces, b.faces + a.n_vertices]))


def _pushed_through() -> priors.Mesh:
    sphere = _sphere(10.0)
    vertices = sphere.vertices.clone()
    vertices[0] = -1.3 * vertices[0]          # past the antipode: its fan crosses the far side
    return priors.Mesh(vertices, sphere.faces)


@pytest.mark.parametrize("method", ["libigl", "pymeshlab"])
def test_an_icosphere_has_no_self_intersections(method):
    assert not metrics.self_intersecting_faces(_sphere(10.0, level=4), method=method).any()


@pytest.mark.parametrize("make", [_two_overlapping_spheres, _pushed_through])
def test_self_intersections_are_found_and_both_methods_agree(make):
    mesh = make()
    found = metrics.self_intersections(mesh)
    assert len(found.pairs) > 0
    np.testing.assert_array_equal(found.faces, metrics.self_intersecting_faces(mesh, method="pymeshlab"))


def test_two_spheres_cross_along_one_circle_and_every_pair_mixes_them():
    mesh = _two_overlapping_spheres()
    pairs = metrics.self_intersections(mesh).pairs
    n_first = _sphere(10.0).n_faces
    assert bool(((pairs[:, 0] < n_first) & (pairs[:, 1] >= n_first)).all())


def test_faces_sharing_an_edge_are_not_counted():
    # A flat square of two triangles: they share edge 1-2 and touch along it, nothing more.
    square = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float64)
    found = metrics.self_intersections(priors.Mesh(square, torch.tensor([[0, 1, 2], [1, 3, 2]])))
    assert found.pairs.shape == (0, 2)


@pytest.mark.parametrize("method", ["libigl", "pymeshlab"])
def test_marching_cubes_touches_on_its_lattice_are_not_self_intersections(method):
    # On this grid two MC faces meet in single points (a vertex exactly in another face's plane);
    # the surface does not cross itself.
    from wof_teach import baselines

    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in (24, 22, 20)], indexing="ij"), -1)
    mask = np.linalg.norm(ijk - np.array([13, 11, 10]), axis=-1) < 7
    vertices, faces = baselines.marching_cubes(mask, np.diag([1.0, 0.8, 1.2, 1.0]))
    mesh = priors.Mesh(torch.from_numpy(vertices), torch.from_numpy(faces))
    assert not metrics.self_intersecting_faces(mesh, method=method).any()
