"""Check the MAE exercises: the masked loss and the nearest-visible-ray baseline.

Chapter "Spherical MAE". Rays are (R, S) samples; directions (R, 3) are unit vectors on the
sphere."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies


def _masked_mse_mistakes(prediction: Any, target: Any, hidden: Any) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of masked_mse on these (torch) inputs."""
    square = (prediction - target).square()                                  # (B, R, S)
    per_ray = square.mean(dim=2)                                             # (B, R)
    summed = ("you summed the squared errors where the loss averages them: take the mean over the "
              "hidden rays' samples, err[hidden].mean().")
    mistakes = (
        (square.mean(), "you averaged over every ray: the visible rays (hidden False), however wrong, "
                        "must not count; keep only err[hidden]."),
        (per_ray[~hidden].mean(), "you scored the visible rays: `hidden` is True where a ray was "
                                  "withheld, and only those rays count."),
        ((square * hidden[..., None]).mean(),
         "multiplying by the mask zeroes the visible rays but still divides by every ray's samples; "
         "average over the hidden rays only, err[hidden].mean()."),
        (square[hidden].sum(), summed),
        (per_ray[hidden].sum(), summed),
        (per_ray[hidden].mean().sqrt(), "that is the root of the mean squared error: leave out the "
                                        "square root."),
    )
    return tuple((np.array(float(answer)), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_masked_mse(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(prediction (B, R, S), target (B, R, S), hidden (B, R) bool) -> scalar``: the mean
    squared error over the samples of hidden rays only (wof_teach.mae.masked_mse)."""
    import torch

    from wof_teach.mae import masked_mse

    target = torch.zeros(1, 3, 2, dtype=torch.float64)
    prediction = torch.tensor([[[1.0, 1.0], [2.0, 0.0], [9.0, 9.0]]], dtype=torch.float64)
    hidden = torch.tensor([[True, True, False]])
    rng = torch.Generator().manual_seed(5)
    pr, tr = (torch.randn(2, 6, 4, generator=rng, dtype=torch.float64) for _ in range(2))
    hr = torch.rand(2, 6, generator=rng) < 0.5
    hr[:, 0] = True
    cases = [
        Case("two hidden rays, one visible", (prediction, target, hidden), np.array(1.5),
             "Ray 0 has squared errors (1, 1), ray 1 (4, 0): mean 6 / 4 = 1.5. The visible ray 2, "
             "however wrong, must not count.", known_wrong=_masked_mse_mistakes(prediction, target, hidden)),
        Case("random batch", (pr, tr, hr), np.array(float(masked_mse(pr, tr, hr))),
             "Average the squared error over samples per ray, then over the hidden rays of every "
             "sample in the batch: err[hidden].mean().", known_wrong=_masked_mse_mistakes(pr, tr, hr)),
    ]
    checked = on_copies(fn, ("prediction", "target", "hidden"))
    return run_cases("masked_mse", lambda p, t, h: np.array(float(checked(p, t, h))), cases)


def _nearest_mistakes(rays: Any, directions: Any, visible_ids: Any) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of nearest_visible on these (torch) inputs."""
    slot = (directions @ directions[visible_ids].T).argmax(dim=1)             # (R,) in 0..K-1
    mistakes = (
        (rays[slot], "argmax gives each ray's slot among the K visible rays (0..K-1), not a ray "
                     "number: look the ray up through visible_ids[slot]."),
        (rays, "every ray came back as it was, its own nearest: compare each direction with the "
               "visible directions only, directions[visible_ids], so that hidden rays are replaced."),
        (rays[visible_ids].mean(dim=0).expand_as(rays),
         "every ray got the mean of the visible rays (the 'mean ray' baseline); this one copies the "
         "single visible ray whose direction is nearest."),
    )
    return tuple((answer.numpy(), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_nearest_visible(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(rays (R, S), directions (R, 3), visible_ids (K,)) -> (R, S)``: every ray replaced
    by the visible ray whose direction is angularly nearest (a visible ray is its own nearest)."""
    import torch

    from wof_teach.pretrain import nearest_visible

    axes = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.8, 0.6, 0]], dtype=torch.float64)
    rays = torch.tensor([[1.0], [2.0], [3.0], [4.0]], dtype=torch.float64)
    rng = torch.Generator().manual_seed(6)
    # random directions, not the icosphere's: its symmetry gives exact ties in the nearest visible
    # ray, which rounding in the matrix product then breaks differently on different CPUs
    sphere = torch.nn.functional.normalize(torch.randn(162, 3, generator=rng, dtype=torch.float64), dim=1)
    rr = torch.randn(len(sphere), 5, generator=rng, dtype=torch.float64)
    vis = torch.randperm(len(sphere), generator=rng)[:9].sort().values
    x_and_y = torch.tensor([0, 1])
    cases = [
        Case("x, y, z and a ray near x", (rays, axes, x_and_y), np.array([[1.0], [2.0], [1.0], [1.0]]),
             "Ray 3 points at (0.8, 0.6, 0): closer to x (cos 0.8) than to y (cos 0.6). Ray 2 (z) is "
             "equally far from both: take the first, as argmax does.",
             known_wrong=_nearest_mistakes(rays, axes, x_and_y)),
        Case("162 random directions, 9 visible", (rr, sphere, vis),
             nearest_visible(rr[None], sphere, vis[None])[0].numpy(),
             "Nearest on the sphere = largest dot product directions @ directions[visible].T; "
             "gather the visible rays at the argmax.", known_wrong=_nearest_mistakes(rr, sphere, vis)),
    ]
    return run_cases("nearest_visible", on_copies(fn, ("rays", "directions", "visible_ids")), cases)
