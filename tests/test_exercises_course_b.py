"""Second exercises of chapters 04-06: the right answer passes, each plausible mistake gets its own
diagnosis, and a function that writes into its input is caught (chapter 06's rotate_features too)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from wof_teach import exercises
from wof_teach.exercises.gauge_equivariance import _rho
from wof_teach.nn.geometry import rotate_onto
from wof_teach.nn.gem_kernel import rotate_features

BOOK = Path(__file__).resolve().parents[1] / "book"


def _failing(result, *phrases):
    """The checker failed and its message holds every phrase (the specific diagnosis)."""
    assert not result, result
    for phrase in phrases:
        assert phrase in result.hint, f"{phrase!r} not in:\n{result.hint}"


# --- chapter 04: how many positions a stack of 1D convolutions leaves ------------------------------

def _output_length(n_samples, kernels, strides, paddings):
    for k, s, p in zip(kernels, strides, paddings):
        n_samples = (n_samples + 2 * p - k) // s + 1
    return n_samples


def test_output_length_right_answer_passes_every_case():
    result = exercises.check_output_length(_output_length)
    assert result and repr(result) == f"output_length: {result.n_cases}/{result.n_cases} cases pass"


def test_output_length_hand_case_is_the_encoders_own_halving():
    from wof_teach.nn import RayEncoder

    # 256 samples through 7 blocks of (3, 3, 3)-tap convolutions, strides (1, 1, 2), padding 1
    assert _output_length(256, [3, 3, 3] * 7, [1, 1, 2] * 7, [1] * 21) == 2
    assert RayEncoder().blocks(torch.zeros(1, 1, 256)).shape[-1] == 2


def test_output_length_catches_padding_counted_once():
    def one_end(n_samples, kernels, strides, paddings):
        for k, s, p in zip(kernels, strides, paddings):
            n_samples = (n_samples + p - k) // s + 1                  # p zeros, not 2p
        return n_samples

    _failing(exercises.check_output_length(one_end), "padding adds p zeros at *each* end")


def test_output_length_catches_ignored_padding():
    result = exercises.check_output_length(lambda n, k, s, p: _output_length(n, k, s, [0] * len(p)))
    _failing(result, "the padding was ignored")


def test_output_length_catches_no_rounding_down():
    def no_floor(n_samples, kernels, strides, paddings):
        for k, s, p in zip(kernels, strides, paddings):
            n_samples = (n_samples + 2 * p - k) / s + 1
        return n_samples

    _failing(exercises.check_output_length(no_floor), "not a whole number of positions")


def test_output_length_catches_halving_the_length():
    def halve(n_samples, kernels, strides, paddings):
        for s in strides:
            n_samples //= s
        return n_samples

    _failing(exercises.check_output_length(halve), "7 // 2 = 3 loses the last start",
             "rounded up, or took L / s")


def test_output_length_catches_ignored_strides():
    result = exercises.check_output_length(lambda n, k, s, p: _output_length(n, k, [1] * len(s), p))
    _failing(result, "the stride was ignored", "the strides were ignored")


def test_output_length_catches_layers_in_reverse_order():
    result = exercises.check_output_length(
        lambda n, k, s, p: _output_length(n, k[::-1], s[::-1], p[::-1]))
    _failing(result, "the layers in reverse order")


def test_output_length_catches_a_missing_return():
    _failing(exercises.check_output_length(lambda n, k, s, p: None), "returned None")


# --- chapter 05: attention-weighted aggregation ----------------------------------------------------

def _attention(x, scores, edge_index):
    source, target = edge_index
    top = scores.new_full((len(x),), -math.inf).scatter_reduce(0, target, scores, "amax")   # (V,)
    w = torch.exp(scores - top[target])                                                       # (E,)
    total = torch.zeros(len(x), dtype=x.dtype).index_add_(0, target, w)                       # (V,)
    return torch.zeros_like(x).index_add_(0, target, (w / total[target])[:, None] * x[source])


def _weighted(x, weights, edge_index):
    source, target = edge_index
    return torch.zeros_like(x).index_add_(0, target, weights[:, None] * x[source])


def test_attention_right_answer_passes_every_case():
    assert exercises.check_attention_aggregation(_attention)


def test_attention_hand_case():
    # into vertex 0: exp(0) : exp(ln 3) = 1 : 3 of x = 4 and 8 -> 7; vertex 2 has one edge from 0
    x = torch.tensor([[2.0], [4.0], [8.0]], dtype=torch.float64)
    out = _attention(x, torch.tensor([0.0, math.log(3.0), 5.0], dtype=torch.float64),
                     torch.tensor([[1, 2, 0], [0, 0, 2]]))
    np.testing.assert_allclose(out.numpy(), [[7.0], [0.0], [2.0]], atol=1e-12)


def test_attention_catches_a_softmax_over_every_edge():
    result = exercises.check_attention_aggregation(
        lambda x, s, e: _weighted(x, torch.softmax(s, dim=0), e))
    _failing(result, "you normalised over every edge of the graph")


def test_attention_catches_a_softmax_over_each_sources_edges():
    def by_source(x, scores, edge_index):
        source = edge_index[0]
        top = scores.new_full((len(x),), -math.inf).scatter_reduce(0, source, scores, "amax")
        w = torch.exp(scores - top[source])
        return _weighted(x, w / torch.zeros(len(x), dtype=x.dtype).index_add_(0, source, w)[source],
                         edge_index)

    _failing(exercises.check_attention_aggregation(by_source),
             "you normalised over each source's outgoing edges")


def test_attention_catches_raw_scores_as_weights():
    _failing(exercises.check_attention_aggregation(_weighted), "you weighted by the raw scores")


def test_attention_catches_ignored_scores():
    result = exercises.check_attention_aggregation(lambda x, s, e: _attention(x, torch.zeros_like(s), e))
    _failing(result, "the plain mean of the neighbours")


def test_attention_catches_unnormalised_exp():
    result = exercises.check_attention_aggregation(lambda x, s, e: _weighted(x, torch.exp(s), e))
    _failing(result, "were not normalised")


def test_attention_catches_overflow_without_subtracting_each_targets_max():
    def global_max(x, scores, edge_index):
        w = torch.exp(scores - scores.max())                                 # one max for all edges
        total = torch.zeros(len(x), dtype=x.dtype).index_add_(0, edge_index[1], w)
        return _weighted(x, w / total[edge_index[1]], edge_index)

    result = exercises.check_attention_aggregation(global_max)
    assert result.n_passed == result.n_cases - 1
    _failing(result, "case 'scores of +-1000': the answer contains NaN or inf",
             "subtract each target's own largest score")


def test_attention_catches_subtracting_the_max_in_place():
    def in_place(x, scores, edge_index):
        scores -= scores.max()                                  # changes the caller's scores
        return _attention(x, scores, edge_index)

    result = exercises.check_attention_aggregation(in_place)
    assert result.n_passed == 0
    _failing(result, "raised ChangedInPlace: your function changed its input `scores` in place")


def test_mean_aggregation_now_catches_writing_into_x():
    def in_place(x, edge_index):
        source, target = edge_index
        n = torch.zeros(len(x), dtype=x.dtype).index_add_(0, target, torch.ones_like(target, dtype=x.dtype))
        total = torch.zeros_like(x).index_add_(0, target, x[source])
        x[:] = total / n.clamp(min=1)[:, None]
        return x

    _failing(exercises.check_mean_aggregation(in_place), "changed its input `x` in place")


# --- chapter 06: the transport angle between two tangent frames ------------------------------------

def _transport(normal_q, gauge_x_q, normal_p, gauge_x_p):
    moved = rotate_onto(gauge_x_q, normal_q, normal_p)                      # (E, 3) in p's plane
    gauge_y_p = torch.linalg.cross(normal_p, gauge_x_p, dim=1)             # (E, 3)
    return torch.atan2((moved * gauge_y_p).sum(1), (moved * gauge_x_p).sum(1))


def test_transport_right_answer_passes_every_case():
    assert exercises.check_transport_angle(_transport)


def test_transport_catches_reading_the_axis_without_carrying_it_over():
    def projected(normal_q, gauge_x_q, normal_p, gauge_x_p):
        gauge_y_p = torch.linalg.cross(normal_p, gauge_x_p, dim=1)
        return torch.atan2((gauge_x_q * gauge_y_p).sum(1), (gauge_x_q * gauge_x_p).sum(1))

    _failing(exercises.check_transport_angle(projected), "without carrying it over",
             "Rodrigues' formula")


def test_transport_catches_the_reverse_direction():
    def p_to_q(normal_q, gauge_x_q, normal_p, gauge_x_p):
        return _transport(normal_p, gauge_x_p, normal_q, gauge_x_q)

    _failing(exercises.check_transport_angle(p_to_q), "the angle has the wrong sign",
             "g_{p->q} = -g_{q->p}")


def test_transport_catches_an_arccos():
    def unsigned(normal_q, gauge_x_q, normal_p, gauge_x_p):
        moved = rotate_onto(gauge_x_q, normal_q, normal_p)
        return torch.arccos((moved * gauge_x_p).sum(1).clamp(-1, 1))

    result = exercises.check_transport_angle(unsigned)
    _failing(result, "case 'a 60-degree fold, q's x-axis at -120 degrees': the angle has the wrong "
                     "sign", "arccos")


def test_transport_catches_degrees():
    result = exercises.check_transport_angle(lambda *frames: torch.rad2deg(_transport(*frames)))
    _failing(result, "that is the angle in degrees; return radians")


def test_transport_catches_the_range_zero_to_two_pi():
    result = exercises.check_transport_angle(lambda *frames: _transport(*frames) % (2 * math.pi))
    _failing(result, "return the angle in (-pi, pi]")


def test_transport_catches_overwriting_an_axis_in_place():
    def in_place(normal_q, gauge_x_q, normal_p, gauge_x_p):
        gauge_x_q.copy_(rotate_onto(gauge_x_q, normal_q, normal_p))      # the caller's axis is lost
        gauge_y_p = torch.linalg.cross(normal_p, gauge_x_p, dim=1)
        return torch.atan2((gauge_x_q * gauge_y_p).sum(1), (gauge_x_q * gauge_x_p).sum(1))

    result = exercises.check_transport_angle(in_place)
    assert result.n_passed == 1                     # only in one plane is the carried axis unchanged
    _failing(result, "raised ChangedInPlace: your function changed its input `gauge_x_q` in place")


# --- chapter 06: rotate_features, with the checker's own reference and inputs left alone ---------

def test_rho_reference_agrees_with_the_library():
    feats = torch.randn(7, 2, 7, dtype=torch.float64)
    angle = 6.28 * torch.rand(7, dtype=torch.float64)
    np.testing.assert_allclose(_rho(feats.numpy(), angle.numpy()), rotate_features(feats, angle).numpy(),
                               atol=1e-12)


def test_rotate_features_right_answer_passes_every_case():
    result = exercises.check_rotate_features(rotate_features)
    assert result and result.n_cases == 4


def test_rotate_features_catches_writing_into_feats():
    def in_place(feats, angle_rad):
        feats[:] = rotate_features(feats, angle_rad)           # right values, caller's feats lost
        return feats

    result = exercises.check_rotate_features(in_place)
    assert result.n_passed == 0
    _failing(result, "raised ChangedInPlace: your function changed its input `feats` in place")


def test_rotate_features_catches_turning_the_wrong_way():
    result = exercises.check_rotate_features(lambda f, a: rotate_features(f, -a))
    _failing(result, "the pair turned the wrong way")


def test_rotate_features_catches_rho0_taken_into_a_pair():
    def shifted(feats, angle_rad):
        padded = torch.cat([feats, feats[..., :1] * 0], dim=-1)                  # (N, C, 2M+2)
        c, s = torch.cos(angle_rad)[:, None, None], torch.sin(angle_rad)[:, None, None]
        a, b = padded[..., 0::2], padded[..., 1::2]
        out = torch.stack([a * c - b * s, a * s + b * c], dim=-1).flatten(-2)
        return out[..., :feats.shape[-1]]

    _failing(exercises.check_rotate_features(shifted), "component 0 is rho_0, a scalar")


def test_rotate_features_catches_one_speed_for_every_order():
    def one_speed(feats, angle_rad):
        out = feats.clone()
        c, s = torch.cos(angle_rad)[:, None], torch.sin(angle_rad)[:, None]
        for n in range(1, (feats.shape[-1] - 1) // 2 + 1):
            a, b = feats[..., 2 * n - 1], feats[..., 2 * n]
            out[..., 2 * n - 1], out[..., 2 * n] = a * c - b * s, a * s + b * c
        return out

    _failing(exercises.check_rotate_features(one_speed), "the order-2 pair turned by 1 * angle",
             "twice as fast")


def test_rotate_features_catches_one_angle_for_every_row():
    result = exercises.check_rotate_features(lambda f, a: rotate_features(f, a[:1].expand(len(a))))
    _failing(result, "both rows turned by the first angle")


def test_chapter_06_no_longer_imports_the_answer():
    notebook = json.loads((BOOK / "06_gauge_equivariance.ipynb").read_text())
    code = ["".join(c["source"]) for c in notebook["cells"] if c["cell_type"] == "code"]
    assert not any("import" in cell and "rotate_features" in cell for cell in code)
