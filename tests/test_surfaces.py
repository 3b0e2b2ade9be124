"""Voxelisation of closed meshes and capped tubes: the analytic ball, a straight cylinder, VTK."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from wof_teach import metrics, priors
from wof_teach.surfaces import voxelize

RADIUS_MM = 14.0


def _voxel_centres(affine: np.ndarray, shape) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return ijk @ affine[:3, :3].T + affine[:3, 3]                     # (I, J, K, 3) mm


def _rotated_affine(shape, spacing_mm=(0.7, -0.6, 0.9)) -> np.ndarray:
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("zyx", [30.0, 20.0, -50.0], degrees=True).as_matrix() @ np.diag(spacing_mm)
    affine[:3, 3] = -affine[:3, :3] @ ((np.array(shape) - 1) / 2)     # grid centred on the origin
    return affine


def test_icosphere_voxelises_to_the_analytic_ball_on_a_rotated_grid():
    shape = (50, 56, 44)
    affine = _rotated_affine(shape)
    ico = priors.icosphere(5, dtype=torch.float64)
    mask = voxelize(priors.Mesh(ico.vertices * RADIUS_MM, ico.faces), affine, shape)
    ball = np.linalg.norm(_voxel_centres(affine, shape), axis=-1) < RADIUS_MM
    # only voxel centres within the polygon's sagitta (< 0.01 mm at level 5) of the sphere may differ
    near = np.abs(np.linalg.norm(_voxel_centres(affine, shape), axis=-1) - RADIUS_MM) < 0.01
    assert not ((mask ^ ball) & ~near).any()


def test_capped_straight_tube_voxelises_to_the_solid_cylinder():
    length_mm, radius_mm = 12.0, 3.0
    tube = priors.tube(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, length_mm]], dtype=torch.float64), 5,
                       radius_mm=radius_mm, ring_spacing_mm=0.5)
    shape = (30, 30, 40)
    affine = np.diag([0.3, 0.3, 0.4, 1.0])
    affine[:3, 3] = [-4.35, -4.35, -1.8]
    mask = voxelize(tube, affine, shape)
    xyz = _voxel_centres(affine, shape)
    radial = np.linalg.norm(xyz[..., :2], axis=-1)
    solid = (radial < radius_mm) & (xyz[..., 2] > 0) & (xyz[..., 2] < length_mm)
    boundary = (np.abs(radial - radius_mm) < 0.02) | (np.abs(xyz[..., 2]) < 0.02) | (np.abs(xyz[..., 2] - length_mm) < 0.02)
    assert not ((mask ^ solid) & ~boundary).any()


def test_voxelize_agrees_with_vtk_stencil_on_a_bumpy_mesh():
    pv = pytest.importorskip("pyvista")
    ico = priors.icosphere(4, dtype=torch.float64)
    d = ico.vertices
    mesh = priors.Mesh(d * (RADIUS_MM * (1 + 0.2 * torch.sin(3 * d[:, :1]) * d[:, 1:2]) + 0.5), ico.faces)
    shape = (48, 48, 48)
    affine = np.diag([0.75, 0.75, 0.75, 1.0])
    affine[:3, 3] = -17.6
    ijk = (mesh.vertices.numpy() - affine[:3, 3]) / 0.75
    poly = pv.PolyData(ijk, np.hstack([np.full((mesh.n_faces, 1), 3), mesh.faces.numpy()]).ravel())
    grid = pv.ImageData(dimensions=shape, spacing=(1, 1, 1), origin=(0, 0, 0))
    stencil = poly.voxelize_binary_mask(reference_volume=grid)
    vtk = np.asarray(stencil.point_data[stencil.point_data.keys()[0]]).reshape(shape[::-1]).transpose(2, 1, 0) > 0
    mask = voxelize(mesh, affine, shape)
    assert metrics.dice(mask, vtk) > 0.999
    assert (mask ^ vtk).sum() <= 0.001 * vtk.sum()


def test_icosphere_4_onto_a_200_cubed_grid_takes_under_half_a_second():
    ico = priors.icosphere(4, dtype=torch.float64)
    mesh = priors.Mesh(ico.vertices * 70.0 + 100.0, ico.faces)
    voxelize(mesh, np.eye(4), (200, 200, 200))                         # warm-up
    start = time.perf_counter()
    mask = voxelize(mesh, np.eye(4), (200, 200, 200))
    assert time.perf_counter() - start < 0.5
    assert mask.sum() == pytest.approx(4 / 3 * np.pi * 70.0 ** 3, rel=0.01)


def test_voxelize_rejects_a_bad_affine():
    with pytest.raises(ValueError, match="needs a \\(4, 4\\) affine"):
        voxelize(priors.icosphere(1, dtype=torch.float64), np.eye(3), (4, 4, 4))


# --- the radii's 1-ring median filter ---------------------------------------------------------

def _rings_by_hand(mesh):
    """Each vertex's neighbours from the faces, with a plain loop (independent of edge_index)."""
    rings = [set() for _ in range(mesh.n_vertices)]
    for a, b, c in mesh.faces.tolist():
        rings[a] |= {b, c}
        rings[b] |= {a, c}
        rings[c] |= {a, b}
    return rings


def test_one_ring_table_lists_each_vertex_then_its_neighbours():
    from wof_teach.priors import icosphere
    from wof_teach.surfaces import one_ring_table

    mesh = icosphere(2)
    table = one_ring_table(mesh)
    assert table is one_ring_table(mesh)                                  # kept on the mesh
    for v, ring in enumerate(_rings_by_hand(mesh)):
        row = table[v].tolist()
        assert row[0] == v and set(x for x in row[1:] if x < mesh.n_vertices) == ring
        assert row.count(mesh.n_vertices) == table.shape[1] - 1 - len(ring)


def test_ring_median_filter_removes_a_spike_and_keeps_a_smooth_surface():
    from wof_teach.priors import icosphere
    from wof_teach.surfaces import ring_median_filter

    mesh = icosphere(3)
    smooth = 50.0 + 2.0 * mesh.vertices[:, 2].double()                    # (V,) mm, a gentle tilt
    spiky = smooth.clone()
    spiky[100] += 12.0                                                     # one ray on a wrong edge
    out = ring_median_filter(spiky, mesh, 3.0)
    torch.testing.assert_close(ring_median_filter(smooth, mesh, 3.0), smooth)   # nothing to remove
    assert abs(float(out[100] - smooth[100])) < 0.5
    keep = torch.ones(mesh.n_vertices, dtype=torch.bool)
    keep[100] = False
    torch.testing.assert_close(out[keep], spiky[keep])


def test_ring_median_filter_matches_numpy_medians_on_random_values():
    from wof_teach.priors import icosphere
    from wof_teach.surfaces import ring_median_filter

    mesh = icosphere(2)
    values = torch.randn(mesh.n_vertices, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    got = ring_median_filter(values, mesh, 0.5).numpy()
    for v, ring in enumerate(_rings_by_hand(mesh)):
        for c in range(2):
            x = np.sort(values[[v, *ring], c].numpy())
            lower_median = x[(len(x) - 1) // 2]                           # torch.nanmedian's choice
            own = float(values[v, c])
            expected = lower_median if abs(own - lower_median) > 0.5 else own
            assert got[v, c] == pytest.approx(expected, abs=1e-12)
    with pytest.raises(ValueError, match="one row per mesh vertex"):
        ring_median_filter(values[:-1], mesh, 0.5)


def test_capped_cylinder_is_closed_and_encloses_the_prism():
    """A 48-gon cylinder of radius 6.4 mm and length 10 mm, capped: Euler characteristic 2, every
    edge in two faces, outward orientation, and the volume of the prism, n/2 r^2 sin(2 pi/n) L."""
    from wof_teach.priors import cylinder
    from wof_teach.surfaces import capped
    open_tube = cylinder(4, length_mm=10.0, radius_mm=6.4, ring_spacing_mm=0.5, dtype=torch.float64)
    closed = capped(open_tube)
    assert closed.vertices.shape[0] == open_tube.vertices.shape[0] + 2          # one centre per end
    faces = closed.faces.numpy()
    undirected = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges, counts = np.unique(undirected, axis=0, return_counts=True)
    assert (counts == 2).all()
    assert closed.vertices.shape[0] - len(edges) + len(faces) == 2
    v = closed.vertices.numpy()[faces]                                           # (F, 3, 3)
    volume = np.einsum("fi,fi->f", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    assert volume == pytest.approx(48 / 2 * 6.4 ** 2 * np.sin(2 * np.pi / 48) * 10.0, rel=1e-9)
    assert capped(closed).faces.shape == closed.faces.shape                     # closed stays as is
