"""Gauge-equivariant mesh convolution, the regular nonlinearity, and the GEM-CNN built from them.

Chapter "Gauge equivariance" (de Haan et al. 2021). Features are (V, C, 2M+1): per channel the SO(2)
irreps of orders 0..M as (rho_0, cos 1, sin 1, ..., cos M, sin M), in each vertex's own gauge.
The kernels that keep a layer gauge equivariant, and why, are in `gem_kernel`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

from wof_teach.priors import Mesh

from .geometry import DEFAULT_N_RINGS, GemGeometry, gem_geometry
from .gem_kernel import n_components, self_interaction_basis, slot_groups, slot_to_output, slot_turns

GEM_LAYERS, GEM_WIDTH = 3, 16  # appendix A.3 ("layers 3, width 16"; 84,625 parameters, see GEMCNN)
GEM_MAX_ORDER = 2              # not in the paper: the reference gem_cnn's order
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


def slot_operator(geometry: GemGeometry, in_order: int, out_order: int, dtype: torch.dtype,
                  device: torch.device) -> tuple[Tensor, tuple[Tensor, ...]]:
    """Per vertex p: which neighbour entries it reads, and per input order m how they feed its
    ring-weighted, averaged slots (`slot_turns`), laid out for one bmm.

    Entry [p, (r, s, i), (j, d)] of the order-m matrix = ring_w[e, r] / deg(p) * (how entry j of
    order m at the source of e feeds slot v_s[i], transport included), e the d-th edge into p
    (`GemGeometry.in_edges`); zero for padding. Computed in the geometry's precision, then cast,
    and kept on the geometry per order pair, dtype and device, so a model computes it once per
    template.

    Returns:
        rows (V, 2 M_in + 1, D) int64: which row of the features stacked component by component,
        ((2 M_in + 1) (V + 1), C), to read: k (V + 1) + source of the d-th in-edge for component
        k (padding: the zero row V), so order m's entries j are components 2m - 1 + j (0 for
        m = 0); and per input order m = 0..M_in the matrix (V, R S_m 2, n_m D) in `dtype`
        (n_0 = 1, n_m = 2).
    """
    def compute(geo: GemGeometry) -> tuple[Tensor, tuple[Tensor, ...]]:
        # Built vertex-first, as the bmm reads it, so no transposed copy is needed at the end.
        source, mean_w, theta_rad, transport_rad = geo.derived("gem_in_edge_tables", _in_edge_tables)
        out = []
        for m, (turn, sign) in enumerate(slot_turns(theta_rad, transport_rad, in_order, out_order)):
            turn = turn.transpose(0, 1)[:, None]                                # (V, 1, S_m, D)
            sign = sign.view(-1, 1)                                             # (S_m, 1)
            n_j = 1 if m == 0 else 2
            # Entries (i, j) of [[c, -sign s], [s, sign c]]; order 0 has column j = 0 only.
            op = mean_w.new_empty(*mean_w.shape[:2], turn.shape[2], 2, n_j, mean_w.shape[-1])
            torch.mul(mean_w, turn.cos(), out=op[:, :, :, 0, 0])              # (V, R, S_m, D)
            torch.mul(mean_w, turn.sin(), out=op[:, :, :, 1, 0])
            if m > 0:
                torch.mul(op[:, :, :, 1, 0], -sign, out=op[:, :, :, 0, 1])
                torch.mul(op[:, :, :, 0, 0], sign, out=op[:, :, :, 1, 1])
            # op: (V, R, S_m, 2, n_j, D) -> (V, R S_m 2, n_j D) for the bmm.
            out.append(op.flatten(4).flatten(1, 3).to(dtype=dtype, device=device))
        component = torch.arange(n_components(in_order), device=source.device)
        rows = component[None, :, None] * (geo.n_vertices + 1) + source[:, None]  # (V, 2M_in+1, D)
        # e.g. V = 642, component 2 (sin 1), source 7: row 2 * 643 + 7 = 1293.
        return rows.to(device), tuple(out)
    return geometry.derived(("gem_slot_operator", in_order, out_order, dtype, device), compute)


def _in_edge_tables(geo: GemGeometry) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """What every order pair's `slot_operator` reads, in-edge by in-edge (padding: no edge).

    Returns:
        source (V, D) int64 (V for padding); mean_w (V, R, 1, D) ring_w / deg(p) (0 for
        padding); theta_rad and transport_rad (V, D) (0 for padding).
    """
    src, dst = geo.edge_index
    degree = torch.bincount(dst, minlength=geo.n_vertices).to(geo.ring_w)       # (V,)
    mean_w = torch.cat([geo.ring_w / degree[dst, None],
                        geo.ring_w.new_zeros(1, geo.n_rings)])[geo.in_edges]    # (V, D, R)
    angles = [torch.cat([a, a.new_zeros(1)])[geo.in_edges] for a in (geo.theta_rad, geo.transport_rad)]
    source = torch.cat([src, src.new_tensor([geo.n_vertices])])[geo.in_edges]   # (V, D)
    return source, mean_w.transpose(1, 2)[:, :, None], angles[0], angles[1]


class GEMConv(nn.Module):
    """Gauge-equivariant mesh convolution: transported neighbours through the kernel basis, mean.

    y_p = 1/|N(p)| sum_{q in N(p)} sum_{r,b} ring_w[pq, r] W[r, b] K_b(theta_pq) rho(g_{q->p}) x_q
          + self-interaction(x_p) + bias on rho_0.

    The weights W do not depend on the edge, so the code first sums the slots v_s (see
    `slot_turns`) over each vertex's neighbours per ring (`slot_operator`),
    then applies W once per vertex: the same sum, with V rather than E rows through the weights.
    `gem_reference.gem_conv_reference` computes it edge by edge, as written above.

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
        self.groups = slot_groups(in_order, out_order)               # slots per input order
        std = 1 / math.sqrt(in_channels * n_components(in_order))
        self.weight = nn.Parameter(std * torch.randn(n_rings, len(route), out_channels, in_channels))
        self.self_interaction = GEMLinear(in_channels, out_channels, in_order, out_order)

    def forward(self, x: Tensor, geometry: GemGeometry) -> Tensor:
        _check_features(x, geometry, self.in_order)
        if geometry.n_rings != self.n_rings:
            raise ValueError(f"geometry has {geometry.n_rings} rings but this layer was built with "
                             f"n_rings={self.n_rings}; compute it with gem_geometry(mesh, "
                             f"n_rings={self.n_rings})")
        # Transport x_q into p's gauge first (inside the slots), else y depends on the gauge.
        rows, ops = slot_operator(geometry, self.in_order, self.out_order, x.dtype, x.device)
        n_vertices, n_channels, n_in = x.shape
        x_rows = torch.cat([x.permute(2, 0, 1), x.new_zeros(n_in, 1, n_channels)], dim=1)  # (m, V+1, C)
        x_rows = x_rows.flatten(0, 1)                             # row k (V+1) + q: component k of q
        # r ring, b basis element, o/c out/in channel, s slot, i slot entry, k out component
        w = torch.einsum("rboc,bsik->rsicok", self.weight, self.route)  # (R, S, 2, C, C_out, k)
        w_orders = [w[:, slots].flatten(0, 3).flatten(1) for slots in self.groups]
        # w_orders[m]: (R S_m 2 C, C_out k), the weights of the slots that read order m.
        n_degree = rows.shape[2]                                  # D
        # Vertex blocks keep every intermediate a few MB, so the cost stays linear in V (one
        # pass over 40K vertices at once spills the caches and pays for fresh pages).
        blocks = []
        for start in range(0, n_vertices, VERTEX_BLOCK):
            block = slice(start, start + VERTEX_BLOCK)
            index = rows[block]                                                  # (B, m, D)
            x_nbr = x_rows.index_select(0, index.flatten()).view(index.shape[0], -1, n_channels)
            # x_nbr: (B, m D, C), each neighbour's components side by side, component-major.
            y_block = None
            for order, (op, w_m) in enumerate(zip(ops, w_orders)):
                first, count = (0, 1) if order == 0 else (2 * order - 1, 2)      # its components
                part = x_nbr[:, first * n_degree:(first + count) * n_degree]     # (B, n_m D, C)
                # slots[p, (r, s, i)] = sum over entries j and in-edges d: one bmm.
                slots = (op[block] @ part).flatten(1)                            # (B, R S_m 2 C)
                y_block = slots @ w_m if y_block is None else y_block.addmm_(slots, w_m)
            blocks.append(y_block)                                               # (B, C_out k)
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

    Size: with 64 inputs and 1 output the defaults have 84,625 parameters; the paper reports
    86.2K (appendix A.3 and table B) but states only "layers 3, width 16". The choices it leaves
    open are the reference gem_cnn's: orders up to 2, 2 rings, 7 samples, GemResNetBlock's shape
    (the shortcut a GEMConv where sizes or orders change), one self-interaction per conv. The 1.6K
    (1.8 %) it has more cannot be placed from the text (one input channel more would add 352;
    no choice of order or rings lands within 1K of it), so we keep the reference's choices.

    Args:
        in_channels: scalar features per vertex (the ray encoder's 64 for the sphere).
        out_channels: predictions per vertex (1 radius; 2 for the nested LV radii).
        n_layers: residual blocks, >= 2.
        width: channels of every block.
        max_order: highest irrep order inside the network.
        n_rings, n_samples: as GEMResBlock.

    Shapes:
        x (V, in_channels), mesh with V vertices -> (V, out_channels). The mesh's GEM geometry is
        computed on the first call and kept on it (`gem_geometry`): call the model on the same
        template every step (turn the rays, not the mesh).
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

    def forward(self, x: Tensor, mesh: Mesh) -> Tensor:
        geometry = gem_geometry(mesh, n_rings=self.n_rings)           # kept on the mesh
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
