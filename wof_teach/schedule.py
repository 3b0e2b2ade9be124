"""The learning-rate schedule of the paper: linear warm-up, then cosine cycles with warm restarts.

Chapters "Spherical MAE" and "One-shot pericardium" (appendix A.2, A.3; SGDR, Loshchilov & Hutter
2017). Steps count optimiser updates. `adamw_with_schedule` and `optimise` are the loop the
one-shot fits share (train.fit for the sphere tasks, train_lumen.fit_lumen for the lumen)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import torch
from torch import Tensor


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


def adamw_with_schedule(parameters: Iterable[Tensor], *, learning_rate: float,
                        betas: tuple[float, float], weight_decay: float, warmup_steps: int,
                        t0_steps: int, t_mult: int) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.LambdaLR]:
    """AdamW at peak `learning_rate` and its schedule (`lr_factor`), stepped once per update."""
    optimiser = torch.optim.AdamW(list(parameters), lr=learning_rate, betas=betas,
                                  weight_decay=weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda s: lr_factor(s, warmup_steps, t0_steps, t_mult))
    return optimiser, schedule


def optimise(optimiser: torch.optim.Optimizer, schedule: torch.optim.lr_scheduler.LRScheduler,
             steps: int, batch_size: int, view_loss: Callable[[int, int], tuple[Tensor, float]],
             progress: Callable[[int, float], None] | None = None) -> list[float]:
    """`steps` updates of `batch_size` views each; returns the reported loss of every step.

    view_loss(step, i) gives view i's share of the step's loss to back-propagate (already divided
    by batch_size) and the share to report (a float, e.g. without a regularising term); the
    gradients of a step's views add up before its update. progress(step, loss) after each step.
    """
    losses = []
    for step in range(steps):
        optimiser.zero_grad(set_to_none=True)
        total = 0.0
        for i in range(batch_size):
            loss, reported = view_loss(step, i)
            loss.backward()
            total += reported
        optimiser.step()
        schedule.step()
        losses.append(total)
        if progress is not None:
            progress(step, total)
    return losses
