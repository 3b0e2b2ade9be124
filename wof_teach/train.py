"""One-shot training (appendix A.3) and prediction: fit a sphere model to one annotated scan.

Chapters "Message passing" (a first short fit) and "One-shot pericardium" / "One-shot LV and
myocardium" (the paper's protocol). World mm throughout. Every step draws `batch_size` augmented
views (augment.draw_view: the seed moved, the rays turned, the image zoomed), casts the template's
rays through the scan, reads each task's per-ray targets off the training masks along the same
rays, and takes one AdamW step on the mean of the views' losses.

The rotation turns the rays, not the template: the network always sees the same template mesh
(so its geometry is computed once per fit) with the rays of a turned view on its vertices, which
is what a rotated scan under a fixed template would give.

With one training scan an "epoch" is one step: one batch of views of the whole training set.
The paper's schedule (warm-up 10 epochs, then cosine cycles of 90 and 180 epochs) is therefore
280 steps of 10 views (`paper_config`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from wof_teach import augment, io, raycast
from wof_teach.augment import ViewRanges, random_rotation  # noqa: F401  (random_rotation: old home)
from wof_teach.model import SphereModel
from wof_teach.nn import batch_graph
from wof_teach.priors import Mesh, icosphere
from wof_teach.schedule import adamw_with_schedule, cycles_steps, optimise
from wof_teach.sphere_functions import harmonic_filter, smallest_harmonic_degree
from wof_teach.surfaces import ring_median_filter
from wof_teach.tasks import SphereTask
from wof_teach.tasks.pericardium import RadiusTask

TARGET_STEP_MM = 0.25          # sampling step of the masks when reading targets (a quarter voxel)
PAPER_BATCH, PAPER_LR, PAPER_BETAS = 10, 0.01, (0.9, 0.95)
PAPER_WARMUP, PAPER_T0, PAPER_T_MULT, PAPER_CYCLES = 10, 90, 2, 2     # epochs = steps here


@dataclass(frozen=True)
class FitConfig:
    """How a one-shot fit runs. Defaults are the short teaching fit; `paper_config` gives A.3.

    The schedule is lr_factor(step, warmup_steps, t0_steps or steps, t_mult): with the defaults a
    single cosine decay over all steps.
    """

    steps: int = 150                    # optimiser steps
    batch_size: int = 1                 # augmented views per step (paper: 10)
    learning_rate: float = 1e-3         # peak (paper: 0.01)
    betas: tuple[float, float] = (0.9, 0.999)   # paper: 0.9, 0.95
    weight_decay: float = 1e-4
    warmup_steps: int = 0               # paper: 10
    t0_steps: int | None = None         # first cosine cycle; None: all steps (paper: 90)
    t_mult: int = 1                     # paper: 2
    level: int = 4                      # icosphere level of the template (paper: 4)
    n_samples: int = raycast.SPHERE_SAMPLES
    step_mm: float = raycast.SPHERE_STEP_MM
    shift_mm: float = 10.0              # seed displacement per axis, uniform in +-shift (paper: 40 / 10)
    scale_range: tuple[float, float] = (0.7, 1.4)   # paper: RandomScale [0.7, 1.4]
    gain_range: tuple[float, float] = (1.0, 1.0)    # intensity draws (augment.ViewRanges; not in the paper)
    offset_hu: float = 0.0
    noise_hu: float = 0.0
    warp_mm: float = 0.0                # shape draws (augment.SineWarp; not in the paper): amplitude, mm
    warp_wavelength_mm: tuple[float, float] = (80.0, 160.0)
    seed: int = 0
    # prediction: a radius further than this from its 1-ring median becomes the median
    # (surfaces.ring_median_filter, not in the paper); 0 or less: no filter
    ring_median_mm: float = 3.0
    # a boundary head's loss adds this times the task's loss on its prior alone (the graph's
    # own prediction, BoundaryHead.prior_outputs), so that the prior carries the shape
    prior_weight: float = 1.0
    # prediction: each output further than harmonic_mm from its robust spherical-harmonic fit
    # of degree harmonic_degrees[output] becomes the fit (sphere_functions.harmonic_filter, not
    # in the paper); the degrees are read off the training scans (with_harmonic_degrees: the
    # smallest that replaces at most harmonic_max_replaced of their reference rays). 0: off
    harmonic_mm: float = 0.0
    harmonic_max_replaced: float = 0.01
    harmonic_degrees: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "n_samples", "t_mult"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not (self.learning_rate > 0 and self.step_mm > 0 and self.warmup_steps >= 0):
            raise ValueError(f"learning_rate and step_mm must be positive and warmup_steps at least 0, "
                             f"got {self.learning_rate}, {self.step_mm}, {self.warmup_steps}")
        if not (0 <= self.harmonic_max_replaced < 1 and all(d >= 0 for d in self.harmonic_degrees)):
            raise ValueError(f"harmonic_max_replaced must lie in [0, 1) and harmonic_degrees be at least 0, "
                             f"got {self.harmonic_max_replaced}, {self.harmonic_degrees}")
        self.views                                           # checks the augmentation ranges

    @property
    def views(self) -> ViewRanges:
        return ViewRanges(self.shift_mm, tuple(self.scale_range), gain_range=tuple(self.gain_range),
                          offset_hu=self.offset_hu, noise_hu=self.noise_hu, warp_mm=self.warp_mm,
                          warp_wavelength_mm=tuple(self.warp_wavelength_mm))

    @property
    def length_mm(self) -> float:
        """Length of an unzoomed ray, mm (paper: 256 x 0.5 = 128 mm)."""
        return self.n_samples * self.step_mm

    def to_record(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> FitConfig:
        tuples = {k: tuple(record[k]) for k in ("betas", "scale_range", "gain_range", "harmonic_degrees",
                                                "warp_wavelength_mm") if k in record}
        return cls(**{**record, **tuples})


def paper_config(task: SphereTask, **changes: Any) -> FitConfig:
    """Appendix A.3 for `task`: AdamW lr 0.01, betas 0.9/0.95, batches of 10 views, 10 warm-up
    steps then cosine cycles of 90 and 180 steps (280 in all), the task's shift and zoom."""
    config = FitConfig(steps=PAPER_WARMUP + cycles_steps(PAPER_T0, PAPER_T_MULT, PAPER_CYCLES),
                       batch_size=PAPER_BATCH, learning_rate=PAPER_LR, betas=PAPER_BETAS,
                       warmup_steps=PAPER_WARMUP, t0_steps=PAPER_T0, t_mult=PAPER_T_MULT,
                       shift_mm=task.views.shift_mm, scale_range=task.views.scale_range)
    return replace(config, **changes)


class TrainingScan(NamedTuple):
    """One annotated scan made ready for casting rays and reading a task's targets."""

    caster: raycast.RayCaster      # the CT, HU
    masks: Any                     # tasks.MaskRays of the structures the task reads
    seed_mm: Tensor                # (3,) float64, the task's landmark, world mm
    name: str


def training_scan(subject: io.Subject, task: SphereTask) -> TrainingScan:
    """Check that `subject` has what `task` trains on, and make it ready (volumes in memory)."""
    where = subject.path or "subject"
    missing = [s for s in task.structures if s not in subject.masks]
    if missing:
        raise ValueError(f"{where}: no mask {', '.join(map(repr, missing))} to train task {task.name!r} on "
                         f"(has {sorted(subject.masks) or 'none'}; expected masks/<structure>.nii.gz)")
    if task.landmark not in subject.landmarks_mm:
        raise ValueError(f"{where}: no landmark {task.landmark!r} for task {task.name!r} "
                         f"(has {sorted(subject.landmarks_mm) or 'none'})")
    caster = raycast.image_caster(subject.image_hu, subject.affine)
    return TrainingScan(caster, task.mask_rays(subject.masks, subject.affine),
                        torch.as_tensor(subject.landmarks_mm[task.landmark], dtype=torch.float64),
                        str(where))


class FitLog(NamedTuple):
    losses: list[float]           # mean loss of each step's views (the outputs', not the prior's), mm
    seconds: float                # wall time of the steps


def view_batch(scan: TrainingScan, task: SphereTask, directions: Tensor, view: augment.View,
               config: FitConfig, generator: torch.Generator) -> tuple[Tensor, Tensor, float]:
    """One view's rays (V, S) in HU, its targets (V, T) in mm, and its ray length in mm."""
    origins, world = augment.view_rays(view, directions, scan.seed_mm)               # (V, 3) each
    step_mm = config.step_mm * view.scale                                             # zoom the image
    length_mm = config.n_samples * step_mm
    with torch.no_grad():
        rays = scan.caster.sample(origins.float(), world.float(), config.n_samples, step_mm, view.warp)  # (V, S)
        rays = augment.view_intensities(view, rays, generator)
        masks = scan.masks if view.warp is None else scan.masks.warped(view.warp)    # read where the image is
        target = task.targets_mm(masks, origins, world, length_mm, TARGET_STEP_MM)
    return rays, target, length_mm


def fit(model: SphereModel, task: SphereTask, scans: Sequence[TrainingScan], config: FitConfig,
        progress: Callable[[int, float], None] | None = None) -> FitLog:
    """Train `model` in place on `scans` (one or a few annotated scans) for `task`.

    The device is the model's; views are cast on the CPU and moved there. Each view of a batch
    picks a scan in turn (view i of step s: scan (s * batch + i) mod len(scans)). A step's views
    run as one graph (copies of the template joined by `nn.batch_graph`, once per fit); the loss
    is the mean over views of each view's task loss, as view by view.

    Args:
        model: encoder + graph network with task.n_outputs outputs; trained in place.
        task: what is predicted per ray and how it is scored.
        scans: from `training_scan`.
        config: schedule, batch, augmentation, template level, seed.
        progress: called as progress(step, loss_mm) after every step (e.g. a tqdm update).
    """
    if not scans:
        raise ValueError("scans is empty: a fit needs at least one annotated scan")
    device = next(model.parameters()).device
    gen = torch.Generator().manual_seed(config.seed)
    directions = icosphere(config.level, dtype=torch.float64).sphere.directions       # (V, 3)
    template = icosphere(config.level)
    # one per fit; one view runs on the template itself (any graph network then)
    views_graph = template if config.batch_size == 1 else batch_graph([template] * config.batch_size,
                                                                      model.graph)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimiser, schedule = adamw_with_schedule(
        trainable, learning_rate=config.learning_rate, betas=config.betas,
        weight_decay=config.weight_decay, warmup_steps=config.warmup_steps,
        t0_steps=config.t0_steps or config.steps, t_mult=config.t_mult)

    def step_loss(step: int, _: int) -> tuple[Tensor, float]:
        views = [view_batch(scans[(step * config.batch_size + i) % len(scans)], task, directions,
                            augment.draw_view(config.views, gen), config, gen)
                 for i in range(config.batch_size)]
        rays = torch.cat([rays for rays, _, _ in views]).to(device)                   # (B V, S)
        outputs, prior = model.outputs_and_prior(rays, views_graph)                   # (B V, n_outputs)
        loss, reported = outputs.new_zeros(()), 0.0
        for i, (_, target, length_mm) in enumerate(views):
            part = slice(i * len(directions), (i + 1) * len(directions))
            target = target.to(device, outputs.dtype)
            view_loss = task.loss(outputs[part] * length_mm, target)
            reported += view_loss.item() / config.batch_size
            if prior is not None and config.prior_weight > 0:
                view_loss = view_loss + config.prior_weight * task.loss(prior[part] * length_mm, target)
            loss = loss + view_loss / config.batch_size
        return loss, reported

    start = time.perf_counter()
    model.train()
    losses = optimise(optimiser, schedule, config.steps, 1, step_loss, progress)
    return FitLog(losses, time.perf_counter() - start)


class Prediction(NamedTuple):
    """A fitted model's output on one subject."""

    radii_mm: dict[str, Tensor]        # surface -> (V,) distance along each template ray, mm
    surfaces: dict[str, Mesh]          # surface -> mesh, world mm, the template's faces
    masks: dict[str, np.ndarray]       # structure -> (I, J, K) bool on the subject's grid


def subject_rays(task: SphereTask, subject: io.Subject, config: FitConfig) -> tuple[Tensor, Tensor, Tensor]:
    """The untouched template's rays from `subject`'s landmark for `task`, and the image along them.

    Returns:
        origins (V, 3) and directions (V, 3), float64 world mm, and the rays (V, S) in HU.
    """
    if task.landmark not in subject.landmarks_mm:
        raise ValueError(f"{subject.path or 'subject'}: no landmark {task.landmark!r} for task "
                         f"{task.name!r} (has {sorted(subject.landmarks_mm) or 'none'})")
    seed = torch.as_tensor(subject.landmarks_mm[task.landmark], dtype=torch.float64)
    origins, directions = raycast.template_rays(icosphere(config.level, dtype=torch.float64), seed)
    caster = raycast.image_caster(subject.image_hu, subject.affine)
    return origins, directions, caster.sample(origins.float(), directions.float(), config.n_samples, config.step_mm)


@torch.no_grad()
def predicted_radii(model: SphereModel, task: SphereTask, rays_hu: Tensor, template: Mesh, config: FitConfig,
                    where: str = "subject") -> dict[str, Tensor]:
    """Surface -> (V,) radii in mm that the fitted `model` gives for rays (V, S) in HU, each
    output (a radius, the LV's thickness) through the 1-ring median filter of config.ring_median_mm."""
    model.eval()
    device = next(model.parameters()).device
    prediction_mm = model(rays_hu.to(device), template).double().cpu() * config.length_mm   # (V, n_outputs)
    if not torch.isfinite(prediction_mm).all():
        raise ValueError(f"{where}: the network gave non-finite radii; does the image hold NaN or inf voxels?")
    if config.ring_median_mm > 0:
        prediction_mm = ring_median_filter(prediction_mm, template, config.ring_median_mm)
    if config.harmonic_mm > 0:
        if len(config.harmonic_degrees) != task.n_outputs:
            raise ValueError(f"config.harmonic_mm is {config.harmonic_mm} but harmonic_degrees is "
                             f"{config.harmonic_degrees}: read them off the training scans with "
                             "train.with_harmonic_degrees (pipeline.fit_model does), or set harmonic_mm=0")
        prediction_mm = harmonic_filter(prediction_mm, template, config.harmonic_degrees, config.harmonic_mm)
    return task.radii_mm(prediction_mm)


def with_harmonic_degrees(task: SphereTask, scans: Sequence[TrainingScan], config: FitConfig) -> FitConfig:
    """`config` with harmonic_degrees read off the training scans (when harmonic_mm > 0).

    For each output, the smallest degree whose harmonic filter replaces at most
    config.harmonic_max_replaced of a scan's reference values along the untouched rays
    (sphere_functions.smallest_harmonic_degree), the largest over the scans: the smoothest shape
    the annotations allow, learnt from them like the weights.
    """
    if config.harmonic_mm <= 0:
        return config
    template = icosphere(config.level, dtype=torch.float64)
    chosen = []
    for scan in scans:
        origins, directions = raycast.template_rays(template, scan.seed_mm)
        target_mm = task.targets_mm(scan.masks, origins, directions, config.length_mm, TARGET_STEP_MM)
        chosen.append(smallest_harmonic_degree(target_mm[:, :task.n_outputs], template, config.harmonic_mm,
                                               config.harmonic_max_replaced))
    return replace(config, harmonic_degrees=tuple(max(d) for d in zip(*chosen)))


def predict(model: SphereModel, task: SphereTask, subject: io.Subject, config: FitConfig,
            *, template: Mesh | None = None) -> Prediction:
    """The fitted model on a new subject: rays from its landmark along the untouched template.

    The steps, each its own function so that bench/bench_oneshot.py times the same code:
    subject_rays, predicted_radii, task.surfaces, task.masks.

    Args:
        model: fitted for `task`.
        task: whose landmark, surfaces and masks to produce.
        subject: needs only the image and the task's landmark.
        config: the fit's template level, samples and step.
        template: the icosphere of config.level to reuse across subjects (its geometry is cached
            on it); built here when None.
    """
    template = icosphere(config.level) if template is None else template
    origins, directions, rays = subject_rays(task, subject, config)
    radii = predicted_radii(model, task, rays, template, config, str(subject.path or "subject"))
    surfaces = task.surfaces(template, origins, directions, radii)
    return Prediction(radii, surfaces, task.masks(surfaces, subject.affine, subject.shape))


# --- the short teaching fit (chapter "Message passing") -------------------------------------

def fit_sphere(model: SphereModel, subject: io.Subject, structure: str, landmark: str,
               config: FitConfig = FitConfig(), progress: Callable[[int, float], None] | None = None) -> FitLog:
    """Fit `model` (one output) to one subject: rays from `landmark`, radii from mask `structure`.

    `fit` with a one-radius task built for this structure; the default config is the short fit.
    """
    task = RadiusTask(structure, landmark, name=structure)
    return fit(model, task, [training_scan(subject, task)], config, progress)


def predict_sphere(model: SphereModel, subject: io.Subject, landmark: str,
                   config: FitConfig = FitConfig(), structure: str = "structure") -> tuple[Mesh, np.ndarray]:
    """The fitted one-radius model on a new subject: its mesh (world mm) and that mesh as a mask."""
    result = predict(model, RadiusTask(structure, landmark, name=structure), subject, config)
    return result.surfaces[structure], result.masks[structure]
