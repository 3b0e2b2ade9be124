"""Precompute what a gauge-equivariant mesh convolution needs: gauges, log maps, parallel transport.

Chapter "Gauge equivariance". Positions are in the mesh's unit (world mm, or unitless on the unit
icosphere); angles are radians in a vertex's tangent gauge (x-axis `gauge_x`, y-axis n x gauge_x).

The geometry is kept on the template it was computed from (`Mesh.derived`), so a model called on
the same template every step computes it once. A training loop passes that template itself and
turns the rays, not the mesh (a rigidly turned copy is a new Mesh, with its own geometry: the same
numbers, the gauges turned with it, see `reference_neighbours`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from wof_teach.priors import Mesh, in_edge_table, side_keys, start_offsets

DEFAULT_N_RINGS = 2
GEOMETRY_KEY = "gem_geometry"  # key of the geometry kept on a Mesh, with the number of rings
# Direction used only where a vertex's neighbourhood leaves no intrinsic choice (see
# `reference_neighbours`); an "irrational" one keeps exact ties between neighbours out of the way.
REFERENCE_HINT = (1.0, math.sqrt(2.0), math.pi)
# Edge lengths closer than this many float steps of the largest coordinate are a tie: rounding
# (of a rotation, of the prior's own construction) moves them by a few steps, a real difference
# in edge length by far more.
TIE_STEPS = 64
MIN_TANGENT = 1e-9      # a reference edge whose tangent part is shorter (relative) has no direction
MIN_NORMAL_DOT = -0.99  # normals across an edge closer to opposite than this: no unique transport
MIN_NORMAL_NORM = 0.5   # Mesh.vertex_normals is unit or, where face normals cancel, zero


@dataclass(frozen=True, eq=False)  # eq=False: fields are tensors, compare them yourself
class GemGeometry:
    """Everything about a mesh that a GEM convolution reads, one field per quantity.

    Edge e carries a message from its source q to its target p; all angles of edge e are in p's
    gauge. Changing p's gauge by g_p (rotating its x-axis by g_p about n_p) changes `theta_rad` by
    -g_p and `transport_rad` by -g_p + g_q, and nothing else; a GEM network's output does not change.
    """

    edge_index: Tensor     # (2, E) int64, row 0 source q, row 1 target p
    theta_rad: Tensor      # (E,) log-map angle: direction of q - p in p's gauge, in (-pi, pi]
    edge_length: Tensor    # (E,) log-map distance |q - p|, in the vertex unit (mm, or unitless)
    transport_rad: Tensor  # (E,) parallel transport g_{q->p}: angle a in q's gauge -> a + g in p's
    ring_w: Tensor         # (E, n_rings) tent weights of edge_length / (p's mean), see `ring_weights`
    normals: Tensor        # (V, 3) unit vertex normals (surface_normals)
    gauge_x: Tensor        # (V, 3) unit tangent x-axis of each gauge, towards the reference neighbour

    @property
    def n_vertices(self) -> int:
        return self.normals.shape[0]

    @property
    def n_rings(self) -> int:
        return self.ring_w.shape[1]

    @cached_property
    def in_edges(self) -> Tensor:
        """(V, D) int64 the edges into each vertex side by side, in edge order, padded with E (no
        edge); D is the largest in-degree (`in_edge_table`)."""
        return in_edge_table(self.edge_index[1], self.n_vertices)

    @property
    def gauge_y(self) -> Tensor:
        """(V, 3) unit tangent y-axis, n x gauge_x (a quarter turn anticlockwise seen from outside)."""
        return torch.linalg.cross(self.normals, self.gauge_x, dim=1)

    def derived(self, key: Hashable, compute: Callable[[GemGeometry], Any]) -> Any:
        """`compute(self)`, computed once per `key` and kept on this geometry (as `Mesh.derived`):
        the convolutions keep their per-vertex operators here. A geometry in other gauges
        (`change_gauges`) is a new object and starts with nothing kept."""
        kept = self.__dict__.setdefault("_derived", {})  # frozen dataclass: not via setattr
        if key not in kept:
            kept[key] = compute(self)
        return kept[key]


def anticlockwise_next(mesh: Mesh) -> Tensor:
    """For every edge q -> p of `mesh.edge_index`, the edge from p's next neighbour anticlockwise.

    A face (a, b, c) runs anticlockwise seen from outside, so around its corner a the neighbour
    after b is c: the next edge of b -> a is c -> a, and likewise at b and c.

    Returns:
        (E,) int64 index into `mesh.edge_index` of the next edge into the same target; E where
        there is none (q is the last neighbour of a boundary vertex p).
    """
    edges = mesh.edges                                      # (E_u, 2) i < j, sorted; E = 2 E_u
    n_undirected = edges.shape[0]
    # Find each side among the edges by its key (`side_keys`): the edges' keys are sorted.
    n = mesh.n_vertices
    undirected = torch.searchsorted(edges[:, 0] * n + edges[:, 1], side_keys(mesh.faces, n))  # (F, 3)
    start, end = mesh.faces, mesh.faces.roll(-1, dims=1)                   # (F, 3) sides ab, bc, ca
    # edge_index column e is i -> j of edges[e], column E_u + e is j -> i.
    forward = undirected + n_undirected * (start > end)                    # (F, 3) a->b, b->c, c->a
    backward = undirected + n_undirected * (start < end)                   # b->a, c->b, a->c
    following = torch.full((2 * n_undirected,), 2 * n_undirected, dtype=torch.int64,
                           device=edges.device)
    # Around a: b->a is followed by c->a (backward ab, forward ca); around b: c->b by a->b;
    # around c: a->c by b->c.
    following[backward] = forward[:, [2, 0, 1]]
    return following


def reference_neighbours(mesh: Mesh, in_edges: Tensor | None = None) -> Tensor:
    """Each vertex's reference neighbour, chosen from the mesh's own shape where it can be.

    The GEM paper points the x-axis at "a" neighbour; any choice works because the network is
    gauge equivariant, but the regular nonlinearity is so only approximately, and every gauge that
    changes costs a little of it. So the choice here depends on neither the labels nor the mesh's
    orientation in the world: relabelling and rigidly moving the mesh pick the same neighbours.
    Vertex p reads the lengths of its edges anticlockwise from each neighbour q, (|q - p|,
    |q' - p|, |q'' - p|, ...), and takes the q whose sequence is largest (compared entry by
    entry, lengths within rounding counting as equal). Only where that leaves a tie, a
    neighbourhood whose lengths repeat under a turn (the 12 five-fold vertices of an icosphere,
    the 2-fold midpoints of its base edges), no intrinsic choice exists; the tie goes to the
    neighbour furthest along the fixed world direction REFERENCE_HINT.

    With a fixed world direction alone (the choice before), a random rotation changed about 95 %
    of the gauges of icosphere 3 and a random GEM-CNN's output by 3.7e-2 (relative, mean of 5
    seeds); with this choice 20 to 40 gauges of 642 change, and the output by 0.9e-2 (see
    bench/bench_nn.py).

    Args:
        mesh: faces counter-clockwise seen from outside; its `edge_index` (2, E) are the edges.
        in_edges: (V, D) `in_edge_table` of those edges, if already at hand.

    Returns:
        (V,) int64 index of each vertex's reference neighbour.
    """
    vertices = mesh.vertices
    src, dst = mesh.edge_index
    n_vertices, n_edges = vertices.shape[0], src.shape[0]
    table = in_edge_table(dst, n_vertices) if in_edges is None else in_edges   # (V, D)
    has_edges = table[:, 0] < n_edges if table.shape[1] else torch.zeros(n_vertices, dtype=torch.bool)
    if not bool(has_edges.all()):
        i = int((~has_edges).nonzero()[0])
        raise ValueError(f"vertex {i} has no edges: every vertex needs a neighbour for its gauge; "
                         f"drop vertices that are in no face")
    d = _take(vertices, src) - _take(vertices, dst)                              # (E, 3) q - p
    length = torch.cat([d.norm(dim=1), d.new_full((1,), -1.0)])                   # row E: none
    following = torch.cat([anticlockwise_next(mesh), src.new_full((1,), n_edges)])  # (E + 1,)
    tie = TIE_STEPS * torch.finfo(vertices.dtype).eps * float(vertices.abs().max())
    candidate = table < n_edges                                                   # (V, D)
    step = table                                  # the k-th edge on, anticlockwise, from each
    for _ in range(table.shape[1]):
        value = _take(length, step).masked_fill(~candidate, -math.inf)            # (V, D)
        candidate &= value >= value.max(dim=1, keepdim=True).values - tie
        step = _take(following, step)
    hint = torch.tensor(REFERENCE_HINT, dtype=vertices.dtype, device=vertices.device)
    score = torch.cat([(d * hint).sum(1), d.new_zeros(1)])                        # (E + 1,)
    score = _take(score, table).masked_fill(~candidate, -math.inf)               # (V, D)
    # Among p's candidates that reach the best score (one, barring exact ties), take the first.
    winner = (score == score.max(dim=1, keepdim=True).values).to(torch.uint8).argmax(dim=1)  # (V,)
    return _take(src, table.gather(1, winner[:, None])[:, 0])


def rotate_onto(u: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Apply, per row, the smallest rotation that takes unit vector a onto unit vector b.

    The rotation turns about a x b by the angle between a and b (Rodrigues' formula); it is the
    discrete Levi-Civita transport between two tangent planes with normals a and b.

    Args:
        u: (E, 3) vectors to rotate.
        a, b: (E, 3) unit vectors with a . b > -1.

    Returns:
        (E, 3) rotated u.
    """
    v = torch.linalg.cross(a, b, dim=1)                   # (E, 3) axis * sin(angle)
    c = (a * b).sum(1, keepdim=True)                      # (E, 1) cos(angle)
    return c * u + torch.linalg.cross(v, u, dim=1) + v * (v * u).sum(1, keepdim=True) / (1 + c)


def ring_weights(r: Tensor, n_rings: int) -> Tensor:
    """Tent (linear interpolation) weights of each edge length on evenly spaced radial rings.

    Ring k sits at k r_max / (n_rings - 1), r_max the longest edge, so the weights do not depend on
    the mesh's scale; an edge between two rings splits between them and every row sums to 1.

    Args:
        r: (E,) edge lengths (any unit), > 0.
        n_rings: number of rings, >= 1 (1: every edge has weight 1).

    Returns:
        (E, n_rings) weights in [0, 1].
    """
    if isinstance(n_rings, bool) or not isinstance(n_rings, int) or n_rings < 1:
        raise ValueError(f"n_rings must be an int >= 1, got {n_rings!r}")
    if n_rings == 1:
        return torch.ones_like(r)[:, None]                                   # (E, 1)
    r_max = r.max()
    if not r_max > 0:
        raise ValueError(f"the longest edge has length {float(r_max)}: expected a mesh with "
                         f"distinct vertices")
    spacing = r_max / (n_rings - 1)
    centres = spacing * torch.arange(n_rings, dtype=r.dtype, device=r.device)  # (n_rings,)
    return (1 - (r[:, None] - centres[None, :]).abs() / spacing).clamp(min=0)  # (E, n_rings)


def surface_normals(mesh: Mesh) -> Tensor:
    """(V, 3) the unit normal of each vertex's tangent plane: for a ring prior (cylinder, tube) its
    ray's radial direction, the normal of the smooth tube it samples, which stays defined where a
    sharp bend of the centerline folds the mesh (rings 6.4 mm wide, a few mm apart, cross there
    and the faces' normals flip); for any other mesh the area-weighted normal of its faces."""
    if mesh.rings is not None:
        return mesh.rings.directions.to(mesh.vertices)
    return mesh.vertex_normals


def compute_gem_geometry(mesh: Mesh, *, n_rings: int = DEFAULT_N_RINGS) -> GemGeometry:
    """Gauges, log maps, transport angles and ring weights of every directed edge of a mesh.

    Args:
        mesh: a triangle mesh; its `edge_index` (2, E) becomes the geometry's edges, in order.
        n_rings: radial rings of the kernel (see `ring_weights`). The rings see each edge's
            length relative to the mean length of the edges into its target, so they do not
            follow the icosphere's slow variation of triangle size (about 0.8x to 1.2x the mean,
            at the scale of the 20 base faces, at every level). With absolute lengths a random
            GEM-CNN's output followed a rotated input to 0.13 relative error at icosphere 4,
            0.17 at 3; with relative ones 0.06 and 0.12 (see the random-rotation test).

    Returns:
        GemGeometry in the mesh vertices' dtype.
    """
    vertices, normals = mesh.vertices, surface_normals(mesh)
    flat = normals.norm(dim=1) < MIN_NORMAL_NORM
    if flat.any():
        i = int(flat.nonzero()[0])
        raise ValueError(f"vertex {i} has no normal: the normals of its faces cancel (or it is in "
                         f"no face); are the faces oriented consistently?")
    edge_index = mesh.edge_index.to(vertices.device)
    src, dst = edge_index                                              # (E,) each

    in_edges = in_edge_table(edge_index[1], len(vertices))             # (V, D)
    ref = reference_neighbours(mesh, in_edges)                         # (V,)
    d_ref = _take(vertices, ref) - vertices                            # (V, 3)
    tangent = d_ref - (d_ref * normals).sum(1, keepdim=True) * normals  # (V, 3)
    short = tangent.norm(dim=1) <= MIN_TANGENT * d_ref.norm(dim=1)
    if short.any():
        i = int(short.nonzero()[0])
        raise ValueError(f"vertex {i}: the edge to its reference neighbour {int(ref[i])} is "
                         f"parallel to its normal, so it gives no tangent direction; is the mesh "
                         f"degenerate there?")
    gauge_x = F.normalize(tangent, dim=1)                              # (V, 3)
    gauge_y = torch.linalg.cross(normals, gauge_x, dim=1)              # (V, 3)

    # Log map at p: the edge q - p seen in p's tangent frame (its normal part drops out).
    d = _take(vertices, src) - _take(vertices, dst)                    # (E, 3)
    x_p, y_p, n_p, n_q = (_take(t, i) for t, i in ((gauge_x, dst), (gauge_y, dst), (normals, dst),
                                                   (normals, src)))    # (E, 3) each
    theta_rad = torch.atan2((d * y_p).sum(1), (d * x_p).sum(1))        # (E,)
    edge_length = d.norm(dim=1)                                        # (E,)
    degree = torch.bincount(dst, minlength=len(vertices)).to(edge_length)           # (V,)
    local_mean = _take(torch.zeros_like(degree).index_add_(0, dst, edge_length) / degree, dst)  # (E,)

    # Transport: carry q's x-axis into p's tangent plane, then read its angle in p's gauge.
    n_dot = (n_q * n_p).sum(1)                                         # (E,)
    if (n_dot <= MIN_NORMAL_DOT).any():
        e = int((n_dot <= MIN_NORMAL_DOT).nonzero()[0])
        raise ValueError(f"edge {int(src[e])} -> {int(dst[e])}: the vertex normals are nearly "
                         f"opposite (cos {float(n_dot[e]):.3f}), so parallel transport is not "
                         f"unique; are the faces oriented consistently?")
    x_moved = rotate_onto(_take(gauge_x, src), n_q, n_p)               # (E, 3)
    transport_rad = torch.atan2((x_moved * y_p).sum(1), (x_moved * x_p).sum(1))  # (E,)

    geometry = GemGeometry(edge_index=edge_index, theta_rad=theta_rad, edge_length=edge_length,
                           transport_rad=transport_rad,
                           ring_w=ring_weights(edge_length / local_mean, n_rings),
                           normals=normals, gauge_x=gauge_x)
    geometry.__dict__["in_edges"] = in_edges  # the table `GemGeometry.in_edges` would build
    return geometry


def gem_geometry(mesh: Mesh, *, n_rings: int = DEFAULT_N_RINGS) -> GemGeometry:
    """`compute_gem_geometry`, computed on first use and kept on the mesh (`Mesh.derived`).

    Treat the mesh as read-only (as `Mesh` asks): moved vertices need a new Mesh, for example
    `dataclasses.replace(mesh, vertices=new_vertices)`, which computes its own geometry.
    """
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a wof_teach.priors.Mesh, got {type(mesh).__name__}")
    return mesh.derived((GEOMETRY_KEY, n_rings),
                        lambda m: compute_gem_geometry(m, n_rings=n_rings))


def join_gem_geometries(parts: Sequence[GemGeometry]) -> GemGeometry:
    """The geometry of several meshes joined into one (`priors.join_meshes`), from each part's own:
    vertices and edges part after part, each part's indices shifted by the parts before it. A GEM
    layer on the join computes each part exactly as on its own (the ring weights included, which
    `compute_gem_geometry` scales by each mesh's longest edge).

    Args:
        parts: geometries of one number of rings, at least one.
    """
    if not parts:
        raise ValueError("join_gem_geometries needs at least one geometry")
    if len({g.n_rings for g in parts}) > 1:
        raise ValueError(f"the geometries must have one number of rings, got "
                         f"{[g.n_rings for g in parts]}")
    n_edges = [g.edge_index.shape[1] for g in parts]
    vertex_offsets = start_offsets([g.n_vertices for g in parts])
    edge_offsets = start_offsets(n_edges)
    total_edges, degree = sum(n_edges), max(g.in_edges.shape[1] for g in parts)
    in_edges = []
    for g, e, off in zip(parts, n_edges, edge_offsets):       # padding (E_i) -> the join's E
        table = torch.where(g.in_edges < e, g.in_edges + off, total_edges)           # (V_i, D_i)
        in_edges.append(F.pad(table, (0, degree - table.shape[1]), value=total_edges))
    joined = GemGeometry(
        edge_index=torch.cat([g.edge_index + o for g, o in zip(parts, vertex_offsets)], dim=1),
        **{name: torch.cat([getattr(g, name) for g in parts])
           for name in ("theta_rad", "edge_length", "transport_rad", "ring_w", "normals", "gauge_x")})
    joined.__dict__["in_edges"] = torch.cat(in_edges)          # (V, D)
    return joined


def change_gauges(geometry: GemGeometry, g_rad: Tensor) -> GemGeometry:
    """The same geometry seen with every vertex's gauge turned by g_rad (V,) about its normal.

    Angles measured in p's gauge drop by g_p; the transport from q to p becomes
    g_{q->p} - g_p + g_q; the x-axes turn by g. Chapter "Gauge equivariance" uses this to show
    that a GEM network's scalar output does not depend on the choice of gauges.
    """
    src, dst = geometry.edge_index
    cos, sin = torch.cos(g_rad)[:, None], torch.sin(g_rad)[:, None]                  # (V, 1)
    gauge_x = cos * geometry.gauge_x + sin * geometry.gauge_y                        # (V, 3)
    return dataclasses.replace(geometry, theta_rad=geometry.theta_rad - g_rad[dst],
                               transport_rad=geometry.transport_rad - g_rad[dst] + g_rad[src],
                               gauge_x=gauge_x)


def _take(table: Tensor, index: Tensor) -> Tensor:
    """table[index] for an int64 index of any shape: rows of `table` (index_select, which is
    several times faster than advanced indexing on the CPU)."""
    return table.index_select(0, index.flatten()).view(*index.shape, *table.shape[1:])


def with_turned_gauges(mesh: Mesh, g_rad: Tensor, *, n_rings: int = DEFAULT_N_RINGS) -> Mesh:
    """The same mesh, as a new Mesh object whose GEM geometry has every gauge turned by g_rad (V,).

    Pass it to a GEM network in place of `mesh` (chapter "Gauge equivariance"): the network reads
    `change_gauges(gem_geometry(mesh), g_rad)` and its scalar output should not change.
    """
    turned = change_gauges(gem_geometry(mesh, n_rings=n_rings), g_rad)
    copy = dataclasses.replace(mesh)                       # same tensors, nothing kept yet
    copy.derived((GEOMETRY_KEY, n_rings), lambda _: turned)
    return copy
