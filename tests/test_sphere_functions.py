"""The robust spherical-harmonic filter of predicted radii (wof_teach.sphere_functions).

References not written here: a polynomial of degree L in the direction's Cartesian components is
a spherical-harmonic expansion of degree at most L (and needs degree L when it is a harmonic
polynomial of degree L), so a fit of that degree must return it exactly and a lower degree
cannot; numpy's least squares on the same basis shows what the robust fit is robust against.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wof_teach.priors import icosphere
from wof_teach.sphere_functions import (harmonic_filter, harmonics, robust_harmonic_fit,
                                        smallest_harmonic_degree)


def sphere_function(template) -> torch.Tensor:
    """(V,) a shape of radius 50 mm with harmonic terms of degrees 1, 2 and 3 (x y z is one)."""
    x, y, z = template.sphere.directions.double().unbind(dim=1)
    return 50.0 + 6.0 * x - 4.0 * y * z + 3.0 * (x * x - y * y) + 12.0 * x * y * z


def test_a_polynomial_of_degree_three_is_fitted_exactly_at_degree_three():
    template = icosphere(3)
    r = sphere_function(template)
    torch.testing.assert_close(robust_harmonic_fit(r, template, 3), r, atol=1e-6, rtol=0)
    low = robust_harmonic_fit(r, template, 2)
    assert (low - r).abs().max() > 1.0            # x y z is not in the span of degrees 0..2


def test_a_group_of_wrong_rays_does_not_move_the_robust_fit():
    template = icosphere(3)
    r = sphere_function(template)
    directions = template.sphere.directions.double()
    # a vessel-like cluster: every ray within 25 degrees of one direction overshoots by 15 mm
    axis = torch.nn.functional.normalize(torch.tensor([0.6, -0.3, 0.74], dtype=torch.float64), dim=0)
    cluster = directions @ axis > np.cos(np.radians(25))
    assert 10 < int(cluster.sum()) < 0.1 * len(r)
    wrong = r + 15.0 * cluster
    robust = robust_harmonic_fit(wrong, template, 3)
    assert (robust - r).abs().max() < 1e-3
    basis = harmonics(template, 3).numpy()                                # plain least squares follows them
    plain = basis @ np.linalg.lstsq(basis, wrong.numpy(), rcond=None)[0]
    assert np.abs(plain - r.numpy()).max() > 2.0


def test_harmonic_filter_replaces_only_the_wrong_rays_and_keeps_the_rest_bit_for_bit():
    template = icosphere(3)
    r = sphere_function(template)
    generator = torch.Generator().manual_seed(0)
    wrong_rays = torch.randperm(len(r), generator=generator)[:20]
    wrong = r.clone()
    wrong[wrong_rays] += torch.where(torch.arange(20) % 2 == 0, 9.0, -7.0).double()
    out = harmonic_filter(wrong, template, 3, threshold=3.0)
    changed = torch.nonzero(out != wrong).flatten()
    assert set(changed.tolist()) == set(wrong_rays.tolist())
    torch.testing.assert_close(out[wrong_rays], r[wrong_rays], atol=1e-3, rtol=0)
    # two columns (the LV's radius and thickness) with their own degrees; 0 leaves a column alone
    both = torch.stack([wrong, wrong], dim=1)
    out2 = harmonic_filter(both, template, (3, 0), threshold=3.0)
    torch.testing.assert_close(out2[:, 0], out)
    assert torch.equal(out2[:, 1], wrong)


def test_smallest_degree_is_read_off_the_shape():
    template = icosphere(3)
    r = sphere_function(template)
    assert smallest_harmonic_degree(r, template, threshold=0.5, max_replaced=0.0) == (3,)
    ball = torch.full((template.n_vertices, 2), 40.0, dtype=torch.float64)
    assert smallest_harmonic_degree(ball, template, 0.5, 0.0, degrees=range(2, 6)) == (2, 2)


def test_bad_input_names_the_problem():
    template = icosphere(2)
    with pytest.raises(ValueError, match="one row per template vertex"):
        harmonic_filter(torch.zeros(5), template, 3, 1.0)
    with pytest.raises(ValueError, match="2 for 1 columns"):
        harmonic_filter(torch.zeros(template.n_vertices), template, (3, 3), 1.0)
    with pytest.raises(ValueError, match="at least 0"):
        harmonics(template, -1)


def test_a_coarse_template_caps_the_degree_so_the_fit_cannot_pass_through_every_ray():
    r1 = sphere_function(icosphere(1)) + 5.0 * (torch.arange(42) % 7 == 0)   # 42 rays: degree <= 3
    assert smallest_harmonic_degree(r1, icosphere(1), 0.5, 0.0) == (3,)
    assert smallest_harmonic_degree(torch.ones(12), icosphere(0), 0.5, 0.0) == (0,)   # none fits 12 rays
