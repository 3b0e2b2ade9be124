"""The LV cavity and myocardium: two nested surfaces from one ray per vertex from the LV landmark.

Chapter "One-shot LV and myocardium" (paper "Left ventricle cavity and myocardium segmentation").
Per ray the network predicts the endocardial radius r_in and the myocardial thickness r_myo; the
epicardium is r_out = r_in + r_myo. The thickness is |raw output|, so it is never negative and
the endocardium never lies outside the epicardium, ray by ray and (since a star-shaped triangle's
radius along any direction grows with each corner's radius) on the whole surface. Rays that
leave through the mitral or aortic valve cross no myocardium: their thickness target is 0.

Loss (mm):
    L = L_lv + L_myo + LAMBDA_OUT * L_out
    L_lv  = 1/K sum_v |r_in_v - r^_in_v|
    L_myo = 1/|M| sum_{v in M} |r_myo_v - r^_myo_v| + 1/(K - |M|) sum_{v not in M} r^_myo_v
    L_out = 1/K sum_v |r_out_v - (r^_in_v + r^_myo_v)|
with M the rays whose reference wall is at least MIN_WALL_MM thick (the balanced term of van
Herten et al. 2023: the valve rays, a small minority, weigh as much as the wall rays).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from wof_teach.augment import ViewRanges
from wof_teach.baselines import ball_mask, equivalent_radius_mm
from wof_teach.tasks.base import MaskRays, SphereTask, mean_or_zero

CAVITY, MYOCARDIUM = "lv_cavity", "lv_myocardium"
ENDOCARDIUM, EPICARDIUM = "lv_endocardium", "lv_epicardium"
HEART = "lv_epicardium_region"     # cavity and myocardium together: the inside of the epicardium
LAMBDA_OUT = 1.0                   # weight of the epicardium term: the paper leaves it open
MIN_WALL_MM = 1.0                  # thinner reference walls count as "no myocardium" (valves);
                                   # predicted walls thinner than this are dropped from the masks


class LVMyoTask(SphereTask):
    name = "lv-myo"
    landmark = "lv_center"
    structures = (CAVITY, MYOCARDIUM)
    outputs = ("r_in", "r_myo")
    views = ViewRanges(shift_mm=10.0, scale_range=(0.7, 1.4))     # appendix A.3 (Myocardium)

    def mask_rays(self, masks: dict[str, np.ndarray], affine: np.ndarray) -> MaskRays:
        heart = np.logical_or(masks[CAVITY], masks[MYOCARDIUM])
        return MaskRays.from_masks({CAVITY: masks[CAVITY], HEART: heart}, affine)

    def targets_mm(self, masks: MaskRays, origins: Tensor, directions: Tensor, max_mm: float,
                   step_mm: float) -> Tensor:
        """(R, 3) r_in, r_myo, r_out, mm: where each ray last leaves the cavity and the epicardium."""
        r_in = masks.exit_mm(CAVITY, origins, directions, max_mm, step_mm)               # (R,)
        r_out = masks.exit_mm(HEART, origins, directions, max_mm, step_mm).maximum(r_in)  # (R,)
        return torch.stack([r_in, r_out - r_in, r_out], dim=1)                           # (R, 3)

    def loss(self, prediction_mm: Tensor, target_mm: Tensor) -> Tensor:
        return self.loss_terms(prediction_mm, target_mm).sum()

    def loss_terms(self, prediction_mm: Tensor, target_mm: Tensor) -> Tensor:
        """(3,) L_lv, L_myo and LAMBDA_OUT * L_out, mm, of outputs (R, 2) against targets (R, 3)."""
        r_in_hat, r_myo_hat = prediction_mm[:, 0], prediction_mm[:, 1].abs()           # (R,) each
        r_in, r_myo, r_out = target_mm.unbind(dim=1)                                     # (R,) each
        wall = r_myo >= MIN_WALL_MM                                                      # (R,) the set M
        l_lv = (r_in - r_in_hat).abs().mean()
        l_myo = mean_or_zero((r_myo - r_myo_hat)[wall].abs()) + mean_or_zero(r_myo_hat[~wall])
        l_out = (r_out - (r_in_hat + r_myo_hat)).abs().mean()
        return torch.stack([l_lv, l_myo, LAMBDA_OUT * l_out])

    def radii_mm(self, prediction_mm: Tensor) -> dict[str, Tensor]:
        r_in = prediction_mm[:, 0].clamp(min=0.0)                                        # (R,)
        r_myo = prediction_mm[:, 1].abs()                                                # (R,)
        r_myo = torch.where(r_myo >= MIN_WALL_MM, r_myo, torch.zeros_like(r_myo))        # valves: no wall
        return {ENDOCARDIUM: r_in, EPICARDIUM: r_in + r_myo}

    def masks_from_surfaces(self, surfaces: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        endo, epi = surfaces[ENDOCARDIUM], surfaces[EPICARDIUM]
        return {CAVITY: endo, MYOCARDIUM: epi & ~endo}

    def trivial_masks(self, train_masks: dict[str, np.ndarray], train_affine: np.ndarray,
                      landmark_mm: np.ndarray, affine: np.ndarray,
                      shape: tuple[int, int, int]) -> dict[str, np.ndarray]:
        """A ball of the training cavity's volume, and the shell from it out to the ball of the
        cavity + myocardium volume."""
        r_cavity = equivalent_radius_mm(train_masks[CAVITY], train_affine)
        r_heart = equivalent_radius_mm(train_masks[CAVITY] | train_masks[MYOCARDIUM], train_affine)
        cavity = ball_mask(landmark_mm, r_cavity, affine, shape)
        return {CAVITY: cavity, MYOCARDIUM: ball_mask(landmark_mm, r_heart, affine, shape) & ~cavity}
