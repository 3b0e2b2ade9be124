"""Check the ray-encoder exercises: how many samples one output of a 1D CNN sees, how many are left.

Chapter "Ray encoders". Counts are samples along a ray, not mm."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, _scalar, checker, run_cases


def _field(kernels: list[int], strides: list[int], start: int = 1, stride_first: bool = False,
           last_stride_only: bool = False) -> int:
    """Samples one output sees; the keywords make the plausible mistakes (a field starting at 0,
    a layer's stride applied to its own taps, the jump taken as the previous stride alone)."""
    field, jump = start, 1
    for k, s in zip(kernels, strides):
        if stride_first:
            jump *= s
        field += (k - 1) * jump
        if not stride_first:
            jump = s if last_stride_only else jump * s
    return field


def _field_mistakes(kernels: list[int], strides: list[int]) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of receptive_field on these layers."""
    mistakes = (
        (_field(kernels, [1] * len(kernels)),
         "the strides were ignored: after a stride s every later layer's step (the jump) spans s "
         "times as many input samples."),
        (_field(kernels, strides, start=0),
         "one short: start the field at 1 (an output sees 1 sample before any layer), so a 3-tap "
         "kernel sees 3 samples, not 2."),
        (_field(kernels, strides, stride_first=True),
         "a layer's stride spaces the taps of the *later* layers, not its own: widen by "
         "(k - 1) * jump first, then multiply the jump by s."),
        (_field(kernels, strides, last_stride_only=True),
         "the jump is the product of *all* earlier strides, not the last one alone: after two "
         "stride-2 layers one step spans 4 input samples."),
    )
    return tuple((np.array(float(answer)), diagnosis) for answer, diagnosis in mistakes)


@checker
def check_receptive_field(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(kernels: list[int], strides: list[int]) -> int``: input samples one output sees.

    Each layer widens the field by (kernel - 1) times the product of all earlier strides.
    """
    encoder_layers = ([3, 3, 3] * 7, [1, 1, 2] * 7)

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_field_mistakes(*args))

    cases = [
        case("one 3-tap convolution", ([3], [1]), np.array(3.0), "A kernel of 3 sees 3 samples."),
        case("two 3-tap convolutions", ([3, 3], [1, 1]), np.array(5.0),
             "Stacking adds (kernel - 1) = 2 samples per layer: 3, then 5."),
        case("a stride before a convolution", ([3, 3], [2, 1]), np.array(7.0),
             "After a stride of 2, each step of the next layer spans 2 input samples: 3 + 2 * 2 = 7."),
        case("the sphere RayEncoder", encoder_layers, np.array(float(_field(*encoder_layers))),
             "Multiply the running 'jump' by every stride, and widen by (k - 1) * jump per layer."),
    ]
    # The reader gets fresh lists every call, so a list changed by one call cannot spoil the next.
    return run_cases("receptive_field", lambda k, s: np.array(float(fn(list(k), list(s)))), cases)


@checker
def check_output_length(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(n_samples: int, kernels, strides, paddings: list[int]) -> int``: positions left
    after a stack of 1D convolutions, layer l with kernels[l] taps, stride strides[l] and
    paddings[l] zeros at each end.

    Each layer maps L samples to (L + 2 p - k) // s + 1; the reference is torch's Conv1d itself.
    """
    import torch

    def torch_length(n_samples, kernels, strides, paddings):
        x = torch.zeros(1, 1, n_samples)                                # (batch, channel, L)
        for k, s, p in zip(kernels, strides, paddings):
            x = torch.nn.functional.conv1d(x, torch.ones(1, 1, k), stride=s, padding=p)
        return float(x.shape[-1])

    rng = np.random.default_rng(4)
    n_layers = 6
    kernels = rng.integers(1, 8, n_layers).tolist()
    strides = rng.integers(1, 4, n_layers).tolist()
    paddings = [int(rng.integers(0, k // 2 + 1)) for k in kernels]
    random_stack = (97, kernels, strides, paddings)
    sphere = (256, [3, 3, 3] * 7, [1, 1, 2] * 7, [1] * 21)              # RayEncoder(SPHERE_BLOCKS)
    cases = [
        Case("a 3-tap convolution, no padding", (5, [3], [1], [0]), np.array(3.0),
             "A kernel of 3 taps fits at places 0, 1 and 2 of 5 samples: L - k + 1 = 3.",
             known_wrong=((5.0, "without padding a 3-tap kernel fits at only 5 - 3 + 1 = 3 places; "
                                "the length is kept only with a padding of 1."),)),
        Case("padding 1 at each end", (5, [3], [1], [1]), np.array(5.0),
             "Padding adds p zeros at each end: L + 2p - k + 1 = 5 + 2 - 3 + 1 = 5.",
             known_wrong=((4.0, "padding adds p zeros at *each* end, 2p in all: 5 + 2 - 3 + 1 = 5."),
                          (3.0, "the padding was ignored: 1 zero at each end makes room for the "
                                "kernel's two edge positions."))),
        Case("stride 2 on an odd length", (7, [3], [2], [1]), np.array(4.0),
             "Padded to 9, a 3-tap kernel starts at 0, 2, 4 and 6: (7 + 2 - 3) // 2 + 1 = 4.",
             known_wrong=((3.0, "7 // 2 = 3 loses the last start: a stride keeps the first place and "
                                "every s-th after it, (L + 2p - k) // s + 1 = 4 (RayBlock rounds up, "
                                "ceil(S / 2))."),
                          (7.0, "the stride was ignored: a stride of 2 keeps every second place."))),
        Case("stride 2 where the kernel does not fit evenly", (8, [3], [2], [0]), np.array(3.0),
             "Without padding, 3 taps start at 0, 2 and 4; a start at 6 would need sample 8, "
             "past the last (7): (8 - 3) // 2 + 1 = 3.",
             known_wrong=((3.5, "not a whole number of positions: round (L + 2p - k) / s down before "
                                "adding 1."),
                          (4.0, "rounded up, or took L / s: a start at 6 would need sample 8, past the "
                                "end; round (L + 2p - k) / s down."))),
        Case("a stride, then a convolution", (16, [3, 3], [2, 1], [0, 0]), np.array(5.0),
             "The first layer leaves (16 - 3) // 2 + 1 = 7, the second 7 - 3 + 1 = 5.",
             known_wrong=((6.0, "that is the layers in reverse order: feed each layer's output "
                                "length to the next, first to last."),
                          (12.0, "the stride was ignored: the first layer leaves 7 positions, not 14."))),
        Case("the sphere RayEncoder", sphere, np.array(torch_length(*sphere)),
             "Each block keeps the length twice, then halves it (rounding up): 256 -> 128 -> ... -> 2.",
             known_wrong=((256.0, "the strides were ignored: every block's stride-2 convolution halves "
                                  "the ray."),)),
        Case(f"a random stack {kernels}, {strides}, {paddings} on 97 samples", random_stack,
             np.array(torch_length(*random_stack)),
             "This case is checked against torch.nn.functional.conv1d; apply "
             "(L + 2p - k) // s + 1 layer by layer."),
    ]
    # The reader gets fresh lists every call, so a list changed by one call cannot spoil the next.
    return run_cases("output_length",
                     lambda n, k, s, p: _scalar(fn(n, list(k), list(s), list(p))), cases)
