"""Check the pooling exercises: to a coarser level, and back with parallel transport.

Chapter "Multiresolution". No positions: `parent` indexes the coarse vertices, transport angles
are radians."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies


def _pool_mistakes(x: Any, parent: Any, n_coarse: int) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of pool_mean on these (torch) inputs."""
    import torch

    total = x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x)                    # (V_c, C)
    count = torch.bincount(parent, minlength=n_coarse).to(x.dtype)                        # (V_c,)
    mistakes = [
        (total / count[:, None], "a coarse vertex without children has count 0, and 0 / 0 is NaN: "
                                 "divide by the count clamped to at least 1, count.clamp(min=1)."),
        (total / len(x), "you divided every sum by V, the number of all fine vertices; divide each "
                         "coarse vertex's sum by its own number of children (torch.bincount)."),
    ]
    if x.shape[1] == 1:                   # with C > 1 the same slip raises a broadcasting error
        mistakes.append((total / count.clamp(min=1),
                         "the counts (V_c,) divided the sums (V_c, C) along the wrong axis, giving a "
                         "(V_c, V_c) table: divide by count[:, None], one count per row."))
    return tuple((answer.numpy(), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_pool_mean(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(x (V, C), parent (V,), n_coarse) -> (V_c, C)``: each coarse vertex's mean over
    the fine vertices whose parent it is (scalars, so no transport is needed)."""
    import torch

    def ref(x, parent, n_coarse):
        total = x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x)
        return total / torch.bincount(parent, minlength=n_coarse).clamp(min=1).to(x.dtype)[:, None]

    x = torch.tensor([[1.0], [2.0], [3.0], [4.0], [5.0]], dtype=torch.float64)
    parent = torch.tensor([0, 0, 1, 0, 1])
    rng = torch.Generator().manual_seed(3)
    xr = torch.randn(40, 3, generator=rng, dtype=torch.float64)
    pr = torch.randint(0, 7, (40,), generator=rng)
    cases = [
        Case("five vertices, two parents", (x, parent, 2), np.array([[7 / 3], [4.0]]),
             "Parent 0 has vertices 0, 1, 3: (1 + 2 + 4) / 3; parent 1 has vertices 2, 4.",
             known_wrong=_pool_mistakes(x, parent, 2)),
        Case("a coarse vertex with no children", (x, parent, 3), np.array([[7 / 3], [4.0], [0.0]]),
             "Return n_coarse rows; a vertex nobody pools into gets 0 (divide by max(count, 1)).",
             known_wrong=_pool_mistakes(x, parent, 3)),
        Case("random, 3 channels", (xr, pr, 7), ref(xr, pr, 7).numpy(),
             "Sum with index_add_ over `parent`, count with torch.bincount(parent, minlength=n_coarse).",
             known_wrong=_pool_mistakes(xr, pr, 7)),
    ]
    return run_cases("pool_mean", on_copies(fn, ("x", "parent", "n_coarse")), cases)


def _unpool_mistakes(y: Any, parent: Any, transport_rad: Any) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of unpool_vectors on these (torch) inputs."""
    from wof_teach.nn.gem_kernel import rotate_features

    gathered = y[parent]                                                                  # (V, C, 3)
    # features 0 and 1 turned: roll them into the places of the order-1 pair, turn, roll back
    first_pair = rotate_features(gathered.roll(1, dims=-1), -transport_rad).roll(-1, dims=-1)
    mistakes = (
        (gathered, "the children got their parent's numbers unturned: turn each order-1 pair into "
                   "the child's own gauge by -transport_rad."),
        (rotate_features(gathered, transport_rad),
         "you turned by +transport_rad, which carries the child's gauge into the parent's; going "
         "back turns by -transport."),
        (first_pair,
         "you turned features 0 and 1: feature 0 is the order-0 scalar (rho_0 never turns); the "
         "order-1 pair is features 1 and 2."),
        (rotate_features(gathered, -transport_rad[parent]),
         "transport_rad holds one angle per fine vertex (V,): turn child i by -transport_rad[i]; "
         "transport_rad[parent] takes other vertices' angles."),
    )
    return tuple((answer.numpy(), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_unpool_vectors(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(y (V_c, C, 3), parent (V,), transport_rad (V,)) -> (V, C, 3)``: every fine
    vertex gets its parent's order-1 features turned back into its own gauge, rho(-g_{i->c})."""
    import torch

    from wof_teach.nn.gem_kernel import rotate_features

    y = torch.tensor([[[2.0, 1.0, 0.0]]], dtype=torch.float64)         # one coarse vertex
    parent = torch.tensor([0, 0])
    turns = torch.tensor([0.0, np.pi / 2], dtype=torch.float64)
    rng = torch.Generator().manual_seed(4)
    yr = torch.randn(5, 2, 3, generator=rng, dtype=torch.float64)
    pr = torch.randint(0, 5, (30,), generator=rng)
    gr = torch.rand(30, generator=rng, dtype=torch.float64) * 6.28
    still = torch.zeros(2, dtype=torch.float64)
    cases = [
        Case("no turn: a copy", (y, parent, still), np.array([[[2.0, 1.0, 0.0]]] * 2),
             "With transport 0 every child simply gets its parent's features.",
             known_wrong=_unpool_mistakes(y, parent, still)),
        Case("a quarter turn, undone", (y, parent, turns), np.array([[[2.0, 1.0, 0.0]], [[2.0, 0.0, -1.0]]]),
             "transport_rad carries the child's gauge into the parent's; going back turns by "
             "-transport: (1, 0) turned by -90 degrees is (0, -1). rho_0 never turns.",
             known_wrong=_unpool_mistakes(y, parent, turns)),
        Case("random", (yr, pr, gr), rotate_features(yr[pr], -gr).numpy(),
             "Gather y[parent], then turn each (cos 1, sin 1) pair by -transport_rad.",
             known_wrong=_unpool_mistakes(yr, pr, gr)),
    ]
    return run_cases("unpool_vectors", on_copies(fn, ("y", "parent", "transport_rad")), cases)
