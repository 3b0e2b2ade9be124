"""Joined meshes and batched graphs: several views in one network call, each as on its own.

The checks: a join's topology against the Euler characteristic of its parts (closed form), the
joined geometry against the geometry computed on the joined mesh itself where the two must agree
(translated copies, whose longest edges are the same), and every graph network on a batch
against the same network run part by part, outputs and gradients."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from wof_teach.nn import (GAT, GEMCNN, GEMConv, GEMUNet, batch_graph, gem_geometry,
                          join_gem_geometries, join_multires_geometries)
from wof_teach.nn.geometry import compute_gem_geometry
from wof_teach.priors import Mesh, icosphere, join_meshes, tube


def bent_tube(n_rings: int, bend_mm: float) -> Mesh:
    """A tube of `n_rings` rings 0.5 mm apart, level 2, on an arc of radius `bend_mm` (float64)."""
    s = torch.linspace(0.0, 0.5 * (n_rings - 1) + 0.01, 200, dtype=torch.float64)  # no ring lost
    points = torch.stack([bend_mm * (1 - torch.cos(s / bend_mm)), torch.zeros_like(s),
                          bend_mm * torch.sin(s / bend_mm)], 1)
    return tube(points, 2, radius_mm=6.4, ray_length_mm=6.4)


def test_join_meshes_keeps_each_part_closed_and_its_levels():
    """Two level-2 icospheres joined: V - E + F = 2 per sphere, so 4; the joined level-1 mesh is
    the join of the parts' level-1 meshes; parents move by the coarse vertices before them."""
    a = icosphere(2)
    b = replace(a, vertices=a.vertices * 2.0 + 5.0)
    joined = join_meshes([a, b])
    assert joined.n_vertices - joined.edges.shape[0] + joined.n_faces == 4
    coarse = joined.at_level(1)
    expected = join_meshes([a.at_level(1), b.at_level(1)])
    assert torch.equal(coarse.vertices, expected.vertices) and torch.equal(coarse.faces, expected.faces)
    n1 = a.hierarchy.n_vertices(1)                                   # 42
    assert torch.equal(joined.hierarchy.parent(1),
                       torch.cat([a.hierarchy.parent(1), b.hierarchy.parent(1) + n1]))
    assert torch.equal(joined.sphere.directions, torch.cat([a.sphere.directions, b.sphere.directions]))
    # no edge crosses from one part to the other
    assert bool(((joined.edges < a.n_vertices).sum(1) != 1).all())


def test_join_meshes_keeps_the_levels_every_part_has():
    """A level-2 tube of 3 rings has no level 0 (its every 4th ring is one ring); one of 9 rings
    has levels 0 and 1. Joined, in either order, level 0 is gone and level 1 is the parts' level
    1 side by side: its vertices and parents move by those of the part before."""
    short, long = bent_tube(3, 40.0), bent_tube(9, 40.0)
    assert short.hierarchy.levels == (1, 2) and long.hierarchy.levels == (0, 1, 2)
    for parts in ([short, long], [long, short]):
        joined = join_meshes(parts)
        assert joined.hierarchy.levels == (1, 2)
        a, b = (m.hierarchy for m in parts)
        assert torch.equal(joined.hierarchy.ids_at(1), torch.cat([a.ids_at(1), b.ids_at(1) + a.n_fine]))
        n1 = a.n_vertices(1)
        assert torch.equal(joined.hierarchy.parent(1),
                           torch.cat([parts[0].hierarchy.parent(1), parts[1].hierarchy.parent(1) + n1]))


def test_join_meshes_refuses_parts_of_different_kinds():
    with pytest.raises(ValueError, match="at least one mesh"):
        join_meshes([])
    with pytest.raises(ValueError, match="same level"):
        join_meshes([icosphere(2), icosphere(1)])
    bare = replace(icosphere(1), hierarchy=None, sphere=None)
    with pytest.raises(ValueError, match="no hierarchy"):
        join_meshes([icosphere(1), bare])


def test_joined_geometry_is_the_geometry_of_the_join_for_translated_copies():
    """A tube and its copy moved by 100 mm: their longest relative edge is the same, so the GEM
    geometry computed on the joined mesh must equal the join of the parts' geometries, edge by
    edge (matched by their end points: the two list edges in different orders), and a GEMConv on
    either gives the same output."""
    a = bent_tube(17, 20.0)
    b = replace(a, vertices=a.vertices + 100.0,
                rings=replace(a.rings, origins_mm=a.rings.origins_mm + 100.0))
    direct = compute_gem_geometry(join_meshes([a, b]))
    joined = join_gem_geometries([gem_geometry(a), gem_geometry(b)])
    n = direct.n_vertices

    def by_edge(geometry, field):
        key = geometry.edge_index[0] * n + geometry.edge_index[1]
        return getattr(geometry, field)[key.argsort()]

    for field in ("theta_rad", "edge_length", "transport_rad", "ring_w"):
        torch.testing.assert_close(by_edge(joined, field), by_edge(direct, field))
    torch.testing.assert_close(joined.gauge_x, direct.gauge_x)
    conv = GEMConv(3, 4, 1, 2).double()
    x = torch.randn(n, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(conv(x, joined), conv(x, direct))


def test_joined_geometry_keeps_each_parts_ring_weights():
    """Parts of different edge lengths: each part's ring weights stay its own (scaled by its own
    longest edge), which the geometry of the join itself would not give."""
    a, b = bent_tube(9, 15.0), bent_tube(17, 40.0)
    joined = join_gem_geometries([gem_geometry(a), gem_geometry(b)])
    e_a = gem_geometry(a).edge_index.shape[1]
    assert torch.equal(joined.ring_w[:e_a], gem_geometry(a).ring_w)
    assert torch.equal(joined.ring_w[e_a:], gem_geometry(b).ring_w)
    assert int(joined.in_edges.max()) == joined.edge_index.shape[1]          # padding: the join's E
    with pytest.raises(ValueError, match="number of rings"):
        join_gem_geometries([gem_geometry(a), gem_geometry(b, n_rings=3)])


@pytest.mark.parametrize("make", [
    lambda: GAT(3, 2),
    lambda: GEMCNN(3, 2, n_layers=2, width=4),
    lambda: GEMUNet(3, 2, blocks=(4,)),
], ids=["gat", "gem-cnn", "gem-unet"])
def test_batch_graph_runs_each_part_as_on_its_own(make):
    """Three tubes of different lengths and bends through one call: the outputs are the parts'
    own, and the gradient of a sum over the batch is the sum of the parts' gradients."""
    torch.manual_seed(0)
    network = make().double()
    parts = [bent_tube(9, 15.0), bent_tube(17, 40.0), bent_tube(9, 1e4)]
    xs = [torch.randn(m.n_vertices, 3, dtype=torch.float64) for m in parts]
    separate = [network(x, m) for x, m in zip(xs, parts)]
    sum(y.square().sum() for y in separate).backward()
    grads = [p.grad.clone() for p in network.parameters()]
    network.zero_grad()
    batched = network(torch.cat(xs), batch_graph(parts, network))
    torch.testing.assert_close(batched, torch.cat(separate))
    batched.square().sum().backward()
    for g, p in zip(grads, network.parameters()):
        torch.testing.assert_close(p.grad, g)


def test_batch_graph_refuses_what_it_cannot_join():
    """A level-2 tube and a level-3 icosphere have different levels; a network batch_graph does
    not know is refused by name rather than run on geometry derived from the join."""
    sphere = icosphere(3)
    sphere = replace(sphere, vertices=sphere.vertices.double())
    with pytest.raises(ValueError, match="same level"):
        batch_graph([bent_tube(9, 15.0), sphere], GEMUNet(3, 1, blocks=(4,)))
    with pytest.raises(ValueError, match="share a dtype"):
        batch_graph([bent_tube(9, 15.0), icosphere(3)], GAT(3, 1))
    with pytest.raises(ValueError, match="knows GAT"):
        batch_graph([bent_tube(9, 15.0)], torch.nn.Linear(3, 1))
    with pytest.raises(ValueError, match="same level"):
        join_multires_geometries([GEMUNet(3, 1, blocks=(4,)).geometry(bent_tube(9, 15.0)),
                                  GEMUNet(3, 1, blocks=(4,)).geometry(icosphere(3))])


def test_a_join_of_ring_meshes_has_no_coarse_levels_of_its_own():
    """Tubes of 9 and 17 rings joined: ring 9 of the join is the second tube's first, not on every
    4th ring, so cutting a coarse level from the join is refused by name (batch_graph joins the
    parts' own levels instead)."""
    joined = join_meshes([bent_tube(9, 15.0), bent_tube(17, 40.0)])
    assert joined.rings.origins_mm.shape[0] == 26 and int(joined.rings.ring.max()) == 25
    with pytest.raises(ValueError, match="join_meshes, keeps only its fine level"):
        joined.at_level(0)
