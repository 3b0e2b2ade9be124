"""What a one-shot sphere task is: rays from a landmark, per-ray targets, a loss, meshes and masks.

Chapters "One-shot pericardium" and "One-shot LV and myocardium". Every task casts the icosphere's
rays from one landmark (world mm). The network predicts, per ray, `n_outputs` numbers in units of
the ray's length (so a zoomed view asks for the same numbers), which the engine scales to mm; a
task turns them into radii (mm),
nested meshes and masks on the image grid. Training, prediction, the command and the chapters
look a task up by name (`tasks.get_task`) instead of branching on it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from wof_teach import baselines, raycast
from wof_teach.augment import ViewRanges
from wof_teach.priors import Mesh
from wof_teach.surfaces import mesh_from_radii, voxelize


@dataclass(frozen=True)
class MaskRays:
    """Training masks made ready for casting, one RayCaster (0/1 values, fill 0) per name, read
    through a view's warp when one is set (`warped`)."""

    casters: dict[str, raycast.RayCaster]
    warp: Callable[[Tensor], Tensor] | None = None

    @classmethod
    def from_masks(cls, masks: dict[str, np.ndarray], affine: np.ndarray) -> MaskRays:
        """Casters for each mask (I, J, K) bool on the grid of `affine` (4, 4), voxel -> mm."""
        a = torch.as_tensor(affine, dtype=torch.float64)
        return cls({name: raycast.RayCaster(torch.as_tensor(m, dtype=torch.float32), a, fill=0.0)
                    for name, m in masks.items()})

    def exit_mm(self, name: str, origins: Tensor, directions: Tensor, max_mm: float,
                step_mm: float) -> Tensor:
        """(R,) where each ray last leaves mask `name`, mm (see raycast.exit_radii)."""
        return raycast.exit_radii(self.casters[name], origins, directions, max_mm, step_mm, warp=self.warp)

    def warped(self, warp: Callable[[Tensor], Tensor] | None) -> MaskRays:
        """The same masks read through `warp` (augment.SineWarp), as the view's image is."""
        return MaskRays(self.casters, warp)


class SphereTask(ABC):
    """One structure (or a nested pair) meshed by moving icosphere vertices along their rays."""

    name: str                     # the command's --task value, e.g. "lv-myo"
    landmark: str                 # landmarks.json key the rays start from
    structures: tuple[str, ...]   # masks needed for training and written by prediction
    outputs: tuple[str, ...]      # what the network predicts per ray, e.g. ("r_in", "r_myo")
    views: ViewRanges             # the paper's augmentation for this task (appendix A.3)

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    def mask_rays(self, masks: dict[str, np.ndarray], affine: np.ndarray) -> MaskRays:
        """The training masks this task reads targets from, ready for casting."""
        return MaskRays.from_masks({s: masks[s] for s in self.structures}, affine)

    @abstractmethod
    def targets_mm(self, masks: MaskRays, origins: Tensor, directions: Tensor, max_mm: float,
                   step_mm: float) -> Tensor:
        """(R, n_outputs) reference values per ray, mm, read off the training masks.

        Rays that start outside a structure or end inside it get the clipped values of
        raycast.exit_radii (0 and max_mm), never an error: augmentation makes both happen.
        """

    @abstractmethod
    def loss(self, prediction_mm: Tensor, target_mm: Tensor) -> Tensor:
        """Scalar loss (mm) of network outputs (R, n_outputs), already scaled from units of the
        ray length to mm, against targets_mm (R, T)."""

    @abstractmethod
    def radii_mm(self, prediction_mm: Tensor) -> dict[str, Tensor]:
        """Surface name -> (R,) radii, mm, from outputs (R, n_outputs) in mm; non-negative, nested."""

    @abstractmethod
    def masks_from_surfaces(self, surfaces: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Structure -> (I, J, K) bool mask from the voxelised surfaces (surface -> bool mask)."""

    @abstractmethod
    def trivial_masks(self, train_masks: dict[str, np.ndarray], train_affine: np.ndarray,
                      landmark_mm: np.ndarray, affine: np.ndarray,
                      shape: tuple[int, int, int]) -> dict[str, np.ndarray]:
        """The trivial predictor fitted on one training scan, placed at a new scan's landmark.

        Structure -> (I, J, K) bool on the new grid (`affine`, `shape`): balls of the training
        structures' equivalent radii (baselines.equivalent_radius_mm) around `landmark_mm` (3,),
        world mm. Every one-shot figure stands beside it.
        """

    def surfaces(self, template: Mesh, origins: Tensor, directions: Tensor,
                 radii_mm: dict[str, Tensor]) -> dict[str, Mesh]:
        """Surface name -> the template moved to its radii (world mm, the template's faces)."""
        return {name: mesh_from_radii(template, origins, directions, r) for name, r in radii_mm.items()}

    def masks(self, surfaces: dict[str, Mesh], affine: np.ndarray, shape: tuple[int, int, int]) -> dict[str, np.ndarray]:
        """Structure -> (I, J, K) bool mask on the image grid of `affine`/`shape`."""
        return self.masks_from_surfaces({n: voxelize(m, affine, shape) for n, m in surfaces.items()})


def mean_or_zero(values: Tensor) -> Tensor:
    """The mean of `values`, or a zero (keeping the graph) when there are none."""
    return values.mean() if values.numel() else values.sum()
