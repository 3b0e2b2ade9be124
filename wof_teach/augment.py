"""Draw the augmented views that one-shot training and MAE pretraining both learn from.

Chapters "Message passing" and "Spherical MAE" (appendix A.2, A.3). A view is the template's rays
cast from a seed moved off the landmark (world mm), turned by a uniformly random rotation, and
zoomed: the sampling step is multiplied by `scale`, so a scale above 1 makes the anatomy look
smaller along the rays. Optionally (not in the paper) the view is warped by a smooth 1-D sine
displacement (`SineWarp`), which changes the anatomy's proportions (an LV's length against its
width, where the valve sits along it) where a zoom keeps them. Every draw takes its randomness
from the caller's generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor


@dataclass(frozen=True)
class ViewRanges:
    """How far views may stray from the annotated pose (appendix A.3's augmentation table)."""

    shift_mm: float = 40.0                            # seed offset per axis, uniform in +-shift_mm
    scale_range: tuple[float, float] = (0.7, 1.4)     # RandomScale
    rotate: bool = True                               # RandomRotate "any"
    # Intensity draws (not in the paper; off by default): HU -> HU * gain + offset + noise, so a
    # fit on one scan meets other contrast protocols, scanners and noise levels.
    gain_range: tuple[float, float] = (1.0, 1.0)      # contrast gain about 0 HU (water)
    offset_hu: float = 0.0                            # offset, uniform in +-offset_hu
    noise_hu: float = 0.0                             # Gaussian noise, std uniform in [0, noise_hu]
    # Shape draws (not in the paper; off by default): a SineWarp of amplitude uniform in
    # [0, warp_mm] and wavelength uniform in warp_wavelength_mm.
    warp_mm: float = 0.0
    warp_wavelength_mm: tuple[float, float] = (80.0, 160.0)

    @property
    def changes_intensity(self) -> bool:
        return self.gain_range != (1.0, 1.0) or self.offset_hu > 0 or self.noise_hu > 0

    def __post_init__(self) -> None:
        if not self.shift_mm >= 0:
            raise ValueError(f"shift_mm must be at least 0, got {self.shift_mm}")
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"scale_range must be (low, high) with 0 < low <= high, got {self.scale_range}")
        if not (0 < self.gain_range[0] <= self.gain_range[1] and self.offset_hu >= 0 and self.noise_hu >= 0):
            raise ValueError(f"gain_range must be (low, high) with 0 < low <= high and offset_hu, noise_hu "
                             f"at least 0; got {self.gain_range}, {self.offset_hu}, {self.noise_hu}")
        w_lo, w_hi = self.warp_wavelength_mm
        if not (self.warp_mm >= 0 and 0 < w_lo <= w_hi):
            raise ValueError(f"warp_mm must be at least 0 and warp_wavelength_mm (low, high) with 0 < low <= high, "
                             f"got {self.warp_mm}, {self.warp_wavelength_mm}")
        if 2 * math.pi * self.warp_mm / w_lo > MAX_WARP_SLOPE:
            raise ValueError(f"warp_mm {self.warp_mm} with wavelengths from {w_lo} mm folds space: the "
                             f"warp's slope 2 pi warp_mm / wavelength must stay at most {MAX_WARP_SLOPE}")


MAX_WARP_SLOPE = 0.5    # |d displacement / d position| of a SineWarp: below 1 it never folds space


class SineWarp(NamedTuple):
    """x -> x + amplitude sin(2 pi (axis . x) / wavelength + phase) axis, world mm.

    A displacement along one axis that varies along that same axis: the anatomy is stretched in
    some slabs and squeezed in others (by at most 2 pi amplitude / wavelength, MAX_WARP_SLOPE),
    so proportions along the axis change and nothing folds. The view's rays stay straight in the
    view and read the scan, image and masks alike, at the warped points.
    """

    axis: Tensor            # (3,) float64 unit vector
    amplitude_mm: float
    wavelength_mm: float
    phase_rad: float

    def __call__(self, points_mm: Tensor) -> Tensor:
        """(..., 3) world mm -> (..., 3) the points the view reads, world mm."""
        axis = self.axis.to(points_mm)
        along = points_mm @ axis                                                     # (...)
        shift = self.amplitude_mm * torch.sin(2 * math.pi * along / self.wavelength_mm + self.phase_rad)
        return points_mm + shift[..., None] * axis


class View(NamedTuple):
    """One augmented pose of the template's rays."""

    rotation: Tensor      # (3, 3) float64, template frame -> world
    shift_mm: Tensor      # (3,) float64, seed offset from the landmark, world mm
    scale: float          # zoom: the sampling step is step_mm * scale
    gain: float = 1.0     # intensities HU * gain + offset_hu (+ noise, see `view_intensities`)
    offset_hu: float = 0.0
    noise_hu: float = 0.0  # standard deviation of the added Gaussian noise, HU
    warp: SineWarp | None = None   # where the view reads the scan (None: at the rays' own points)


IDENTITY_VIEW = View(torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64), 1.0)


def random_rotation(generator: torch.Generator, dtype: torch.dtype = torch.float64) -> Tensor:
    """A uniformly random 3D rotation (3, 3): QR of a Gaussian matrix with the signs fixed.

    Fixing the signs of R's diagonal makes Q Haar-distributed on O(3); flipping one column when
    det Q = -1 keeps it a proper rotation (still uniform on SO(3)).
    """
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=generator, dtype=dtype))
    q = q * torch.sign(torch.diagonal(r))[None, :]
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def draw_view(ranges: ViewRanges, generator: torch.Generator) -> View:
    """One view: shift uniform per axis in +-shift_mm, a random rotation, scale uniform in range.

    The draws happen in a fixed order (shift, rotation, scale, then the intensity draws only when
    `ranges` asks for them, then the warp's only when it does) so a seed gives the same views
    however the caller uses them, and turning a later draw on leaves the earlier ones as they were.
    """
    shift_mm = (torch.rand(3, generator=generator, dtype=torch.float64) * 2 - 1) * ranges.shift_mm
    rotation = random_rotation(generator) if ranges.rotate else torch.eye(3, dtype=torch.float64)
    lo, hi = ranges.scale_range
    scale = lo + (hi - lo) * float(torch.rand(1, generator=generator))            # float32 draw, as before
    view = View(rotation, shift_mm, scale)
    if ranges.changes_intensity:
        u = torch.rand(3, generator=generator, dtype=torch.float64)               # gain, offset, noise
        g_lo, g_hi = ranges.gain_range
        view = view._replace(gain=g_lo + (g_hi - g_lo) * float(u[0]),
                             offset_hu=(2 * float(u[1]) - 1) * ranges.offset_hu,
                             noise_hu=float(u[2]) * ranges.noise_hu)
    if ranges.warp_mm > 0:
        view = view._replace(warp=draw_warp(ranges, generator))
    return view


def draw_warp(ranges: ViewRanges, generator: torch.Generator) -> SineWarp:
    """A SineWarp: a uniformly random axis, amplitude uniform in [0, warp_mm], wavelength uniform
    in warp_wavelength_mm, phase uniform in [0, 2 pi)."""
    axis = torch.randn(3, generator=generator, dtype=torch.float64)
    u = torch.rand(3, generator=generator, dtype=torch.float64)                   # amplitude, wavelength, phase
    w_lo, w_hi = ranges.warp_wavelength_mm
    return SineWarp(axis / axis.norm(), float(u[0]) * ranges.warp_mm, w_lo + (w_hi - w_lo) * float(u[1]),
                    2 * math.pi * float(u[2]))


def view_intensities(view: View, rays_hu: Tensor, generator: torch.Generator) -> Tensor:
    """The view's intensity change applied to sampled rays (R, S), HU -> HU.

    The noise is drawn per sample from `generator` (only when view.noise_hu > 0).
    """
    out = rays_hu * view.gain + view.offset_hu
    if view.noise_hu > 0:
        out = out + view.noise_hu * torch.randn(rays_hu.shape, generator=generator, dtype=rays_hu.dtype)
    return out


def view_rays(view: View, directions: Tensor, seed_mm: Tensor) -> tuple[Tensor, Tensor]:
    """The view's rays: origins (V, 3) at seed + shift, world mm, and turned directions (V, 3).

    Args:
        view: the pose.
        directions: (V, 3) unit template directions, template frame.
        seed_mm: (3,) the landmark, world mm.
    """
    world = directions.to(torch.float64) @ view.rotation.T                      # (V, 3)
    origin = torch.as_tensor(seed_mm, dtype=torch.float64) + view.shift_mm      # (3,)
    return origin.expand_as(world), world
