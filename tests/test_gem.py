"""wof_teach.nn.gem, geometry and gem_reference: gauges and transport, the kernel basis, the
fast convolution against the per-edge reference, gauge and rotation equivariance, the regular
nonlinearity, orientation sensitivity, geometry kept on the template, and the GEM-CNN's size."""

from __future__ import annotations

import dataclasses
import importlib
import math

import pytest
import torch
from torch import Tensor

from conftest import ATOL64, assert_close32, assert_close64
from wof_teach.augment import random_rotation
from wof_teach.nn.gem import GEM_N_SAMPLES, GEMCNN, GEMConv, GEMLinear, GEMResBlock, RegularNonlinearity
from wof_teach.nn.gem_kernel import kernel_basis, n_components, rotate_features, self_interaction_basis
from wof_teach.nn.geometry import (GemGeometry, anticlockwise_next, change_gauges,
                                       compute_gem_geometry, gem_geometry, reference_neighbours,
                                       ring_weights, with_turned_gauges)
from wof_teach.nn.gem_reference import gem_conv_reference
from wof_teach.nn import geometry as geometry_module
from wof_teach.nn import invariance as nn_invariance
from wof_teach.nn.gat import GAT
from wof_teach.priors import Mesh, cylinder, icosphere, tube

gem_module = importlib.import_module("wof_teach.nn.gem")
PAPER_GEM_CNN_PARAMS = 86_200   # appendix A.3
GEM_CNN_PARAMS = 84_625         # ours for 64 -> 1 (GEMCNN's docstring says why it differs)
RAY_EMBEDDING = 64              # the ray encoder's output per vertex (appendix A.1: last block 64)
ORDER_PAIRS = [(0, 0), (0, 2), (2, 0), (1, 1), (2, 2), (1, 3)]
N_ROTATIONS = 8                 # random rotations (each with fresh random networks) to average
GAUGE_SEEDS = 5                 # relabel + rotation trials (performance-facts.md)
GAUGE_ERROR_BOUND = 2.6e-2      # twice the reference gem_cnn's 1.3e-2 (issue 14)
TRAINING_STEPS = 20             # steps of the geometry-count loop


# ------------------------------------------------------------------------------- helpers


def _flat_hexagon() -> Mesh:
    """Vertex 0 at the origin, vertices 1..6 at unit distance and angles 0, 60, ..., 300 degrees,
    six triangles anticlockwise seen from +z (float64)."""
    angles = torch.arange(6, dtype=torch.float64) * math.pi / 3
    ring = torch.stack([angles.cos(), angles.sin(), torch.zeros(6, dtype=torch.float64)], dim=1)
    vertices = torch.cat([torch.zeros(1, 3, dtype=torch.float64), ring])            # (7, 3)
    faces = torch.tensor([[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)])             # (6, 3)
    return Mesh(vertices, faces)


def _bumpy_sphere(level: int = 2) -> Mesh:
    """A float64 icosphere with random radial and tangential jitter: no symmetry left."""
    sphere = icosphere(level, dtype=torch.float64)
    v = sphere.vertices
    v = v * (1 + 0.1 * torch.rand(len(v), 1, dtype=v.dtype)) + 0.02 * torch.randn_like(v)
    return Mesh(v, sphere.faces)


def _geometry_in_gauges(mesh: Mesh, geometry: GemGeometry, gauge_x: Tensor) -> GemGeometry:
    """`geometry` recomputed from the vertices with the x-axes gauge_x (V, 3), independently of
    `change_gauges`: the log map read off in the new frame, the transport by an explicit rotation
    about n_q x n_p (Rodrigues with the axis and the angle)."""
    src, dst = mesh.edge_index
    normals = geometry.normals
    gauge_y = torch.linalg.cross(normals, gauge_x, dim=1)
    d = mesh.vertices[src] - mesh.vertices[dst]                             # (E, 3)
    theta = torch.atan2((d * gauge_y[dst]).sum(1), (d * gauge_x[dst]).sum(1))
    rotations = []
    for n_q, n_p in zip(normals[src], normals[dst]):
        axis = torch.linalg.cross(n_q, n_p, dim=0)
        angle = math.atan2(float(axis.norm()), float(n_q @ n_p))
        rotations.append(torch.eye(3, dtype=d.dtype) if float(axis.norm()) < 1e-15
                         else _axis_rotation(axis, angle))
    x_moved = (torch.stack(rotations) @ gauge_x[src][:, :, None])[:, :, 0]   # (E, 3)
    transport = torch.atan2((x_moved * gauge_y[dst]).sum(1), (x_moved * gauge_x[dst]).sum(1))
    return GemGeometry(edge_index=geometry.edge_index, theta_rad=theta,
                       edge_length=geometry.edge_length, transport_rad=transport,
                       ring_w=geometry.ring_w, normals=normals, gauge_x=gauge_x)


def _turned_axes(geometry: GemGeometry, g_rad: Tensor) -> Tensor:
    """(V, 3) each gauge's x-axis turned by g_rad about its normal (anticlockwise from outside)."""
    return torch.cos(g_rad)[:, None] * geometry.gauge_x + torch.sin(g_rad)[:, None] * geometry.gauge_y


def _wrap(angle_rad: Tensor) -> Tensor:
    """Angles folded into [-pi, pi)."""
    return torch.remainder(angle_rad + math.pi, 2 * math.pi) - math.pi


def _random_gauges(n: int) -> Tensor:
    return 2 * math.pi * torch.rand(n, dtype=torch.float64)


def _random_rotation() -> Tensor:
    """(3, 3) float64 rotation, uniform on SO(3) (QR of a Gaussian matrix, signs fixed)."""
    q, r = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.det(q) > 0 else -q


def _axis_rotation(axis: Tensor, angle_rad: float) -> Tensor:
    """(3, 3) rotation by angle_rad about axis (Rodrigues)."""
    a = axis / axis.norm()
    k = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=axis.dtype)
    return torch.eye(3, dtype=axis.dtype) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * k @ k


def _smooth_signal(points: Tensor) -> Tensor:
    """(P, 3) three polynomials of degree <= 3 of unit vectors (P, 3)."""
    x, y, z = points.unbind(dim=1)
    return torch.stack([x + 0.5 * y * z, y * y - z + x * z, x * y * z + 0.3 * x * x], dim=1)


def _interpolate_on_sphere(mesh: Mesh, values: Tensor, points: Tensor) -> Tensor:
    """Barycentric interpolation of per-vertex values (V, C) at unit vectors points (P, 3), on the
    face each point's ray passes through."""
    corners = mesh.vertices[mesh.faces]                                  # (F, 3, 3) a, b, c rows
    # f face, p point, i/j corner/coordinate: lam solves [a b c] lam = point on every face.
    lam = torch.einsum("fij,pj->pfi", torch.linalg.inv(corners.transpose(1, 2)), points)  # (P, F, 3)
    face = lam.min(dim=2).values.argmax(dim=1)                           # (P,) all lam >= 0 there
    lam = lam[torch.arange(len(points)), face]                           # (P, 3)
    lam = lam / lam.sum(dim=1, keepdim=True)
    return torch.einsum("pk,pkc->pc", lam, values[mesh.faces[face]])    # (P, C)


class _NaiveAnisotropicNet(torch.nn.Module):
    """Scalar convolutions with an unconstrained angular kernel a_0 + sum_k a_k cos k theta +
    b_k sin k theta (k <= 2), theta measured from the first neighbour in edge order, no transport:
    anisotropic like GEM, but its output depends on which neighbour comes first."""

    def __init__(self, in_channels: int, out_channels: int, width: int = 16, layers: int = 3) -> None:
        super().__init__()
        sizes = [in_channels] + [width] * layers
        self.weights = torch.nn.ParameterList(
            torch.nn.Parameter(torch.randn(5, b, a) / math.sqrt(a)) for a, b in zip(sizes, sizes[1:]))
        self.head = torch.nn.Linear(width, out_channels)

    def forward(self, x: Tensor, mesh: Mesh) -> Tensor:
        src, dst = mesh.edge_index
        n_edges = len(src)
        first = torch.full((mesh.n_vertices,), n_edges).scatter_reduce(
            0, dst, torch.arange(n_edges), reduce="amin")                  # (V,) first in-edge
        theta = gem_geometry(mesh).theta_rad
        theta = theta - theta[first][dst]                                  # 0 at the first neighbour
        k_theta = theta[:, None] * torch.tensor([1.0, 2.0], dtype=x.dtype)
        basis = torch.cat([torch.ones_like(theta)[:, None], k_theta.cos(), k_theta.sin()], dim=1)
        degree = torch.bincount(dst, minlength=len(x)).to(x.dtype)[:, None]
        for w in self.weights:
            # e edge, k angular basis function, o/c out/in channel
            msg = torch.einsum("ek,koc,ec->eo", basis, w, x[src])           # (E, C_out)
            x = torch.relu(x.new_zeros(len(x), w.shape[1]).index_add_(0, dst, msg) / degree)
        return self.head(x)


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ---------------------------------------------------------------------------- geometry


def test_flat_hexagon_log_map_by_hand():
    geometry = compute_gem_geometry(_flat_hexagon(), n_rings=2)
    src, dst = geometry.edge_index
    into_centre = dst == 0
    # Seen from the centre, neighbour k lies at 60 k degrees in the world x-y frame; the gauge
    # starts at the reference neighbour, so angles are 60 k - (angle of the reference).
    world_rad = (src[into_centre] - 1).double() * math.pi / 3
    ref_rad = math.atan2(geometry.gauge_x[0, 1], geometry.gauge_x[0, 0])
    difference = geometry.theta_rad[into_centre] - (world_rad - ref_rad)
    assert_close64(torch.remainder(difference + math.pi, 2 * math.pi) - math.pi,   # mod 2 pi
                   torch.zeros(6, dtype=torch.float64))
    assert_close64(geometry.edge_length[into_centre], torch.ones(6, dtype=torch.float64))
    assert_close64(geometry.ring_w[into_centre], torch.tensor([[0.0, 1.0]] * 6, dtype=torch.float64))


def test_transport_on_a_flat_mesh_turns_one_gauge_into_the_other():
    geometry = compute_gem_geometry(_flat_hexagon())
    # Same normal everywhere: transport only compares the two gauges' x-axes in the plane.
    x_axis = geometry.gauge_x
    src, dst = geometry.edge_index
    expected = torch.atan2(torch.linalg.cross(x_axis[dst], x_axis[src], dim=1)[:, 2],
                           (x_axis[dst] * x_axis[src]).sum(1))
    assert_close64(geometry.transport_rad, expected)


def test_transport_back_undoes_transport():
    geometry = compute_gem_geometry(_bumpy_sphere())
    n_half = geometry.edge_index.shape[1] // 2       # columns e and E + e are one edge both ways
    there, back = geometry.transport_rad[:n_half], geometry.transport_rad[n_half:]
    assert_close64(torch.remainder(there + back + math.pi, 2 * math.pi) - math.pi,
                   torch.zeros(n_half, dtype=torch.float64))


def test_gauges_are_orthonormal_tangent_frames():
    geometry = compute_gem_geometry(_bumpy_sphere())
    frame = torch.stack([geometry.gauge_x, geometry.gauge_y, geometry.normals], dim=1)  # (V, 3, 3)
    eye = torch.eye(3, dtype=torch.float64).expand_as(frame)
    assert_close64(frame @ frame.transpose(1, 2), eye)
    assert bool((torch.det(frame) > 0).all())          # right-handed: anticlockwise seen from out


def test_ring_weights_interpolate_between_rings():
    r = torch.tensor([0.0, 0.25, 0.5, 1.0])
    assert_close32(ring_weights(r, 3), torch.tensor([[1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0, 1.0]]))
    assert_close32(ring_weights(r, 1), torch.ones(4, 1))


def test_gem_geometry_is_computed_once_per_mesh():
    mesh = icosphere(1)
    assert gem_geometry(mesh) is gem_geometry(mesh)
    assert gem_geometry(mesh, n_rings=3).n_rings == 3
    assert gem_geometry(icosphere(1)) is not gem_geometry(mesh)


def test_gem_geometry_is_kept_on_the_mesh():
    mesh = icosphere(1)
    geometry = gem_geometry(mesh)
    assert mesh.derived(("gem_geometry", 2), lambda _: None) is geometry
    assert gem_geometry(dataclasses.replace(mesh)) is not geometry     # a new Mesh starts empty


def test_a_training_loop_on_one_template_computes_the_geometry_once(monkeypatch):
    calls = {"geometry": 0, "operators": 0}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(geometry_module, "compute_gem_geometry",
                        counted("geometry", geometry_module.compute_gem_geometry))
    monkeypatch.setattr(gem_module, "slot_turns", counted("operators", gem_module.slot_turns))
    template = icosphere(4)
    model = GEMCNN(4, 1, width=4)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3)
    for _ in range(TRAINING_STEPS):
        x = torch.randn(template.n_vertices, 4)                        # new rays every step
        loss = model(x, template).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert calls["geometry"] == 1
    assert calls["operators"] == 3                                     # order pairs 0-2, 2-2, 2-0


def test_gem_geometry_needs_a_mesh():
    with pytest.raises(ValueError, match="mesh must be a wof_teach.priors.Mesh, got Tensor"):
        gem_geometry(torch.zeros(3, 3))


def test_in_edges_lists_each_vertex_in_edges():
    geometry = compute_gem_geometry(_flat_hexagon())
    table = geometry.in_edges                                            # (V, D) padded with E
    n_edges = geometry.edge_index.shape[1]
    assert table.shape == (7, 6)
    for p in range(7):
        listed = table[p][table[p] < n_edges]
        assert torch.equal(listed, (geometry.edge_index[1] == p).nonzero()[:, 0])


def test_next_neighbour_anticlockwise_on_the_flat_hexagon():
    mesh = _flat_hexagon()
    following = anticlockwise_next(mesh)
    src, dst = mesh.edge_index
    into_centre = (dst == 0).nonzero()[:, 0]
    # Neighbour k sits at 60 k degrees, anticlockwise seen from +z: after k comes k + 1.
    assert torch.equal(src[following[into_centre]], 1 + src[into_centre] % 6)
    # On the rim, vertex 1's neighbours anticlockwise are 2, 0, 6 (the fan opens towards +x):
    # after 2 comes the centre, after the centre 6, and 6 is the last.
    into_1 = {int(src[e]): int(following[e]) for e in (dst == 1).nonzero()[:, 0]}
    assert src[into_1[2]] == 0 and src[into_1[0]] == 6 and into_1[6] == src.shape[0]


def test_reference_neighbour_is_across_the_longest_edge():
    mesh = _flat_hexagon()
    vertices = mesh.vertices.clone()
    vertices[4] *= 1.5                                                 # neighbour 4: the far one
    assert int(reference_neighbours(Mesh(vertices, mesh.faces))[0]) == 4


def test_reference_neighbour_breaks_a_mirror_tie_by_orientation():
    # Neighbours 1 and 3 equally far (a mirror image in the line through 2 and 5): the one whose
    # next neighbour anticlockwise is further wins, which a mirror would swap.
    mesh = _flat_hexagon()
    vertices = mesh.vertices.clone()
    vertices[[1, 3]] *= 1.5
    vertices[4] *= 1.2                                                  # after 3 comes 4
    assert int(reference_neighbours(Mesh(vertices, mesh.faces))[0]) == 3


def test_gauges_follow_a_relabelled_and_rotated_icosphere():
    mesh = icosphere(3, dtype=torch.float64)
    perm, rotation = torch.randperm(mesh.n_vertices), _random_rotation()
    relabelled = mesh.permute(perm)
    moved = Mesh(relabelled.vertices @ rotation.T, relabelled.faces)
    carried = gem_geometry(mesh).gauge_x[perm] @ rotation.T          # the old gauges, moved along
    changed = (gem_geometry(moved).gauge_x - carried).norm(dim=1) > 1e-6
    # Only where the neighbourhood's symmetry leaves no intrinsic choice (12 five-fold, 30 two-fold
    # vertices) may the gauge change; a fixed world direction changed about 95 % of them.
    assert int(changed.sum()) <= 42


def test_change_gauges_matches_the_geometry_recomputed_in_the_turned_gauges():
    mesh = _bumpy_sphere()
    geometry = compute_gem_geometry(mesh)
    g = _random_gauges(geometry.n_vertices)
    turned, recomputed = change_gauges(geometry, g), _geometry_in_gauges(mesh, geometry,
                                                                         _turned_axes(geometry, g))
    assert_close64(turned.gauge_x, recomputed.gauge_x)
    assert_close64(_wrap(turned.theta_rad - recomputed.theta_rad),
                   torch.zeros(len(turned.theta_rad), dtype=torch.float64))
    assert_close64(_wrap(turned.transport_rad - recomputed.transport_rad),
                   torch.zeros(len(turned.transport_rad), dtype=torch.float64))


def test_vertex_without_edges_is_an_error():
    mesh = _flat_hexagon()
    lonely = Mesh(torch.cat([mesh.vertices, torch.ones(1, 3, dtype=torch.float64)]), mesh.faces)
    with pytest.raises(ValueError, match="vertex 7 has no normal"):
        compute_gem_geometry(lonely)


def test_inconsistent_orientation_is_an_error():
    mesh = _flat_hexagon()
    flipped = mesh.faces.clone()
    flipped[:3] = flipped[:3].flip(1)                   # half the fan now faces down
    with pytest.raises(ValueError, match="vertex 0 has no normal.*oriented consistently"):
        compute_gem_geometry(Mesh(mesh.vertices, flipped))


def test_a_ring_prior_folded_by_a_noisy_centerline_keeps_its_radial_normals():
    """One centerline point 0.4 mm off a straight line folds the 6.4 mm rings beside it (faces turn
    inside out, so the face-averaged normals of two neighbours come out nearly opposite and give no
    transport); the ring prior's geometry uses each ray's radial direction instead, which the
    fold does not touch: its normals are the ray directions, its gauges orthonormal tangent
    frames, and every transport angle across the fold stays small (neighbouring radial planes)."""
    x = torch.arange(0.0, 10.01, 0.5, dtype=torch.float64)
    noisy = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], 1)
    noisy[10, 1] = 0.4
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)           # the tube warns of the sharp bend
        folded = tube(noisy, 4, radius_mm=6.4, ray_length_mm=6.4)
    face_normals = folded.vertex_normals
    src, dst = folded.edge_index
    assert float((face_normals[src] * face_normals[dst]).sum(1).min()) < -0.9
    g = compute_gem_geometry(folded)
    assert_close64(g.normals, folded.rings.directions)
    assert_close64((g.gauge_x * g.normals).sum(1), torch.zeros(folded.vertices.shape[0], dtype=torch.float64))
    n_half = g.edge_index.shape[1] // 2                        # transport back undoes it
    there, back = g.transport_rad[:n_half], g.transport_rad[n_half:]
    assert_close64(torch.remainder(there + back + math.pi, 2 * math.pi) - math.pi,
                   torch.zeros(n_half, dtype=torch.float64))
    # a mesh without ring metadata keeps the face normals
    plain = Mesh(folded.vertices, folded.faces)
    with pytest.raises(ValueError, match="nearly opposite"):
        compute_gem_geometry(plain)


# ------------------------------------------------------------------------ kernel basis


def test_rotate_features_by_hand():
    x = torch.tensor([[[7.0, 1.0, 0.0, 1.0, 0.0]]])                     # rho_0, order 1, order 2
    y = rotate_features(x, torch.tensor([math.pi / 2]))
    # order 1 turns a quarter (x -> y), order 2 half a turn (x -> -x); rho_0 stays.
    assert_close32(y, torch.tensor([[[7.0, 0.0, 1.0, -1.0, 0.0]]]))


@pytest.mark.parametrize("in_order, out_order", ORDER_PAIRS)
def test_kernel_basis_satisfies_the_gauge_constraint(in_order, out_order):
    # K(theta - g) = rho_out(-g) K(theta) rho_in(g), each element; rho(g) acts on columns.
    theta, g = _random_gauges(40), _random_gauges(40)
    k = kernel_basis(theta, in_order, out_order)                       # (E, B, k, m)
    n_in, n_out = n_components(in_order), n_components(out_order)
    rho_in = rotate_features(torch.eye(n_in, dtype=torch.float64).expand(40, n_in, n_in), g)
    rho_out = rotate_features(torch.eye(n_out, dtype=torch.float64).expand(40, n_out, n_out), -g)
    # rotate_features turns rows; the matrix of rho is its transpose.
    rhs = rho_out.transpose(1, 2)[:, None] @ k @ rho_in.transpose(1, 2)[:, None]
    assert_close64(kernel_basis(theta - g, in_order, out_order), rhs)


@pytest.mark.parametrize("in_order, out_order", ORDER_PAIRS)
def test_kernel_basis_has_one_element_per_matrix_entry(in_order, out_order):
    k = kernel_basis(_random_gauges(3), in_order, out_order)
    n = n_components(in_order) * n_components(out_order)
    assert k.shape[1] == n                                             # (2 M_in + 1)(2 M_out + 1)
    assert torch.linalg.matrix_rank(k[0].flatten(1)) == n              # and they are independent


def test_kernel_basis_counts_per_order_pair():
    k = kernel_basis(_random_gauges(5), 2, 2).abs().sum(0)             # (B, 5, 5)
    order = torch.tensor([0, 1, 1, 2, 2])                              # irrep of each component
    counts = {}
    for element in k:
        rows, cols = element.nonzero(as_tuple=True)
        pair = (int(order[cols].unique()), int(order[rows].unique()))  # (m_in, m_out): one block
        counts[pair] = counts.get(pair, 0) + 1
    expected = {(m, n): 1 if m == n == 0 else 2 if 0 in (m, n) else 4
                for m in range(3) for n in range(3)}
    assert counts == expected


@pytest.mark.parametrize("in_order, out_order", ORDER_PAIRS)
def test_self_interaction_has_two_min_orders_plus_one_elements(in_order, out_order):
    basis = self_interaction_basis(in_order, out_order)
    assert basis.shape == (2 * min(in_order, out_order) + 1, n_components(out_order),
                           n_components(in_order))
    g = _random_gauges(1)
    rho_in = rotate_features(torch.eye(n_components(in_order), dtype=torch.float64)[None], g)[0].T
    rho_out = rotate_features(torch.eye(n_components(out_order), dtype=torch.float64)[None], g)[0].T
    assert_close64(rho_out @ basis, basis @ rho_in)                    # commutes with rotations
    layer = GEMLinear(3, 4, in_order, out_order)
    assert layer.weight.shape == (2 * min(in_order, out_order) + 1, 4, 3)


def test_linear_bias_moves_only_rho0():
    layer = GEMLinear(2, 3, 2, 2)
    with torch.no_grad():
        layer.weight.zero_()
        layer.bias.copy_(torch.tensor([1.0, 2.0, 3.0]))
    y = layer(torch.randn(4, 2, 5))
    assert_close32(y[:, :, 0], torch.tensor([1.0, 2.0, 3.0]).expand(4, 3))
    assert_close32(y[:, :, 1:], torch.zeros(4, 3, 4))


# ------------------------------------------------------------------------- convolution


def _line_mm(n: int = 200, length_mm: float = 30.0) -> Tensor:
    """(n, 3) float64 a gently bent centerline, mm."""
    t = torch.linspace(0, 1, n, dtype=torch.float64)
    return torch.stack([6 * torch.sin(2 * t), 3 * t, length_mm * t], dim=1)


REFERENCE_MESHES = {"icosphere": lambda: icosphere(2, dtype=torch.float64),
                    "cylinder": lambda: cylinder(2, dtype=torch.float64),
                    "tube": lambda: tube(_line_mm(), 2, radius_mm=2.0)}


@pytest.mark.parametrize("mesh_name", sorted(REFERENCE_MESHES))
@pytest.mark.parametrize("in_order, out_order", ORDER_PAIRS)
def test_fast_conv_equals_the_per_edge_reference(mesh_name, in_order, out_order):
    mesh = REFERENCE_MESHES[mesh_name]()
    geometry = gem_geometry(mesh)
    conv = GEMConv(3, 2, in_order, out_order).double()
    with torch.no_grad():                                        # every weight matters
        conv.self_interaction.bias.normal_()
    x = torch.randn(mesh.n_vertices, 3, n_components(in_order), dtype=torch.float64)
    assert_close64(conv(x, geometry), gem_conv_reference(conv, x, geometry))


def test_reference_conv_is_gauge_equivariant():
    mesh = _bumpy_sphere()
    geometry = compute_gem_geometry(mesh)
    g = _random_gauges(geometry.n_vertices)
    conv = GEMConv(3, 4, 1, 2).double()
    x = torch.randn(geometry.n_vertices, 3, 3, dtype=torch.float64)
    in_new_gauges = _geometry_in_gauges(mesh, geometry, _turned_axes(geometry, g))
    assert_close64(gem_conv_reference(conv, rotate_features(x, -g), in_new_gauges),
                   rotate_features(gem_conv_reference(conv, x, geometry), -g))


@pytest.mark.parametrize("in_order, out_order", ORDER_PAIRS)
def test_conv_is_gauge_equivariant(in_order, out_order):
    mesh = _bumpy_sphere()
    geometry = compute_gem_geometry(mesh)
    g = _random_gauges(geometry.n_vertices)
    conv = GEMConv(3, 4, in_order, out_order).double()
    x = torch.randn(geometry.n_vertices, 3, n_components(in_order), dtype=torch.float64)
    in_new_gauges = _geometry_in_gauges(mesh, geometry, _turned_axes(geometry, g))
    y_new_gauge = conv(rotate_features(x, -g), in_new_gauges)
    assert_close64(y_new_gauge, rotate_features(conv(x, geometry), -g))


def test_linear_res_block_is_gauge_equivariant():
    mesh = _bumpy_sphere()
    geometry = compute_gem_geometry(mesh)
    g = _random_gauges(geometry.n_vertices)
    block = GEMResBlock(3, 4, 2, 1, activation=None).double()
    x = torch.randn(geometry.n_vertices, 3, 5, dtype=torch.float64)
    in_new_gauges = _geometry_in_gauges(mesh, geometry, _turned_axes(geometry, g))
    y_new_gauge = block(rotate_features(x, -g), in_new_gauges)
    assert_close64(y_new_gauge, rotate_features(block(x, geometry), -g))


def test_conv_rejects_a_geometry_with_other_rings():
    mesh = icosphere(1)
    with pytest.raises(ValueError, match="n_rings=3"):
        GEMConv(2, 2, 0, 1, n_rings=3)(torch.randn(mesh.n_vertices, 2, 1), gem_geometry(mesh))


def test_conv_rejects_features_of_the_wrong_order():
    mesh = icosphere(1)
    with pytest.raises(ValueError, match="order 2"):
        GEMConv(2, 2, 2, 1)(torch.randn(mesh.n_vertices, 2, 3), gem_geometry(mesh))


# ---------------------------------------------------------------- regular nonlinearity


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_identity_nonlinearity_gives_back_its_input(order):
    x = torch.randn(10, 4, n_components(order), dtype=torch.float64)
    for n_samples in (n_components(order), n_components(order) + 4):
        nonlin = RegularNonlinearity(order, n_samples, activation=lambda t: t)
        assert_close32(nonlin(x.float()), x.float())
        assert_close64(nonlin.double()(x), x)


def test_relu_on_scalars_is_plain_relu():
    x = torch.randn(10, 4, 1)
    assert_close32(RegularNonlinearity(0, 7)(x), torch.relu(x))


def _nonlinearity_equivariance_error(n_samples: int) -> float:
    nonlin = RegularNonlinearity(2, n_samples).double()
    x = torch.randn(2000, 4, 5, dtype=torch.float64)
    g = _random_gauges(2000)
    turned_first, turned_after = nonlin(rotate_features(x, g)), rotate_features(nonlin(x), g)
    return float((turned_first - turned_after).norm() / turned_after.norm())


def test_relu_nonlinearity_equivariance_improves_with_samples():
    errors = {n: _nonlinearity_equivariance_error(n) for n in (7, 21, 101, 1001)}
    print("relative equivariance error of ReLU, order 2, by samples:", errors)
    assert errors[7] > errors[21] > errors[101] > errors[1001]
    assert errors[101] < 1e-3 and errors[1001] < 1e-5


def test_too_few_samples_is_an_error():
    with pytest.raises(ValueError, match=r"n_samples must be an int >= 2 \* order \+ 1 = 5"):
        RegularNonlinearity(2, 4)


# ------------------------------------------------------------------------------ GEM-CNN


def test_gem_cnn_defaults_match_the_paper_size():
    model = GEMCNN(RAY_EMBEDDING, 1)
    n = _n_params(model)
    print(f"GEM-CNN parameters: {n} (paper {PAPER_GEM_CNN_PARAMS})")
    assert abs(n - PAPER_GEM_CNN_PARAMS) / PAPER_GEM_CNN_PARAMS < 0.10
    assert n == GEM_CNN_PARAMS


def test_gem_cnn_output_shape():
    mesh = icosphere(2)
    assert GEMCNN(5, 2)(torch.randn(mesh.n_vertices, 5), mesh).shape == (mesh.n_vertices, 2)


def test_gem_cnn_on_a_turned_gauge_mesh_keeps_its_scalar_output():
    mesh = icosphere(2, dtype=torch.float64)
    model = GEMCNN(3, 2).double()
    # Turns by whole steps of the nonlinearity's sample grid commute with it exactly.
    g = 2 * math.pi / GEM_N_SAMPLES * torch.randint(0, GEM_N_SAMPLES, (mesh.n_vertices,)).double()
    x = torch.randn(mesh.n_vertices, 3, dtype=torch.float64)
    with torch.no_grad():
        assert_close64(model(x, with_turned_gauges(mesh, g)), model(x, mesh))


def relabel_rotation_change(seed: int) -> float:
    """Relative change of an untrained GEM-CNN's output (64 -> 1, the defaults) on icosphere 3
    when the mesh is relabelled and rigidly rotated (performance-facts.md; float32)."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mesh, model = icosphere(3), GEMCNN(RAY_EMBEDDING, 1)
    x = torch.randn(mesh.n_vertices, RAY_EMBEDDING, generator=generator)
    return nn_invariance.relabel_rotation_change(model, mesh, x, generator)


def test_relabelling_and_rotating_the_mesh_barely_changes_the_gem_cnn():
    changes = [relabel_rotation_change(seed) for seed in range(GAUGE_SEEDS)]
    mean = sum(changes) / len(changes)
    print(f"relabel + rotation, icosphere 3: mean {mean:.2e}, max {max(changes):.2e}")
    assert mean <= GAUGE_ERROR_BOUND


def test_gem_cnn_rejects_features_of_the_wrong_size():
    mesh = icosphere(1)
    with pytest.raises(ValueError, match=r"x must be \(V, C\) = \(42, 64\)"):
        GEMCNN(64, 1)(torch.randn(mesh.n_vertices, 63), mesh)


def test_gem_cnn_needs_two_layers():
    with pytest.raises(ValueError, match="n_layers must be an int >= 2"):
        GEMCNN(4, 1, n_layers=1)


def _rotation_error_on_symmetry(model: torch.nn.Module, mesh: Mesh, rotation: Tensor) -> float:
    """Relative change of the output when the input turns by a symmetry of the mesh."""
    v = mesh.vertices
    moved = v @ rotation                                          # row i: R^T v_i
    match = (moved[:, None] - v[None]).norm(dim=2).min(dim=1)
    assert float(match.values.max()) < ATOL64                     # a symmetry: vertices to vertices
    with torch.no_grad():
        y, y_turned = model(_smooth_signal(v), mesh), model(_smooth_signal(moved), mesh)
    return float((y_turned - y[match.indices]).norm() / (y - y.mean(0)).norm())


def test_gem_cnn_commutes_with_the_icosphere_symmetries():
    mesh = icosphere(3, dtype=torch.float64)
    v = mesh.vertices
    face = icosphere(0).faces[0]                                        # an icosahedron face
    rotations = [_axis_rotation(v[0], 2 * math.pi / 5),                   # 5-fold, through a vertex
                 _axis_rotation(v[face].sum(0), 2 * math.pi / 3)]        # 3-fold, through a face
    gem, gem_fine, naive = GEMCNN(3, 2).double(), GEMCNN(3, 2, n_samples=101).double(), \
        _NaiveAnisotropicNet(3, 2).double()
    gat = GAT(3, 2).double()
    errors = {name: max(_rotation_error_on_symmetry(model, mesh, r) for r in rotations)
              for name, model in (("gem", gem), ("gem_101_samples", gem_fine), ("naive", naive),
                                  ("gat", gat))}
    print("relative output change under icosahedral rotations:", errors)
    # Only the 7-sample nonlinearity is left to break equivariance; more samples shrink it.
    assert errors["gem"] < 1e-2 and errors["gem_101_samples"] < 1e-4
    assert errors["naive"] > 10 * errors["gem"]
    # GAT is isotropic: a symmetry relabels the graph, which it follows exactly.
    assert errors["gat"] < 1e-10


def _random_rotation_error(model: torch.nn.Module, mesh: Mesh, rotation: Tensor) -> float:
    """Relative error of "turn the input, get the turned output" for a rotation of no symmetry."""
    v = mesh.vertices
    with torch.no_grad():
        y = model(_smooth_signal(v), mesh)
        y_turned = model(_smooth_signal(v @ rotation), mesh)              # input f(R^T v)
    # ... should give at v what the original gave at R^T v (interpolated between vertices).
    expected = _interpolate_on_sphere(mesh, y, v @ rotation)
    return float((y_turned - expected).norm() / (y - y.mean(0)).norm())


def test_gem_cnn_roughly_rotates_with_a_rotated_signal():
    mesh = icosphere(3, dtype=torch.float64)
    errors = {"gem": [], "naive": [], "gat": []}
    for _ in range(N_ROTATIONS):
        rotation = _random_rotation()
        for name, model in (("gem", GEMCNN(3, 2)), ("naive", _NaiveAnisotropicNet(3, 2)), ("gat", GAT(3, 2))):
            errors[name].append(_random_rotation_error(model.double(), mesh, rotation))
    gem_error, naive_error, gat_error = (sum(errors[k]) / N_ROTATIONS for k in ("gem", "naive", "gat"))
    print(f"relative rotation error, icosphere-3: GEM-CNN {gem_error:.3f}, naive {naive_error:.3f}, "
          f"GAT {gat_error:.3f}")
    # What GEM leaves is discretisation (uneven triangles: angles and relative edge lengths),
    # which shrinks as the mesh refines; the naive net adds its arbitrary reference directions.
    assert gem_error < 0.16
    assert naive_error > 3 * gem_error


def _only_element(conv: GEMConv, element: int) -> GEMConv:
    """conv with every weight zero but basis element `element` (weight 1 on every ring)."""
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[:, element] = 1
        conv.self_interaction.weight.zero_()
    return conv


def test_gem_tells_mirror_images_apart_where_mean_aggregation_cannot():
    mesh = _flat_hexagon()
    geometry = compute_gem_geometry(mesh)
    # Values 1, 2, 3 on consecutive neighbours anticlockwise, and the mirror image in the x-axis
    # (clockwise): neighbour k, at 60 k degrees, gets what neighbour -k had.
    mirror = torch.cat([torch.zeros(1, dtype=torch.int64), 1 + (-torch.arange(6)) % 6])  # (7,)
    x_a = torch.tensor([0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0], dtype=torch.float64)[:, None, None]
    x_b = x_a[mirror]                                                   # ring [1, 0, 0, 0, 3, 2]
    src, dst = geometry.edge_index
    degree = torch.bincount(dst, minlength=7).double()[:, None, None]

    def isotropic(x: Tensor) -> Tensor:                                # two mean layers, ReLU
        for _ in range(2):
            x = torch.relu(x - 0.5 + torch.zeros_like(x).index_add_(0, dst, x[src]) / degree)
        return x

    # Any isotropic operator sees the mirrored input as the same pattern, relabelled; vertex 1
    # sits on the mirror line, so there it gives exactly the same output.
    assert_close64(isotropic(x_b), isotropic(x_a)[mirror])
    # GEM through order 1: scalar -> a(x) along the quarter-turned direction J R(theta) e_1 (the
    # tangential one), then order 1 -> its radial part e_1^T R(-theta): a curl, which mirroring
    # turns into minus itself.
    k_up, k_down = kernel_basis(torch.zeros(1), 0, 1)[0], kernel_basis(torch.zeros(1), 1, 0)[0]
    up = _only_element(GEMConv(1, 1, 0, 1).double(), int((k_up[:, 2, 0] == 1).nonzero()[0]))
    down = _only_element(GEMConv(1, 1, 1, 0).double(), int((k_down[:, 0, 1] == 1).nonzero()[0]))
    with torch.no_grad():
        y_a, y_b = down(up(x_a, geometry), geometry), down(up(x_b, geometry), geometry)
    assert_close64(y_b, -y_a[mirror])
    # By hand at vertex 1 = (1, 0, 0): its neighbours' tangential means are (-0.722, 0.083) at the
    # centre, (0.289, -0.833) at vertex 2 and (-0.289, 0.167) at vertex 6; their parts along the
    # directions from vertex 1, averaged: (0.722 - 0.866 + 0) / 3 = -sqrt(3) / 36, not 0, so
    # y_b[1] = +sqrt(3) / 36 differs.
    assert_close64(y_a[1], torch.tensor([[-math.sqrt(3) / 36]], dtype=torch.float64))
