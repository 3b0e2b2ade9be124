"""Geometric priors: icosphere counts and order, parent maps, cylinder and tube layouts, quality."""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import numpy as np
import pytest
import torch

from wof_teach.metrics import aspect_ratio, min_angle_deg, scaled_jacobian, triangle_angles_rad
from wof_teach.priors import (Hierarchy, Mesh, cylinder, equilateral_ring_spacing_mm, icosphere,
                              icosphere_counts, n_angles, spherical_angles_rad, tube)

ATOL32 = 1e-6   # float32 geometry
ATOL64 = 1e-10  # float64 identities
assert_close32 = functools.partial(torch.testing.assert_close, atol=ATOL32, rtol=0)
assert_close64 = functools.partial(torch.testing.assert_close, atol=ATOL64, rtol=0)
TRIANGULATIONS = ("right", "equilateral")

HELIX_RADIUS_MM, HELIX_PITCH_MM, HELIX_TURNS = 10.0, 20.0, 3


def _helix(n_points: int = 4001, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(n_points, 3) helix (radius 10 mm, pitch 20 mm, 3 turns) about +z, world mm."""
    t = torch.linspace(0, 2 * math.pi * HELIX_TURNS, n_points, dtype=torch.float64)
    c = HELIX_PITCH_MM / (2 * math.pi)
    a = HELIX_RADIUS_MM
    points_mm = torch.stack([a * torch.cos(t), a * torch.sin(t), c * t], dim=1)  # (n_points, 3)
    return points_mm.to(dtype)


def _one_triangle(corners: list[list[float]]) -> Mesh:
    return Mesh(torch.tensor(corners, dtype=torch.float64), torch.tensor([[0, 1, 2]]))


def _directed_edges(faces: torch.Tensor) -> torch.Tensor:
    """(3F, 2) the sides a->b, b->c, c->a of every face."""
    return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)


def _faces_per_edge(mesh: Mesh) -> torch.Tensor:
    """(E,) how many faces share each edge of mesh.edges."""
    sides = _directed_edges(mesh.faces).sort(dim=1).values
    key = sides[:, 0] * mesh.n_vertices + sides[:, 1]
    edge_key = mesh.edges[:, 0] * mesh.n_vertices + mesh.edges[:, 1]
    return torch.bincount(torch.searchsorted(edge_key, key), minlength=len(edge_key))


def _geodesic_rad(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(...,) angle between unit vectors a and b (the geodesic distance on the unit sphere)."""
    return torch.atan2(torch.linalg.cross(a, b, dim=-1).norm(dim=-1), (a * b).sum(-1))


# ---------------------------------------------------------------- icosphere


@pytest.mark.parametrize("level", range(7))
def test_icosphere_counts_match_formula_and_euler_characteristic_is_2(level):
    mesh = icosphere(level)
    n_v, n_e, n_f = icosphere_counts(level)
    assert (mesh.n_vertices, mesh.edges.shape[0], mesh.n_faces) == (n_v, n_e, n_f)
    assert n_v - n_e + n_f == 2
    if level == 4:  # PyTorch3D's ico_sphere(4) has the same counts
        assert (n_v, n_e, n_f) == (2562, 7680, 5120)


@pytest.mark.parametrize("level", range(5))
def test_icosphere_is_closed_and_consistently_oriented(level):
    faces = icosphere(level).faces
    directed = _directed_edges(faces)
    unique_directed = torch.unique(directed, dim=0)
    assert len(unique_directed) == len(directed)  # every directed edge once
    reversed_present = torch.unique(torch.cat([unique_directed, unique_directed.flip(1)]), dim=0)
    assert len(reversed_present) == len(unique_directed)  # ... and its reverse too: closed


@pytest.mark.parametrize("level", range(5))
def test_icosphere_faces_point_outward(level):
    mesh = icosphere(level)
    centroids = mesh.vertices[mesh.faces].mean(dim=1)  # (F, 3)
    assert bool(((mesh.face_normals * centroids).sum(dim=1) > 0).all())


@pytest.mark.parametrize("level", range(7))
def test_icosphere_vertices_are_unit_vectors(level):
    norms = icosphere(level).vertices.norm(dim=1)
    assert_close32(norms, torch.ones_like(norms))


def test_level_0_is_the_regular_icosahedron():
    mesh = icosphere(0, dtype=torch.float64)
    lengths = (mesh.vertices[mesh.edges[:, 0]] - mesh.vertices[mesh.edges[:, 1]]).norm(dim=1)
    assert len(lengths) == 30
    # edge of the icosahedron inscribed in the unit sphere: 4 / sqrt(10 + 2 sqrt(5))
    edge = 4 / math.sqrt(10 + 2 * math.sqrt(5))
    assert_close64(lengths, torch.full((30,), edge, dtype=torch.float64))
    degree = torch.bincount(mesh.edges.reshape(-1), minlength=12)
    assert degree.tolist() == [5] * 12


def test_subdivision_puts_new_vertices_at_edge_midpoints_on_the_sphere():
    coarse, fine = icosphere(0, dtype=torch.float64), icosphere(1, dtype=torch.float64)
    a, b = coarse.vertices[coarse.edges[:, 0]], coarse.vertices[coarse.edges[:, 1]]  # (30, 3)
    expected = (a + b) / (a + b).norm(dim=1, keepdim=True)
    assert_close64(fine.vertices[12:], expected)


@pytest.mark.parametrize("coarse_level", range(6))
def test_icosphere_is_coarse_first(coarse_level):
    n_coarse = icosphere_counts(coarse_level)[0]
    assert_close32(icosphere(6).vertices[:n_coarse], icosphere(coarse_level).vertices)


def test_spherical_angles_rebuild_the_directions():
    sphere = icosphere(3, dtype=torch.float64).sphere
    theta, phi = sphere.theta_rad, sphere.phi_rad
    rebuilt = torch.stack([torch.sin(theta) * torch.cos(phi), torch.sin(theta) * torch.sin(phi),
                           torch.cos(theta)], dim=1)
    assert_close64(rebuilt, sphere.directions)
    assert bool((theta >= 0).all() and (theta <= math.pi).all())
    assert bool((phi > -math.pi).all() and (phi <= math.pi).all())


def test_spherical_angles_by_hand():
    directions = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, -0.0, 0.0],
                               [0.0, 0.0, -1.0]], dtype=torch.float64)
    theta, phi = spherical_angles_rad(directions)
    assert_close64(theta, torch.tensor([0, math.pi / 2, math.pi / 2, math.pi], dtype=torch.float64))
    # -x with y = -0.0 is +pi, not -pi
    assert_close64(phi[1:3], torch.tensor([math.pi / 2, math.pi], dtype=torch.float64))


def test_icosphere_vertex_normals_point_radially():
    mesh = icosphere(3)
    cosines = (mesh.vertex_normals * mesh.vertices).sum(dim=1)
    assert float(cosines.min()) > 0.999


@pytest.mark.parametrize("level", [-1, 1.5, True])
def test_icosphere_rejects_a_bad_level(level):
    with pytest.raises(ValueError, match="level must be an int >= 0"):
        icosphere(level)


# ---------------------------------------------------------------- hierarchy


PRIORS_WITH_HIERARCHY = {
    "icosphere": lambda: icosphere(4),
    "cylinder-right": lambda: cylinder(4),
    "cylinder-equilateral": lambda: cylinder(4, triangulation="equilateral"),
    "tube": lambda: tube(_helix(), 4, triangulation="equilateral"),
}


@pytest.mark.parametrize("prior", PRIORS_WITH_HIERARCHY)
def test_every_coarse_vertex_is_its_own_parent(prior):
    mesh = PRIORS_WITH_HIERARCHY[prior]()
    for k in mesh.hierarchy.coarse_levels:
        ids = mesh.hierarchy.ids_at(k)
        assert torch.equal(mesh.hierarchy.parent(k)[ids], torch.arange(len(ids)))


def test_parents_index_coarse_vertices():
    hierarchy = icosphere(4).hierarchy
    assert hierarchy.levels == (0, 1, 2, 3, 4)
    for k in hierarchy.coarse_levels:
        parent = hierarchy.parent(k)
        assert parent.shape == (2562,) and parent.dtype == torch.int64
        assert 0 <= int(parent.min()) and int(parent.max()) < icosphere_counts(k)[0]


@pytest.mark.parametrize("coarse_level", [0, 2])
def test_parent_is_a_nearest_coarse_vertex(coarse_level):
    fine, coarse = icosphere(4, dtype=torch.float64), icosphere(coarse_level, dtype=torch.float64)
    parent = fine.hierarchy.parent(coarse_level)
    to_parent = _geodesic_rad(fine.vertices, coarse.vertices[parent])                   # (V,)
    to_nearest = _geodesic_rad(fine.vertices[:, None], coarse.vertices[None]).min(1).values  # (V,)
    assert_close64(to_parent, to_nearest)
    coarse_edge = _geodesic_rad(*coarse.vertices[coarse.edges].unbind(dim=1))  # (E_k,)
    assert float(to_parent.max()) <= float(coarse_edge.max())


def test_children_invert_the_parent_map():
    hierarchy = icosphere(3).hierarchy
    parent = hierarchy.parent(1)
    children = hierarchy.children(1)
    assert children.offsets.shape == (43,) and int(children.offsets[-1]) == 642
    assert torch.equal(children.members.sort().values, torch.arange(642))
    for c in range(42):
        members = children.members[children.offsets[c]:children.offsets[c + 1]]
        assert bool((parent[members] == c).all())


def test_children_by_hand():
    hierarchy = Hierarchy(level=1, n_fine=5, coarse_levels=(0,), coarse_ids=(torch.tensor([0, 2]),),
                          coarse_faces=(torch.empty(0, 3, dtype=torch.int64),),
                          parents=(torch.tensor([0, 0, 1, 0, 1]),))
    children = hierarchy.children(0)
    assert children.offsets.tolist() == [0, 3, 5]
    assert children.members.tolist() == [0, 1, 3, 2, 4]


@pytest.mark.parametrize("coarse_level", range(6))
def test_icosphere_at_level_is_the_coarser_icosphere(coarse_level):
    coarse, reference = icosphere(6).at_level(coarse_level), icosphere(coarse_level)
    assert_close32(coarse.vertices, reference.vertices)
    assert torch.equal(coarse.faces, reference.faces)
    for k in reference.hierarchy.coarse_levels:
        assert torch.equal(coarse.hierarchy.parent(k), reference.hierarchy.parent(k))


def test_icosphere_midpoints_pool_into_the_lower_index_end_of_their_edge():
    # Level-1 vertex 12 + e is the midpoint of level-0 edge e = (i, j), i < j: a tie, so i wins.
    assert torch.equal(icosphere(1).hierarchy.parent(0)[12:], icosphere(0).edges[:, 0])


def test_right_angled_grid_pools_square_blocks():
    mesh = cylinder(4)  # 33 rings: fine rings 2 rc and 2 rc + 1 pool into coarse ring rc
    children = mesh.hierarchy.children(3)
    counts = children.offsets[1:] - children.offsets[:-1]                   # (V_3,)
    coarse_ring = mesh.at_level(3).rings.ring                               # (V_3,)
    assert set(counts[coarse_ring < 16].tolist()) == {4}                    # 2 rings x 2 angles
    assert set(counts[coarse_ring == 16].tolist()) == {2}                   # the last ring alone


def test_hierarchy_rejects_a_level_it_does_not_have():
    with pytest.raises(ValueError, match=r"level 5 is not in this hierarchy; it has levels \(0,"):
        icosphere(2).hierarchy.parent(5)


# ---------------------------------------------------------------- cylinder


def test_cylinder_has_48_angles_per_ring_at_level_4():
    assert [n_angles(level) for level in range(5)] == [3, 6, 12, 24, 48]
    mesh = cylinder(4)
    assert torch.bincount(mesh.rings.ring).tolist() == [48] * 33
    assert mesh.n_vertices == 48 * 33 and mesh.n_faces == 2 * 48 * 32


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
def test_cylinder_seam_repeats_no_angle(triangulation):
    rings = cylinder(4, triangulation=triangulation, dtype=torch.float64).rings
    for r in range(3):
        angles = rings.angle_rad[rings.ring == r].sort().values                # (48,)
        gaps = torch.diff(torch.cat([angles, angles[:1] + 2 * math.pi]))  # (48,) and the seam
        assert_close64(gaps, torch.full_like(gaps, 2 * math.pi / 48))


def test_cylinder_rings_are_0_5_mm_apart_at_radius_1_mm():
    mesh = cylinder(4)
    z_mm = mesh.vertices[:, 2]
    assert_close32(z_mm, 0.5 * mesh.rings.ring.float())
    radius_mm = mesh.vertices[:, :2].norm(dim=1)
    assert_close32(radius_mm, torch.ones_like(radius_mm))


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
def test_cylinder_is_an_open_tube(triangulation):
    mesh = cylinder(4, triangulation=triangulation)
    directed = _directed_edges(mesh.faces)
    assert len(torch.unique(directed, dim=0)) == len(directed)  # consistently oriented
    n_faces = _faces_per_edge(mesh)                               # (E,)
    edge_ring = mesh.rings.ring[mesh.edges]                       # (E, 2)
    end_rings = torch.tensor([0, 32])
    on_end_ring = (edge_ring[:, 0] == edge_ring[:, 1]) & torch.isin(edge_ring[:, 0], end_rings)
    assert bool((n_faces[on_end_ring] == 1).all()) and int(on_end_ring.sum()) == 2 * 48
    assert bool((n_faces[~on_end_ring] == 2).all())


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
def test_cylinder_faces_point_outward(triangulation):
    mesh = cylinder(4, triangulation=triangulation)
    centroids = mesh.vertices[mesh.faces].mean(dim=1)                   # (F, 3)
    radial = centroids * torch.tensor([1.0, 1.0, 0.0])                  # away from the z axis
    assert bool(((mesh.face_normals * radial).sum(dim=1) > 0).all())


def test_equilateral_scheme_turns_odd_rings_by_half_a_step():
    rings = cylinder(2, triangulation="equilateral", dtype=torch.float64).rings  # 12 angles
    step = 2 * math.pi / 12
    for r in range(4):
        first = float(rings.angle_rad[rings.ring == r].min())
        assert first == pytest.approx(step / 2 if r % 2 else 0.0, abs=ATOL64)


@pytest.mark.parametrize("spacing_mm", [0.05, 0.1308, 0.5, 2.0])
def test_right_angled_triangles_have_a_minimum_angle_of_at_most_45_degrees(spacing_mm):
    mesh = cylinder(4, ring_spacing_mm=spacing_mm, length_mm=8 * spacing_mm, dtype=torch.float64)
    chord_mm = 2 * math.sin(math.pi / 48)  # the side along a ring; the other leg is the spacing
    expected_deg = math.degrees(math.atan(min(chord_mm, spacing_mm) / max(chord_mm, spacing_mm)))
    assert_close64(min_angle_deg(mesh), torch.full_like(mesh.face_areas, expected_deg))
    assert expected_deg <= 45.0


def test_equilateral_scheme_is_equilateral_at_its_spacing():
    spacing_mm = equilateral_ring_spacing_mm(4)
    mesh = cylinder(4, ring_spacing_mm=spacing_mm, length_mm=16 * spacing_mm,
                    triangulation="equilateral", dtype=torch.float64)
    assert float(min_angle_deg(mesh).min()) == pytest.approx(60.0, abs=0.05)  # 59.99: the sagitta
    assert float(aspect_ratio(mesh).max()) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("spacing_mm, right_deg, equilateral_deg", [
    (equilateral_ring_spacing_mm(4), 40.89, 59.99),  # the paper's 45 degree ceiling vs ~60
    (0.5, 14.66, 14.90),                              # the paper's 0.5 mm rings: both are slivers
])
def test_equilateral_scheme_has_a_larger_minimum_angle_than_the_right_one(spacing_mm, right_deg,
                                                                          equilateral_deg):
    measured = {t: float(min_angle_deg(cylinder(4, ring_spacing_mm=spacing_mm, triangulation=t,
                                                length_mm=16 * spacing_mm)).min())
                for t in TRIANGULATIONS}
    assert measured == {"right": pytest.approx(right_deg, abs=0.01),
                        "equilateral": pytest.approx(equilateral_deg, abs=0.01)}
    assert measured["equilateral"] > measured["right"]


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
@pytest.mark.parametrize("coarse_level", range(4))
def test_cylinder_is_coarse_first(triangulation, coarse_level):
    fine = cylinder(4, triangulation=triangulation)
    coarse = cylinder(coarse_level, ring_spacing_mm=0.5 * 2 ** (4 - coarse_level),
                      triangulation=triangulation)
    assert_close32(fine.vertices[:coarse.n_vertices], coarse.vertices)


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
def test_cylinder_at_level_is_the_coarser_cylinder(triangulation):
    coarse = cylinder(4, triangulation=triangulation).at_level(2)
    reference = cylinder(2, ring_spacing_mm=2.0, triangulation=triangulation)
    assert_close32(coarse.vertices, reference.vertices)
    assert torch.equal(coarse.faces, reference.faces)
    assert torch.equal(coarse.rings.ring, reference.rings.ring)
    assert_close32(coarse.rings.origins_mm, reference.rings.origins_mm)
    for k in reference.hierarchy.coarse_levels:
        assert torch.equal(coarse.hierarchy.parent(k), reference.hierarchy.parent(k))


@pytest.mark.parametrize("kwargs, match", [
    ({"triangulation": "square"}, "triangulation must be one of"),
    ({"length_mm": 0.2}, "length_mm must be at least one ring spacing"),
    ({"ring_spacing_mm": 0.0}, "ring_spacing_mm must be a positive number"),
])
def test_cylinder_rejects_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cylinder(4, **kwargs)


# ---------------------------------------------------------------- quality


def test_quality_of_an_equilateral_triangle():
    mesh = _one_triangle([[0, 0, 0], [2, 0, 0], [1, math.sqrt(3), 0]])
    assert float(min_angle_deg(mesh)) == pytest.approx(60.0, abs=1e-4)
    assert float(aspect_ratio(mesh)) == pytest.approx(1.0, abs=1e-4)
    assert float(scaled_jacobian(mesh)) == pytest.approx(1.0, abs=1e-4)


def test_quality_of_a_right_isosceles_triangle():
    mesh = _one_triangle([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    expected = torch.tensor([[math.pi / 2, math.pi / 4, math.pi / 4]], dtype=torch.float64)
    assert_close64(triangle_angles_rad(mesh), expected)
    assert float(min_angle_deg(mesh)) == pytest.approx(45.0, abs=1e-4)
    assert float(aspect_ratio(mesh)) == pytest.approx(1.3938, abs=1e-4)
    assert float(scaled_jacobian(mesh)) == pytest.approx(0.8165, abs=1e-4)


def test_triangle_angles_sum_to_pi():
    angles = triangle_angles_rad(tube(_helix(), 2, triangulation="equilateral"))
    assert_close64(angles.sum(dim=1), torch.full((len(angles),), math.pi, dtype=torch.float64))


# ---------------------------------------------------------------- tube


def test_straight_tube_along_z_is_the_cylinder():
    centerline_mm = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 7.0], [0.0, 0.0, 16.0]])
    straight, reference = tube(centerline_mm, 4), cylinder(4, length_mm=16.0)
    assert_close32(straight.vertices, reference.vertices)
    assert torch.equal(straight.faces, reference.faces)


def test_tube_frames_are_orthonormal_along_a_helix():
    rings = tube(_helix(dtype=torch.float32), 4).rings
    frame = torch.stack([rings.normals, rings.binormals, rings.tangents], dim=2)  # (R, 3, 3)
    gram = frame.transpose(1, 2) @ frame                                          # (R, 3, 3)
    assert_close32(gram, torch.eye(3).expand_as(gram))
    assert bool((torch.linalg.det(frame) > 0).all())  # right-handed: angles run about the tangent


def test_tube_frames_match_the_helix_rotation_minimizing_frame():
    # Against the helix's Frenet frame (N, B), an RMF normal turns at minus the torsion tau:
    # n(s) = cos(phi) N + sin(phi) B with dphi/ds = -tau (Bishop 1975).
    rings = tube(_helix(), 4).rings
    a, c = HELIX_RADIUS_MM, HELIX_PITCH_MM / (2 * math.pi)
    torsion_per_mm = c / (a * a + c * c)
    t = rings.arclength_mm / math.sqrt(a * a + c * c)                         # (R,) helix parameter
    frenet_n = torch.stack([-torch.cos(t), -torch.sin(t), torch.zeros_like(t)], dim=1)
    frenet_t = torch.stack([-a * torch.sin(t), a * torch.cos(t), torch.full_like(t, c)], 1)
    frenet_t = frenet_t / math.hypot(a, c)
    frenet_b = torch.linalg.cross(frenet_t, frenet_n, dim=1)
    phi_rad = torch.atan2((rings.normals * frenet_b).sum(1), (rings.normals * frenet_n).sum(1))
    phi_rad = torch.from_numpy(np.unwrap(phi_rad.numpy()))                      # (R,)
    expected = phi_rad[0] - torsion_per_mm * rings.arclength_mm
    assert float((phi_rad - expected).abs().max()) < 1e-3  # rad, over 3 turns (198 mm)


def test_tube_frames_do_not_twist_between_rings():
    rings = tube(_helix(), 4).rings
    n0, n1, t1 = rings.normals[:-1], rings.normals[1:], rings.tangents[1:]
    carried = n0 - (n0 * t1).sum(1, keepdim=True) * t1   # normal i laid into plane i + 1
    twist_rad = torch.atan2((torch.linalg.cross(carried, n1, dim=1) * t1).sum(1),
                            (carried * n1).sum(1))       # (R - 1,) turn about tangent i + 1
    # The Frenet frame turns by torsion * 0.5 mm = 0.83 degrees per ring here.
    assert float(twist_rad.abs().max()) < math.radians(0.1)


def test_planar_tube_keeps_its_normals_at_a_fixed_angle_to_the_plane():
    # A circular arc in a tilted plane: no torsion, so the RMF does not turn about the tangent and
    # every normal makes the same angle with the plane (here a non-trivial one).
    plane_normal = torch.tensor([1.0, 2.0, 2.0], dtype=torch.float64) / 3
    e1 = torch.tensor([2.0, -1.0, 0.0], dtype=torch.float64) / math.sqrt(5)  # in the plane
    e2 = torch.linalg.cross(plane_normal, e1, dim=0)
    t = torch.linspace(0, 1.5 * math.pi, 500, dtype=torch.float64)
    arc_mm = 20 * (torch.cos(t)[:, None] * e1 + torch.sin(t)[:, None] * e2)     # (500, 3)
    out_of_plane = tube(arc_mm, 4).rings.normals @ plane_normal                  # (R,)
    assert 0.1 < abs(float(out_of_plane[0])) < 0.9
    assert_close64(out_of_plane, out_of_plane[:1].expand_as(out_of_plane))


def test_tube_ring_origins_lie_on_the_centerline_every_spacing():
    points_mm = _helix(n_points=200)  # coarse, so the polyline differs visibly from the helix
    rings = tube(points_mm, 4).rings
    steps_mm = (rings.origins_mm[1:] - rings.origins_mm[:-1]).norm(dim=1)
    assert 0.49 < float(steps_mm.min()) and float(steps_mm.max()) <= 0.5 + ATOL64  # 0.5 mm arcs
    assert_close64(rings.arclength_mm, 0.5 * torch.arange(len(steps_mm) + 1, dtype=torch.float64))
    # distance of each origin to the nearest segment of the input polyline
    a, b = points_mm[:-1], points_mm[1:]                                           # (N - 1, 3)
    from_a = rings.origins_mm[:, None] - a                                          # (R, N - 1, 3)
    w = ((from_a * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1)).clamp(0, 1)          # (R, N - 1)
    to_segment_mm = (from_a - w[..., None] * (b - a)).norm(dim=-1)                 # (R, N - 1)
    to_polyline_mm = to_segment_mm.min(dim=1).values                               # (R,)
    assert float(to_polyline_mm.max()) < ATOL64


def test_tube_ring_vertices_lie_on_circles_orthogonal_to_the_tangent():
    mesh = tube(_helix(), 4, radius_mm=1.5)
    rings = mesh.rings
    offset_mm = mesh.vertices - rings.origins_mm[rings.ring]                           # (V, 3)
    assert_close64(offset_mm.norm(dim=1), torch.full((mesh.n_vertices,), 1.5, dtype=torch.float64))
    along_tangent_mm = (offset_mm * rings.tangents[rings.ring]).sum(dim=1)       # (V,)
    assert_close64(along_tangent_mm, torch.zeros_like(along_tangent_mm))
    assert_close64(offset_mm / 1.5, rings.directions)


def test_tube_faces_point_outward():
    mesh = tube(_helix(), 4, triangulation="equilateral")
    rings = mesh.rings
    centroids = mesh.vertices[mesh.faces].mean(dim=1)                  # (F, 3)
    outward = centroids - rings.origins_mm[rings.ring[mesh.faces[:, 0]]]
    assert bool(((mesh.face_normals * outward).sum(dim=1) > 0).all())


@pytest.mark.parametrize("triangulation", TRIANGULATIONS)
def test_tube_has_the_topology_and_hierarchy_of_the_cylinder(triangulation):
    bent = tube(_helix(), 4, triangulation=triangulation)
    n_rings = len(bent.rings.origins_mm)
    straight = cylinder(4, length_mm=0.5 * (n_rings - 1), triangulation=triangulation)
    assert torch.equal(bent.faces, straight.faces)
    assert bent.hierarchy.levels == straight.hierarchy.levels == (0, 1, 2, 3, 4)
    for k in straight.hierarchy.coarse_levels:
        assert torch.equal(bent.hierarchy.parent(k), straight.hierarchy.parent(k))


def test_tube_keeps_the_centerline_dtype():
    assert tube(_helix(dtype=torch.float64), 1).vertices.dtype == torch.float64
    assert tube(_helix(dtype=torch.float32), 1).vertices.dtype == torch.float32


def test_tube_rejects_duplicate_points():
    points_mm = _helix(n_points=50)
    points_mm = torch.cat([points_mm[:4], points_mm[3:]])  # point 4 repeats point 3
    with pytest.raises(ValueError, match="centerline points 3 and 4 coincide"):
        tube(points_mm, 4)


def test_tube_rejects_a_centerline_shorter_than_two_ring_spacings():
    with pytest.raises(ValueError, match="centerline is 0.9 mm long: expected at least two ring"):
        tube(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.9]]), 4)


def test_tube_rejects_non_finite_points():
    points_mm = _helix(n_points=50)
    points_mm[2, 1] = float("nan")
    with pytest.raises(ValueError, match="centerline point 2 is .*expected finite"):
        tube(points_mm, 4)


def test_tube_rejects_a_bad_shape():
    with pytest.raises(ValueError, match=r"\(N, 3\) points"):
        tube(torch.zeros(10, 2), 4)


def test_tube_warns_at_a_kink_sharper_than_the_rays():
    corner_mm = torch.tensor([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 5.0, 0.0]])  # 90 degrees
    with pytest.warns(UserWarning, match="centerline point 1 bends with a radius of curvature of "
                                         "3.18 mm"):
        tube(corner_mm, 4, ray_length_mm=6.4)


def test_tube_along_a_smooth_helix_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # radius of curvature 11 mm > 6.4 mm
        tube(_helix(), 4)


def test_tangent_smoothing_keeps_a_circle_exact_and_the_origins_in_place():
    """On a circle of radius 20 mm a symmetric Gaussian of tangents points along the tangent
    (closed form: the sideways parts cancel), away from the ends; the ring origins do not move."""
    s = torch.linspace(0.0, 30.0, 301, dtype=torch.float64)
    circle = torch.stack([20 * torch.cos(s / 20), 20 * torch.sin(s / 20), torch.zeros_like(s)], 1)
    plain, smooth = tube(circle, 2, radius_mm=6.4), tube(circle, 2, radius_mm=6.4, tangent_sigma_mm=2.0)
    assert torch.equal(plain.rings.origins_mm, smooth.rings.origins_mm)
    arc = smooth.rings.arclength_mm
    exact = torch.stack([-torch.sin(arc / 20), torch.cos(arc / 20), torch.zeros_like(arc)], 1)
    interior = (arc > 6.0) & (arc < arc[-1] - 6.0)                  # beyond 3 sigma of the ends
    assert interior.sum() > 30
    # 1e-5: the rings lie on the 0.1 mm polyline through the circle, not on the circle itself
    torch.testing.assert_close(smooth.rings.tangents[interior], exact[interior], atol=1e-5, rtol=0)


def _inward_faces(mesh) -> int:
    """Faces whose normal points towards the centerline (against their corners' ray directions)."""
    v, f = mesh.vertices.double(), mesh.faces
    normal = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
    radial = mesh.rings.directions.double()[f].sum(dim=1)
    return int(((normal * radial).sum(dim=1) < 0).sum())


def test_tangent_smoothing_unfolds_a_noisy_centerline():
    """A straight centerline sampled every 0.5 mm with one point 0.4 mm off (extraction noise):
    unsmoothed, the ring planes on either side of it tilt by about 20 degrees in opposite
    directions 1 mm apart, so the 6.4 mm rings cross and faces turn inside out; with tangents
    smoothed over 2 mm the planes tilt by under 5 degrees and no face does. The origins stay."""
    x = torch.arange(0.0, 10.01, 0.5, dtype=torch.float64)
    noisy = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], 1)
    noisy[10, 1] = 0.4
    with pytest.warns(UserWarning, match="bends with a radius of curvature"):
        folded = tube(noisy, 4, radius_mm=6.4, ray_length_mm=6.4)
    assert _inward_faces(folded) > 0
    smooth = tube(noisy, 4, radius_mm=6.4, ray_length_mm=6.4, tangent_sigma_mm=2.0)
    assert torch.equal(smooth.rings.origins_mm, folded.rings.origins_mm)
    tilt = torch.rad2deg(torch.arccos(smooth.rings.tangents[:, 0].clamp(-1, 1)))   # from the x axis
    assert float(tilt.max()) < 5.0
    assert _inward_faces(smooth) == 0


def test_tangent_smoothing_warns_where_it_is_not_enough():
    corner = torch.tensor([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 5.0, 0.0]], dtype=torch.float64)
    with pytest.warns(UserWarning, match=r"ring \d+ turns after tangent smoothing with a radius of "
                                         r"curvature of"):
        tube(corner, 4, ray_length_mm=6.4, tangent_sigma_mm=0.5)
    with pytest.raises(ValueError, match="tangent_sigma_mm"):
        tube(corner, 4, tangent_sigma_mm=-1.0)


# ---------------------------------------------------------------- mesh container


def test_edge_index_holds_each_edge_in_both_directions():
    mesh = icosphere(1)
    n_edges = mesh.edges.shape[0]
    assert mesh.edge_index.shape == (2, 2 * n_edges)
    assert torch.equal(mesh.edge_index[:, :n_edges], mesh.edges.T)
    assert torch.equal(mesh.edge_index[:, n_edges:], mesh.edges.T.flip(0))
    assert bool((mesh.edges[:, 0] < mesh.edges[:, 1]).all())


def test_vertex_normals_of_a_flat_pair_of_triangles_point_up():
    vertices = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    mesh = Mesh(vertices, torch.tensor([[0, 1, 2], [0, 2, 3]]))
    assert_close32(mesh.vertex_normals, torch.tensor([[0.0, 0.0, 1.0]]).expand(4, 3))
    assert_close32(mesh.face_areas, torch.tensor([0.5, 0.5]))


def test_permute_relabels_vertices_faces_and_normals_consistently():
    mesh = icosphere(2)
    perm = torch.randperm(mesh.n_vertices)
    shuffled = mesh.permute(perm)
    assert_close32(shuffled.vertices, mesh.vertices[perm])
    assert_close32(shuffled.face_normals, mesh.face_normals)  # faces keep their order
    assert_close32(shuffled.vertex_normals, mesh.vertex_normals[perm])
    as_old = perm[shuffled.edges].sort(dim=1).values                       # back in old labels
    assert torch.equal(torch.unique(as_old, dim=0), mesh.edges)
    assert_close32(shuffled.sphere.directions, mesh.sphere.directions[perm])


def test_permute_keeps_the_hierarchy_consistent():
    mesh = cylinder(3, triangulation="equilateral")
    perm = torch.randperm(mesh.n_vertices)
    shuffled = mesh.permute(perm)
    coarse, reference = shuffled.at_level(1), mesh.at_level(1)
    assert_close32(coarse.vertices, reference.vertices)
    assert torch.equal(coarse.faces, reference.faces)
    assert torch.equal(shuffled.hierarchy.parent(1), mesh.hierarchy.parent(1)[perm])
    assert torch.equal(shuffled.rings.ring, mesh.rings.ring[perm])


def test_permute_rejects_a_non_permutation():
    with pytest.raises(ValueError, match="perm must be an int64 permutation of 0..11"):
        icosphere(0).permute(torch.zeros(12, dtype=torch.int64))


@pytest.mark.parametrize("vertices, faces, match", [
    (torch.zeros(4, 2), torch.tensor([[0, 1, 2]]), r"vertices must be a \(V, 3\) float tensor"),
    (torch.zeros(4, 3), torch.tensor([[0, 1, 2]], dtype=torch.int32),
     r"faces must be an \(F, 3\) int64"),
    (torch.zeros(4, 3), torch.tensor([[0, 1, 4]]), "faces must index vertices 0..3, got 0..4"),
])
def test_mesh_rejects_bad_arrays(vertices, faces, match):
    with pytest.raises(ValueError, match=match):
        Mesh(vertices, faces)


def test_mesh_rejects_metadata_of_another_size():
    mesh = icosphere(1)
    with pytest.raises(ValueError, match="sphere describes 12 vertices but the mesh has 42"):
        dataclasses.replace(mesh, sphere=icosphere(0).sphere)


def test_side_keys_by_hand():
    """Two faces sharing side (1, 2), 4 vertices: key i * 4 + j with i < j, per side ab, bc, ca."""
    from wof_teach.priors import side_keys
    faces = torch.tensor([[0, 1, 2], [2, 1, 3]])
    assert side_keys(faces, 4).tolist() == [[1, 6, 2], [6, 7, 11]]
    # The shared side has one key in both faces, which is what makes a 1-D unique find 5 edges.
    assert torch.unique(side_keys(faces, 4)).tolist() == [1, 2, 6, 7, 11]
