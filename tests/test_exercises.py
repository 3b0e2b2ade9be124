"""Exercise checkers: a right answer passes, typical wrong answers get the hint that fits."""

from __future__ import annotations

import numpy as np

from wof_teach import exercises


def _right(seed_mm, directions, center_mm, radius_mm):
    offset = seed_mm - center_mm
    b = directions @ offset
    return -b + np.sqrt(b**2 - offset @ offset + radius_mm**2)


def test_right_answer_passes_every_case():
    result = exercises.check_ray_sphere_radius(_right)
    assert bool(result) and result.n_passed == result.n_cases == 4
    assert repr(result) == "ray_sphere_radius: 4/4 cases pass"


def test_hand_worked_case_off_centre_seed():
    # seed 2 mm along +x in a 5 mm sphere: +x has 3 mm to go, -x 7 mm, +y sqrt(25 - 4) mm
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    t = exercises._ray_sphere_radius(np.array([2.0, 0, 0]), dirs, np.zeros(3), 5.0)
    np.testing.assert_allclose(t, [3.0, 7.0, np.sqrt(21.0)], atol=1e-12)


def _wrong_root(seed_mm, directions, center_mm, radius_mm):
    offset = seed_mm - center_mm
    b = directions @ offset
    return -b - np.sqrt(b**2 - offset @ offset + radius_mm**2)


def test_wrong_root_gets_the_quadratic_hint():
    result = exercises.check_ray_sphere_radius(_wrong_root)
    assert not result
    assert "expected 5.0000, got -5.0000" in result.hint
    assert "seed at the centre" in result.hint


def test_wrong_shape_is_reported_with_both_shapes():
    result = exercises.check_ray_sphere_radius(lambda s, d, c, r: _right(s, d, c, r)[:, None])
    assert not result
    assert "expected shape (3,), got (3, 1)" in result.hint


def test_stub_counts_as_not_attempted():
    def stub(*args):
        raise NotImplementedError("Exercise: ray_sphere_radius")

    result = exercises.check_ray_sphere_radius(stub)
    assert not result and result.n_passed == 0
    assert "not attempted yet" in repr(result)


def test_a_crash_in_the_readers_code_is_reported_not_raised():
    result = exercises.check_ray_sphere_radius(lambda *a: 1 / 0)
    assert not result
    assert "raised ZeroDivisionError" in result.hint


def test_every_failing_case_gets_its_own_line_and_a_crash_keeps_the_case_hint():
    result = exercises.check_ray_sphere_radius(_wrong_root)
    lines = result.hint.splitlines()
    assert len(lines) == result.n_cases - result.n_passed >= 2
    assert all(line.strip().startswith("case '") for line in lines)
    crash = exercises.check_ray_sphere_radius(lambda *a: 1 / 0)
    assert crash.hint.count("raised ZeroDivisionError") == crash.n_cases
    assert "seed at the centre" in crash.hint                                     # the case's own hint is kept


def test_a_missing_return_is_named_not_a_type_error():
    result = exercises.check_ray_sphere_radius(lambda *a: None)
    assert not result and "returned None" in result.hint and "TypeError" not in result.hint


def test_nan_answers_are_flagged():
    result = exercises.check_ray_sphere_radius(lambda s, d, c, r: np.full(len(d), np.nan))
    assert "NaN or inf" in result.hint


def test_stenosis_checker_accepts_the_cos2_profile():
    def profile(arc_mm, center_mm, length_mm, severity):
        u = (arc_mm - center_mm) / (length_mm / 2)
        return 1 - severity * np.where(np.abs(u) < 1, np.cos(np.pi * u / 2) ** 2, 0.0)

    assert exercises.check_stenosis_profile(profile)


def test_stenosis_checker_catches_radius_instead_of_factor():
    def wrong(arc_mm, center_mm, length_mm, severity):
        u = (arc_mm - center_mm) / length_mm               # forgot the / 2: twice as long
        return 1 - severity * np.where(np.abs(u) < 1, np.cos(np.pi * u / 2) ** 2, 0.0)

    result = exercises.check_stenosis_profile(wrong)
    assert not result and "half-way up the shoulder" in result.hint


def test_ray_points_checker_accepts_k_from_one():
    import torch

    def right(o, d, n, s):
        return o[:, None] + s * torch.arange(1, n + 1, dtype=o.dtype)[None, :, None] * d[:, None]

    assert exercises.check_ray_points(right)


def test_ray_points_checker_catches_k_from_zero():
    import torch

    def from_zero(o, d, n, s):
        return o[:, None] + s * torch.arange(0, n, dtype=o.dtype)[None, :, None] * d[:, None]

    result = exercises.check_ray_points(from_zero)
    assert not result and "k = 1..n_samples" in result.hint


def test_ray_points_checker_names_swapped_axes():
    import torch

    def swapped(o, d, n, s):
        pts = o[:, None] + s * torch.arange(1, n + 1, dtype=o.dtype)[None, :, None] * d[:, None]
        return pts.transpose(0, 1)

    result = exercises.check_ray_points(swapped)
    assert not result and "expected shape (1, 3, 3), got (3, 1, 3)" in result.hint


def test_subdivide_checker_accepts_the_library_step():
    from wof_teach.priors import subdivide

    assert exercises.check_subdivide(subdivide)


def test_subdivide_checker_catches_unprojected_midpoints():
    import torch
    from wof_teach.priors import subdivide, unique_edges

    def flat(v, f):
        new_v, new_f = subdivide(v, f)
        e = unique_edges(f)
        new_v = new_v.clone()
        new_v[len(v):] = 0.5 * (v[e[:, 0]] + v[e[:, 1]])           # forgot to normalise
        return new_v, new_f

    result = exercises.check_subdivide(flat)
    assert not result and "edge midpoints on the sphere" in result.hint


def test_mean_aggregation_checker_accepts_index_add():
    import torch

    def mean(x, edge_index):
        total = torch.zeros_like(x).index_add_(0, edge_index[1], x[edge_index[0]])
        n = torch.zeros(len(x)).index_add_(0, edge_index[1], torch.ones(edge_index.shape[1]))
        return total / n.clamp(min=1)[:, None]

    assert exercises.check_mean_aggregation(mean)


def test_mean_aggregation_checker_catches_reversed_edges():
    import torch

    def reversed_mean(x, edge_index):
        total = torch.zeros_like(x).index_add_(0, edge_index[0], x[edge_index[1]])
        n = torch.zeros(len(x)).index_add_(0, edge_index[0], torch.ones(edge_index.shape[1]))
        return total / n.clamp(min=1)[:, None]

    result = exercises.check_mean_aggregation(reversed_mean)
    assert not result and "row 0 to row 1" in result.hint


def test_receptive_field_checker_accepts_the_encoders_own_rule():
    from wof_teach.nn import RayEncoder

    def rf(kernels, strides):
        field, jump = 1, 1
        for k, s in zip(kernels, strides):
            field, jump = field + (k - 1) * jump, jump * s
        return field

    assert exercises.check_receptive_field(rf)
    assert rf([3, 3, 3] * 7, [1, 1, 2] * 7) == RayEncoder().receptive_field()


def test_receptive_field_checker_catches_ignored_strides():
    result = exercises.check_receptive_field(lambda k, s: 1 + sum(x - 1 for x in k))
    assert not result and "stride" in result.hint


def test_rotate_features_checker_accepts_the_library_rho():
    from wof_teach.nn.gem_kernel import rotate_features

    assert exercises.check_rotate_features(rotate_features)


def test_rotate_features_checker_catches_order_two_turning_like_order_one():
    import torch

    def one_speed(feats, angle):
        out = feats.clone()
        c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
        for n in range(1, (feats.shape[-1] - 1) // 2 + 1):
            a, b = feats[..., 2 * n - 1], feats[..., 2 * n]
            out[..., 2 * n - 1], out[..., 2 * n] = a * c - b * s, a * s + b * c
        return out

    result = exercises.check_rotate_features(one_speed)
    assert not result and "twice as fast" in result.hint


def test_pool_mean_checker_accepts_the_library_pool_on_scalars():
    import torch

    from wof_teach.nn.pool import PoolGeometry, pool

    def library(x, parent, n_coarse):
        geometry = PoolGeometry(parent=parent, transport_rad=torch.zeros(len(parent), dtype=x.dtype),
                                n_coarse=n_coarse)
        return pool(x[:, :, None], geometry)[:, :, 0]

    assert exercises.check_pool_mean(library)


def test_pool_mean_checker_catches_a_sum():
    import torch

    result = exercises.check_pool_mean(
        lambda x, parent, n: x.new_zeros(n, x.shape[1]).index_add_(0, parent, x))
    assert not result and "(1 + 2 + 4) / 3" in result.hint


def test_unpool_vectors_checker_accepts_the_library_unpool():
    from wof_teach.nn.pool import PoolGeometry, unpool

    assert exercises.check_unpool_vectors(
        lambda y, parent, g: unpool(y, PoolGeometry(parent=parent, transport_rad=g, n_coarse=len(y))))


def test_unpool_vectors_checker_catches_the_forward_turn():
    from wof_teach.nn.gem_kernel import rotate_features

    result = exercises.check_unpool_vectors(lambda y, parent, g: rotate_features(y[parent], g))
    assert not result and "-transport" in result.hint


def test_masked_mse_checker_accepts_the_library_loss():
    from wof_teach.mae import masked_mse

    assert exercises.check_masked_mse(masked_mse)


def test_masked_mse_checker_catches_a_loss_over_every_ray():
    result = exercises.check_masked_mse(lambda p, t, h: (p - t).square().mean())
    assert not result and "must not count" in result.hint


def test_nearest_visible_checker_accepts_the_library_baseline():
    from wof_teach.pretrain import nearest_visible

    assert exercises.check_nearest_visible(lambda r, d, v: nearest_visible(r[None], d, v[None])[0])


def test_nearest_visible_checker_catches_the_farthest_ray():
    def farthest(rays, directions, visible):
        return rays[visible[(directions @ directions[visible].T).argmin(dim=1)]]

    result = exercises.check_nearest_visible(farthest)
    assert not result and "closer to x" in result.hint


# --- one-shot chapters: each checker names the plausible mistake -----------------------------------

def _library_last_exit(values, step):
    """raycast.exit_radii on the samples laid out as a (S, 1, 1) volume along x, one ray from voxel 0."""
    import torch

    from wof_teach import raycast

    volume = torch.as_tensor(np.asarray(values, dtype=np.float32))[:, None, None]
    caster = raycast.RayCaster(volume, torch.diag(torch.tensor([step, 1.0, 1.0, 1.0], dtype=torch.float64)), fill=0.0)
    origin, direction = torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    return float(raycast.exit_radii(caster, origin, direction, (len(values) - 1) * step, step)[0])


def _last_exit_first_fall(values, step):
    v = np.asarray(values)
    inside = v >= 0.5
    if inside[-1]:
        return (len(v) - 1) * step
    falls = np.flatnonzero(inside[:-1] & ~inside[1:])
    if not len(falls):
        return 0.0
    k = falls[0]
    return (k + (v[k] - 0.5) / (v[k] - v[k + 1])) * step


def test_last_exit_checker_accepts_the_reference_and_names_each_mistake():
    assert exercises.check_last_exit(_library_last_exit)
    no_interpolation = exercises.check_last_exit(
        lambda v, s: 0.0 if not (np.asarray(v) >= 0.5).any() else
        (len(v) - 1) * s if v[-1] >= 0.5 else np.flatnonzero(np.asarray(v) >= 0.5)[-1] * s)
    assert "last sample inside" in no_interpolation.hint and no_interpolation.hint.count("case '") == 3
    first = exercises.check_last_exit(_last_exit_first_fall)
    assert not first and "keep the last fall, not the first" in first.hint
    no_clip = exercises.check_last_exit(lambda v, s: 0.0 if np.asarray(v)[-1] >= 0.5 else _library_last_exit(v, s))
    assert not no_clip and "clip it at its end" in no_clip.hint
    length = exercises.check_last_exit(lambda v, s: len(v) * s if np.asarray(v)[-1] >= 0.5 else _library_last_exit(v, s))
    assert not length and "not S x step" in length.hint
    missing_return = exercises.check_last_exit(lambda v, s: None)
    assert missing_return.n_passed == 0 and "returned None" in missing_return.hint


def _library_first_exit(values, step):
    """raycast.exit_radii(which="first") on the samples laid out along x, one ray from voxel 0."""
    import torch

    from wof_teach import raycast

    volume = torch.as_tensor(np.asarray(values, dtype=np.float32))[:, None, None]
    caster = raycast.RayCaster(volume, torch.diag(torch.tensor([step, 1.0, 1.0, 1.0], dtype=torch.float64)), fill=0.0)
    origin, direction = torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    return float(raycast.exit_radii(caster, origin, direction, (len(values) - 1) * step, step, which="first")[0])


def test_first_exit_checker_accepts_the_library_and_names_the_last_exit():
    assert exercises.check_first_exit(_library_first_exit)
    last = exercises.check_first_exit(_library_last_exit)
    assert not last and "keep the first fall, not the last" in last.hint
    no_interpolation = exercises.check_first_exit(
        lambda v, s: 0.0 if not (np.asarray(v) >= 0.5).any() else
        (len(v) - 1) * s if (np.asarray(v) >= 0.5).all() else (np.argmin(np.asarray(v) >= 0.5) - 1) * s)
    assert not no_interpolation and "last sample inside" in no_interpolation.hint
    length = exercises.check_first_exit(lambda v, s: len(v) * s if np.asarray(v)[-1] >= 0.5 and np.asarray(v).min() >= 0.5
                                        else _library_first_exit(v, s))
    assert not length and "not S x step" in length.hint


def test_diameter_stenosis_checker_names_each_mistake():
    import torch

    from wof_teach.tasks.lumen import diameter_stenosis_pct

    def library(r, a, c, w):
        return diameter_stenosis_pct(torch.as_tensor(r), torch.as_tensor(a), c, w)

    assert exercises.check_diameter_stenosis(library)
    fraction = exercises.check_diameter_stenosis(lambda r, a, c, w: library(r, a, c, w) / 100)
    assert not fraction and "in percent" in fraction.hint
    area = exercises.check_diameter_stenosis(lambda r, a, c, w: 100 * (1 - (1 - library(r, a, c, w) / 100) ** 2))
    assert not area and "area stenosis" in area.hint

    def means(r, a, c, w):
        s, h = np.asarray(a) - c, w / 2
        sides = [np.asarray(r)[(s < -h - 1) & (s >= -h - 6)], np.asarray(r)[(s > h + 1) & (s <= h + 6)]]
        return 100 * (1 - np.asarray(r)[np.abs(s) <= h].min() / np.mean([x.mean() for x in sides if len(x)]))

    mean_sides = exercises.check_diameter_stenosis(means)
    assert not mean_sides and "side's median" in mean_sides.hint

    def lesion_anywhere(r, a, c, w):
        s, h = np.asarray(a) - c, w / 2
        sides = [np.asarray(r)[(s < -h - 1) & (s >= -h - 6)], np.asarray(r)[(s > h + 1) & (s <= h + 6)]]
        return 100 * (1 - np.min(r) / np.mean([np.median(x) for x in sides if len(x)]))

    anywhere = exercises.check_diameter_stenosis(lesion_anywhere)
    assert not anywhere and "other lesion's grade" in anywhere.hint


def test_equivalent_radius_checker_names_each_mistake():
    from wof_teach.baselines import equivalent_radius_mm

    assert exercises.check_equivalent_radius(equivalent_radius_mm)
    counted = exercises.check_equivalent_radius(lambda m, a: (3 * m.sum() / (4 * np.pi)) ** (1 / 3))
    assert not counted and counted.hint.count("you counted voxels") == 2
    diagonal = exercises.check_equivalent_radius(
        lambda m, a: (3 * m.sum() * abs(np.prod(np.diag(a)[:3])) / (4 * np.pi)) ** (1 / 3))
    assert diagonal.n_passed == 2 and "diagonal of a turned affine" in diagonal.hint
    cube = exercises.check_equivalent_radius(lambda m, a: (m.sum() * abs(np.linalg.det(a[:3, :3]))) ** (1 / 3))
    assert not cube and "side of a cube" in cube.hint
    diameter = exercises.check_equivalent_radius(lambda m, a: 2 * equivalent_radius_mm(m, a))
    assert not diameter and "diameter" in diameter.hint


def _library_boundary_position(evidence, places, centre, width):
    """nn.BoundaryHead.terms on one ray whose logits are `evidence` (LocalEvidence stood in for)."""
    import torch

    from wof_teach.nn import BoundaryHead, boundary

    class Given(torch.nn.Module):
        def forward(self, rays):
            return torch.as_tensor(evidence, dtype=torch.float64)[None, None]     # (1, 1, K)

        def positions(self, n_samples, like):
            return torch.as_tensor(places, dtype=torch.float64)                   # (K,)

    head = BoundaryHead(1, prior_width=width)
    head.local = Given()
    prior = torch.tensor([[centre - boundary.PRIOR_CENTRE]], dtype=torch.float64)
    terms = head.terms(torch.zeros(1, 2 * len(places), dtype=torch.float64), prior)
    return float((terms.weights * terms.places).sum())


def test_boundary_position_checker_accepts_the_head_and_names_each_mistake():
    assert exercises.check_boundary_position(_library_boundary_position)

    def posterior(e, t, c, w, sign=-1.0, power=2, normalise=True, expect=True):
        logits = np.asarray(e) + sign * 0.5 * (np.abs(np.asarray(t) - c) / w) ** power
        weights = np.exp(logits - (logits.max() if normalise else 0.0))
        if not expect:
            return float(np.asarray(t)[np.argmax(logits)])
        return float((weights * t).sum() / (weights.sum() if normalise else 1.0))

    hard = exercises.check_boundary_position(lambda e, t, c, w: posterior(e, t, c, w, expect=False))
    assert not hard and "posterior's argmax" in hard.hint
    plus = exercises.check_boundary_position(lambda e, t, c, w: posterior(e, t, c, w, sign=1.0))
    assert not plus and "must be subtracted" in plus.hint
    linear = exercises.check_boundary_position(lambda e, t, c, w: posterior(e, t, c, w, power=1))
    assert not linear and "squared distance" in linear.hint
    no_prior = exercises.check_boundary_position(lambda e, t, c, w: posterior(e, t, 0.0, 1e9))
    assert not no_prior and "left the prior out" in no_prior.hint
    centre = exercises.check_boundary_position(lambda e, t, c, w: c)
    assert centre.n_passed == 0 and "centre itself" in centre.hint and "evidence along the ray" in centre.hint
    unnormalised = exercises.check_boundary_position(lambda e, t, c, w: posterior(e, t, c, w, normalise=False))
    assert not unnormalised and "sum to 1" in unnormalised.hint


def test_balanced_myo_loss_checker_names_each_mistake():
    import torch

    def balanced(t, r, m):
        wall = r >= m
        return ((t - r)[wall].abs().mean() if wall.any() else 0.0) + (t[~wall].mean() if (~wall).any() else 0.0)

    assert exercises.check_balanced_myo_loss(balanced)
    plain = exercises.check_balanced_myo_loss(lambda t, r, m: (t - r).abs().mean())
    assert not plain and "plain mean absolute error" in plain.hint
    no_valves = exercises.check_balanced_myo_loss(lambda t, r, m: (t - r)[r >= m].abs().mean())
    assert not no_valves and "the valve rays are missing" in no_valves.hint
    positive = exercises.check_balanced_myo_loss(
        lambda t, r, m: (t - r)[r > 0].abs().mean() + (t[r <= 0].mean() if (r <= 0).any() else 0.0))
    assert not positive and "not > 0" in positive.hint
    nan = exercises.check_balanced_myo_loss(lambda t, r, m: (t - r)[r >= m].abs().mean() + t[r < m].mean())
    assert nan.n_passed == 3 and "mean of nothing" in nan.hint
    assert torch.is_tensor(balanced(torch.ones(2), torch.ones(2), 1.0))


def test_nested_radii_checker_names_each_mistake():
    import torch
    from wof_teach.tasks.lv_myo import LVMyoTask

    task = LVMyoTask()
    assert exercises.check_nested_radii(lambda raw, m: torch.stack(list(task.radii_mm(raw).values()), 1))

    def answer(raw, m, thickness=torch.abs, drop=True, clamp=True):
        r_in = raw[:, 0].clamp(min=0) if clamp else raw[:, 0]
        t = thickness(raw[:, 1])
        t = torch.where(t >= m, t, torch.zeros_like(t)) if drop else t
        return r_in, r_in + t

    clamped = exercises.check_nested_radii(lambda r, m: answer(r, m, thickness=lambda x: x.clamp(min=0)))
    assert not clamped and "clamping the thickness at 0" in clamped.hint
    kept = exercises.check_nested_radii(lambda r, m: answer(r, m, drop=False))
    assert not kept and "walls thinner than min_wall_mm are dropped" in kept.hint
    unclamped = exercises.check_nested_radii(lambda r, m: answer(r, m, clamp=False))
    assert not unclamped and "clamp the inner radius at 0" in unclamped.hint
    thickness_only = exercises.check_nested_radii(lambda r, m: torch.stack([r[:, 0].clamp(min=0), r[:, 1].abs()], 1))
    assert not thickness_only and "not the thickness" in thickness_only.hint


def test_dice_checker_names_each_mistake():
    from wof_teach.metrics import dice

    assert exercises.check_dice(dice)
    iou = exercises.check_dice(lambda a, b: (a.astype(bool) & b.astype(bool)).sum() / max((a.astype(bool) | b.astype(bool)).sum(), 1))
    assert not iou and "Jaccard" in iou.hint
    no_two = exercises.check_dice(lambda a, b: (a.astype(bool) & b.astype(bool)).sum() / max(a.astype(bool).sum() + b.astype(bool).sum(), 1))
    assert not no_two and "forgot the factor 2" in no_two.hint
    empty_zero = exercises.check_dice(lambda a, b: 2 * (a.astype(bool) & b.astype(bool)).sum() / max(a.astype(bool).sum() + b.astype(bool).sum(), 1))
    assert empty_zero.n_passed == 3 and "agree perfectly" in empty_zero.hint
    values = exercises.check_dice(lambda a, b: 1.0 if not (a.any() or b.any()) else 2 * (a * b).sum() / (a.sum() + b.sum()))
    assert not values and "summed the mask values" in values.hint


def test_triangle_quality_checker_names_each_mistake():
    import torch
    from wof_teach.metrics import aspect_ratio, min_angle_deg
    from wof_teach.metrics.quality import triangle_angles_rad
    from wof_teach.priors import Mesh

    def library(a, b, c, *, angle=lambda m: float(min_angle_deg(m)[0])):
        mesh = Mesh(torch.tensor(np.array([a, b, c]), dtype=torch.float64), torch.tensor([[0, 1, 2]]))
        return angle(mesh), float(aspect_ratio(mesh)[0])

    assert exercises.check_triangle_quality(library)
    radians = exercises.check_triangle_quality(lambda a, b, c: (np.radians(library(a, b, c)[0]), library(a, b, c)[1]))
    assert not radians and radians.hint.count("in radians") == 2
    largest = exercises.check_triangle_quality(
        lambda a, b, c: library(a, b, c, angle=lambda m: float(torch.rad2deg(triangle_angles_rad(m).max()))))
    assert not largest and "largest angle" in largest.hint

    def side_ratio(a, b, c):
        sides = [np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)]
        return library(a, b, c)[0], max(sides) / min(sides)

    ratio = exercises.check_triangle_quality(side_ratio)
    assert not ratio and "longest / shortest side" in ratio.hint
