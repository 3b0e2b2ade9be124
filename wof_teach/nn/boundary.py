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
PRIOR_WIDTH = 0.04      # its width by default, ray lengths (5.1 mm of a 128 mm ray)
LOCAL_WIDTH = 8         # channels of the local 1D CNN
LOCAL_KERNEL = 5
LOCAL_DILATIONS = (1, 2, 4)     # after the stride-2 input layer: it sees 61 samples (30.5 mm)


class LocalEvidence(nn.Module):
    """A small 1D CNN that scores every `stride`-th sample of a ray as the place of each boundary.

    A strided convolution, then dilated convolutions with ReLU, then a 1x1 convolution to one
    logit per boundary. Output j sits on input sample stride j + 1 (of 1..S): the kernel of
    width 5 and padding 2 is centred there. Stride 2 (the default: every other sample) for the
    sphere tasks' long rays; stride 1 scores every sample, for boundaries a few samples from
    the ray's start (a narrowed coronary lumen, 3 samples of 0.2 mm).

    Shapes:
        rays (R, S), or (R, in_channels, S) -> logits (R, B, ceil(S / stride)).
    """

    def __init__(self, n_boundaries: int, *, width: int = LOCAL_WIDTH, kernel: int = LOCAL_KERNEL,
                 dilations: tuple[int, ...] = LOCAL_DILATIONS, stride: int = 2, in_channels: int = 1) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 (every sample) or 2 (every other), got {stride!r}")
        pad = kernel // 2
        self.stride, self.channels = stride, width
        layers: list[nn.Module] = [nn.Conv1d(in_channels, width, kernel, stride=stride, padding=pad), nn.ReLU()]
        for d in dilations:
            layers += [nn.Conv1d(width, width, kernel, padding=d * pad, dilation=d), nn.ReLU()]
        layers.append(nn.Conv1d(width, n_boundaries, 1))
        self.layers = nn.Sequential(*layers)

    def forward(self, rays: Tensor) -> Tensor:
        x = rays[:, None, :] if rays.ndim == 2 else rays        # (R, in_channels, S)
        return self.layers(x)                                   # (R, B, ceil(S / stride))

    def positions(self, n_samples: int, like: Tensor) -> Tensor:
        """(ceil(S / stride),) where each logit sits along the ray, ray lengths: (stride j + 1) / S."""
        j = torch.arange(-(-n_samples // self.stride), dtype=like.dtype, device=like.device)
        return (self.stride * j + 1) / n_samples


class BoundaryTerms(NamedTuple):
    """The parts of `BoundaryHead`'s sum, for a picture of one ray (chapter "One-shot pericardium")."""

    places: Tensor       # (S2,) t_k, where each logit sits, ray lengths
    evidence: Tensor     # (R, B, S2) l_k, the local logits
    log_prior: Tensor    # (R, B, S2) -(t_k - mu)^2 / (2 sigma^2)
    weights: Tensor      # (R, B, S2) w_k, the posterior over places; sums to 1 over k


class BoundaryHead(nn.Module):
    """Each boundary's position along each ray as the expectation of a posterior over samples.

    For boundary b of ray r, with logits l_k from `LocalEvidence` (an edge seen in the ray
    itself) and a Gaussian prior from the graph network (centre mu: where the neighbouring rays
    and the whole shape put it; width sigma, fixed),

        w_k = softmax_k( l_k - (t_k - mu)^2 / (2 sigma^2) ),      p = sum_k w_k t_k,

    with t_k the samples' places along the ray (ray lengths). The graph outputs mu - PRIOR_CENTRE
    per boundary. The fit trains mu on its own as well (`prior_outputs`, FitConfig.prior_weight):
    mu is then the paper's linear read-out, a shape seen from the whole sphere, and the evidence
    only moves the boundary to an edge within a few sigma of it. Where the ray shows no edge there,
    the prior decides; where it shows one, the edge does, to a fraction of a sample.

    With `nested` the outputs are the first boundary and then the gaps between successive ones
    (the LV task's r_in and myocardial thickness), else the positions themselves.

    Measured (pericardium, one fatty training phantom, GAT + 1D encoder, level 3, appendix A.3;
    the same 6 unseen per style): the linear read-out, DSC 0.931 / HD95 9.8 mm on its training
    scan, unseen fatty 0.930 / 8.0 mm, lean 0.856 / 11.3 mm; this head with a free width and
    no loss on mu, 0.982 / 2.6 mm, unseen fatty 0.967 / 5.4 mm but lean 0.755, below the ball's
    0.804 (mu stayed 12 mm off, the evidence did all the work and on the other style picked
    another edge); this head as it is, 0.979 / 3.4 mm, fatty 0.976 / 3.1 mm, lean 0.868 / 11.1 mm.
    A narrower prior holds the other style better: the shipped pericardium checkpoint (width
    0.02, intensity draws, 10 unseen per style) reaches fatty 0.973 / 4.9 mm and lean 0.910 /
    8.9 mm, where width 0.04 gave 0.974 / 4.3 mm and 0.857 / 11.6 mm (pipeline.DEFAULTS).

    Shapes:
        rays (R, S) normalised intensities, prior (R, B) -> (R, B) ray lengths.
    """

    def __init__(self, n_boundaries: int, *, nested: bool = False, channels: int = LOCAL_WIDTH,
                 prior_width: float = PRIOR_WIDTH, stride: int = 2) -> None:
        super().__init__()
        if n_boundaries < 1:
            raise ValueError(f"n_boundaries must be at least 1, got {n_boundaries}")
        if not prior_width > 0:
            raise ValueError(f"prior_width must be positive (ray lengths), got {prior_width}")
        self.n_boundaries, self.nested, self.prior_width = n_boundaries, nested, prior_width
        self.local = LocalEvidence(n_boundaries, width=channels, stride=stride)

    @property
    def prior_channels(self) -> int:
        """Graph outputs this head reads per vertex: a centre per boundary."""
        return self.n_boundaries

    def terms(self, rays: Tensor, prior: Tensor) -> BoundaryTerms:
        """Evidence, prior and posterior over each ray's places; `forward` sums w_k t_k."""
        b = self.n_boundaries
        if rays.ndim != 2 or prior.shape != (rays.shape[0], b):
            raise ValueError(f"rays must be (R, S) and prior (R, {b}), got {tuple(rays.shape)} "
                             f"and {tuple(prior.shape)}")
        evidence = self.local(rays)                                            # (R, B, S2)
        t = self.local.positions(rays.shape[1], evidence)                      # (S2,)
        centre = PRIOR_CENTRE + prior[:, :, None]                              # (R, B, 1)
        log_prior = -0.5 * ((t - centre) / self.prior_width) ** 2              # (R, B, S2)
        return BoundaryTerms(t, evidence, log_prior, torch.softmax(evidence + log_prior, dim=-1))

    def forward(self, rays: Tensor, prior: Tensor) -> Tensor:
        terms = self.terms(rays, prior)
        return self._as_outputs((terms.weights * terms.places).sum(dim=-1))   # (R, B)

    def evidence_loss(self, rays: Tensor, target: Tensor,
                      ray_weights: Tensor | None = None) -> Tensor:
        """Cross-entropy of the local evidence alone against where each boundary truly is: a loss
        that reaches the right place however far the prior sits from it.

        The posterior's soft argmax trains the evidence only near where it already puts weight
        (the gradient at place k is w_k (t_k - p)): a boundary the prior keeps 1 mm away, such as
        a lumen narrowed by calcified plaque, is never learnt. Here the target position tau
        (clamped to the first and last place) is split linearly between its two neighbouring
        places, y, and the loss is -sum_k y_k log softmax_k(l_k), averaged over rays and
        boundaries (with `ray_weights`, summed over rays with those weights), in nats.

        Shapes:
            rays (R, S) normalised intensities, target (R, B) positions along the ray, ray
            lengths (the first boundary and the next ones, not the gaps, when nested),
            ray_weights (R,) or None -> ().
        """
        evidence = self.local(rays)                                            # (R, B, S2)
        t = self.local.positions(rays.shape[1], evidence)                      # (S2,)
        if target.shape != evidence.shape[:2]:
            raise ValueError(f"target must be (R, B) = {tuple(evidence.shape[:2])}, got {tuple(target.shape)}")
        step = t[1] - t[0]
        u = ((target.clamp(float(t[0]), float(t[-1])) - t[0]) / step)[..., None]   # (R, B, 1)
        labels = (1.0 - (torch.arange(t.numel(), dtype=t.dtype, device=t.device) - u).abs()).clamp(min=0.0)
        per_ray = -(labels * torch.log_softmax(evidence, dim=-1)).sum(dim=-1).mean(dim=1)  # (R,)
        if ray_weights is None:
            return per_ray.mean()
        if ray_weights.shape != per_ray.shape:
            raise ValueError(f"ray_weights must be (R,) = {tuple(per_ray.shape)}, got "
                             f"{tuple(ray_weights.shape)}")
        return (ray_weights.to(per_ray) * per_ray).sum()

    def prior_outputs(self, prior: Tensor) -> Tensor:
        """The prior's centres in the form of the outputs (R, B): what the graph alone predicts."""
        return self._as_outputs(PRIOR_CENTRE + prior)

    def _as_outputs(self, positions: Tensor) -> Tensor:
        """(R, B) positions along the ray -> the outputs: themselves, or first and gaps if nested."""
        if not self.nested or self.n_boundaries == 1:
            return positions
        return torch.cat([positions[:, :1], positions.diff(dim=1)], dim=1)
