"""Functions on the icosphere's ray directions, smoothed robustly with spherical harmonics.

Chapter "One-shot pericardium". A sphere task predicts one radius (or thickness) per ray, so
its answer is a function on the unit sphere sampled at the template's vertices.
`harmonic_filter` fits that function with real spherical harmonics up to a low degree, robustly
(Tukey's biweight, so that a group of rays that caught the wrong edge does not pull the fit),
and puts the fit in place of the values that lie far from it (not in the paper). A ray that
leaves the pericardium along a great vessel sees no edge where the sac ends (the reflection is
invisible in CT), and its neighbours along the vessel err with it, so the 1-ring median
(surfaces.ring_median_filter) cannot see it; the smooth shape around the vessel can.
`smallest_harmonic_degree` reads the degree off the one annotated scan: the smallest that
leaves its reference radii alone.

Spherical harmonics: e3nn's real harmonics, "component" normalised, of the directions as they
are (e3nn reads y as its polar axis, see mae.py); any rotation of the axes spans the same
functions of each degree, so the fit does not depend on that choice.
"""

from __future__ import annotations

from typing import Sequence

import torch
from e3nn import o3
from torch import Tensor

from wof_teach.priors import Mesh

HARMONICS_KEY = "sphere_harmonics"             # Mesh.derived key of `harmonics`
TUKEY_C = 4.685                                # Tukey's biweight constant (95% efficiency)
ROBUST_ITERATIONS = 10
RIDGE = 1e-6                                   # keeps the weighted normal equations invertible


def harmonics(template: Mesh, degree: int) -> Tensor:
    """(V, (degree + 1)^2) float64: real spherical harmonics of degrees 0..degree at the template's
    directions, kept on the template."""
    if degree < 0:
        raise ValueError(f"harmonic degree must be at least 0, got {degree}")

    def build(m: Mesh) -> Tensor:
        return o3.spherical_harmonics(list(range(degree + 1)), m.sphere.directions.double(),
                                      normalize=True, normalization="component")

    return template.derived((HARMONICS_KEY, degree), build)


def robust_harmonic_fit(values: Tensor, template: Mesh, degree: int) -> Tensor:
    """The spherical-harmonic expansion up to `degree` that fits `values` best, outliers aside.

    Iteratively reweighted least squares with Tukey's biweight, started from the plain
    least-squares fit: residuals beyond TUKEY_C robust standard deviations (1.4826 x the median
    absolute residual) get weight 0, so a group of rays far off the rest stops pulling the fit
    after a few rounds (a least-squares fit follows them; tests/test_sphere_functions.py has a
    cluster of about 5% of the rays 15 mm out).

    Args:
        values: (V,) or (V, C) per-vertex values, e.g. radii in mm; each column is fitted alone.
        template: the icosphere the values live on.
        degree: the largest harmonic degree ((degree + 1)^2 coefficients).

    Returns:
        The fit at the vertices, values' shape and dtype.
    """
    _check(template, values)
    basis = harmonics(template, degree)                                          # (V, K)
    eye = RIDGE * torch.eye(basis.shape[1], dtype=torch.float64)
    columns = values.reshape(len(values), -1).double()                          # (V, C)
    fits = []
    for v in columns.T:
        w = torch.ones_like(v)
        for _ in range(ROBUST_ITERATIONS):
            coef = torch.linalg.solve(basis.T @ (basis * w[:, None]) + eye, basis.T @ (w * v))
            residual = v - basis @ coef
            scale = 1.4826 * residual.abs().median() + 1e-9
            w = (1 - (residual / (TUKEY_C * scale)) ** 2).clamp_min(0) ** 2
        fits.append(basis @ coef)
    return torch.stack(fits, dim=1).reshape(values.shape).to(values.dtype)


def harmonic_filter(values: Tensor, template: Mesh, degrees: int | Sequence[int],
                    threshold: float) -> Tensor:
    """Replace each value further than `threshold` from the robust harmonic fit by the fit.

    Args:
        values: (V,) or (V, C), e.g. radii in mm.
        template: the icosphere the values live on.
        degrees: the fit's degree, one for all columns or one per column (0 or less: that column
            is left as it is).
        threshold: same unit as values.

    Returns:
        Tensor of values' shape and dtype.
    """
    columns = values.reshape(len(values), -1)
    per_column = [degrees] * columns.shape[1] if isinstance(degrees, int) else list(degrees)
    if len(per_column) != columns.shape[1]:
        raise ValueError(f"harmonic degrees: {len(per_column)} for {columns.shape[1]} columns of values")
    out = columns.clone()
    for c, degree in enumerate(per_column):
        if degree > 0:
            fit = robust_harmonic_fit(columns[:, c], template, degree)
            out[:, c] = torch.where((columns[:, c] - fit).abs() > threshold, fit, columns[:, c])
    return out.reshape(values.shape)


def smallest_harmonic_degree(values: Tensor, template: Mesh, threshold: float, max_replaced: float,
                             degrees: Sequence[int] = range(2, 13)) -> tuple[int, ...]:
    """Per column, the smallest degree whose harmonic_filter replaces at most a `max_replaced`
    fraction of the values (e.g. 0.01 of a training scan's reference radii): as smooth a shape
    as the annotated one allows. The largest degree tried when none does. Only degrees with at
    most half as many coefficients, (degree + 1)^2, as the template has vertices are tried (a
    fit with as many would pass through every value); 0 (no filter) when none is.

    Args:
        values: (V,) or (V, C), e.g. the reference radii of a training scan, mm.
        template: the icosphere the values live on.
        threshold: harmonic_filter's threshold, values' unit.
        max_replaced: in [0, 1).
        degrees: tried in increasing order.
    """
    columns = values.reshape(len(values), -1)
    allowed = [d for d in degrees if (d + 1) ** 2 <= template.n_vertices // 2] or [0]
    chosen = []
    for v in columns.T:
        for degree in allowed:
            replaced = (harmonic_filter(v, template, degree, threshold) != v).double().mean()
            if replaced <= max_replaced:
                break
        chosen.append(int(degree))
    return tuple(chosen)


def _check(template: Mesh, values: Tensor) -> None:
    if template.sphere is None:
        raise ValueError("needs an icosphere template (with sphere directions)")
    if values.shape[0] != template.n_vertices:
        raise ValueError(f"values must have one row per template vertex ({template.n_vertices}), "
                         f"got {tuple(values.shape)}")
