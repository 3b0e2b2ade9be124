"""Read where a surface crosses each ray: per-sample evidence, a prior from the graph, a soft argmax.

Chapter "One-shot pericardium". Rays are (R, S) normalised intensities (raycast.normalize_hu),
sample k = 1..S at k / S of the ray's length; positions come out in units of the ray length,
like every sphere model's output (model.SphereModel).

Not in the paper, whose read-out is a linear layer on each vertex's graph feature: that feature
comes from the 1D encoder's average over the whole ray, so the network has to recover where
along the ray an edge sat from a pooled vector, and on one training scan it did not (pericardium,
fold 0: mean ray error 2.4 mm on the training scan itself, DSC 0.93; see `BoundaryHead`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

PRIOR_CENTRE = 0.4      # the prior's centre before training, ray lengths (51 mm of a 128 mm ray)
PRIOR_WIDTH = 0.1       # its width before training, ray lengths (12.8 mm)
LOG_WIDTH_RANGE = (-4.0, 3.0)   # the width stays within PRIOR_WIDTH * exp(range): 0.23 to 257 mm
LOCAL_WIDTH = 8         # channels of the local 1D CNN
LOCAL_KERNEL = 5
LOCAL_DILATIONS = (1, 2, 4)     # after the stride-2 input layer: it sees 61 samples (30.5 mm)


class LocalEvidence(nn.Module):
    """A small 1D CNN that scores every other sample of a ray as the place of each boundary.

    A stride-2 convolution, then dilated convolutions with ReLU, then a 1x1 convolution to one
    logit per boundary. Output j sits on input sample 2j + 1 (of 1..S): the stride-2 kernel of
    width 5 and padding 2 is centred there.

    Shapes:
        rays (R, S) -> logits (R, B, ceil(S / 2)).
    """

    def __init__(self, n_boundaries: int, *, width: int = LOCAL_WIDTH, kernel: int = LOCAL_KERNEL,
                 dilations: tuple[int, ...] = LOCAL_DILATIONS) -> None:
        super().__init__()
        pad = kernel // 2
        layers: list[nn.Module] = [nn.Conv1d(1, width, kernel, stride=2, padding=pad), nn.ReLU()]
        for d in dilations:
            layers += [nn.Conv1d(width, width, kernel, padding=d * pad, dilation=d), nn.ReLU()]
        layers.append(nn.Conv1d(width, n_boundaries, 1))
        self.layers = nn.Sequential(*layers)

    def forward(self, rays: Tensor) -> Tensor:
        return self.layers(rays[:, None, :])                    # (R, B, ceil(S / 2))

    def positions(self, n_samples: int, like: Tensor) -> Tensor:
        """(ceil(S / 2),) where each logit sits along the ray, ray lengths: (2j + 1) / S."""
        j = torch.arange((n_samples + 1) // 2, dtype=like.dtype, device=like.device)
        return (2 * j + 1) / n_samples


class BoundaryTerms(NamedTuple):
    """The parts of `BoundaryHead`'s sum, for a picture of one ray (chapter "One-shot pericardium")."""

    places: Tensor       # (S2,) t_k, where each logit sits, ray lengths
    evidence: Tensor     # (R, B, S2) l_k, the local logits
    log_prior: Tensor    # (R, B, S2) -(t_k - mu)^2 / (2 sigma^2)
    weights: Tensor      # (R, B, S2) w_k, the posterior over places; sums to 1 over k


class BoundaryHead(nn.Module):
    """Each boundary's position along each ray as the expectation of a posterior over samples.

    For boundary b of ray r, with logits l_k from `LocalEvidence` (an edge seen in the ray
    itself) and a Gaussian prior from the graph network (centre mu, width sigma: where the
    neighbouring rays and the whole shape put it),

        w_k = softmax_k( l_k - (t_k - mu)^2 / (2 sigma^2) ),      p = sum_k w_k t_k,

    with t_k the samples' places along the ray (ray lengths). The graph outputs, per boundary,
    mu - PRIOR_CENTRE and log(sigma / PRIOR_WIDTH). Where the ray shows no edge the prior
    decides; where it shows one near the prior, the edge does, to a fraction of a sample.

    With `nested` the outputs are the first boundary and then the gaps between successive ones
    (the LV task's r_in and myocardial thickness), else the positions themselves.

    Measured (pericardium, one training phantom, 6 unseen, GAT + 1D encoder, level 3, appendix
    A.3): the linear read-out gives a mean ray error of 2.37 mm on the training scan and DSC 0.931
    / HD95 9.8 mm, unseen 0.930 / 8.0 mm; this head 0.72 mm, 0.982 / 2.6 mm, unseen 0.967 / 5.4 mm
    (0.974 / 2.8 mm after surfaces.ring_median_filter). But the prior stays uninformative (its
    centre 12 mm off, its width where it started) and the evidence does all the work, so on the
    lean phantom style, whose boundary looks different, the same fit gave DSC 0.76, below the
    ball's 0.80 (the linear read-out 0.85-0.88): not the default until that is solved.

    Shapes:
        rays (R, S) normalised intensities, prior (R, 2B) -> (R, B) ray lengths.
    """

    def __init__(self, n_boundaries: int, *, nested: bool = False, width: int = LOCAL_WIDTH) -> None:
        super().__init__()
        if n_boundaries < 1:
            raise ValueError(f"n_boundaries must be at least 1, got {n_boundaries}")
        self.n_boundaries, self.nested = n_boundaries, nested
        self.local = LocalEvidence(n_boundaries, width=width)

    @property
    def prior_channels(self) -> int:
        """Graph outputs this head reads per vertex: a centre and a log-width per boundary."""
        return 2 * self.n_boundaries

    def terms(self, rays: Tensor, prior: Tensor) -> BoundaryTerms:
        """Evidence, prior and posterior over each ray's places; `forward` sums w_k t_k."""
        b = self.n_boundaries
        if rays.ndim != 2 or prior.shape != (rays.shape[0], 2 * b):
            raise ValueError(f"rays must be (R, S) and prior (R, {2 * b}), got {tuple(rays.shape)} "
                             f"and {tuple(prior.shape)}")
        evidence = self.local(rays)                                            # (R, B, S2)
        t = self.local.positions(rays.shape[1], evidence)                      # (S2,)
        centre = PRIOR_CENTRE + prior[:, :b, None]                             # (R, B, 1)
        width = PRIOR_WIDTH * torch.exp(prior[:, b:, None].clamp(*LOG_WIDTH_RANGE))   # (R, B, 1)
        log_prior = -0.5 * ((t - centre) / width) ** 2                         # (R, B, S2)
        return BoundaryTerms(t, evidence, log_prior, torch.softmax(evidence + log_prior, dim=-1))

    def forward(self, rays: Tensor, prior: Tensor) -> Tensor:
        terms = self.terms(rays, prior)
        positions = (terms.weights * terms.places).sum(dim=-1)                 # (R, B)
        if not self.nested or self.n_boundaries == 1:
            return positions
        return torch.cat([positions[:, :1], positions.diff(dim=1)], dim=1)    # (R, B) first, gaps
