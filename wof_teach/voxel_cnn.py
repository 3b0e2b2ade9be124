"""The one-shot voxel CNN baseline: a small 3D U-Net trained on one annotated scan.

Chapters "One-shot pericardium" and "One-shot LV and myocardium" (the paper's "Baseline methods":
nnU-Net trained on the same single subject). World mm. The network sees a cube of
`crop_voxels`^3 voxels of `spacing_mm` resampled around the landmark (axes along the world's, or
turned by the view's rotation in training) and predicts one sigmoid channel per structure
(structures may overlap: the pericardium holds the LV). Predictions are resampled back onto the
scan's own grid.

nnU-Net itself is not run here: it needs a GPU for days of its default schedule, picks its patch
and spacing from a dataset fingerprint that one scan does not give, and downloads nothing we
could ship. What is kept from it: the U-Net shape (two 3x3x3 convolutions with instance norm and
leaky ReLU per level, strided convolutions down, transposed convolutions up), Dice + cross-entropy
loss, and its augmentation spirit (rotations up to 30 degrees about each axis, scaling 0.7-1.4,
contrast, brightness and noise; no mirroring, which would swap the heart's left and right).
Sized for 2 CPU cores: a 160 mm cube at 2.5 mm (64^3 voxels), widths 8-64 (351K parameters),
300 steps of 2 crops; 80^3 at 2 mm with widths 16-128 cost 9x more per step.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from wof_teach import augment, raycast
from wof_teach.schedule import lr_factor

STRUCTURES = ("pericardium", "lv_cavity", "lv_myocardium")
LANDMARK = "pericardium_center"           # the crop's centre: the sac holds the LV


@dataclass(frozen=True)
class VoxelCNNConfig:
    """How the voxel CNN trains on one scan (CPU-sized; see the module docstring for the choices)."""

    steps: int = 300
    batch_size: int = 2                      # crops per step
    learning_rate: float = 3e-3              # AdamW peak, cosine decay to 0 after a linear warm-up
    warmup_steps: int = 10
    weight_decay: float = 1e-4
    crop_voxels: int = 64                    # cube side, voxels (divisible by 2^(levels-1))
    spacing_mm: float = 2.5                  # crop voxel size: 64 x 2.5 mm = 160 mm, the sac and margin
    widths: tuple[int, ...] = (8, 16, 32, 64)     # channels per U-Net level (351K parameters)
    max_rotation_deg: float = 30.0           # per axis (nnU-Net's default)
    shift_mm: float = 10.0                   # crop centre off the landmark, per axis
    scale_range: tuple[float, float] = (0.7, 1.4)
    gain_range: tuple[float, float] = (0.75, 1.35)
    offset_hu: float = 30.0
    noise_hu: float = 15.0
    structures: tuple[str, ...] = STRUCTURES
    landmark: str = LANDMARK
    seed: int = 0

    def __post_init__(self) -> None:
        factor = 2 ** (len(self.widths) - 1)
        if self.crop_voxels % factor:
            raise ValueError(f"crop_voxels {self.crop_voxels} must be divisible by {factor} "
                             f"for {len(self.widths)} U-Net levels")
        if self.steps < 1 or self.batch_size < 1 or not self.spacing_mm > 0:
            raise ValueError(f"steps and batch_size must be at least 1 and spacing_mm positive, got "
                             f"{self.steps}, {self.batch_size}, {self.spacing_mm}")

    @property
    def views(self) -> augment.ViewRanges:
        return augment.ViewRanges(self.shift_mm, tuple(self.scale_range), rotate=False,
                                  gain_range=tuple(self.gain_range), offset_hu=self.offset_hu,
                                  noise_hu=self.noise_hu)

    def to_record(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# --- the network ---------------------------------------------------------------------------

class ConvBlock(nn.Module):
    """Two 3x3x3 convolutions, each with instance norm and leaky ReLU (the first may stride 2).

    Shapes:
        (B, C_in, D, H, W) -> (B, C_out, D / stride, H / stride, W / stride).
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv3d(in_channels, out_channels, 3, stride=stride, padding=1),
            nn.InstanceNorm3d(out_channels, affine=True), nn.LeakyReLU(0.01),
            nn.Conv3d(out_channels, out_channels, 3, padding=1),
            nn.InstanceNorm3d(out_channels, affine=True), nn.LeakyReLU(0.01))

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x)


class UNet3D(nn.Module):
    """A U-Net on voxel crops: strided convolutions down, transposed convolutions up, skips.

    Args:
        out_channels: one logit per structure.
        widths: channels per level, finest first; each level halves the crop.

    Shapes:
        (B, 1, D, D, D) normalised intensities -> (B, out_channels, D, D, D) logits.
    """

    def __init__(self, out_channels: int, widths: Sequence[int] = (8, 16, 32, 64)) -> None:
        super().__init__()
        self.down = nn.ModuleList(ConvBlock(1 if i == 0 else widths[i - 1], w, stride=1 if i == 0 else 2)
                                  for i, w in enumerate(widths))
        self.up = nn.ModuleList(nn.ConvTranspose3d(widths[i + 1], widths[i], 2, stride=2)
                                for i in range(len(widths) - 1))
        self.merge = nn.ModuleList(ConvBlock(2 * widths[i], widths[i]) for i in range(len(widths) - 1))
        self.head = nn.Conv3d(widths[0], out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)                                   # level i: (B, widths[i], D / 2^i, ...)
        x = skips.pop()
        for i in reversed(range(len(self.up))):
            x = self.merge[i](torch.cat([self.up[i](x), skips[i]], dim=1))
        return self.head(x)


# --- crops ----------------------------------------------------------------------------------

def crop_affine(center_mm: Tensor, rotation: Tensor, crop_voxels: int, spacing_mm: float) -> Tensor:
    """(4, 4) float64 voxel index -> world mm of a cube of crop_voxels^3 voxels centred on
    `center_mm` (3,), its axes the columns of `rotation` (3, 3)."""
    axes = rotation.to(torch.float64) * spacing_mm                                   # (3, 3)
    half = torch.full((3,), (crop_voxels - 1) / 2, dtype=torch.float64)
    affine = torch.eye(4, dtype=torch.float64)
    affine[:3, :3] = axes
    affine[:3, 3] = center_mm.to(torch.float64) - axes @ half                        # voxel `half` at centre
    return affine


def small_rotation(max_deg: float, generator: torch.Generator) -> Tensor:
    """(3, 3) float64: turns about x, y and z, each uniform in +-max_deg (nnU-Net's draw)."""
    angles = (torch.rand(3, generator=generator, dtype=torch.float64) * 2 - 1) * math.radians(max_deg)
    out = torch.eye(3, dtype=torch.float64)
    for axis, a in enumerate(angles.tolist()):
        i, j = [k for k in range(3) if k != axis]
        turn = torch.eye(3, dtype=torch.float64)
        turn[i, i], turn[i, j], turn[j, i], turn[j, j] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
        out = turn @ out
    return out


class VoxelScan(NamedTuple):
    """One scan ready for crops: the CT and (for training) its masks as casters."""

    image: raycast.RayCaster                   # HU
    masks: dict[str, raycast.RayCaster]        # 0/1, fill 0
    landmark_mm: Tensor                        # (3,) float64


def voxel_scan(subject: Any, config: VoxelCNNConfig, *, with_masks: bool = True) -> VoxelScan:
    """Make io.Subject `subject` ready for crops; checks its landmark (and masks when training)."""
    where = subject.path or "subject"
    if config.landmark not in subject.landmarks_mm:
        raise ValueError(f"{where}: no landmark {config.landmark!r} (has {sorted(subject.landmarks_mm) or 'none'})")
    missing = [s for s in config.structures if s not in subject.masks] if with_masks else []
    if missing:
        raise ValueError(f"{where}: no mask {', '.join(map(repr, missing))} to train the voxel CNN on")
    affine = torch.as_tensor(subject.affine, dtype=torch.float64)
    masks = {s: raycast.RayCaster(torch.as_tensor(subject.masks[s], dtype=torch.float32), affine, fill=0.0)
             for s in config.structures} if with_masks else {}
    return VoxelScan(raycast.image_caster(subject.image_hu, affine),
                     masks, torch.as_tensor(subject.landmarks_mm[config.landmark], dtype=torch.float64))


def training_crop(scan: VoxelScan, config: VoxelCNNConfig, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """One augmented crop: the image (1, D, D, D) normalised and the soft targets (M, D, D, D) in [0, 1]."""
    view = augment.draw_view(config.views, generator)
    rotation = small_rotation(config.max_rotation_deg, generator)
    affine = crop_affine(scan.landmark_mm + view.shift_mm, rotation, config.crop_voxels,
                         config.spacing_mm * view.scale)
    shape = (config.crop_voxels,) * 3
    image = augment.view_intensities(view, scan.image.sample_grid(affine, shape), generator)
    targets = torch.stack([scan.masks[s].sample_grid(affine, shape) for s in config.structures])
    return raycast.normalize_hu(image, raycast.CT_WINDOW_HU)[None], targets.clamp(0.0, 1.0)


def dice_ce_loss(logits: Tensor, target: Tensor) -> Tensor:
    """nnU-Net's loss: binary cross-entropy plus (1 - soft Dice), per channel, averaged.

    Shapes:
        logits, target (B, M, D, H, W); target in [0, 1].
    """
    ce = nn.functional.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dims = (0, 2, 3, 4)
    dice = (2 * (p * target).sum(dims) + 1.0) / (p.sum(dims) + target.sum(dims) + 1.0)   # (M,)
    return ce + (1 - dice).mean()


class VoxelFitLog(NamedTuple):
    losses: list[float]
    seconds: float


def fit_voxel_cnn(model: UNet3D, scans: Sequence[VoxelScan], config: VoxelCNNConfig,
                  progress: Callable[[int, float], None] | None = None) -> VoxelFitLog:
    """Train `model` in place on augmented crops of `scans` (one annotated scan, or a few)."""
    if not scans:
        raise ValueError("scans is empty: the voxel CNN needs at least one annotated scan")
    device = next(model.parameters()).device
    gen = torch.Generator().manual_seed(config.seed)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)

    cosine_steps = max(1, config.steps - config.warmup_steps)          # one cycle, no restart
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: lr_factor(step, config.warmup_steps, cosine_steps, 1))
    losses, start = [], time.perf_counter()
    model.train()
    for step in range(config.steps):
        crops = [training_crop(scans[(step * config.batch_size + i) % len(scans)], config, gen)
                 for i in range(config.batch_size)]
        images = torch.stack([c[0] for c in crops]).to(device)                   # (B, 1, D, D, D)
        targets = torch.stack([c[1] for c in crops]).to(device)                  # (B, M, D, D, D)
        loss = dice_ce_loss(model(images), targets)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(loss.item())
        if progress is not None:
            progress(step, losses[-1])
    return VoxelFitLog(losses, time.perf_counter() - start)


@torch.no_grad()
def predict_voxel_cnn(model: UNet3D, subject: Any, config: VoxelCNNConfig) -> dict[str, np.ndarray]:
    """Structure -> (I, J, K) bool mask on `subject`'s own grid: the crop at its landmark (world
    axes), the network's probabilities resampled trilinearly onto the scan's voxels, > 0.5.
    Voxels outside the crop are background."""
    scan = voxel_scan(subject, config, with_masks=False)
    affine = crop_affine(scan.landmark_mm, torch.eye(3, dtype=torch.float64), config.crop_voxels, config.spacing_mm)
    shape = (config.crop_voxels,) * 3
    image = raycast.normalize_hu(scan.image.sample_grid(affine, shape), raycast.CT_WINDOW_HU)
    if not torch.isfinite(image).all():
        raise ValueError(f"{subject.path or 'subject'}: the image holds NaN or inf voxels near the landmark")
    model.eval()
    device = next(model.parameters()).device
    probs = torch.sigmoid(model(image[None, None].to(device)))[0].cpu()          # (M, D, D, D)
    on_crop = raycast.RayCaster(probs, affine.expand(len(probs), 4, 4), fill=0.0)
    on_scan = on_crop.sample_grid(torch.as_tensor(subject.affine, dtype=torch.float64), subject.shape)
    return {s: (on_scan[i] > 0.5).numpy() for i, s in enumerate(config.structures)}
