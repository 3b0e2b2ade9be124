"""The intra-pericardial space: one radius per ray from the pericardium landmark.

Chapter "One-shot pericardium" (paper "Intra-pericardial space segmentation"): the network
regresses each ray's radius with the mean absolute error, L_peri = 1/K sum_v |r_v - r^_v|.
`RadiusTask` is the same for any one structure seen from one landmark (chapter "Message passing"
fits it to the pericardium in a few steps).
"""

from __future__ import annotations

import numpy as np
from torch import Tensor

from wof_teach.augment import ViewRanges
from wof_teach.baselines import ball_mask, equivalent_radius_mm
from wof_teach.tasks.base import MaskRays, SphereTask

PAPER_VIEWS = ViewRanges(shift_mm=40.0, scale_range=(0.7, 1.4))     # appendix A.3 (Pericardium)


class RadiusTask(SphereTask):
    """One star-shaped structure: one radius per ray, mean absolute error.

    Args:
        structure: the mask it trains on and the surface/mask it predicts, e.g. "pericardium".
        landmark: the landmarks.json key its rays start from.
        name: the task's name (the command's --task).
        views: its augmentation.
    """

    outputs = ("r",)

    def __init__(self, structure: str, landmark: str, *, name: str, views: ViewRanges = PAPER_VIEWS) -> None:
        self.structure, self.landmark, self.name, self.views = structure, landmark, name, views
        self.structures = (structure,)

    def targets_mm(self, masks: MaskRays, origins: Tensor, directions: Tensor, max_mm: float,
                   step_mm: float) -> Tensor:
        return masks.exit_mm(self.structure, origins, directions, max_mm, step_mm)[:, None]   # (R, 1)

    def loss(self, prediction_mm: Tensor, target_mm: Tensor) -> Tensor:
        return (prediction_mm - target_mm).abs().mean()

    def radii_mm(self, prediction_mm: Tensor) -> dict[str, Tensor]:
        return {self.structure: prediction_mm[:, 0].clamp(min=0.0)}

    def masks_from_surfaces(self, surfaces: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {self.structure: surfaces[self.structure]}

    def trivial_masks(self, train_masks: dict[str, np.ndarray], train_affine: np.ndarray,
                      landmark_mm: np.ndarray, affine: np.ndarray,
                      shape: tuple[int, int, int]) -> dict[str, np.ndarray]:
        radius = equivalent_radius_mm(train_masks[self.structure], train_affine)
        return {self.structure: ball_mask(landmark_mm, radius, affine, shape)}


class PericardiumTask(RadiusTask):
    def __init__(self) -> None:
        super().__init__("pericardium", "pericardium_center", name="pericardium", views=PAPER_VIEWS)
