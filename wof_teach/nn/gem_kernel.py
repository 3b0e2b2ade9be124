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


def slot_matrices(theta_rad: Tensor, transport_rad: Tensor, in_order: int,
                  out_order: int) -> Tensor:
    """The slot values of each unit input component: v_s = R(f theta +- m g) C z_m, edge by edge.

    Slot s reads z_m = (x[cos m], sign * x[sin m]) of its input order m (z_0 = (x_0, 0); sign -1
    where C = P) and turns it by the angle f theta + m g (- m g where conjugated: P R(m g) =
    R(-m g) P, so transport turns a conjugated slot the other way). A unit input on z_m's first
    entry gives the slot (cos, sin) of that angle, one on its second entry sign * (-sin, cos); so
    the slots of any input x_q are sum_m x_q[m] * row[m] (transport included).

    Args:
        theta_rad, transport_rad: (E,) log-map angle and transport of each edge.
        in_order, out_order: M_in, M_out.

    Returns:
        (E, 2 M_in + 1, S, 2) in theta_rad's dtype: entry [e, m, s, i] = v_s[i] for unit x[m].
    """
    tables = {k: v.to(theta_rad) if v.is_floating_point() else v.to(theta_rad.device)
              for k, v in _slot_tables(in_order, out_order).items()}
    n_edges, n_in, n_slots = theta_rad.shape[0], n_components(in_order), tables["freq"].shape[0]
    turn = theta_rad[:, None] * tables["freq"] + transport_rad[:, None] * tables["transport"]  # (E, S)
    c, s, sign = turn.cos(), turn.sin(), tables["sign_b"]
    slot = torch.arange(n_slots, device=theta_rad.device)
    out = theta_rad.new_zeros(n_edges, n_in + 1, n_slots, 2)  # row n_in: z_0's missing entry
    out[:, tables["col_a"], slot, 0], out[:, tables["col_a"], slot, 1] = c, s
    out[:, tables["col_b"], slot, 0], out[:, tables["col_b"], slot, 1] = -sign * s, sign * c
    return out[:, :n_in]                                                  # (E, m, S, 2)


def slot_groups(in_order: int, out_order: int) -> list[Tensor]:
    """Per input order m = 0..M_in: (S_m,) int64 the slots that read z_m, in slot order.

    e.g. M_in = M_out = 1: slots (m, n) = (0, 0), (1, 0), (0, 1), (1, 1), (1, 1)* -> [0, 2], [1, 3, 4].
    """
    orders = torch.tensor([m for m, _, _, _ in _slots(in_order, out_order)])
    return [(orders == m).nonzero()[:, 0] for m in range(in_order + 1)]


def slot_turns(theta_rad: Tensor, transport_rad: Tensor, in_order: int,
               out_order: int) -> list[tuple[Tensor, Tensor]]:
    """`slot_matrices` grouped by input order and without its zeros: what GEMConv.forward uses.

    A slot of input order m > 0 turns the pair z = (x[cos m], sign * x[sin m]) by its angle
    f theta + m g (- m g where conjugated), so the pair (x[cos m], x[sin m]) goes through
    [[c, -sign s], [s, sign c]] (sign -1 where C = P); a slot of order 0 takes x_0 to (c, s) x_0.

    Args:
        theta_rad, transport_rad: (...) log-map angle and transport of some edges (any shape,
            e.g. (D, V) for each vertex's in-edges).
        in_order, out_order: M_in, M_out.

    Returns:
        per m = 0..M_in (slots as in `slot_groups`): the slot angle (S_m, ...) in radians and the
        sign (S_m, 1, ..., 1), +1 or -1, in theta_rad's dtype.
    """
    tables = {k: v.to(theta_rad) if v.is_floating_point() else v.to(theta_rad.device)
              for k, v in _slot_tables(in_order, out_order).items()}
    groups = []
    for slots in slot_groups(in_order, out_order):
        per_slot = {k: tables[k][slots.to(theta_rad.device)].view(-1, *[1] * theta_rad.ndim)
                    for k in ("freq", "transport", "sign_b")}                      # (S_m, 1, ...)
        turn = per_slot["freq"] * theta_rad + per_slot["transport"] * transport_rad  # (S_m, ...)
        groups.append((turn, per_slot["sign_b"]))
    return groups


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
