"""The learning-rate schedule of the paper: linear warm-up, then cosine cycles with warm restarts.

Chapters "Spherical MAE" and "One-shot pericardium" (appendix A.2, A.3; SGDR, Loshchilov & Hutter
2017). Steps count optimiser updates."""

from __future__ import annotations

import math


def lr_factor(step: int, warmup_steps: int, t0_steps: int, t_mult: int) -> float:
    """Learning rate / peak at `step`: linear warm-up, then cosine cycles with warm restarts (SGDR).

    e.g. warmup 2, T_0 4, T_mult 2: steps 0..1 give 0.5, 1.0 (warm-up, counting the update
    being made), then 1.0, 0.85, 0.5, 0.15 (cycle of 4), then a restart into a cycle of 8.
    """
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    t, length = step - warmup_steps, t0_steps
    while t >= length:
        t, length = t - length, length * t_mult
    return 0.5 * (1.0 + math.cos(math.pi * t / length))


def cycles_steps(t0_steps: int, t_mult: int, cycles: int) -> int:
    """Steps in `cycles` warm-restart cycles, e.g. T_0 90, T_mult 2, 2 cycles: 90 + 180 = 270."""
    return sum(t0_steps * t_mult ** c for c in range(cycles))
