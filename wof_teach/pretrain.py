"""Pretrain a spherical MAE on augmented icosphere rays cast from many scans' pericardium landmarks.

Chapter "Spherical MAE" (appendix A.2). World mm. Every training sample is one view: a subject,
a seed moved off its landmark, a uniformly random rotation and a scale; the view's rays are cast
on the fly from volumes held in memory. Runs data-parallel under torchrun (torch.distributed).

Rays go along the template directions turned by the view's rotation, but each token's position
stays its template direction: the rotation turns the image under a fixed sphere, exactly as
train.fit_sphere feeds rays to mae.FrozenMAEEncoder (template order, fixed positions).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor
from tqdm.auto import tqdm

from wof_teach import augment, io, mae, raycast
from wof_teach.augment import random_rotation
from wof_teach.checkpoint import save_checkpoint
from wof_teach.schedule import lr_factor
from wof_teach.priors import icosphere, icosphere_counts
from wof_teach.raycast import CT_WINDOW_HU

LANDMARK = "pericardium_center"
MAX_LEVEL = 6                                # 40962 rays: beyond that attention over all rays is hopeless


@dataclass(frozen=True)
class PretrainConfig:
    """How pretraining runs (appendix A.2). Steps count optimiser updates of one global batch."""

    steps: int
    batch_size: int                          # global batch, split evenly over the ranks
    learning_rate: float                     # peak learning rate after warm-up
    warmup_steps: int                        # linear warm-up from 0
    t0_steps: int                            # first cosine cycle, steps (paper: 40 epochs)
    t_mult: int = 2                          # each cycle this many times longer than the last
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    mask_ratio: float = 0.95                 # paper 0.95; the authors' released configs use 0.98
    level: int = 4                           # icosphere level: 2562 rays
    n_samples: int = raycast.SPHERE_SAMPLES  # 256 samples ...
    step_mm: float = raycast.SPHERE_STEP_MM  # ... 0.5 mm apart: 128 mm from the seed
    shift_mm: float = 40.0                   # seed offset per axis, uniform in +-shift_mm
    scale_range: tuple[float, float] = (0.7, 1.4)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "t0_steps", "t_mult", "n_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        mae.n_visible(1, self.mask_ratio)                      # raises for a ratio outside (0, 1)
        if not 0 <= self.level <= MAX_LEVEL:
            raise ValueError(f"level must be an icosphere level 0..{MAX_LEVEL}, got {self.level}")
        if not (self.learning_rate > 0 and self.step_mm > 0 and self.warmup_steps >= 0 and self.shift_mm >= 0):
            raise ValueError("learning_rate and step_mm must be positive, warmup_steps and shift_mm "
                             f"at least 0; got {self.learning_rate}, {self.step_mm}, {self.warmup_steps}, "
                             f"{self.shift_mm}")
        if not 0 < self.scale_range[0] <= self.scale_range[1]:
            raise ValueError(f"scale_range must be (low, high) with 0 < low <= high, got {self.scale_range}")


# Teach: timed with tools/make_mae_checkpoint.py on two shared CPU cores. Level 3 (642 rays): a
# level-4 step cost 7x more. Warm-up, then two of the paper's doubling cycles (1000 + 2000 steps);
# the paper's seven need 127 T_0. Masked-ray loss stalls near the mean ray for ~1000 steps, then
# drops once the decoder's attention finds the nearby visible rays.
TEACH = PretrainConfig(steps=3000, batch_size=8, learning_rate=1e-3, warmup_steps=20, t0_steps=2980,
                       t_mult=2, level=3)
PAPER_EPOCHS = dict(warmup=40, t0=40, t_mult=2, cycles=7)   # appendix A.2, in epochs
PAPER_BATCH, PAPER_LR = 16, 1.5e-4


def paper_config(n_subjects: int, **changes: Any) -> PretrainConfig:
    """Appendix A.2's schedule with one epoch = one view of every subject: warm-up 40, then 7 cycles.

    e.g. 200 subjects, batch 16: 13 steps an epoch, warm-up 520 steps, cycles 520, 1040, .. 33280.
    """
    per_epoch = math.ceil(n_subjects / PAPER_BATCH)
    cycles = sum(PAPER_EPOCHS["t_mult"] ** c for c in range(PAPER_EPOCHS["cycles"]))   # 127 * T_0
    config = PretrainConfig(steps=(PAPER_EPOCHS["warmup"] + PAPER_EPOCHS["t0"] * cycles) * per_epoch,
                            batch_size=PAPER_BATCH, learning_rate=PAPER_LR,
                            warmup_steps=PAPER_EPOCHS["warmup"] * per_epoch,
                            t0_steps=PAPER_EPOCHS["t0"] * per_epoch, t_mult=PAPER_EPOCHS["t_mult"])
    return replace(config, **changes)


def preset(name: str, n_subjects: int, **changes: Any) -> PretrainConfig:
    """The pretraining settings that go with MAE config `name`: TEACH, or paper_config(n_subjects)."""
    if name == "paper":
        return paper_config(n_subjects, **changes)
    if name == "teach":
        return replace(TEACH, **changes)
    raise ValueError(f"no pretraining preset for MAE config {name!r}; expected 'teach' or 'paper'")


# --- data -------------------------------------------------------------------------------------

class RaySource(NamedTuple):
    """One scan made ready for casting: its volume in memory and its landmark."""

    caster: raycast.RayCaster
    seed_mm: Tensor            # (3,) float64, the landmark, world mm
    name: str                  # where it came from, for messages


def subject_folders(paths: Sequence[str | Path]) -> list[Path]:
    """Every subject folder named: a folder holding image.nii.gz, or a folder of such folders."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            raise io.SubjectError(f"{p}: is a file; --data takes subject folders (here {p.parent}?) or folders of them")
        if not p.is_dir():
            raise io.SubjectError(f"{p}: no such folder (--data takes subject folders or folders of them)")
        inner = [p] if (p / io.IMAGE_FILE).is_file() else sorted(c for c in p.iterdir()
                                                                  if (c / io.IMAGE_FILE).is_file())
        if not inner:
            raise io.SubjectError(f"{p}: holds no {io.IMAGE_FILE} and no subject folders with one")
        found += inner
    return found


def ray_source(subject: io.Subject, landmark: str = LANDMARK, device: torch.device | None = None) -> RaySource:
    """Make one subject ready for casting from `landmark`; its image is copied to float32 on `device`."""
    if landmark not in subject.landmarks_mm:
        raise io.SubjectError(f"{subject.path or 'subject'}: no landmark {landmark!r} "
                              f"(has {sorted(subject.landmarks_mm)})")
    volume = torch.as_tensor(subject.image_hu, dtype=torch.float32, device=device)
    caster = raycast.RayCaster(volume, torch.as_tensor(subject.affine, dtype=torch.float64))
    seed_mm = torch.as_tensor(subject.landmarks_mm[landmark], dtype=torch.float64)
    return RaySource(caster, seed_mm, str(subject.path or "in-memory subject"))


def load_sources(paths: Sequence[str | Path], landmark: str = LANDMARK,
                 device: torch.device | None = None) -> list[RaySource]:
    """Load every subject under `paths` (see subject_folders) and keep only what casting needs."""
    return [ray_source(io.load_subject(p, require=[landmark]), landmark, device) for p in subject_folders(paths)]


def cast_view(source: RaySource, directions: Tensor, rotation: Tensor, shift_mm: Tensor, scale: float,
              config: PretrainConfig) -> Tensor:
    """The rays of one view, normalised like train.SphereModel's input.

    The template turned by `rotation` is cast from landmark + shift_mm. Scale zooms the image as
    train.fit_sphere does: the sampling step becomes step_mm * scale, so the S samples of a ray
    cover scale times the usual 128 mm (a scale above 1 makes the anatomy look smaller).

    Args:
        directions: (R, 3) unit template directions.
        rotation: (3, 3) template frame -> world.
        shift_mm: (3,) seed offset from the landmark, world mm.
        scale: zoom factor.

    Returns:
        (R, S) intensities in [-1, 1] (raycast.normalize_hu with raycast.CT_WINDOW_HU).
    """
    world = (directions.double() @ rotation.T).float()                                  # (R, 3)
    origins = (source.seed_mm + shift_mm).float().expand_as(world)                      # (R, 3)
    rays_hu = source.caster.sample(origins, world, config.n_samples, config.step_mm * scale)
    return raycast.normalize_hu(rays_hu, CT_WINDOW_HU)


def view_generator(seed: int, step: int, index: int) -> torch.Generator:
    """The generator of sample `index` of the global batch at `step`: the same on any number of ranks."""
    state = np.random.SeedSequence([seed, step, index]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 31 ^ int(state[1]))


def draw_view(sources: Sequence[RaySource], directions: Tensor, config: PretrainConfig,
              generator: torch.Generator) -> Tensor:
    """One augmented view (appendix A.2): a random subject, offset, rotation and scale; (R, S) rays."""
    index = int(torch.randint(len(sources), (1,), generator=generator))
    view = augment.draw_view(augment.ViewRanges(config.shift_mm, config.scale_range), generator)
    rotation, shift_mm, scale = view.rotation, view.shift_mm, view.scale
    return cast_view(sources[index], directions, rotation, shift_mm, scale, config)


def draw_batch(sources: Sequence[RaySource], directions: Tensor, config: PretrainConfig, step: int,
               indices: range) -> tuple[Tensor, Tensor]:
    """Views and visible sets of samples `indices` of the global batch at `step`.

    Returns:
        rays (b, R, S) normalised intensities and visible_ids (b, K), b = len(indices).
    """
    rays, visible = [], []
    for i in indices:
        gen = view_generator(config.seed, step, i)
        rays.append(draw_view(sources, directions, config, gen))
        visible.append(mae.random_masking(1, len(directions), config.mask_ratio, gen).visible_ids)
    return torch.stack(rays), torch.cat(visible)


# --- training ---------------------------------------------------------------------------------

class PretrainLog(NamedTuple):
    losses: list[float]        # masked-ray MSE of each step's global batch, normalised intensities
    seconds: float             # wall time of the steps run here


def fit_mae(model: mae.SphereMAE, sources: Sequence[RaySource], config: PretrainConfig,
            out: str | Path | None = None, *, resume: bool = False, save_every: int = 100,
            progress: bool = True) -> PretrainLog:
    """Pretrain `model` in place; under torch.distributed every rank runs this with its own share.

    Rank r of W draws samples r*b .. (r+1)*b - 1 of each global batch (b = batch_size / W), each
    from its own generator (view_generator), so the run does not depend on W; DistributedDataParallel
    averages the gradients. Rank 0 writes `out` every `save_every` steps and at the end.

    Args:
        model: the MAE, on the device to train on (the sources' casters may live elsewhere).
        sources: the scans (see load_sources / ray_source).
        config: schedule, batch, augmentation, seed.
        out: checkpoint path (None: write nothing).
        resume: continue from `out` (model, optimiser, scheduler, step; config checked) to config.steps.
        progress: show a tqdm bar on rank 0.
    """
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    if config.batch_size % world:
        raise ValueError(f"batch_size {config.batch_size} does not split over {world} processes")
    if not sources:
        raise ValueError("sources is empty: pretraining needs at least one scan")
    if config.n_samples != model.config.n_samples:
        raise ValueError(f"config.n_samples {config.n_samples} differs from the model's "
                         f"{model.config.n_samples} samples per ray")
    device = next(model.parameters()).device
    directions = icosphere(config.level).sphere.directions                              # (R, 3)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, betas=config.betas,
                                  weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda s: lr_factor(s, config.warmup_steps, config.t0_steps, config.t_mult))
    start, losses = 0, []
    if resume:
        start, losses = _restore(out, model, optimiser, schedule, config)
    # DDP copies rank 0's weights to every rank here, then averages gradients in backward()
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    per_rank = config.batch_size // world
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, desc="pretrain MAE",
               disable=not progress or rank != 0)
    t0 = time.perf_counter()
    model.train()
    for step in bar:
        rays, visible_ids = draw_batch(sources, directions, config, step,
                                       range(rank * per_rank, (rank + 1) * per_rank))
        rays, visible_ids = rays.to(device), visible_ids.to(device)
        hidden = torch.ones(rays.shape[:2], dtype=torch.bool, device=device).scatter_(1, visible_ids, False)
        loss = mae.masked_mse(net(rays, directions.to(device), visible_ids), rays, hidden)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(_global_mean(loss.detach(), world))
        bar.set_postfix(loss=f"{losses[-1]:.4f}", refresh=False)
        done = step + 1
        if out is not None and rank == 0 and (done % save_every == 0 or done == config.steps):
            save_checkpoint(training_record(model, optimiser, schedule, config, done, losses, world), out)
    bar.close()
    return PretrainLog(losses, time.perf_counter() - t0)


def _global_mean(value: Tensor, world: int) -> float:
    """The mean of a scalar over all ranks (every rank gets it)."""
    if world > 1:
        value = value.clone()
        dist.all_reduce(value)
        value /= world
    return float(value)


# --- checkpoints ------------------------------------------------------------------------------

def training_record(model: mae.SphereMAE, optimiser: torch.optim.Optimizer,
                    schedule: torch.optim.lr_scheduler.LRScheduler, config: PretrainConfig, step: int,
                    losses: list[float], world_size: int) -> dict[str, Any]:
    """A resumable checkpoint: the model record plus optimiser, schedule, step and the run's settings.

    The random state is (config.seed, step): every sample draws from view_generator(seed, step, i),
    so resuming at `step` continues the very same stream without a saved generator.
    """
    return {**mae.model_record(model), "pretrain": settings_record(config), "step": step,
            "optimizer": optimiser.state_dict(), "scheduler": schedule.state_dict(),
            "losses": list(losses), "world_size": world_size}


def settings_record(config: PretrainConfig) -> dict[str, Any]:
    """The settings as a plain dict, tuples as lists (as they read back from a checkpoint)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}


def settings_from_record(record: dict[str, Any]) -> PretrainConfig:
    """The PretrainConfig a checkpoint was made with (its "pretrain" entry)."""
    values = dict(record["pretrain"])
    return PretrainConfig(**{**values, "betas": tuple(values["betas"]), "scale_range": tuple(values["scale_range"])})


def check_resumable(record: dict[str, Any], config: PretrainConfig, path: str | Path) -> None:
    """Raise one ValueError naming `path` and every setting (other than steps) that differs from the run."""
    saved = record.get("pretrain")
    if saved is None or "optimizer" not in record:
        raise ValueError(f"{path}: holds weights only (no optimiser state); it cannot be resumed")
    now = settings_record(config)
    wrong = [f"{f.name}={saved.get(f.name)!r} in the file, {now[f.name]!r} now" for f in fields(config)
             if f.name != "steps" and saved.get(f.name) != now[f.name]]
    if wrong:
        raise ValueError(f"{path}: cannot resume with different settings: " + "; ".join(wrong))
    if record["step"] > config.steps:
        raise ValueError(f"{path}: already at step {record['step']}, past --steps {config.steps}")


def _restore(path: str | Path | None, model: mae.SphereMAE, optimiser: torch.optim.Optimizer,
             schedule: torch.optim.lr_scheduler.LRScheduler, config: PretrainConfig) -> tuple[int, list[float]]:
    if path is None:
        raise ValueError("resume=True needs `out`, the checkpoint to continue")
    record = mae.read_checkpoint(path)
    mae.check_config(record, model.config, path)
    check_resumable(record, config, path)
    model.load_state_dict(record["model"])
    optimiser.load_state_dict(record["optimizer"])
    schedule.load_state_dict(record["scheduler"])
    return record["step"], list(record["losses"])


# --- how good a reconstruction is -------------------------------------------------------------

def nearest_visible(rays: Tensor, directions: Tensor, visible_ids: Tensor) -> Tensor:
    """The baseline: every ray replaced by the visible ray of the angularly nearest direction.

    Args:
        rays: (B, R, S); directions: (R, 3) unit vectors; visible_ids: (B, K).

    Returns:
        (B, R, S); visible rays come back unchanged (each is its own nearest).
    """
    cos = directions @ directions.T                                                   # (R, R)
    near = cos[:, visible_ids].permute(1, 0, 2).argmax(dim=2)                         # (B, R) slot in K
    source = visible_ids.gather(1, near)                                              # (B, R) token id
    return rays.gather(1, source[..., None].expand(-1, -1, rays.shape[2]))            # (B, R, S)


def mean_ray(sources: Sequence[RaySource], config: PretrainConfig, n_views: int, seed: int) -> Tensor:
    """(S,) the average training ray over n_views augmented views (the mean-ray baseline)."""
    directions = icosphere(config.level).sphere.directions
    gen = torch.Generator().manual_seed(seed)
    total = sum(draw_view(sources, directions, config, gen).mean(dim=0) for _ in range(n_views))
    return total / n_views


class ReconstructionErrors(NamedTuple):
    """Masked-ray MSE (normalised intensities) of the MAE and of two baselines on the same views."""

    mae: float
    nearest_visible: float
    mean_ray: float


def landmark_views(sources: Sequence[RaySource], config: PretrainConfig, n_views: int, seed: int) -> Tensor:
    """(n_views, R, S) rays from the landmarks themselves (no offset, scale 1), randomly turned."""
    directions = icosphere(config.level).sphere.directions
    gen = torch.Generator().manual_seed(seed)
    return torch.stack([cast_view(sources[i % len(sources)], directions, random_rotation(gen),
                                  torch.zeros(3, dtype=torch.float64), 1.0, config) for i in range(n_views)])


@torch.no_grad()
def reconstruction_errors(model: mae.SphereMAE, rays: Tensor, mean: Tensor, mask_ratio: float,
                          seed: int) -> ReconstructionErrors:
    """Score `model` on views (B, R, S) of the icosphere of their R against the baselines.

    Each view gets a random visible set (from `seed`); errors are over hidden rays only.
    """
    directions = icosphere(_level(rays.shape[1])).sphere.directions
    masking = mae.random_masking(rays.shape[0], rays.shape[1], mask_ratio, torch.Generator().manual_seed(seed))
    model.eval()
    pred = model(rays, directions, masking.visible_ids)
    return ReconstructionErrors(
        float(mae.masked_mse(pred, rays, masking.hidden)),
        float(mae.masked_mse(nearest_visible(rays, directions, masking.visible_ids), rays, masking.hidden)),
        float(mae.masked_mse(mean.expand_as(rays), rays, masking.hidden)))


def _level(n_rays: int) -> int:
    """The icosphere level with n_rays vertices (priors.icosphere_counts), e.g. 2562 -> 4."""
    level = 0
    while icosphere_counts(level)[0] < n_rays:
        level += 1
    if icosphere_counts(level)[0] == n_rays:
        return level
    raise ValueError(f"{n_rays} rays is not an icosphere's vertex count (12, 42, 162, 642, 2562, ...)")
