"""The GEM convolution written as its equation reads, one message per edge: GEMConv's reference.

Chapter "Gauge equivariance". For a GEMConv `conv` with weights W (n_rings, B, C_out, C_in),

    y_p = 1/|N(p)| sum_{q in N(p)} sum_{r,b} ring_w[pq, r] W[r, b] K_b(theta_pq) rho(g_{q->p}) x_q
          + sum_b W_self[b] S_b x_p + bias on rho_0,

with K_b the kernel basis and S_b the self-interaction basis of `gem_kernel`. `GEMConv.forward`
computes the same numbers per vertex rather than per edge, which is faster and harder to read;
tests/test_gem.py checks the two agree to 1e-10 in float64. GEM-UNet's pooling (`pool.pool`) is
already written this way: it needs no second version.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .gem import GEMConv, GEMLinear
from .geometry import GemGeometry
from .gem_kernel import kernel_basis, rotate_features


def gem_message(conv: GEMConv, x_q: Tensor, theta_rad: Tensor, transport_rad: Tensor,
                ring_w: Tensor) -> Tensor:
    """What neighbour q tells p along each edge: sum_{r,b} ring_w[r] W[r, b] K_b(theta) rho(g) x_q.

    Args:
        conv: the layer whose weights are used.
        x_q: (E, C_in, 2 M_in + 1) each edge's source features, in the source's gauge.
        theta_rad: (E,) direction of q seen from p, in p's gauge.
        transport_rad: (E,) g_{q->p}.
        ring_w: (E, n_rings) radial weights of each edge.

    Returns:
        (E, C_out, 2 M_out + 1) messages in the target's gauge.
    """
    x_in_p_gauge = rotate_features(x_q, transport_rad)                     # rho(g_{q->p}) x_q
    kernels = kernel_basis(theta_rad, conv.in_order, conv.out_order)       # (E, B, k, m) K_b(theta)
    # e edge, r ring, b basis kernel, o/c out/in channel, k/m out/in component
    return torch.einsum("er,rboc,ebkm,ecm->eok", ring_w, conv.weight, kernels, x_in_p_gauge)


def self_interaction_reference(linear: GEMLinear, x: Tensor) -> Tensor:
    """sum_b W_self[b] S_b x_p + bias on rho_0, vertex by vertex.

    Args:
        linear: a GEMLinear (a GEMConv's `self_interaction`).
        x: (V, C_in, 2 M_in + 1) features.

    Returns:
        (V, C_out, 2 M_out + 1).
    """
    # b basis element, o/c out/in channel, k/m out/in component, v vertex
    y = torch.einsum("boc,bkm,vcm->vok", linear.weight, linear.basis.to(x.dtype), x)
    if linear.bias is not None:
        y[:, :, 0] += linear.bias                                  # a bias moves rho_0 only
    return y


def gem_conv_reference(conv: GEMConv, x: Tensor, geometry: GemGeometry) -> Tensor:
    """`conv(x, geometry)` computed edge by edge, as the equation in the module docstring reads.

    Args:
        conv: a GEMConv.
        x: (V, C_in, 2 M_in + 1) features, each in its vertex's gauge.
        geometry: GemGeometry of the V-vertex mesh.

    Returns:
        (V, C_out, 2 M_out + 1), equal to `conv(x, geometry)` up to rounding.
    """
    src, dst = geometry.edge_index                                          # q -> p, (E,) each
    messages = gem_message(conv, x[src], geometry.theta_rad, geometry.transport_rad,
                           geometry.ring_w.to(x.dtype))                     # (E, C_out, k)
    total = messages.new_zeros(x.shape[0], *messages.shape[1:]).index_add_(0, dst, messages)
    n_neighbours = torch.bincount(dst, minlength=x.shape[0]).to(x.dtype)   # |N(p)|, (V,)
    return total / n_neighbours[:, None, None] + self_interaction_reference(conv.self_interaction, x)
