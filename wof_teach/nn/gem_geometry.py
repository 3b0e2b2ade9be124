"""Precompute what a gauge-equivariant mesh convolution needs: gauges, log maps, parallel transport.

Chapter "Gauge equivariance". Positions are in the mesh's unit (world mm, or unitless on the unit
icosphere); angles are radians in a vertex's tangent gauge (x-axis `gauge_x`, y-axis n x gauge_x)."""

from __future__ import annotations

import dataclasses

import math
import weakref
from dataclasses import dataclass
from functools import cached_property

import torch
import torch.nn.functional as F
from torch import Tensor

from wof_teach.priors import Mesh

DEFAULT_N_RINGS = 2
# Direction used only to choose each vertex's reference neighbour (see `tangent_frames`). Any
# fixed direction works; an "irrational" one keeps exact ties between neighbours out of the way.
REFERENCE_HINT = (1.0, math.sqrt(2.0), math.pi)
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
    r: Tensor              # (E,) log-map distance |q - p| (edge length), in the vertex unit
    transport_rad: Tensor  # (E,) parallel transport g_{q->p}: angle a in q's gauge -> a + g in p's
    ring_w: Tensor         # (E, n_rings) tent weights of r / (p's mean edge length), see `ring_weights`
    normals: Tensor        # (V, 3) unit area-weighted vertex normals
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
        edge); D is the largest in-degree. E.g. targets [1, 0, 1] -> [[1, 3], [0, 2]]."""
        dst = self.edge_index[1]
        n_edges = dst.shape[0]
        degree = torch.bincount(dst, minlength=self.n_vertices)               # (V,)
        order = torch.argsort(dst, stable=True)                               # grouped by target
        first = torch.cumsum(degree, 0) - degree                              # e.g. [1, 2] -> [0, 1]
        column = torch.arange(n_edges, device=dst.device) - first[dst[order]]  # place in its group
        table = torch.full((self.n_vertices, int(degree.max())), n_edges, dtype=torch.int64,
                           device=dst.device)
        table[dst[order], column] = order
        return table

    @property
    def gauge_y(self) -> Tensor:
        """(V, 3) unit tangent y-axis, n x gauge_x (a quarter turn anticlockwise seen from outside)."""
        return torch.linalg.cross(self.normals, self.gauge_x, dim=1)


def tangent_frames(vertices: Tensor, edge_index: Tensor, normals: Tensor) -> tuple[Tensor, Tensor]:
    """Each vertex's gauge: its normal and the tangent direction of a reference neighbour.

    The GEM paper points the x-axis at "a" neighbour; any choice works because the network is
    gauge equivariant. We choose the neighbour q maximising (q - p) . REFERENCE_HINT rather than
    the first by label, so relabelling the vertices picks the same neighbour: the regular
    nonlinearity is only approximately equivariant, and a label-dependent gauge would leak that
    approximation into an otherwise exact permutation equivariance.

    Args:
        vertices: (V, 3) positions.
        edge_index: (2, E) int64 directed edges, row 0 source, row 1 target.
        normals: (V, 3) unit normals.

    Returns:
        ref (V,) int64 reference neighbour of each vertex; gauge_x (V, 3) unit tangent vectors.
    """
    src, dst = edge_index
    n_vertices, n_edges = vertices.shape[0], src.shape[0]
    hint = torch.tensor(REFERENCE_HINT, dtype=vertices.dtype, device=vertices.device)
    score = (vertices[src] - vertices[dst]) @ hint                                   # (E,)
    best = torch.full((n_vertices,), -math.inf, dtype=score.dtype, device=score.device)
    best = best.scatter_reduce(0, dst, score, reduce="amax")                         # (V,)
    # Among edges into p that reach the best score (one, barring exact ties), take the first.
    column = torch.where(score == best[dst], torch.arange(n_edges, device=src.device), n_edges)
    first = torch.full((n_vertices,), n_edges, dtype=torch.int64, device=src.device)
    first = first.scatter_reduce(0, dst, column, reduce="amin")                      # (V,)
    if (first == n_edges).any():
        i = int((first == n_edges).nonzero()[0])
        raise ValueError(f"vertex {i} has no edges: every vertex needs a neighbour for its gauge; "
                         f"drop vertices that are in no face")
    ref = src[first]                                                                 # (V,)
    d = vertices[ref] - vertices                                                     # (V, 3)
    tangent = d - (d * normals).sum(1, keepdim=True) * normals                       # (V, 3)
    short = tangent.norm(dim=1) <= MIN_TANGENT * d.norm(dim=1)
    if short.any():
        i = int(short.nonzero()[0])
        raise ValueError(f"vertex {i}: the edge to its reference neighbour {int(ref[i])} is "
                         f"parallel to its normal, so it gives no tangent direction; is the mesh "
                         f"degenerate there?")
    return ref, F.normalize(tangent, dim=1)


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
        r: (E,) edge lengths, > 0.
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
    vertices, normals = mesh.vertices, mesh.vertex_normals
    flat = normals.norm(dim=1) < MIN_NORMAL_NORM
    if flat.any():
        i = int(flat.nonzero()[0])
        raise ValueError(f"vertex {i} has no normal: the normals of its faces cancel (or it is in "
                         f"no face); are the faces oriented consistently?")
    edge_index = mesh.edge_index.to(vertices.device)
    src, dst = edge_index                                              # (E,) each
    _, gauge_x = tangent_frames(vertices, edge_index, normals)
    gauge_y = torch.linalg.cross(normals, gauge_x, dim=1)              # (V, 3)

    # Log map at p: the edge q - p seen in p's tangent frame (its normal part drops out).
    d = vertices[src] - vertices[dst]                                  # (E, 3)
    theta_rad = torch.atan2((d * gauge_y[dst]).sum(1), (d * gauge_x[dst]).sum(1))  # (E,)
    r = d.norm(dim=1)                                                  # (E,)
    degree = torch.bincount(dst, minlength=len(vertices)).to(r)        # (V,)
    local_mean_length = (torch.zeros_like(degree).index_add_(0, dst, r) / degree)[dst]  # (E,)

    # Transport: carry q's x-axis into p's tangent plane, then read its angle in p's gauge.
    n_dot = (normals[src] * normals[dst]).sum(1)                       # (E,)
    if (n_dot <= MIN_NORMAL_DOT).any():
        e = int((n_dot <= MIN_NORMAL_DOT).nonzero()[0])
        raise ValueError(f"edge {int(src[e])} -> {int(dst[e])}: the vertex normals are nearly "
                         f"opposite (cos {float(n_dot[e]):.3f}), so parallel transport is not "
                         f"unique; are the faces oriented consistently?")
    x_moved = rotate_onto(gauge_x[src], normals[src], normals[dst])    # (E, 3)
    transport_rad = torch.atan2((x_moved * gauge_y[dst]).sum(1), (x_moved * gauge_x[dst]).sum(1))

    return GemGeometry(edge_index=edge_index, theta_rad=theta_rad, r=r,
                       transport_rad=transport_rad, ring_w=ring_weights(r / local_mean_length, n_rings),
                       normals=normals, gauge_x=gauge_x)


# One entry per live mesh: a Mesh compares and hashes by identity, and the entry goes with it.
_CACHE: weakref.WeakKeyDictionary[Mesh, dict[int, GemGeometry]] = weakref.WeakKeyDictionary()


def gem_geometry(mesh: Mesh, *, n_rings: int = DEFAULT_N_RINGS) -> GemGeometry:
    """`compute_gem_geometry`, computed once per mesh object and number of rings.

    Treat the mesh as read-only (as `Mesh` asks): moved vertices need a new Mesh, for example
    `dataclasses.replace(mesh, vertices=new_vertices)`, which gets its own geometry.
    """
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a wof_teach.priors.Mesh, got {type(mesh).__name__}")
    per_mesh = _CACHE.setdefault(mesh, {})
    if n_rings not in per_mesh:
        per_mesh[n_rings] = compute_gem_geometry(mesh, n_rings=n_rings)
    return per_mesh[n_rings]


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
