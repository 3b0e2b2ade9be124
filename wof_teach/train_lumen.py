"""One-shot lumen training and prediction: fit a tube model to one centerline or one patient.

Chapter "One-shot coronary lumen" (paper "Coronary lumen segmentation"). World mm throughout.
The rays and targets are those of `tasks.lumen`; this module adds the views and the loop.

A view is a crop of `crop_rings` consecutive rings of one training vessel (0.5 mm apart, so 16 mm
for 33 rings; a shorter vessel is used whole, cut to 1 + a multiple of 8 rings), its centerline
moved by a random offset of at most `jitter_mm` (so a prediction tolerates a centerline that is
not exactly central: the targets are read from the moved rays), the image zoomed by a factor
drawn from `scale_range` (the sampling step times the factor). The
crop is rebuilt as a tube of its own, so a bend in the crop is what the tube prior's graph sees;
(crop_rings - 1) is a multiple of 8, so the GEM-UNet's coarse levels (every 4th and 8th ring)
end on the crop's last ring. Turns about the centerline, which the issue lists, are left out: a
turn changes no ray for the tube prior (the rays are fixed in the scan) and, for the cylinder
prior, is a symmetry of the straight graph that GAT and the GEM networks are blind to.

With one training vessel an "epoch" is one step, as for the sphere tasks: the paper's schedule
(AdamW lr 0.01, betas 0.9 / 0.95, 10 warm-up steps, cosine cycles of 90 and 180) is 280 steps of
10 views.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from wof_teach import io, lesions, raycast
from wof_teach.model import GRAPHS, SphereModel
from wof_teach.nn import BoundaryHead, RayEncoder, batch_graph
from wof_teach.nn.encoder import TUBE_BLOCKS
from wof_teach.nn.boundary import LOCAL_WIDTH
from wof_teach.priors import Mesh, cylinder, tube
from wof_teach.schedule import adamw_with_schedule, cycles_steps, optimise
from wof_teach.tasks.base import MaskRays
from wof_teach.tasks.lumen import (LEVEL, LUMEN, N_SAMPLES, PRIORS, RAY_LENGTH_MM, RING_SPACING_MM,
                                   STEP_MM, TANGENT_SIGMA_MM, TEMPLATE_RADIUS_MM, VesselRays,
                                   check_centerlines_inside, lumen_mask, lumen_surface,
                                   lumen_targets_mm, ring_radii_mm, vessel_rays)

COARSE_RING_STEP = 8     # GEM-UNet at level 4 pools to levels 2 and 1: every 4th, then 8th ring
MIN_VIEW_RINGS = COARSE_RING_STEP + 1   # the shortest crop: 4 mm of vessel


@dataclass(frozen=True)
class LumenFitConfig:
    """How a one-shot lumen fit runs (defaults: the paper's schedule, our augmentation)."""

    steps: int = 10 + cycles_steps(90, 2, 2)   # 280
    batch_size: int = 10
    learning_rate: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 1e-4
    warmup_steps: int = 10
    t0_steps: int = 90
    t_mult: int = 2
    level: int = LEVEL
    prior: str = "tube"
    crop_rings: int = 33                       # 16 mm of vessel per view
    jitter_mm: float = 0.3                     # centerline offset of a view, at most, mm
    scale_range: tuple[float, float] = (0.8, 1.25)
    paint_every_mm: float = 10.0               # a painted lesion per this much vessel (0: none)
    paint_copies: int = 1                      # painted copies of the scan, each its own lesions
    paint_max_severity: float = lesions.SEVERITY[1]   # painted plaques' severities run up to this
    paint_concentric: float = 0.0              # the share of painted plaques made concentric
    prior_weight: float = 1.0                  # a boundary head's loss adds this times its prior's
    evidence_weight: float = 0.0               # ... and this times its evidence_loss, mm^2 per nat
    seed: int = 0

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {self.prior!r}")
        if self.crop_rings < COARSE_RING_STEP + 1 or (self.crop_rings - 1) % COARSE_RING_STEP:
            raise ValueError(f"crop_rings must be 1 + a multiple of {COARSE_RING_STEP} (at least "
                             f"{COARSE_RING_STEP + 1}), got {self.crop_rings}")
        if not (self.prior_weight >= 0 and self.evidence_weight >= 0):
            raise ValueError(f"prior_weight and evidence_weight must be at least 0, got "
                             f"{self.prior_weight}, {self.evidence_weight}")
        if not self.paint_every_mm >= 0:
            raise ValueError(f"paint_every_mm must be at least 0 (0: no painted lesions), got "
                             f"{self.paint_every_mm}")
        if not (self.jitter_mm >= 0 and 0 < self.scale_range[0] <= self.scale_range[1]):
            raise ValueError(f"jitter_mm must be at least 0 and scale_range (low, high) with "
                             f"0 < low <= high, got {self.jitter_mm}, {self.scale_range}")
        lesions.check_plaque_draws(self.paint_max_severity, self.paint_concentric,
                                   ("paint_max_severity", "paint_concentric"))
        for name in ("steps", "batch_size", "t_mult", "paint_copies"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")

    def to_record(self) -> dict[str, Any]:
        """Plain values for a checkpoint (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> LumenFitConfig:
        tuples = {k: tuple(record[k]) for k in ("betas", "scale_range") if k in record}
        # fits before painting had none; fits before paint_copies had one copy
        return cls(**{"paint_every_mm": 0.0, "paint_copies": 1, **record, **tuples})


# the paper's 1D encoder; with a ray-position channel; and with EDGE_PLACES edge places (nn.EdgePlaces)
LUMEN_ENCODERS = ("conv", "conv-pos", "conv-pos-edge")
EDGE_PLACES = 2
LUMEN_HEADS = ("linear", "boundary")       # the paper's linear read-out; nn.BoundaryHead
LUMEN_PRIOR_WIDTH = 0.06                   # the boundary head's prior width, ray lengths (0.38 mm)
LUMEN_EVIDENCE_STRIDE = 2                  # its evidence scores every other sample (0.4 mm apart)


def build_lumen_model(graph: str = "gem-unet", *, encoder: str = "conv", head: str = "linear",
                      prior_width: float = LUMEN_PRIOR_WIDTH,
                      evidence_stride: int = LUMEN_EVIDENCE_STRIDE,
                      evidence_channels: int = LOCAL_WIDTH) -> SphereModel:
    """A fresh tube model: the paper's tube ray encoder (TUBE_BLOCKS, 32 samples; "conv-pos" adds
    each sample's place along the ray as a second channel, "conv-pos-edge" also EDGE_PLACES
    learnt edge places, `nn.EdgePlaces`, so the graph sees where along a ray its edges sit) and a
    graph network with one output
    per ray, the radius in units of the ray length: read out linearly (the paper) or, with head
    "boundary", placed on the ray's own samples by an `nn.BoundaryHead` around the graph's
    prediction (prior width `prior_width` ray lengths; its evidence on every `evidence_stride`-th
    sample, `nn.LocalEvidence`, of `evidence_channels` channels)."""
    if graph not in GRAPHS:
        raise ValueError(f"graph {graph!r}: expected one of {sorted(GRAPHS)}")
    if encoder not in LUMEN_ENCODERS or head not in LUMEN_HEADS:
        raise ValueError(f"encoder must be one of {LUMEN_ENCODERS} and head one of {LUMEN_HEADS}, "
                         f"got {encoder!r}, {head!r}")
    rays = RayEncoder(TUBE_BLOCKS, position=encoder != "conv",
                      places=EDGE_PLACES if encoder == "conv-pos-edge" else 0)
    if head == "linear":
        return SphereModel(rays, GRAPHS[graph](rays.out_channels, 1))
    boundary = BoundaryHead(1, prior_width=prior_width, stride=evidence_stride, channels=evidence_channels)
    return SphereModel(rays, GRAPHS[graph](rays.out_channels, boundary.prior_channels), boundary)


class TrainingVessel(NamedTuple):
    """One annotated vessel, ready for cropping: its rings, the CT and the lumen mask."""

    name: str
    ring_origins_mm: Tensor      # (R, 3) float64 centerline resampled every RING_SPACING_MM
    caster: raycast.RayCaster    # the CT, HU
    masks: MaskRays              # the lumen mask
    painted: bool = False        # on a copy of the scan with lesions painted in (painted_vessels)
    lesions: tuple[lesions.PaintedLesion, ...] = ()   # those painted on this vessel


def training_vessels(subject: io.Subject, names: Sequence[str] | None = None, *,
                     paint_every_mm: float = 0.0, paint_copies: int = 1, seed: int = 0,
                     paint_max_severity: float = lesions.SEVERITY[1],
                     paint_concentric: float = 0.0) -> list[TrainingVessel]:
    """The vessels of `subject` to train on: all of them (the paper's "Pat") or those in `names`
    (one name: "CL"). Of all of them, those shorter than a view (MIN_VIEW_RINGS rings, 4 mm: a
    branch cut by the image's edge) are left out with a warning; a named one is an error. Raises
    ValueError naming the subject and what is missing.

    With `paint_every_mm` > 0 each vessel comes 1 + `paint_copies` times: as annotated, and on
    each of `paint_copies` copies of the scan with a lesion painted every paint_every_mm of it
    (`lesions`; copy k drawn with numpy's generator of `seed`, and of (seed, k) for k >= 1),
    marked `painted`; the vessels of one copy share its painted scan. `paint_max_severity` and
    `paint_concentric` are `lesions.draw_lesions`' max_severity and concentric_share."""
    where = subject.path or "subject"
    if LUMEN not in subject.masks:
        raise ValueError(f"{where}: no masks/{LUMEN}.nii.gz to train the lumen on")
    if not subject.centerlines:
        raise ValueError(f"{where}: no centerlines.json (the lumen task casts from the centerlines)")
    check_centerlines_inside(subject)
    chosen = [c for c in subject.centerlines if names is None or c.name in names]
    missing = sorted(set(names or ()) - {c.name for c in chosen})
    if missing:
        raise ValueError(f"{where}: no vessel named {missing} (has {[c.name for c in subject.centerlines]})")
    caster = raycast.image_caster(subject.image_hu, subject.affine)
    masks = MaskRays.from_masks({LUMEN: subject.masks[LUMEN]}, subject.affine)
    rays = [vessel_rays(c) for c in chosen]
    vessels = [TrainingVessel(c.name, r.mesh.rings.origins_mm.double(), caster, masks)
               for c, r in zip(chosen, rays)]
    long_enough = [v.ring_origins_mm.shape[0] >= MIN_VIEW_RINGS for v in vessels]
    short = [v for v, ok in zip(vessels, long_enough) if not ok]
    if short and names is not None:        # asked for by name: say so rather than drop it
        raise ValueError(f"{where}: vessel '{short[0].name}' is {_length_mm(short[0]):.1f} mm long; a "
                         f"training view needs {(MIN_VIEW_RINGS - 1) * RING_SPACING_MM:g} mm of it")
    if short:
        warnings.warn(f"{where}: vessels {[v.name for v in short]} are shorter than "
                      f"{(MIN_VIEW_RINGS - 1) * RING_SPACING_MM:g} mm, a training view; left out",
                      stacklevel=2)
    kept = [v for v, ok in zip(vessels, long_enough) if ok]
    if not kept:
        raise ValueError(f"{where}: no vessel is {(MIN_VIEW_RINGS - 1) * RING_SPACING_MM:g} mm long, "
                         f"the least a training view takes")
    if paint_every_mm > 0:
        kept_rays = [r for r, ok in zip(rays, long_enough) if ok]
        seeds = [seed if k == 0 else (seed, k) for k in range(paint_copies)]
        kept = kept + painted_vessels(subject, kept, kept_rays, paint_every_mm, seeds,
                                      max_severity=paint_max_severity, concentric_share=paint_concentric)
    return kept


def vessels_for_fit(subject: io.Subject, config: LumenFitConfig,
                    names: Sequence[str] | None = None) -> list[TrainingVessel]:
    """`training_vessels` of `subject` painted as `config` says (its paint_* settings and seed)."""
    return training_vessels(subject, names, paint_every_mm=config.paint_every_mm,
                            paint_copies=config.paint_copies, seed=config.seed,
                            paint_max_severity=config.paint_max_severity,
                            paint_concentric=config.paint_concentric)


def painted_vessels(subject: io.Subject, vessels: Sequence[TrainingVessel], rays: Sequence[VesselRays],
                    every_mm: float, seeds: Sequence[int | tuple[int, int]], *,
                    max_severity: float = lesions.SEVERITY[1],
                    concentric_share: float = 0.0) -> list[TrainingVessel]:
    """`vessels` of `subject` again, once per seed of `seeds`: on a copy of its scan and lumen mask
    with a lesion painted every `every_mm` of each (`lesions.draw_lesions` with numpy's generator
    of that seed), copy after copy; `rays` are the vessels' own (vessel_rays, whose rings are
    their ring_origins_mm), and the painted radii are relative to each ring's annotated radius
    (its first-exit targets, read once for every copy)."""
    radii = [ring_radii_mm(r, lumen_targets_mm(v.masks, r)).numpy() for v, r in zip(vessels, rays)]
    origins = [v.ring_origins_mm.numpy() for v in vessels]
    lengths = [_length_mm(v) for v in vessels]
    copies = []
    for seed in seeds:
        drawn = lesions.draw_lesions(lengths, every_mm, np.random.default_rng(seed), max_severity=max_severity,
                                     concentric_share=concentric_share)
        image, mask = lesions.paint_lesions(subject.image_hu, subject.masks[LUMEN], subject.affine,
                                            origins, radii, drawn)
        caster = raycast.image_caster(image, subject.affine)
        masks = MaskRays.from_masks({LUMEN: mask}, subject.affine)
        copies += [TrainingVessel(v.name, v.ring_origins_mm, caster, masks, painted=True,
                                  lesions=tuple(d for d in drawn if d.vessel == i))
                   for i, v in enumerate(vessels)]
    return copies


def _length_mm(vessel: TrainingVessel) -> float:
    return (vessel.ring_origins_mm.shape[0] - 1) * RING_SPACING_MM


class LumenView(NamedTuple):
    rays_hu: Tensor      # (V, N_SAMPLES) the image along the crop's rays
    target_mm: Tensor    # (V,) where each ray first leaves the lumen, mm (clipped to the ray)
    graph: Mesh          # the crop's graph for the network
    length_mm: float     # the view's ray length, mm


def draw_lumen_view(vessel: TrainingVessel, config: LumenFitConfig, generator: torch.Generator,
                    cylinders: dict[int, Mesh]) -> LumenView:
    """One augmented crop of `vessel` (see the module docstring); `cylinders` keeps the straight
    graph of each ring count, so the cylinder prior computes its GEM geometry once per fit."""
    n = vessel.ring_origins_mm.shape[0]
    # a vessel shorter than a crop is used whole, down to the last ring the coarse levels keep
    length = min(config.crop_rings, 1 + COARSE_RING_STEP * ((n - 1) // COARSE_RING_STEP))
    if length < MIN_VIEW_RINGS:
        raise ValueError(f"vessel '{vessel.name}' has {n} rings ({(n - 1) * RING_SPACING_MM:.1f} mm): "
                         f"a view needs at least {COARSE_RING_STEP + 1}; leave it out of training")
    start = int(torch.randint(0, n - length + 1, (1,), generator=generator))
    offset = torch.randn(3, generator=generator, dtype=torch.float64)
    offset = offset / offset.norm() * config.jitter_mm * float(torch.rand(1, generator=generator))
    lo, hi = config.scale_range
    scale = lo + (hi - lo) * float(torch.rand(1, generator=generator))
    points = vessel.ring_origins_mm[start:start + length] + offset              # (length, 3)
    # one ring per point: on a bend the chords between rings are a little shorter than 0.5 mm
    spacing_mm = float((points[1:] - points[:-1]).norm(dim=1).sum()) / (length - 1)
    with warnings.catch_warnings():     # a sharp bend was reported once, by training_vessels
        warnings.simplefilter("ignore", UserWarning)
        crop = tube(points, config.level, radius_mm=TEMPLATE_RADIUS_MM,
                    ring_spacing_mm=spacing_mm, ray_length_mm=RAY_LENGTH_MM,
                    tangent_sigma_mm=TANGENT_SIGMA_MM)
    rings = crop.rings
    origins, directions = rings.origins_mm[rings.ring].double(), rings.directions.double()
    step_mm = STEP_MM * scale
    length_mm = N_SAMPLES * step_mm
    with torch.no_grad():
        rays = vessel.caster.sample(origins.float(), directions.float(), N_SAMPLES, step_mm)
        rays_view = VesselRays(vessel.name, crop, crop, origins, directions)
        target = lumen_targets_mm(vessel.masks, rays_view, max_mm=length_mm)
    graph = crop
    if config.prior == "cylinder":
        count = rings.origins_mm.shape[0]
        if count not in cylinders:
            cylinders[count] = cylinder(config.level, length_mm=(count - 1) * RING_SPACING_MM,
                                        radius_mm=TEMPLATE_RADIUS_MM, ring_spacing_mm=RING_SPACING_MM)
        graph = cylinders[count]
    return LumenView(rays, target, graph, length_mm)


class LumenFitLog(NamedTuple):
    losses: list[float]    # mean squared error of each step's views, mm^2
    seconds: float


def fit_lumen(model: SphereModel, vessels: Sequence[TrainingVessel], config: LumenFitConfig,
              progress: Callable[[int, float], None] | None = None) -> LumenFitLog:
    """Train `model` in place on crops of `vessels` (view i of step s: vessel (s * batch + i)
    mod len(vessels)). A step's views run as one graph (`nn.batch_graph`): the loss is the mean
    over views of each view's mean over its rays, as view by view. The device is the model's;
    views are cast on the CPU."""
    if not vessels:
        raise ValueError("vessels is empty: a fit needs at least one annotated vessel")
    device, dtype = next(model.parameters()).device, next(model.parameters()).dtype
    gen = torch.Generator().manual_seed(config.seed)
    optimiser, schedule = adamw_with_schedule(
        model.parameters(), learning_rate=config.learning_rate, betas=config.betas,
        weight_decay=config.weight_decay, warmup_steps=config.warmup_steps,
        t0_steps=config.t0_steps, t_mult=config.t_mult)
    cylinders: dict[int, Mesh] = {}

    def step_loss(step: int, _: int) -> tuple[Tensor, float]:
        views = [draw_lumen_view(vessels[(step * config.batch_size + i) % len(vessels)], config,
                                 gen, cylinders) for i in range(config.batch_size)]
        rays_hu, target_mm, length_mm, weight = _stack_views(views, device, dtype)   # (V, ...)
        graph = batch_graph([view.graph for view in views], model.graph)
        outputs, prior = model.outputs_and_prior(rays_hu, graph)                      # (V, 1)

        def view_mean_sq(radius: Tensor) -> Tensor:   # mean over views of each view's MSE, mm^2
            return (weight * (radius[:, 0] * length_mm - target_mm) ** 2).sum()

        loss = view_mean_sq(outputs)
        reported = loss.item()
        if prior is not None and config.prior_weight > 0:      # the graph's own radius, trained too
            loss = loss + config.prior_weight * view_mean_sq(prior)
        if prior is not None and config.evidence_weight > 0:   # the ray's own edge, wherever it is
            evidence = model.evidence_loss(rays_hu, (target_mm / length_mm)[:, None], weight)
            loss = loss + config.evidence_weight * evidence
        return loss, reported

    start = time.perf_counter()
    model.train()
    losses = optimise(optimiser, schedule, config.steps, 1, step_loss, progress)
    return LumenFitLog(losses, time.perf_counter() - start)


def _stack_views(views: Sequence[LumenView], device: torch.device,
                 dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The views' rays (V, S) in HU, targets (V,) mm, ray lengths (V,) mm and ray weights (V,)
    (1 / (rays of its view * views), so a weighted sum is the mean of the views' means), stacked
    view after view, in `dtype` on `device`."""
    counts = torch.tensor([view.rays_hu.shape[0] for view in views])                    # (B,)
    length_mm = torch.tensor([view.length_mm for view in views], dtype=torch.float64)
    length_mm = length_mm.repeat_interleave(counts)                                       # (V,)
    weight = (1.0 / (counts * len(views))).to(torch.float64).repeat_interleave(counts)   # (V,)
    rays_hu = torch.cat([view.rays_hu for view in views]).to(device, dtype)
    return (rays_hu, torch.cat([view.target_mm for view in views]).to(device, dtype),
            length_mm.to(device, dtype), weight.to(device, dtype))


class LumenPrediction(NamedTuple):
    radii_mm: dict[str, Tensor]     # vessel -> (V,) radius along each ray, mm
    surfaces: dict[str, Mesh]       # vessel -> lumen surface, world mm (open ends)
    mask: np.ndarray                # (I, J, K) bool union of the vessels on the subject's grid


@torch.no_grad()
def predict_lumen(model: SphereModel, subject: io.Subject, prior: str = "tube", *,
                  level: int = LEVEL, triangulation: str = "right") -> LumenPrediction:
    """The fitted tube model on every vessel of `subject`: rays along its whole centerline, on
    the tube of `triangulation` ("right", what the fit trains on, or "equilateral": odd rings
    turned by half an angle step, the same network on that graph)."""
    if not subject.centerlines:
        raise ValueError(f"{subject.path or 'subject'}: no centerlines.json (the lumen task casts "
                         f"from the centerlines)")
    check_centerlines_inside(subject)
    model.eval()
    device = next(model.parameters()).device
    caster = raycast.image_caster(subject.image_hu, subject.affine)
    radii, surfaces = {}, {}
    for centerline in subject.centerlines:
        rays = vessel_rays(centerline, prior, level=level, triangulation=triangulation)
        hu = caster.sample(rays.origins_mm.float(), rays.directions.float(), N_SAMPLES, STEP_MM)
        r = model(hu.to(device), rays.graph)[:, 0].double().cpu() * RAY_LENGTH_MM
        if not torch.isfinite(r).all():
            raise ValueError(f"{subject.path or 'subject'}: vessel '{centerline.name}': the network "
                             f"gave non-finite radii; does the image hold NaN or inf voxels?")
        radii[centerline.name] = r.clamp(0.0, RAY_LENGTH_MM)
        surfaces[centerline.name] = lumen_surface(rays, radii[centerline.name])
    mask = lumen_mask(list(surfaces.values()), subject.affine, subject.image_hu.shape)
    return LumenPrediction(radii, surfaces, mask)
