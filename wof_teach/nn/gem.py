"""Gauge-equivariant mesh convolution, the regular nonlinearity, and the GEM-CNN built from them.

Chapter "Gauge equivariance" (de Haan et al. 2021). Features are (V, C, 2M+1): per channel the SO(2)
irreps of orders 0..M as (rho_0, cos 1, sin 1, ..., cos M, sin M), in each vertex's own gauge.
The kernels that keep a layer gauge equivariant, and why, are in `gem_kernel`.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable

import torch
from torch import Tensor, nn

from wof_teach.priors import Mesh

from .gem_geometry import DEFAULT_N_RINGS, GemGeometry, gem_geometry
from .gem_kernel import slot_matrices, slot_to_output, n_components, self_interaction_basis

GEM_LAYERS, GEM_WIDTH, GEM_MAX_ORDER = 3, 16, 2  # appendix A.3 (about 86.2K parameters)
GEM_N_SAMPLES = 7                                # regular nonlinearity samples (reference, order 2)
VERTEX_BLOCK = 1024                              # vertices per block in GEMConv.forward

Activation = Callable[[Tensor], Tensor]


# ---------------------------------------------------------------------------------- layers


class GEMLinear(nn.Module):
    """The self-interaction: a per-vertex linear map that commutes with every gauge rotation.

    Shapes:
        x (V, C_in, 2 M_in + 1) -> (V, C_out, 2 M_out + 1).
    """

    def __init__(self, in_channels: int, out_channels: int, in_order: int, out_order: int, *,
                 bias: bool = True) -> None:
        super().__init__()
        _check_sizes(in_channels=in_channels, out_channels=out_channels, in_order=in_order,
                     out_order=out_order)
        self.in_order, self.out_order = in_order, out_order
        basis = self_interaction_basis(in_order, out_order).float()
        self.register_buffer("basis", basis)                          # (B_self, k, m)
        std = 1 / math.sqrt(in_channels * n_components(in_order))
        self.weight = nn.Parameter(std * torch.randn(len(basis), out_channels, in_channels))
        # A bias may only move rho_0: a constant vector would pick a direction in every gauge.
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        # b basis element, o/c out/in channel, k/m out/in component
        w = torch.einsum("boc,bkm->okcm", self.weight, self.basis)   # (C_out, 2M_out+1, C_in, 2M_in+1)
        y = x.flatten(1) @ w.flatten(2).flatten(0, 1).T              # (V, C_out (2M_out+1))
        y = y.unflatten(1, w.shape[:2])                              # (V, C_out, 2M_out+1)
        if self.bias is not None:
            y = torch.cat([y[..., :1] + self.bias[:, None], y[..., 1:]], dim=-1)
        return y


def slot_operator(geometry: GemGeometry, in_order: int, out_order: int,
                  dtype: torch.dtype | None = None) -> Tensor:
    """Per vertex p and in-edge d (from q): features of q -> ring-weighted, averaged slots at p.

    Entry [p, d, m, (r, s, i)] = ring_w[e, r] / deg(p) * (slot matrix of edge e)[s, i, m] for the
    d-th edge e into p (`geometry.in_edges`), zero for padding. The slot matrix holds the slot
    values of the unit inputs, transport included. Computed once per geometry, order pair and
    dtype (in the geometry's precision, then cast), so a float32 network on a float64 mesh does
    not convert hundreds of MB on every call.

    Returns:
        (V, D, 2 M_in + 1, R S 2) in `dtype` (default: the geometry's).
    """
    per_geometry = _OPERATORS.setdefault(geometry, {})
    dtype = geometry.theta_rad.dtype if dtype is None else dtype
    if (in_order, out_order, dtype) not in per_geometry:
        slot_mat = slot_matrices(geometry.theta_rad, geometry.transport_rad, in_order,
                                  out_order)                                     # (E, m, S, 2)
        dst = geometry.edge_index[1]
        degree = torch.bincount(dst, minlength=geometry.n_vertices).to(slot_mat)  # (V,)
        mean_w = geometry.ring_w / degree[dst, None]                             # (E, R)
        # e edge, m input component, r ring, s slot, i slot entry
        edge_op = torch.einsum("emsi,er->emrsi", slot_mat, mean_w).flatten(2)   # (E, m, R S 2)
        edge_op = torch.cat([edge_op, edge_op.new_zeros(1, *edge_op.shape[1:])])  # row E: padding
        per_geometry[(in_order, out_order, dtype)] = edge_op[geometry.in_edges].to(dtype)
    return per_geometry[(in_order, out_order, dtype)]                            # (V, D, m, J)


# One entry per live geometry (they compare by identity), dropped with it.
# Keys (M_in, M_out, dtype).
_OPERATORS: weakref.WeakKeyDictionary[GemGeometry, dict[tuple[int, int, torch.dtype], Tensor]] = (
    weakref.WeakKeyDictionary())


class GEMConv(nn.Module):
    """Gauge-equivariant mesh convolution: transported neighbours through the kernel basis, mean.

    y_p = 1/|N(p)| sum_{q in N(p)} sum_{r,b} ring_w[pq, r] W[r, b] K_b(theta_pq) rho(g_{q->p}) x_q
          + self-interaction(x_p) + bias on rho_0.

    The weights W do not depend on the edge, so the code first sums the slots v_s (see
    `_slot_values`) over each vertex's neighbours per ring (`slot_operator`), then applies W once
    per vertex: the same sum, with V rather than E rows through the weights.

    Args:
        in_channels, out_channels: C_in, C_out.
        in_order, out_order: M_in, M_out.
        n_rings: radial rings; must match the geometry's.

    Shapes:
        x (V, C_in, 2 M_in + 1), geometry of V vertices -> (V, C_out, 2 M_out + 1).
    """

    def __init__(self, in_channels: int, out_channels: int, in_order: int, out_order: int, *,
                 n_rings: int = DEFAULT_N_RINGS) -> None:
        super().__init__()
        _check_sizes(in_channels=in_channels, out_channels=out_channels, in_order=in_order,
                     out_order=out_order, n_rings=n_rings)
        self.in_order, self.out_order, self.n_rings = in_order, out_order, n_rings
        route = slot_to_output(in_order, out_order).float()
        self.register_buffer("route", route)                         # (B, S, 2, 2M_out+1)
        std = 1 / math.sqrt(in_channels * n_components(in_order))
        self.weight = nn.Parameter(std * torch.randn(n_rings, len(route), out_channels, in_channels))
        self.self_interaction = GEMLinear(in_channels, out_channels, in_order, out_order)

    def forward(self, x: Tensor, geometry: GemGeometry) -> Tensor:
        _check_features(x, geometry, self.in_order)
        if geometry.n_rings != self.n_rings:
            raise ValueError(f"geometry has {geometry.n_rings} rings but this layer was built with "
                             f"n_rings={self.n_rings}; compute it with gem_geometry(mesh, "
                             f"n_rings={self.n_rings})")
        # Transport x_q into p's gauge first (inside the operator), else y depends on the gauge.
        # J = R S 2 numbers per channel: ring, slot, slot entry.
        ops = slot_operator(geometry, self.in_order, self.out_order, x.dtype)  # (V, D, m, J)
        n_vertices, n_channels, n_in = x.shape
        x_t = torch.cat([x.transpose(1, 2), x.new_zeros(1, n_in, n_channels)])   # (V+1, m, C)
        src = torch.cat([geometry.edge_index[0], geometry.edge_index.new_tensor([n_vertices])])
        neighbours = src[geometry.in_edges]                     # (V, D), padding -> row V
        # r ring, b basis element, o/c out/in channel, s slot, i slot entry, k out component
        w = torch.einsum("rboc,bsik->rsicok", self.weight, self.route)  # (R, S, 2, C, C_out, k)
        w_flat = w.flatten(0, 3).flatten(1)                              # (R S 2 C, C_out k)
        # Vertex blocks keep every intermediate a few MB, so the cost stays linear in V (one
        # pass over 40K vertices at once spills the caches and pays for fresh pages).
        blocks = []
        for start in range(0, n_vertices, VERTEX_BLOCK):
            rows = slice(start, start + VERTEX_BLOCK)
            x_nbr = x_t[neighbours[rows]]                                        # (B, D, m, C)
            # slots[p] = sum over in-edges d and components m of ops[p, d, m]^T x_q: one bmm.
            slots = ops[rows].flatten(1, 2).transpose(1, 2) @ x_nbr.flatten(1, 2)  # (B, J, C)
            blocks.append(slots.flatten(1) @ w_flat)                             # (B, C_out k)
        y = torch.cat(blocks).unflatten(1, w.shape[-2:])                         # (V, C_out, k)
        return y + self.self_interaction(x)


class RegularNonlinearity(nn.Module):
    """A pointwise nonlinearity on the signal whose Fourier coefficients the features are.

    Sample f(phi) = x_0 + sum_n (x_cos_n cos n phi + x_sin_n sin n phi) at N evenly spaced angles,
    apply `activation`, and fit the coefficients back by least squares (the discrete Fourier
    transform). A gauge rotation shifts f, which commutes with sampling only for shifts by
    multiples of 2 pi / N: equivariance is approximate, and improves with N.

    Args:
        order: M of the features.
        n_samples: N >= 2M + 1 angles.
        activation: applied to the samples.

    Shapes:
        x (V, C, 2M+1) -> (V, C, 2M+1).
    """

    def __init__(self, order: int, n_samples: int, activation: Activation = torch.relu) -> None:
        super().__init__()
        _check_sizes(order=order)
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < n_components(order):
            raise ValueError(f"n_samples must be an int >= 2 * order + 1 = {n_components(order)} to "
                             f"recover order-{order} features, got {n_samples!r}")
        self.activation = activation
        phi = 2 * math.pi * torch.arange(n_samples, dtype=torch.float64) / n_samples   # (N,)
        n_phi = phi[:, None] * torch.arange(1, order + 1, dtype=torch.float64)         # (N, M)
        fourier = torch.stack([n_phi.cos(), n_phi.sin()], dim=-1).flatten(1)           # (N, 2M)
        fourier = torch.cat([torch.ones(n_samples, 1, dtype=torch.float64), fourier], 1)  # (N, 2M+1)
        # Kept in float64 (not saved): cast per call, so a float64 model inverts to 1e-15.
        self.register_buffer("to_samples", fourier, persistent=False)                  # (N, 2M+1)
        self.register_buffer("from_samples", torch.linalg.pinv(fourier), persistent=False)  # (2M+1, N)

    def forward(self, x: Tensor) -> Tensor:
        samples = x @ self.to_samples.to(x.dtype).T                              # (V, C, N)
        return self.activation(samples) @ self.from_samples.to(x.dtype).T       # (V, C, 2M+1)


class GEMResBlock(nn.Module):
    """conv -> nonlinearity -> conv, plus a shortcut, then a nonlinearity (GemResNetBlock's shape).

    The middle features have order max(M_in, M_out). The shortcut is the identity when sizes and
    orders agree, else a GEMConv from input to output sizes.

    Args:
        in_channels, out_channels, in_order, out_order, n_rings: as GEMConv.
        n_samples: of both RegularNonlinearity layers.
        activation: of both; None leaves them out (the block is then linear).

    Shapes:
        x (V, C_in, 2 M_in + 1), geometry -> (V, C_out, 2 M_out + 1).
    """

    def __init__(self, in_channels: int, out_channels: int, in_order: int, out_order: int, *,
                 n_rings: int = DEFAULT_N_RINGS, n_samples: int = GEM_N_SAMPLES,
                 activation: Activation | None = torch.relu) -> None:
        super().__init__()
        mid = max(in_order, out_order)
        self.conv1 = GEMConv(in_channels, out_channels, in_order, mid, n_rings=n_rings)
        self.conv2 = GEMConv(out_channels, out_channels, mid, out_order, n_rings=n_rings)
        same = in_channels == out_channels and in_order == out_order
        self.shortcut = None if same else GEMConv(in_channels, out_channels, in_order, out_order,
                                                  n_rings=n_rings)
        self.nonlin1, self.nonlin2 = (
            (nn.Identity(), nn.Identity()) if activation is None else
            (RegularNonlinearity(mid, n_samples, activation),
             RegularNonlinearity(out_order, n_samples, activation)))

    def forward(self, x: Tensor, geometry: GemGeometry) -> Tensor:
        y = self.conv2(self.nonlin1(self.conv1(x, geometry)), geometry)
        skip = x if self.shortcut is None else self.shortcut(x, geometry)
        return self.nonlin2(y + skip)


class GEMCNN(nn.Module):
    """The paper's GEM-CNN: residual GEM blocks on one template mesh, then a linear read-out.

    Block 1 lifts the input scalars (order 0) to orders 0..max_order, the middle blocks keep
    them, the last returns to scalars; a Linear maps its width to the outputs.

    Args:
        in_channels: scalar features per vertex (the ray encoder's 64 for the sphere).
        out_channels: predictions per vertex (1 radius; 2 for the nested LV radii).
        n_layers: residual blocks, >= 2.
        width: channels of every block.
        max_order: highest irrep order inside the network.
        n_rings, n_samples: as GEMResBlock.

    Shapes:
        x (V, in_channels), mesh with V vertices (or its GemGeometry) -> (V, out_channels).
    """

    def __init__(self, in_channels: int, out_channels: int, *, n_layers: int = GEM_LAYERS,
                 width: int = GEM_WIDTH, max_order: int = GEM_MAX_ORDER,
                 n_rings: int = DEFAULT_N_RINGS, n_samples: int = GEM_N_SAMPLES) -> None:
        super().__init__()
        if isinstance(n_layers, bool) or not isinstance(n_layers, int) or n_layers < 2:
            raise ValueError(f"n_layers must be an int >= 2 (one block in, one out), got {n_layers!r}")
        kw = dict(n_rings=n_rings, n_samples=n_samples)
        self.in_channels, self.n_rings = in_channels, n_rings
        self.blocks = nn.ModuleList(
            [GEMResBlock(in_channels, width, 0, max_order, **kw)]
            + [GEMResBlock(width, width, max_order, max_order, **kw) for _ in range(n_layers - 2)]
            + [GEMResBlock(width, width, max_order, 0, **kw)])
        self.head = nn.Linear(width, out_channels)

    def forward(self, x: Tensor, mesh: Mesh | GemGeometry) -> Tensor:
        geometry = mesh if isinstance(mesh, GemGeometry) else gem_geometry(mesh, n_rings=self.n_rings)
        if x.ndim != 2 or x.shape != (geometry.n_vertices, self.in_channels):
            raise ValueError(f"x must be (V, C) = ({geometry.n_vertices}, {self.in_channels}): "
                             f"{self.in_channels} scalar features per mesh vertex, got "
                             f"{tuple(x.shape)}")
        h = x[:, :, None]                                              # (V, C, 1): order 0
        for block in self.blocks:
            h = block(h, geometry)                                     # (V, width, 2M+1)
        return self.head(h[:, :, 0])                                   # (V, out_channels)


def _check_sizes(**sizes: int) -> None:
    for name, value in sizes.items():
        low = 0 if name.endswith("order") else 1
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


def _check_features(x: Tensor, geometry: GemGeometry, order: int) -> None:
    expected = (geometry.n_vertices, n_components(order))
    if x.ndim != 3 or (x.shape[0], x.shape[2]) != expected:
        raise ValueError(f"x must be (V, C, 2M+1) = ({expected[0]}, C, {expected[1]}) for "
                         f"{expected[0]} vertices and order {order}, got {tuple(x.shape)}")
