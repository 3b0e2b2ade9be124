"""Cast rays through a CT volume and sample intensities along them; reference radii along rays.

Chapter "Ray casting". Positions are world mm (the image affine's frame) unless named *_vox.
A ray is origin + t * direction with t in mm; sample k sits at t = k * step_mm, k = 1..n_samples
(the origin itself is not sampled).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

if TYPE_CHECKING:
    from wof_teach.priors import Mesh

AIR_HU = -1024.0
SPHERE_SAMPLES, SPHERE_STEP_MM = 256, 0.5        # the paper's sphere rays: 128 mm from the seed
TUBE_SAMPLES, TUBE_STEP_MM = 32, 0.2             # the paper's tube rays: 6.4 mm from the centerline
HU_WINDOW = (-1024.0, 3071.0)
CT_WINDOW_HU = (-1000.0, 1000.0)                # lung to contrast: the networks' input window
UNIT_TOL = 1e-3                                  # |direction| must be 1 within this
MASK_LEVEL = 0.5                                 # a mask's surface: where its interpolation crosses 0.5
MARCH_STEP_MM = 0.25
BISECTIONS = 40


class RayCaster:
    """A CT volume made ready for repeated trilinear sampling along rays.

    Outside the volume the image continues with the value `fill` (interpolation included), as
    scipy.ndimage.map_coordinates(order=1, mode="grid-constant", cval=fill) does. Sampling is
    differentiable with respect to the volume and runs on the volume's device and dtype.

    Args:
        volume: (I, J, K) intensities (HU), indexed like the affine's columns, or (B, I, J, K)
            for B subjects of the same shape.
        affine: (4, 4) voxel index -> world mm, or (B, 4, 4).
        fill: value outside the volume, HU.
    """

    def __init__(self, volume: Tensor, affine: Tensor, fill: float = AIR_HU) -> None:
        volume = torch.as_tensor(volume)
        if volume.ndim not in (3, 4):
            raise ValueError(f"volume must be (I, J, K) or (B, I, J, K), got shape {tuple(volume.shape)}")
        if not volume.is_floating_point():
            volume = volume.float()
        self.batched = volume.ndim == 4
        volume = volume if self.batched else volume[None]
        affine = torch.as_tensor(affine, dtype=torch.float64, device=volume.device)
        affine = affine if affine.ndim == 3 else affine[None].expand(len(volume), 4, 4)
        if affine.shape != (len(volume), 4, 4):
            raise ValueError(f"affine must be (4, 4) or ({len(volume)}, 4, 4), got {tuple(affine.shape)}")
        if torch.any(torch.linalg.det(affine[:, :3, :3]).abs() < 1e-12):
            raise ValueError("affine is singular: its 3x3 part maps voxels to a plane or a line")
        self.fill = float(fill)
        self.shape = tuple(volume.shape[1:])
        # Sample (volume - fill) with zero padding, then add fill back: outside reads fill.
        self._shifted = (volume - self.fill)[:, None]                            # (B, 1, I, J, K)
        self._world_to_grid = _world_to_grid(affine, self.shape)                 # (B, 3, 4)

    def sample(self, origins: Tensor, directions: Tensor, n_samples: int, step_mm: float,
               warp: Callable[[Tensor], Tensor] | None = None) -> Tensor:
        """Intensities at origin + k * step_mm * direction, k = 1..n_samples.

        Args:
            origins: (R, 3) ray starts, world mm (or (B, R, 3) for a batched volume).
            directions: (R, 3) unit vectors, world frame (or (B, R, 3)).
            n_samples: points per ray.
            step_mm: spacing between points, mm.
            warp: where to read instead of each point: (..., 3) world mm -> (..., 3) world mm
                (e.g. augment.SineWarp); None reads the points themselves.

        Returns:
            (R, n_samples) trilinear samples (or (B, R, n_samples)), in the volume's dtype.
        """
        origins, directions = self._check_rays(origins, directions, n_samples, step_mm)
        dtype = self._shifted.dtype
        m = self._world_to_grid.to(dtype)                                         # (B, 3, 4)
        k = torch.arange(1, n_samples + 1, dtype=dtype, device=origins.device)                 # (S,)
        if warp is None:    # in grid coordinates directly: one multiply-add per sample
            g0 = torch.einsum("bij,brj->bri", m[:, :, :3], origins.to(dtype)) + m[:, None, :, 3]   # (B, R, 3)
            gd = torch.einsum("bij,brj->bri", m[:, :, :3], directions.to(dtype)) * step_mm         # (B, R, 3)
            grid = torch.addcmul(g0[:, :, None], k[None, None, :, None], gd[:, :, None])          # (B, R, S, 3)
        else:
            points = origins[:, :, None] + (k * step_mm)[None, None, :, None].to(origins) * directions[:, :, None]
            grid = torch.einsum("bij,brsj->brsi", m[:, :, :3], warp(points).to(dtype)) + m[:, None, None, :, 3]
        out = _grid_sample_parallel(self._shifted, grid)                                       # (B, R, S)
        out = out + self.fill
        return out if self.batched else out[0]

    def sample_grid(self, affine: Tensor, shape: tuple[int, int, int]) -> Tensor:
        """Intensities at every voxel centre of another grid (resampling), trilinear.

        The grid's voxel rows along its last axis are cast as rays: row (i, j) starts one voxel
        before (i, j, 0) and takes shape[2] steps of that axis's length.

        Args:
            affine: (4, 4) the other grid's voxel index -> world mm (any orientation, spacing).
            shape: its (I, J, K).

        Returns:
            (I, J, K) samples (or (B, I, J, K) for a batched volume), in the volume's dtype.
        """
        affine = torch.as_tensor(affine, dtype=torch.float64)
        ni, nj, nk = (int(n) for n in shape)
        column = affine[:3, 2]                                                    # (3,) mm per k step
        step_mm = float(column.norm())
        ij = torch.cartesian_prod(torch.arange(ni, dtype=torch.float64),
                                  torch.arange(nj, dtype=torch.float64)).reshape(-1, 2)   # (I*J, 2)
        origins = ij @ affine[:3, :2].T + affine[:3, 3] - column                  # (I*J, 3), at k = -1
        directions = (column / step_mm).expand_as(origins)                         # (I*J, 3)
        if self.batched:
            b = self._shifted.shape[0]
            origins, directions = origins.expand(b, -1, -1), directions.expand(b, -1, -1)
        out = self.sample(origins, directions, nk, step_mm)                       # ([B,] I*J, K)
        return out.reshape(*out.shape[:-2], ni, nj, nk)

    def _check_rays(self, origins: Tensor, directions: Tensor, n_samples: int,
                    step_mm: float) -> tuple[Tensor, Tensor]:
        device = self._shifted.device
        origins = torch.as_tensor(origins, device=device)
        directions = torch.as_tensor(directions, device=device)
        if origins.shape != directions.shape or origins.shape[-1] != 3:
            raise ValueError(f"origins {tuple(origins.shape)} and directions {tuple(directions.shape)} "
                             "must both be (R, 3) (or (B, R, 3) for a batched volume)")
        want = 3 if self.batched else 2
        if origins.ndim != want:
            raise ValueError(f"rays must have {want} dims for a {'batched' if self.batched else 'single'} "
                             f"volume, got origins of shape {tuple(origins.shape)}")
        if n_samples < 1:
            raise ValueError(f"n_samples must be at least 1, got {n_samples}")
        if not step_mm > 0:
            raise ValueError(f"step_mm must be positive, got {step_mm}")
        norms = directions.norm(dim=-1)
        if torch.any((norms - 1).abs() > UNIT_TOL):
            raise ValueError(f"directions must be unit vectors; norms range {norms.min():.4f}..{norms.max():.4f}")
        if not self.batched:
            origins, directions = origins[None], directions[None]
        return origins, directions


def sample_rays(volume: Tensor, affine: Tensor, origins: Tensor, directions: Tensor, n_samples: int,
                step_mm: float, fill: float = AIR_HU) -> Tensor:
    """Sample CT intensities at evenly spaced points along each ray (see RayCaster.sample).

    Args:
        volume: (I, J, K) intensities in HU, indexed like the affine's columns.
        affine: (4, 4) voxel index -> world mm.
        origins: (R, 3) ray starts, world mm.
        directions: (R, 3) unit vectors, world frame.
        n_samples: points per ray; point k sits at origin + k * step_mm * direction, k = 1..n_samples.
        step_mm: spacing between points, mm.
        fill: value read outside the volume, HU.

    Returns:
        (R, n_samples) trilinear samples, HU.
    """
    return RayCaster(volume, affine, fill).sample(origins, directions, n_samples, step_mm)


def _world_to_grid(affine: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """(B, 3, 4) world mm -> grid_sample coordinates (x, y, z) = (k, j, i) in [-1, 1] (align_corners)."""
    inv = torch.linalg.inv(affine)[:, :3]                                        # (B, 3, 4) world -> ijk
    size = torch.tensor(shape, dtype=affine.dtype, device=affine.device)
    scale = torch.where(size > 1, 2.0 / (size - 1).clamp(min=1), torch.zeros_like(size))   # (3,)
    grid = scale[None, :, None] * inv                                            # ijk * 2 / (n - 1)
    grid[:, :, 3] -= 1.0
    return grid.flip(1)                                                          # rows (k, j, i)


def _grid_sample_parallel(volume: Tensor, grid: Tensor) -> Tensor:
    """grid_sample of (B, 1, I, J, K) at (B, R, S, 3), split over CPU threads.

    PyTorch's CPU grid_sample parallelises over the batch only, so the rays of each subject are
    cut into one chunk per thread and the volume is repeated by stride (no copy).
    """
    b, r, s, _ = grid.shape
    chunks = max(1, min(torch.get_num_threads(), r)) if volume.device.type == "cpu" else 1
    pad = (-r) % chunks
    if pad:
        grid = torch.cat([grid, grid[:, :pad]], dim=1)
    per = grid.shape[1] // chunks
    grid = grid.reshape(b * chunks, 1, per, s, 3)                                 # (B*C, 1, R/C, S, 3)
    vol = volume[:, None].expand(b, chunks, *volume.shape[1:]).reshape(b * chunks, *volume.shape[1:])
    out = F.grid_sample(vol, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.reshape(b, chunks * per, s)[:, :r]                                 # (B, R, S)


def image_caster(image_hu: np.ndarray | Tensor, affine: np.ndarray | Tensor) -> RayCaster:
    """A RayCaster over a CT (I, J, K) in HU, sampled in float32, on the grid of `affine` (4, 4),
    voxel index -> world mm (e.g. a Subject's image_hu and affine)."""
    return RayCaster(torch.as_tensor(image_hu, dtype=torch.float32),
                     torch.as_tensor(affine, dtype=torch.float64))


def normalize_hu(samples_hu: Tensor, window_hu: tuple[float, float] = HU_WINDOW) -> Tensor:
    """Map a HU window linearly to [-1, 1], clipping outside it (the networks' input scale)."""
    lo, hi = window_hu
    if not hi > lo:
        raise ValueError(f"window_hu must have high > low, got {window_hu}")
    return ((samples_hu - lo) / (hi - lo) * 2.0 - 1.0).clamp(-1.0, 1.0)


def sphere_rays(seed_mm: Tensor, directions: Tensor) -> tuple[Tensor, Tensor]:
    """Rays from one seed through every template direction: origins (V, 3) and directions (V, 3)."""
    directions = torch.as_tensor(directions)
    seed = torch.as_tensor(seed_mm, dtype=directions.dtype, device=directions.device).reshape(1, 3)
    return seed.expand(len(directions), 3), directions


def template_rays(mesh: "Mesh", seed_mm: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The ray of every template vertex: origins (V, 3) world mm and unit directions (V, 3).

    An icosphere casts from `seed_mm` (3,) along each vertex direction; a cylinder or tube casts
    from each vertex's ring centre in that ring's plane (its RingFrames), and needs no seed.
    """
    if mesh.sphere is not None:
        if seed_mm is None:
            raise ValueError("an icosphere template needs seed_mm, the point its rays start from")
        return sphere_rays(seed_mm, mesh.sphere.directions)
    if mesh.rings is not None:
        rings = mesh.rings
        return rings.origins_mm[rings.ring], rings.directions
    raise ValueError("template_rays needs an icosphere, cylinder or tube mesh (with sphere or rings)")


# --- radii along rays ---------------------------------------------------------------------------

def vertices_from_radii(origins: Tensor, directions: Tensor, radii_mm: Tensor) -> Tensor:
    """(R, 3) points origin + r * direction, world mm: a template moved to its radii."""
    return origins + radii_mm[..., None] * directions


def radii_from_vertices(origins: Tensor, directions: Tensor, vertices: Tensor) -> Tensor:
    """(R,) distance of each vertex along its ray, (v - o) . d; the inverse of vertices_from_radii."""
    return ((vertices - origins) * directions).sum(-1)


def radii_from_implicit(sdf: Callable[[np.ndarray], np.ndarray], origins_mm: np.ndarray,
                        directions: np.ndarray, max_mm: float, step_mm: float = MARCH_STEP_MM) -> np.ndarray:
    """Exact distance to the first inside -> outside crossing of an implicit surface along each ray.

    Marches in `step_mm` steps from the origin, then bisects the bracketing step BISECTIONS times
    (to far below 1e-6 mm). The origins must be inside (sdf < 0).

    Args:
        sdf: (N, 3) world mm -> (N,), negative inside (e.g. a data_synth shape's .sdf).
        origins_mm: (R, 3) or (3,) ray starts, world mm.
        directions: (R, 3) unit vectors.
        max_mm: the farthest distance searched, mm.

    Returns:
        (R,) radii, mm.
    """
    directions = np.asarray(directions, dtype=np.float64)
    origins = np.broadcast_to(np.asarray(origins_mm, dtype=np.float64), directions.shape)
    t = np.arange(0.0, max_mm + step_mm, step_mm)                                # (T,)
    pts = origins[:, None] + t[None, :, None] * directions[:, None]             # (R, T, 3)
    inside = sdf(pts.reshape(-1, 3)).reshape(len(directions), -1) < 0           # (R, T)
    if not inside[:, 0].all():
        raise ValueError(f"{np.count_nonzero(~inside[:, 0])} ray origins are outside the surface")
    out = ~inside
    if not out.any(axis=1).all():
        raise ValueError(f"{np.count_nonzero(~out.any(axis=1))} rays do not leave the surface "
                         f"within max_mm={max_mm}; increase it")
    k = np.argmax(out, axis=1)                                                   # first outside step
    lo, hi = t[k - 1], t[k]
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        ins = sdf(origins + mid[:, None] * directions) < 0
        lo, hi = np.where(ins, mid, lo), np.where(ins, hi, mid)
    return 0.5 * (lo + hi)


class MaskRadii(NamedTuple):
    """Radii read off a voxel mask along rays."""

    radii_mm: Tensor   # (R,) distance to the first inside -> outside crossing, mm
    samples: Tensor    # (R, S) the interpolated mask along each ray (0 outside .. 1 inside)


def radii_from_mask(mask: Tensor, affine: Tensor, origins: Tensor, directions: Tensor,
                    max_mm: float, step_mm: float = 0.1) -> MaskRadii:
    """Sub-voxel radius where each ray first leaves a binary mask.

    The mask is interpolated trilinearly along the ray (values between 0 and 1 near its
    surface); the radius is where that signal first falls through MASK_LEVEL, found by linear
    interpolation between the two samples around the crossing.

    Args:
        mask: (I, J, K) bool or 0/1 on the image grid.
        affine: (4, 4) voxel index -> world mm.
        origins: (R, 3) ray starts inside the mask, world mm.
        directions: (R, 3) unit vectors.
        max_mm: how far to look, mm.
        step_mm: sampling step along the ray, mm (0.1 mm: well below a voxel).
    """
    mask_f = torch.as_tensor(mask).to(torch.float64)
    n = int(np.ceil(max_mm / step_mm))
    origins = torch.as_tensor(origins, dtype=torch.float64)
    directions = torch.as_tensor(directions, dtype=torch.float64)
    # start one step behind the origin so that sample 1 is the origin itself (t = 0)
    values = RayCaster(mask_f, affine, fill=0.0).sample(origins - step_mm * directions, directions,
                                                        n + 1, step_mm)                    # (R, S+1)
    if torch.any(values[:, 0] < MASK_LEVEL):
        raise ValueError(f"{int((values[:, 0] < MASK_LEVEL).sum())} ray origins lie outside the mask")
    samples = values[:, 1:]
    below = values < MASK_LEVEL
    if not torch.all(below.any(dim=1)):
        raise ValueError(f"{int((~below.any(dim=1)).sum())} rays do not leave the mask within "
                         f"max_mm={max_mm}; increase it")
    k = below.to(torch.int8).argmax(dim=1)                                                  # first sample below
    v_in, v_out = values.gather(1, (k - 1)[:, None])[:, 0], values.gather(1, k[:, None])[:, 0]
    frac = (v_in - MASK_LEVEL) / (v_in - v_out)                                             # in (0, 1]
    return MaskRadii((k - 1 + frac) * step_mm, samples)


def exit_radii(mask: RayCaster, origins: Tensor, directions: Tensor, max_mm: float,
               step_mm: float, *, which: str = "last", warp: Callable[[Tensor], Tensor] | None = None) -> Tensor:
    """Where each ray last (or first) leaves a mask: the training target of an augmented view, mm.

    Unlike `radii_from_mask` this never raises: a seed moved out of the structure, or a zoomed
    ray that ends inside it, are ordinary training views. The mask is sampled at t = 0, step_mm,
    .. (trilinear, 0..1) and the radius is the last (or first) fall through MASK_LEVEL,
    interpolated linearly between the two samples around it. A ray that is still inside at max_mm
    (for "first": without leaving before) gets max_mm (clipped); a ray that is never inside gets 0.

    Args:
        mask: a RayCaster over the mask as 0/1 values with fill=0 (built once per fit).
        origins: (R, 3) ray starts, world mm.
        directions: (R, 3) unit vectors.
        max_mm: the ray's length, mm.
        step_mm: sampling step along the ray, mm (a quarter voxel is plenty: the crossing is
            interpolated).
        which: "last" (the sphere tasks: a star-shaped structure seen from inside) or "first"
            (the lumen: a ray that leaves its vessel and enters another is not followed; a ray
            that is still inside at max_mm gets max_mm either way).
        warp: the view's warp (RayCaster.sample): the mask is read where the view's image is.

    Returns:
        (R,) radii in [0, max_mm], float64.
    """
    if which not in ("first", "last"):
        raise ValueError(f"which must be 'first' or 'last', got {which!r}")
    n = int(np.ceil(max_mm / step_mm))
    origins = torch.as_tensor(origins, dtype=torch.float64)
    directions = torch.as_tensor(directions, dtype=torch.float64)
    # start one step behind the origin so that sample 0 is the origin itself (t = 0)
    values = mask.sample(origins - step_mm * directions, directions, n + 1, step_mm, warp).double()   # (R, n+1)
    inside = values >= MASK_LEVEL                                                          # (R, n+1)
    falls = inside[:, :-1] & ~inside[:, 1:]                                                # (R, n): k -> k+1 leaves
    if which == "first":
        k = falls.to(torch.int8).argmax(dim=1)                                             # (R,) first True
    else:   # last fall: argmax of the flipped rows finds the first True from the end
        k = n - 1 - falls.flip(1).to(torch.int8).argmax(dim=1)                             # (R,) e.g. n=4, falls at 1 -> 1
    v_in, v_out = values.gather(1, k[:, None])[:, 0], values.gather(1, (k + 1)[:, None])[:, 0]
    frac = (v_in - MASK_LEVEL) / (v_in - v_out).clamp(min=torch.finfo(values.dtype).tiny)
    radii = ((k + frac) * step_mm).clamp(max=max_mm)                                       # (R,)
    radii = torch.where(falls.any(dim=1), radii, torch.zeros_like(radii))                  # never inside -> 0
    still_inside = inside[:, -1] if which == "last" else inside[:, -1] & ~falls.any(dim=1)
    return torch.where(still_inside, torch.full_like(radii, max_mm), radii)               # inside at the end
