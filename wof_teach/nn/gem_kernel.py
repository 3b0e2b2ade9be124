"""Features that turn with the gauge, and the kernels that respect it: rho(g) and the GEM basis.

Chapter "Gauge equivariance" (de Haan et al. 2021); angles in radians. Features are (V, C, 2M+1):
per channel the SO(2) irreps of orders 0..M as (rho_0, cos 1, ..., sin M), in each vertex's gauge.

rho_n(g) turns the (cos n, sin n) pair by n g and leaves rho_0 alone. Changing the gauge at p by g
turns every feature there by rho(-g), so a layer is gauge equivariant when its kernel obeys

    K(theta - g) = rho_out(-g) K(theta) rho_in(g)                                       (*)

Block (n <- m) of the solutions, with R(a) the 2x2 rotation, J = R(pi/2), P = diag(1, -1) and
A in {I, J} (A commutes with rotations, P flips them: P R(a) = R(-a) P):

    m = n = 0:  1                                        1 element
    m = 0 < n:  A R(n theta) e_1          (a 2x1 column)   2 elements
    n = 0 < m:  e_1^T A R(-m theta)       (a 1x2 row)      2 elements
    m, n > 0:   A R((n - m) theta),  A R((n + m) theta) P   4 elements

Check the last row: rho_n(-g) K(theta) rho_m(g) must equal K(theta - g), and
    R(-n g) A R(f theta) R(m g)   = A R(f theta - (n - m) g)       so f = n - m,
    R(-n g) A R(f theta) P R(m g) = A R(f theta - (n + m) g) P     so f = n + m.
Summed over m <= M_in, n <= M_out that is (2 M_in + 1)(2 M_out + 1) elements per radial ring.
At r = 0 (a vertex talking to itself) theta is undefined, so only kernels constant in theta
solve (*): by Schur's lemma A on each order present on both sides, 2 min(M_in, M_out) + 1 of them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def n_components(order: int) -> int:
    """Numbers per channel of features with irreps 0..order: 2 order + 1."""
    return 2 * order + 1


def rotate_features(feats: Tensor, angle_rad: Tensor) -> Tensor:
    """Apply rho(angle): turn each (cos n, sin n) pair by n * angle, keep rho_0.

    Args:
        feats: (N, C, 2M+1) features.
        angle_rad: (N,) one angle per row.

    Returns:
        (N, C, 2M+1) rotated features.
    """
    order = (feats.shape[-1] - 1) // 2
    n = torch.arange(1, order + 1, dtype=feats.dtype, device=feats.device)   # (M,)
    turn = angle_rad[:, None, None] * n                                      # (N, 1, M)
    c, s, a, b = turn.cos(), turn.sin(), feats[..., 1::2], feats[..., 2::2]  # a, b (N, C, M)
    pairs = torch.stack([a * c - b * s, a * s + b * c], dim=-1)              # (N, C, M, 2)
    return torch.cat([feats[..., :1], pairs.flatten(-2)], dim=-1)            # (N, C, 2M+1)


# --------------------------------------------------------------- the kernel basis, written out
#
# Every element is "A times a slot": a slot is the 2-vector  v = R(f theta) C z_m  for an input
# order m (z_0 = (x_0, 0)), a frequency f and C in {I, P}; A in {I, J} maps it to output order n
# (for n = 0, only the first entry is kept). The slots are what GEMConv aggregates over edges.


def _slots(in_order: int, out_order: int) -> list[tuple[int, int, int, bool]]:
    """The (m, n, f, conjugate) slots in the order of the table above, n outer, m inner."""
    slots = []
    for n in range(out_order + 1):
        for m in range(in_order + 1):
            if m == 0 or n == 0:
                slots.append((m, n, n - m, False))                    # f = n for m = 0, -m for n = 0
            else:
                slots += [(m, n, n - m, False), (m, n, n + m, True)]
    return slots


def slot_to_output(in_order: int, out_order: int) -> Tensor:
    """(B, S, 2, 2 M_out + 1) float64: entry [b, s, i, k] = how v_s[i] feeds output component k."""
    slots = _slots(in_order, out_order)
    elements = [(s, a) for s, (m, n, _, _) in enumerate(slots) for a in ("I", "J")
                if not (m == 0 and n == 0 and a == "J")]              # J (x_0, 0) has no e_1 part
    route = torch.zeros(len(elements), len(slots), 2, n_components(out_order), dtype=torch.float64)
    for b, (s, a) in enumerate(elements):
        n = slots[s][1]
        cos_k, sin_k = 2 * n - 1, 2 * n                               # e.g. n = 2 -> columns 3, 4
        if a == "I" and n == 0:
            route[b, s, 0, 0] = 1
        elif a == "J" and n == 0:                                     # e_1^T J v = -v_1
            route[b, s, 1, 0] = -1
        elif a == "I":
            route[b, s, 0, cos_k], route[b, s, 1, sin_k] = 1, 1
        else:                                                         # J v = (-v_1, v_0)
            route[b, s, 1, cos_k], route[b, s, 0, sin_k] = -1, 1
    return route


def _slot_tables(in_order: int, out_order: int) -> dict[str, Tensor]:
    """Per slot: input columns of z_m's two entries, sign of the second, and the angle factors."""
    slots = _slots(in_order, out_order)
    zero_col = n_components(in_order)                                 # a padded zero column
    m = torch.tensor([s[0] for s in slots])
    conj = torch.tensor([s[3] for s in slots])
    return {
        "col_a": torch.where(m == 0, 0, 2 * m - 1),                   # e.g. m = 2 -> cos 2 column 3
        "col_b": torch.where(m == 0, zero_col, 2 * m),
        "sign_b": torch.where(conj, -1.0, 1.0).double(),              # C = P flips the sin entry
        "freq": torch.tensor([float(s[2]) for s in slots]).double(),  # f, multiplies theta
        # P R(m g) = R(-m g) P: transport turns a conjugated slot the other way.
        "transport": torch.where(conj, -m, m).double(),               # multiplies g_{q->p}
    }


def _slot_values(x_src: Tensor, theta_rad: Tensor, transport_rad: Tensor,
                 tables: dict[str, Tensor]) -> Tensor:
    """v_s = R(f theta) C rho_m(g) z_m = R(f theta +- m g) C z_m for every edge, channel and slot.

    Args:
        x_src: (E, C, 2 M_in + 1) source features in the source's gauge.
        theta_rad, transport_rad: (E,) log-map angle and transport of each edge.

    Returns:
        (E, C, S, 2) slot vectors in the target's gauge.
    """
    x_pad = F.pad(x_src, (0, 1))                                              # (E, C, 2M_in + 2)
    a = x_pad[..., tables["col_a"]]                                           # (E, C, S)
    b = x_pad[..., tables["col_b"]] * tables["sign_b"]                        # (E, C, S)
    turn = theta_rad[:, None] * tables["freq"] + transport_rad[:, None] * tables["transport"]
    c, s = turn.cos()[:, None], turn.sin()[:, None]                           # (E, 1, S)
    return torch.stack([a * c - b * s, a * s + b * c], dim=-1)                # (E, C, S, 2)


def slot_matrices(theta_rad: Tensor, transport_rad: Tensor, in_order: int,
                   out_order: int) -> Tensor:
    """(E, 2 M_in + 1, S, 2): row m holds the slot values of unit input component m, so the slots
    of any input x_q are sum_m x_q[m] row[m] (transport included)."""
    tables = {k: v.to(theta_rad) if v.is_floating_point() else v.to(theta_rad.device)
              for k, v in _slot_tables(in_order, out_order).items()}
    n_in = n_components(in_order)
    unit = torch.eye(n_in, dtype=theta_rad.dtype, device=theta_rad.device)
    return _slot_values(unit.expand(len(theta_rad), n_in, n_in), theta_rad, transport_rad, tables)


def kernel_basis(theta_rad: Tensor, in_order: int, out_order: int) -> Tensor:
    """The basis kernels K_b(theta) of the table in the module docstring, as matrices.

    Args:
        theta_rad: (E,) angles.
        in_order, out_order: M_in, M_out.

    Returns:
        (E, B, 2 M_out + 1, 2 M_in + 1) with B = (2 M_in + 1)(2 M_out + 1); each satisfies (*).
    """
    slot_mat = slot_matrices(theta_rad, torch.zeros_like(theta_rad), in_order, out_order)
    route = slot_to_output(in_order, out_order).to(theta_rad)                # (B, S, 2, k)
    # e edge, b basis element, s slot, i slot entry, k/m output/input component
    return torch.einsum("bsik,emsi->ebkm", route, slot_mat)


def self_interaction_basis(in_order: int, out_order: int) -> Tensor:
    """The theta-independent solutions of (*): A on each order present on both sides.

    Returns:
        (2 min(M_in, M_out) + 1, 2 M_out + 1, 2 M_in + 1) float64.
    """
    basis = torch.zeros(2 * min(in_order, out_order) + 1, n_components(out_order),
                        n_components(in_order), dtype=torch.float64)
    basis[0, 0, 0] = 1
    for n in range(1, min(in_order, out_order) + 1):
        c, s = 2 * n - 1, 2 * n                                       # e.g. n = 1 -> columns 1, 2
        basis[2 * n - 1, c, c] = basis[2 * n - 1, s, s] = 1           # I
        basis[2 * n, c, s], basis[2 * n, s, c] = -1, 1                # J
    return basis
