"""Check the aggregation exercises: each vertex's mean over its neighbours, and attention weights.

Chapter "Message passing". No positions: feats (V, C), edge_index (2, E) with row 0 source and
row 1 target, scores (E,) one attention score per edge."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies


def _neighbour_sum(x: Any, source: Any, target: Any, self_loops: bool = False) -> tuple[Any, Any]:
    """(V, C) sum of x[source] at each target and the (V,) number of edges into it (+1 each with
    `self_loops`: the vertex itself counted as a neighbour)."""
    import torch

    total = (x.clone() if self_loops else torch.zeros_like(x)).index_add_(0, target, x[source])
    count = torch.full((len(x),), float(self_loops), dtype=x.dtype).index_add_(
        0, target, torch.ones(len(target), dtype=x.dtype))
    return total, count


def _mean_mistakes(x: Any, edge_index: Any) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of mean_aggregation on these (torch) inputs."""
    source, target = edge_index
    total, count = _neighbour_sum(x, source, target)
    backwards, back_count = _neighbour_sum(x, target, source)
    looped, looped_count = _neighbour_sum(x, source, target, self_loops=True)
    mistakes = (
        (backwards / back_count.clamp(min=1)[:, None],
         "messages went from edge_index[1] to edge_index[0]: row 0 holds the sources, row 1 the "
         "targets that receive them."),
        (total, "that is the sum over the incoming edges: divide it by each vertex's number of "
                "incoming edges, counted over edge_index[1]."),
        (total / back_count.clamp(min=1)[:, None],
         "you divided by each vertex's number of outgoing edges (edge_index[0]); divide by its "
         "incoming ones, counted over edge_index[1]."),
        (looped / looped_count[:, None],
         "you counted the vertex itself as well (a self-loop); average only the sources of its "
         "incoming edges."),
        (total / count[:, None], "a vertex with no incoming edges has count 0, and 0 / 0 is NaN: "
                                 "divide by the count clamped to at least 1, count.clamp(min=1)."),
    )
    return tuple((answer.numpy(), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_mean_aggregation(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(x (V, C), edge_index (2, E)) -> (V, C)``: each target's mean over its sources.

    edge_index row 0 holds sources, row 1 targets (PyTorch Geometric's convention); a vertex
    without incoming edges gets zeros.
    """
    import torch

    def ref(x, edge_index):
        total, count = _neighbour_sum(x, *edge_index)
        return total / count.clamp(min=1)[:, None]

    path = torch.tensor([[0, 1, 1, 2], [1, 0, 2, 1]])                 # 0 - 1 - 2
    x = torch.tensor([[1.0], [10.0], [100.0]])
    directed = torch.tensor([[0, 1], [2, 2]])                        # 0 -> 2, 1 -> 2 only
    rng = torch.Generator().manual_seed(1)
    big = torch.randint(0, 20, (2, 60), generator=rng)
    xb = torch.randn(20, 3, generator=rng)

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_mean_mistakes(*args))

    cases = [
        case("a path 0 - 1 - 2", (x, path), np.array([[10.0], [50.5], [10.0]]),
             "Vertex 1 averages its two neighbours (1 + 100) / 2; the ends see only vertex 1."),
        case("edges point from row 0 to row 1", (x, directed), np.array([[0.0], [0.0], [5.5]]),
             "Messages flow from edge_index[0] (source) to edge_index[1] (target); a vertex with "
             "no incoming edge gets 0."),
        case("random graph, 3 channels", (xb, big), ref(xb, big).numpy(),
             "Use index_add_ over the targets for the sum and for the count, then divide."),
    ]
    return run_cases("mean_aggregation", on_copies(fn, ("x", "edge_index")), cases)


@checker
def check_attention_aggregation(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(x (V, C), scores (E,), edge_index (2, E)) -> (V, C)``: attention-weighted sums.

    Target p gets sum_e alpha_e x[source_e] over its incoming edges e, with alpha the softmax of
    the scores over those edges (they sum to 1 at every target); a vertex without incoming edges
    gets zeros. Scores are unbounded (GAT's are), so the answer must stay finite at +-1000. The
    reference is PyTorch Geometric's segment softmax (torch_geometric.utils.softmax).
    """
    import torch
    from torch_geometric.utils import softmax

    def reference(x, scores, edge_index):
        alpha = softmax(scores, edge_index[1], num_nodes=len(x))                   # (E,)
        return torch.zeros_like(x).index_add_(0, edge_index[1], alpha[:, None] * x[edge_index[0]])

    f64 = torch.float64
    x = torch.tensor([[2.0], [4.0], [8.0]], dtype=f64)
    edge_index = torch.tensor([[1, 2, 0], [0, 0, 2]])           # 1 -> 0, 2 -> 0, 0 -> 2
    scores = torch.tensor([0.0, math.log(3.0), 5.0], dtype=f64)   # into 0: weights 1/4 and 3/4
    huge = torch.tensor([1000.0, 1000.0 + math.log(3.0), -1000.0], dtype=f64)
    rng = torch.Generator().manual_seed(5)
    big = torch.randint(0, 12, (2, 50), generator=rng)
    xb = torch.randn(12, 4, generator=rng, dtype=f64)
    sb = 3 * torch.randn(50, generator=rng, dtype=f64)
    hand = np.array([[7.0], [0.0], [2.0]])
    every_edge = 1.0 + 3.0 + math.exp(5.0)                      # one softmax over all three edges
    cases = [
        Case("two edges into vertex 0, one into vertex 2", (x, scores, edge_index), hand,
             "Into 0: exp(0) = 1 and exp(ln 3) = 3 give weights 1/4 and 3/4, so 4/4 + 3 * 8/4 = 7; "
             "vertex 2 has one incoming edge (weight 1): 2; vertex 1 none: 0.",
             known_wrong=(
                 (np.array([[(1 * 4 + 3 * 8) / every_edge], [0.0], [2 * math.exp(5.0) / every_edge]]),
                  "you normalised over every edge of the graph; the softmax runs over the edges into "
                  "one target (edge_index[1]), so each vertex's weights sum to 1."),
                 (np.array([[12.0], [0.0], [2.0]]),
                  "you normalised over each source's outgoing edges (edge_index[0]); attention shares "
                  "one unit of weight among the messages a *target* receives (edge_index[1])."),
                 (np.array([[6.0], [0.0], [2.0]]),
                  "that is the plain mean of the neighbours: the scores were ignored."),
                 (np.array([[0.0 * 4 + math.log(3.0) * 8], [0.0], [10.0]]),
                  "you weighted by the raw scores; turn them into weights with a softmax per target "
                  "first."),
                 (np.array([[28.0], [0.0], [2 * math.exp(5.0)]]),
                  "the weights exp(score) were not normalised: divide each by the sum of exp over "
                  "the edges into the same target."))),
        Case("scores of +-1000", (x, huge, edge_index), hand,
             "A softmax does not change when a constant is subtracted from one target's scores: "
             "subtract each target's own largest score before exp. exp(1000) overflows, and a "
             "single max over all edges leaves 0 / 0 at vertex 2 (exp(-2000) = 0)."),
        Case("random graph, 4 channels", (xb, sb, big), reference(xb, sb, big).numpy(),
             "Checked against torch_geometric.utils.softmax: per target, exp(score - max), divided by "
             "its sum over the target's incoming edges; then index_add_ the weighted sources."),
    ]
    return run_cases("attention_aggregation", on_copies(fn, ("x", "scores", "edge_index")), cases)
