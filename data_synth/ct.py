"""Render implicit shapes as a CT volume: grid, partial volume, point-spread blur, correlated noise.

Chapter "Synthetic CCTA". The grid's affine maps voxel indices to world mm (RAS+), with any
rotation, per-axis spacing and axis flips. Each tissue layer is painted over the ones before
it with a coverage fraction taken from its signed distance (a linear ramp one voxel wide:
partial volume), then the whole volume is blurred by a Gaussian point-spread function (FWHM
0.6-1.0 mm; Nickoloff & Riley, Med Phys 1985) and correlated Gaussian noise is added (standard
deviation 15-40 HU; Arcadi et al.: iterative 17-24, FBP 24-37 HU).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from data_synth import shapes

FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))    # 2.3548
HU_MIN, HU_MAX = -1024.0, 3071.0


@dataclass(frozen=True)
class Grid:
    """A voxel grid placed in the world.

    Attributes:
        shape: (I, J, K) voxels.
        affine: (4, 4) voxel index -> world mm; its 3x3 block is rotation @ diag(+-spacing).
    """

    shape: tuple[int, int, int]
    affine: np.ndarray

    @property
    def spacing_mm(self) -> np.ndarray:
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    def centers_mm(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """World positions (n_i * n_j * n_k, 3) of the voxels lo <= ijk < hi, in C order."""
        axes = [np.arange(lo[d], hi[d], dtype=np.float64) for d in range(3)]
        ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)   # (N, 3)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def index_box(self, lo_mm: np.ndarray, hi_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The voxel index box [lo, hi) that covers the world box lo_mm..hi_mm, clipped to the grid."""
        corners = np.array(np.meshgrid(*zip(lo_mm, hi_mm), indexing="ij")).reshape(3, -1).T   # (8, 3)
        ijk = np.linalg.solve(self.affine[:3, :3], (corners - self.affine[:3, 3]).T).T        # (8, 3)
        lo = np.clip(np.floor(ijk.min(axis=0)).astype(int) - 1, 0, self.shape)
        hi = np.clip(np.ceil(ijk.max(axis=0)).astype(int) + 2, 0, self.shape)
        return lo, hi


def make_grid(center_mm: np.ndarray, extent_mm: np.ndarray, spacing_mm: np.ndarray,
              rotation: np.ndarray, flips: np.ndarray) -> Grid:
    """A grid of `extent_mm` (3,) along the columns of `rotation`, centred on `center_mm`.

    Args:
        flips: (3,) +1 or -1 per axis; -1 runs that voxel axis backwards (as LPS-derived data do).
    """
    shape = tuple(int(np.ceil(e / s)) + 1 for e, s in zip(extent_mm, spacing_mm))
    linear = rotation * (np.asarray(flips, dtype=np.float64) * spacing_mm)[None, :]   # (3, 3)
    half = 0.5 * (np.array(shape) - 1)
    affine = np.eye(4)
    affine[:3, :3] = linear
    affine[:3, 3] = center_mm - linear @ half
    # NIfTI stores the affine in float32: render with exactly the affine the file will hold.
    return Grid(shape, affine.astype(np.float32).astype(np.float64))


@dataclass(frozen=True)
class Layer:
    """One tissue painted over the ones before it.

    Attributes:
        name: what it is; `paint(keep=...)` returns the exact mask of named layers.
        shape: its implicit shape.
        hu: intensity inside the shape.
        bounds_mm: (lo, hi) world box outside which the shape is known to be absent, or None.
        rings: extra (offset_mm, hu) shells from the same values: offset > 0 paints a shell
            outside the shape before it (a wall), offset < 0 an inner core after it. The shape is
            evaluated once for all of them.
    """

    name: str
    shape: shapes.Shape
    hu: float
    bounds_mm: tuple[np.ndarray, np.ndarray] | None = None
    rings: tuple[tuple[float, float], ...] = ()


def paint(grid: Grid, layers: list[Layer], background_hu: float,
          keep: frozenset[str] = frozenset()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Composite the layers in order, with partial volume at every edge.

    Args:
        grid: where to render.
        layers: painted first to last; a later layer covers the earlier ones.
        background_hu: value before any layer (air).
        keep: names of layers whose exact inside mask (value < 0 at voxel centres) to return.

    Returns:
        (I, J, K) float32 HU before blur and noise, and {name: (I, J, K) bool} for `keep`.
    """
    volume = np.full(grid.shape, background_hu, dtype=np.float32)
    masks = {name: np.zeros(grid.shape, dtype=bool) for name in keep}
    ramp_mm = float(grid.spacing_mm.max())       # one (longest) voxel edge of partial volume
    centers: dict[tuple, np.ndarray] = {}      # layers in the same box share one array of points
    for layer in layers:
        bounds = layer.bounds_mm if layer.bounds_mm is not None else shapes.bounds_of(layer.shape)
        if bounds is not None and layer.rings:
            grow = max(0.0, *(offset for offset, _ in layer.rings)) * 1.5 + 1.0
            bounds = (bounds[0] - grow, bounds[1] + grow)
        if bounds is None:
            lo, hi = np.zeros(3, dtype=int), np.array(grid.shape)
        else:
            lo, hi = grid.index_box(*bounds)
        if np.any(hi <= lo):
            continue
        box = tuple(slice(a, b) for a, b in zip(lo, hi))
        key = (*lo, *hi)
        if key not in centers:
            centers[key] = grid.centers_mm(lo, hi)
        value = layer.shape.sdf(centers[key]).reshape(hi - lo)                       # (i, j, k) mm
        for offset_mm, hu in sorted(((0.0, layer.hu), *layer.rings), key=lambda ring: -ring[0]):
            cover = np.clip(0.5 - (value - offset_mm) / ramp_mm, 0.0, 1.0).astype(np.float32)
            volume[box] += cover * (np.float32(hu) - volume[box])                     # partial volume
        if layer.name in keep:
            masks[layer.name][box] |= value < 0.0
    return volume, masks


def blur(volume_hu: np.ndarray, spacing_mm: np.ndarray, fwhm_mm: float | np.ndarray) -> np.ndarray:
    """Gaussian point-spread function of `fwhm_mm`, applied in voxel units per axis.

    `fwhm_mm` is one number (isotropic) or (3,) per voxel axis (e.g. a wider slice profile)."""
    sigma_vox = fwhm_mm / FWHM_PER_SIGMA / np.asarray(spacing_mm)
    return ndimage.gaussian_filter(volume_hu, sigma=sigma_vox, mode="nearest")


def correlated_noise(shape: tuple[int, int, int], spacing_mm: np.ndarray, std_hu: float,
                     correlation_mm: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with standard deviation `std_hu`, smoothed over `correlation_mm` (a Gaussian sigma)."""
    white = rng.standard_normal(shape, dtype=np.float32)
    smooth = ndimage.gaussian_filter(white, sigma=correlation_mm / np.asarray(spacing_mm), mode="wrap")
    return smooth * np.float32(std_hu / max(float(smooth.std()), 1e-12))


def bandpass_noise(shape: tuple[int, int, int], spacing_mm: np.ndarray, std_hu: float, fine_mm: float,
                   coarse_mm: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with a band-pass texture, as filtered back-projection leaves it.

    White noise smoothed over `fine_mm` minus the same smoothed over `coarse_mm` (Gaussian
    sigmas): the noise power spectrum vanishes at zero frequency and peaks in between, so the
    grain is blotchy at about the fine scale with no slow drifts. Scaled to `std_hu`.
    """
    if not 0.0 < fine_mm < coarse_mm:
        raise ValueError(f"need 0 < fine_mm < coarse_mm, got {fine_mm} and {coarse_mm}")
    white = rng.standard_normal(shape, dtype=np.float32)
    spacing = np.asarray(spacing_mm)
    band = ndimage.gaussian_filter(white, sigma=fine_mm / spacing, mode="wrap")
    band -= ndimage.gaussian_filter(white, sigma=coarse_mm / spacing, mode="wrap")
    return band * np.float32(std_hu / max(float(band.std()), 1e-12))


def to_hu_int16(volume_hu: np.ndarray) -> np.ndarray:
    """Round and clip to the CT range [-1024, 3071] as int16."""
    return np.clip(np.rint(volume_hu), HU_MIN, HU_MAX).astype(np.int16)
