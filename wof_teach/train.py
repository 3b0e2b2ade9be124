"""One-shot training: fit a ray encoder and a graph network to the radii of one annotated scan.

Chapter "Message passing" (the first end-to-end fit). World mm throughout. Every step casts the
template's rays from an augmented seed (moved, turned and scaled, appendix A.3), reads the
reference radii off the training mask along the same rays, and regresses them (mean absolute
error, as in the paper) in units of the ray length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from wof_teach import io, raycast
from wof_teach.surfaces import mesh_from_radii, voxelize
from wof_teach.priors import Mesh, icosphere


@dataclass(frozen=True)
class FitConfig:
    """How a one-shot fit runs. The paper's values are noted; teaching defaults are smaller."""

    steps: int = 150                    # optimisation steps, one augmented view each
    learning_rate: float = 1e-3         # paper: 0.01 with AdamW and a cosine schedule
    weight_decay: float = 1e-4
    level: int = 4                      # icosphere level of the template (paper: 4)
    n_samples: int = raycast.SPHERE_SAMPLES
    step_mm: float = raycast.SPHERE_STEP_MM
    shift_mm: float = 10.0              # seed displacement per axis, uniform in +-shift (paper: 40)
    scale_range: tuple[float, float] = (0.7, 1.4)   # paper: RandomScale [0.7, 1.4]
    seed: int = 0


CT_WINDOW_HU = (-1000.0, 1000.0)        # lung to contrast: the range the structures live in


class SphereModel(nn.Module):
    """Ray encoder then a graph network: rays (V, S) of one template -> radii (V,) / ray length."""

    def __init__(self, encoder: nn.Module, graph: nn.Module) -> None:
        super().__init__()
        self.encoder, self.graph = encoder, graph

    def forward(self, rays_hu: Tensor, mesh: Mesh) -> Tensor:
        x = self.encoder(raycast.normalize_hu(rays_hu, CT_WINDOW_HU))        # (V, C)
        return self.graph(x, mesh)[:, 0]                                     # (V,)


class FitLog(NamedTuple):
    losses: list[float]           # mean absolute error per step, fraction of the ray length


def random_rotation(generator: torch.Generator, dtype: torch.dtype = torch.float64) -> Tensor:
    """A uniformly random 3D rotation (QR of a Gaussian matrix, signs fixed), (3, 3)."""
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=generator, dtype=dtype))
    q = q * torch.sign(torch.diagonal(r))[None, :]
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def fit_sphere(model: SphereModel, subject: io.Subject, structure: str, landmark: str,
               config: FitConfig = FitConfig(), progress: Callable[[int, float], None] | None = None) -> FitLog:
    """Fit `model` to one subject: rays from its landmark, radii from its mask of `structure`.

    Args:
        model: encoder + graph network, trained in place.
        subject: the one annotated scan (needs masks/<structure> and landmarks/<landmark>).
        structure: e.g. "pericardium".
        landmark: e.g. "pericardium_center".
        config: steps, augmentation and optimiser settings.
        progress: called as progress(step, loss) after every step (e.g. a tqdm update).
    """
    if structure not in subject.masks:
        raise ValueError(f"{subject.path or 'subject'}: no mask {structure!r} to train on "
                         f"(has {sorted(subject.masks)})")
    if landmark not in subject.landmarks_mm:
        raise ValueError(f"{subject.path or 'subject'}: no landmark {landmark!r} (has {sorted(subject.landmarks_mm)})")
    gen = torch.Generator().manual_seed(config.seed)
    mesh = icosphere(config.level, dtype=torch.float64)
    volume = torch.as_tensor(subject.image_hu, dtype=torch.float32)
    mask = torch.as_tensor(subject.masks[structure])
    affine = torch.as_tensor(subject.affine, dtype=torch.float64)
    caster = raycast.RayCaster(volume, affine)
    seed0 = torch.as_tensor(subject.landmarks_mm[landmark], dtype=torch.float64)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.steps)   # paper: cosine decay
    losses = []
    model.train()
    for step in range(config.steps):
        shift = (torch.rand(3, generator=gen, dtype=torch.float64) * 2 - 1) * config.shift_mm
        lo, hi = config.scale_range
        scale = lo + (hi - lo) * float(torch.rand(1, generator=gen))
        directions = mesh.sphere.directions @ random_rotation(gen).T                     # (V, 3)
        origins = (seed0 + shift).expand_as(directions)
        step_mm = config.step_mm * scale                                                # zoom the image
        length_mm = config.n_samples * step_mm
        with torch.no_grad():
            rays = caster.sample(origins.float(), directions.float(), config.n_samples, step_mm)
            target = raycast.radii_from_mask(mask, affine, origins, directions, max_mm=length_mm,
                                             step_mm=min(0.25, step_mm / 2)).radii_mm / length_mm
        # The turned template; its hierarchy (indices only) still holds, for GEM-UNet's pooling.
        prediction = model(rays, Mesh(directions.float(), mesh.faces, hierarchy=mesh.hierarchy))
        loss = (prediction - target.float()).abs().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(loss.item())
        if progress is not None:
            progress(step, losses[-1])
    return FitLog(losses)


@torch.no_grad()
def predict_sphere(model: SphereModel, subject: io.Subject, landmark: str,
                   config: FitConfig = FitConfig()) -> tuple[Mesh, np.ndarray]:
    """The fitted model on a new subject: its mesh (world mm) and that mesh as a mask on its grid."""
    if landmark not in subject.landmarks_mm:
        raise ValueError(f"{subject.path or 'subject'}: no landmark {landmark!r} (has {sorted(subject.landmarks_mm)})")
    model.eval()
    template = icosphere(config.level, dtype=torch.float64)
    seed = torch.as_tensor(subject.landmarks_mm[landmark], dtype=torch.float64)
    origins, directions = raycast.template_rays(template, seed)
    caster = raycast.RayCaster(torch.as_tensor(subject.image_hu, dtype=torch.float32),
                               torch.as_tensor(subject.affine, dtype=torch.float64))
    rays = caster.sample(origins.float(), directions.float(), config.n_samples, config.step_mm)
    fraction = model(rays, Mesh(directions.float(), template.faces, hierarchy=template.hierarchy))
    fraction = fraction.double().clamp(min=0.0)
    radii_mm = fraction * config.n_samples * config.step_mm
    mesh = mesh_from_radii(template, origins, directions, radii_mm)
    return mesh, voxelize(mesh, subject.affine, subject.shape)
