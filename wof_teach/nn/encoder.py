"""Encode the intensities along each ray as a feature vector with a small 1D ResNet.

Chapter "Ray encoders". Input rays are (R, S) normalised intensities (raycast.normalize_hu),
samples ordered outward from the ray origin; the output is one (R, C) embedding per ray.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from wof_teach.nn.boundary import LocalEvidence

SPHERE_BLOCKS = (8, 8, 16, 16, 32, 32, 64)      # appendix A.1: 256 samples at 0.5 mm; 56,168 parameters
TUBE_BLOCKS = (8, 8, 16)                         # appendix A.1: 32 samples at 0.2 mm; 3,160 parameters
KERNEL = 3


class RayBlock(nn.Module):
    """Two convolutions, then a stride-2 convolution; the block input, downsampled, is added.

    Shapes:
        input (R, C_in, S) -> output (R, C_out, ceil(S / 2)).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        pad = KERNEL // 2
        self.conv1 = nn.Conv1d(in_channels, out_channels, KERNEL, padding=pad)
        self.conv2 = nn.Conv1d(out_channels, out_channels, KERNEL, padding=pad)
        self.down = nn.Conv1d(out_channels, out_channels, KERNEL, stride=2, padding=pad)
        self.pool = nn.AvgPool1d(2, ceil_mode=True)
        # channels change: a 1x1 convolution matches them on the skip path
        self.skip = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        y = torch.relu(self.conv1(x))
        y = torch.relu(self.conv2(y))
        y = self.down(y)                                   # (R, C_out, ceil(S / 2))
        return torch.relu(y + self.skip(self.pool(x)))


def soft_argmax_places(logits: Tensor) -> Tensor:
    """Each row's expected place under softmax(logits) along the last axis, in ray lengths: sample
    k = 1..S sits at k / S (the convention of `RayEncoder`'s position channel).

    Shapes:
        logits (..., S) -> places (...), each in [1 / S, 1].
    """
    n = logits.shape[-1]
    t = torch.arange(1, n + 1, dtype=logits.dtype, device=logits.device) / n
    return (torch.softmax(logits, dim=-1) * t).sum(dim=-1)


class EdgePlaces(nn.Module):
    """Where along each ray learnt patterns sit: a small 1D CNN (`LocalEvidence` on every sample)
    scores every sample for each of `n_places` patterns, and a soft argmax turns each score
    profile into one place, ray lengths.

    Not in the paper. `RayEncoder` ends in an average over the ray, which keeps what a ray holds
    but not where: a narrowed lumen and a healthy one differ only in where the intensity falls.
    A soft argmax keeps where and moves with the pattern (the CNN is convolutional: shifting a
    ray's contents m samples inward shifts the scores m samples, see `soft_argmax_places`).

    Shapes:
        rays (R, C_in, S) -> places (R, n_places).
    """

    def __init__(self, in_channels: int, n_places: int, *, width: int = 8, kernel: int = 5,
                 dilations: tuple[int, ...] = (1, 2)) -> None:
        super().__init__()
        if n_places < 1:
            raise ValueError(f"n_places must be at least 1, got {n_places}")
        self.scores = LocalEvidence(n_places, width=width, kernel=kernel, dilations=dilations, stride=1,
                                    in_channels=in_channels)

    def forward(self, x: Tensor) -> Tensor:
        return soft_argmax_places(self.scores(x))                 # (R, n_places)


class RayEncoder(nn.Module):
    """1D ResNet over each ray, then an average over what is left of the ray: one vector per ray.

    Size: SPHERE_BLOCKS give 56,168 parameters, TUBE_BLOCKS 3,160; the paper reports 55K / 3K
    (appendix A.1) and 55.2K / 3.11K (table B). Appendix A.1 fixes the blocks and their shape
    (two convolutions, a stride-2 convolution, the downsampled input added); kernel 3, biases and
    a 1x1 convolution on the skip where channels change are our choices. No variant of those
    (biases dropped on any of the four convolutions, kernel 1 or 3 or none on the skip, kernel
    1-3 on the stride-2 convolution) gives both 55.2K and 3.11K, so the 1.7 % is left as it is;
    the multiply-accumulates agree with table B to 4 % (1.47G against 1.53G at icosphere 4).

    Args:
        blocks: output channels of each RayBlock; each halves the ray length.
            SPHERE_BLOCKS (256 samples -> 2) or TUBE_BLOCKS (32 samples -> 4).
        position: add a second input channel holding each sample's place along the ray,
            k / S for sample k (not in the paper). Convolutions and the final average are blind to
            where along the ray a pattern sits, and a radius is exactly that; without the
            channel the network can only read it off the zero padding at the ray's ends.
        places: add this many `EdgePlaces` outputs to the embedding (not in the paper; 0: none).

    Shapes:
        rays (R, S) -> embeddings (R, blocks[-1] + places).
    """

    def __init__(self, blocks: tuple[int, ...] = SPHERE_BLOCKS, *, position: bool = False,
                 places: int = 0) -> None:
        super().__init__()
        if not blocks:
            raise ValueError("blocks must name at least one block's channels")
        self.position = position
        channels = (2 if position else 1, *blocks)
        self.blocks = nn.Sequential(*(RayBlock(a, b) for a, b in zip(channels[:-1], channels[1:])))
        self.places = EdgePlaces(channels[0], places) if places else None
        self.out_channels = blocks[-1] + places

    def forward(self, rays: Tensor) -> Tensor:
        if rays.ndim != 2:
            raise ValueError(f"rays must be (R, S), got shape {tuple(rays.shape)}")
        x = rays[:, None, :]                               # (R, 1, S)
        if self.position:
            place = torch.arange(1, rays.shape[1] + 1, dtype=rays.dtype, device=rays.device) / rays.shape[1]
            x = torch.cat([x, place.expand(len(rays), 1, -1)], dim=1)   # (R, 2, S)
        y = self.blocks(x).mean(dim=2)                     # (R, C): over S / 2^n_blocks
        if self.places is None:
            return y
        return torch.cat([y, self.places(x)], dim=1)       # (R, C + places)

    def receptive_field(self) -> int:
        """How many input samples one output position depends on (samples): 7 after one block,
        2 * previous + 5 after each further one (763 for SPHERE_BLOCKS)."""
        field, jump = 1, 1
        for _ in self.blocks:
            for stride in (1, 1, 2):                       # conv1, conv2, down (kernel 3 each)
                field += (KERNEL - 1) * jump
                jump *= stride
        return field
