"""Plausible wrong answers to nine exercises (chapters 01-05, 07 and 08), each written the way a reader
might write it: the checker must fail and name the mistake in the reader's terms, not only count the
failing cases.

Together with the one or two mistakes tests/test_exercises.py already tries on each of these
checkers, every one meets at least three specific wrong answers here. Generic failures (no
`return`, a crash, an input changed in place) are tested elsewhere and do not count.
"""

from __future__ import annotations

import numpy as np
import torch

from wof_teach import exercises
from wof_teach.nn.gem_kernel import rotate_features
from wof_teach.priors import subdivide, unique_edges


def _failed(result, *snippets):
    """The checker failed, and its message holds every snippet."""
    assert not result, repr(result)
    for snippet in snippets:
        assert snippet in result.hint, f"{snippet!r} not in:\n{result!r}"


# -- 01: the radius factor of a stenosis ----------------------------------------------------------

def _stenosis(arc_mm, center_mm, length_mm, severity, power=2, remaining=True, bounded=True):
    u = (np.asarray(arc_mm) - center_mm) / (length_mm / 2)
    bump = np.cos(np.pi * u / 2) ** power
    lost = severity * (np.where(np.abs(u) < 1, bump, 0.0) if bounded else bump)
    return 1 - lost if remaining else lost


def test_stenosis_returning_the_lost_part_is_named():
    result = exercises.check_stenosis_profile(lambda *args: _stenosis(*args, remaining=False))
    _failed(result, "you returned the part of the radius that is lost", "1 - s cos^2(pi u / 2)")
    assert result.n_passed == 0                          # even 'far away' (0 instead of 1) fails


def test_stenosis_cosine_not_squared_is_named():
    result = exercises.check_stenosis_profile(lambda *args: _stenosis(*args, power=1))
    _failed(result, "case 'half-way up the shoulder': square the cosine")
    assert result.n_passed == 2                          # far away and at the centre it agrees


def test_stenosis_bump_without_np_where_is_named():
    result = exercises.check_stenosis_profile(lambda *args: _stenosis(*args, bounded=False))
    _failed(result, "case 'no narrowing far away': outside the narrowing", "cos^2 repeats", "np.where")


def test_stenosis_forgotten_half_length_now_gets_its_diagnosis():
    result = exercises.check_stenosis_profile(
        lambda a, c, length, s: _stenosis(a, c, 2 * length, s))          # u = (a - a0) / L
    _failed(result, "the narrowing came out twice as long", "u = (a - a0) / (L / 2)")


# -- 02: one subdivision step -----------------------------------------------------------------------

def _subdivide_by_sides(vertices, faces, children=("a", "b", "c", "middle"), middle=(0, 1, 2),
                        per_side=False):
    """The notebook's solution, with the reader's slips as keywords: fewer children, the middle
    child's corners reordered, or a new vertex for every face side instead of every edge."""
    edges = unique_edges(faces)
    index = {tuple(e): len(vertices) + k for k, e in enumerate(edges.tolist())}
    mid = torch.nn.functional.normalize(vertices[edges[:, 0]] + vertices[edges[:, 1]], dim=1)
    extra, out = [], []
    for a, b, c in faces.tolist():
        if per_side:                                     # a fresh vertex for each side of each face
            sides = []
            for p, q in ((a, b), (b, c), (c, a)):
                sides.append(len(vertices) + len(extra))
                extra.append(torch.nn.functional.normalize(vertices[p] + vertices[q], dim=0))
            ab, bc, ca = sides
        else:
            ab, bc, ca = (index[(min(p, q), max(p, q))] for p, q in ((a, b), (b, c), (c, a)))
        four = {"a": (a, ab, ca), "b": (b, bc, ab), "c": (c, ca, bc),
                "middle": tuple((ab, bc, ca)[i] for i in middle)}
        out += [four[name] for name in children]
    new = torch.stack(extra) if per_side else mid
    return torch.cat([vertices, new]), torch.tensor(out)


def test_subdivide_reference_of_these_tests_passes():
    assert exercises.check_subdivide(_subdivide_by_sides)


def test_subdivide_forgotten_middle_triangle_is_named():
    result = exercises.check_subdivide(lambda v, f: _subdivide_by_sides(v, f, children=("a", "b", "c")))
    _failed(result, "case 'vertex and face counts': 3F faces", "*and* the middle one")
    assert result.n_passed == result.n_cases - 1         # only the count is wrong


def test_subdivide_one_vertex_per_face_side_is_named():
    result = exercises.check_subdivide(lambda v, f: _subdivide_by_sides(v, f, per_side=True))
    _failed(result, "case 'vertex and face counts': one new vertex per edge, not per face side",
            "12 + 30 = 42 vertices")


def test_subdivide_inward_middle_triangle_is_named():
    result = exercises.check_subdivide(lambda v, f: _subdivide_by_sides(v, f, middle=(0, 2, 1)))
    _failed(result, "case 'faces point outward': some child triangles point inward", "(m_ab, m_bc, m_ca)")
    assert result.n_passed == result.n_cases - 1


def test_subdivide_unprojected_midpoints_now_get_their_diagnosis():
    def flat(v, f):
        new_v, new_f = subdivide(v, f)
        e = unique_edges(f)
        return torch.cat([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])]), new_f

    result = exercises.check_subdivide(flat)
    _failed(result, "(v_a + v_b) / 2 lie inside the sphere", "(v_a + v_b) / |v_a + v_b|")
    assert result.hint.count("lie inside the sphere") == 2   # the midpoints and the norms cases


# -- 03: where the samples of a ray lie -------------------------------------------------------------

def test_ray_points_forgotten_step_is_named():
    def no_step(origins, directions, n_samples, step_mm):
        k = torch.arange(1, n_samples + 1, dtype=origins.dtype)
        return origins[:, None] + k[None, :, None] * directions[:, None]

    result = exercises.check_ray_points(no_step)
    _failed(result, "multiply k by step_mm")
    assert result.n_passed == 0


def test_ray_points_forgotten_origin_is_named():
    def no_origin(origins, directions, n_samples, step_mm):
        t_mm = step_mm * torch.arange(1, n_samples + 1, dtype=origins.dtype)
        return t_mm[None, :, None] * directions[:, None]

    result = exercises.check_ray_points(no_origin)
    _failed(result, "case 'two rays, four samples': add the origin")
    assert result.n_passed == 1                          # the first ray starts at the world's origin


def test_ray_points_float_arange_one_sample_short_is_named():
    def float_arange(origins, directions, n_samples, step_mm):
        t_mm = torch.arange(step_mm, n_samples * step_mm, step_mm, dtype=origins.dtype)  # stops early
        return origins[:, None] + t_mm[None, :, None] * directions[:, None]

    result = exercises.check_ray_points(float_arange)
    _failed(result, "case 'one ray along x': n_samples - 1 samples", "torch.arange(1, n_samples + 1)")
    assert "expected shape" not in result.hint.splitlines()[0]


# -- 04: the receptive field of a stack of 1D convolutions ------------------------------------------

def test_receptive_field_starting_at_zero_is_named():
    def from_zero(kernels, strides):
        field, jump = 0, 1
        for k, s in zip(kernels, strides):
            field += (k - 1) * jump
            jump *= s
        return field

    result = exercises.check_receptive_field(from_zero)
    _failed(result, "case 'one 3-tap convolution': one short: start the field at 1")
    assert result.n_passed == 0


def test_receptive_field_stride_applied_to_its_own_layer_is_named():
    def stride_first(kernels, strides):
        field, jump = 1, 1
        for k, s in zip(kernels, strides):
            jump *= s
            field += (k - 1) * jump
        return field

    result = exercises.check_receptive_field(stride_first)
    _failed(result, "case 'a stride before a convolution': a layer's stride spaces the taps of the *later*")
    assert result.n_passed == 2                          # the stride-1 stacks are right


def test_receptive_field_jump_from_the_last_stride_only_is_named():
    def last_stride(kernels, strides):
        field, jump = 1, 1
        for k, s in zip(kernels, strides):
            field += (k - 1) * jump
            jump = s                                     # not jump * s
        return field

    result = exercises.check_receptive_field(last_stride)
    _failed(result, "case 'the sphere RayEncoder': the jump is the product of *all* earlier strides")
    assert result.n_passed == 3


def test_receptive_field_ignored_strides_now_get_their_diagnosis():
    result = exercises.check_receptive_field(lambda k, s: 1 + sum(x - 1 for x in k))
    _failed(result, "the strides were ignored")
    assert result.hint.count("the strides were ignored") == 2


# -- 05: each vertex's mean over its neighbours -----------------------------------------------------

def _aggregate(x, edge_index, divide=True, count_over=1, self_loop=False, clamp=True):
    source, target = edge_index
    total = (x.clone() if self_loop else torch.zeros_like(x)).index_add_(0, target, x[source])
    if not divide:
        return total
    count = torch.full((len(x),), float(self_loop), dtype=x.dtype).index_add_(
        0, edge_index[count_over], torch.ones(edge_index.shape[1], dtype=x.dtype))
    return total / (count.clamp(min=1) if clamp else count)[:, None]


def test_mean_aggregation_sum_is_named():
    result = exercises.check_mean_aggregation(lambda x, e: _aggregate(x, e, divide=False))
    _failed(result, "case 'a path 0 - 1 - 2': that is the sum over the incoming edges")
    assert result.n_passed == 0


def test_mean_aggregation_divided_by_outgoing_edges_is_named():
    result = exercises.check_mean_aggregation(lambda x, e: _aggregate(x, e, count_over=0))
    _failed(result, "case 'random graph, 3 channels': you divided by each vertex's number of outgoing edges")
    assert "case 'a path 0 - 1 - 2'" not in result.hint          # on the symmetric path it agrees


def test_mean_aggregation_with_the_vertex_itself_is_named():
    result = exercises.check_mean_aggregation(lambda x, e: _aggregate(x, e, self_loop=True))
    _failed(result, "you counted the vertex itself as well (a self-loop)")
    assert result.hint.count("self-loop") == result.n_cases - result.n_passed == 3


def test_mean_aggregation_unclamped_count_is_named_not_only_nan():
    result = exercises.check_mean_aggregation(lambda x, e: _aggregate(x, e, clamp=False))
    _failed(result, "case 'edges point from row 0 to row 1': a vertex with no incoming edges has count 0",
            "count.clamp(min=1)")
    assert "NaN or inf" not in result.hint


def test_mean_aggregation_reversed_edges_now_get_their_diagnosis():
    result = exercises.check_mean_aggregation(lambda x, e: _aggregate(x, e.flip(0)))
    _failed(result, "messages went from edge_index[1] to edge_index[0]")


# -- 07: pooling to a coarser level, and back with transport -----------------------------------------

def test_pool_mean_unclamped_count_is_named():
    def no_clamp(x, parent, n_coarse):
        total = x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x)
        return total / torch.bincount(parent, minlength=n_coarse).to(x.dtype)[:, None]

    result = exercises.check_pool_mean(no_clamp)
    _failed(result, "case 'a coarse vertex with no children': a coarse vertex without children has "
                    "count 0, and 0 / 0 is NaN")
    assert "NaN or inf" not in result.hint and result.n_passed == 2


def test_pool_mean_divided_by_every_fine_vertex_is_named():
    def over_all(x, parent, n_coarse):
        return x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x) / len(x)

    result = exercises.check_pool_mean(over_all)
    _failed(result, "you divided every sum by V, the number of all fine vertices")
    assert result.hint.count("divided every sum by V") == 3


def test_pool_mean_count_on_the_wrong_axis_is_named():
    def no_column(x, parent, n_coarse):
        total = x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x)              # (V_c, C)
        return total / torch.bincount(parent, minlength=n_coarse).clamp(min=1)        # (V_c,): no [:, None]

    result = exercises.check_pool_mean(no_column)
    _failed(result, "case 'five vertices, two parents': the counts (V_c,) divided the sums (V_c, C) "
                    "along the wrong axis", "count[:, None]")
    assert "expected shape (2, 1), got (2, 2)" not in result.hint


def _unpool_turning(pair):
    """my_unpool of the notebook, turning the features at indices `pair` by -transport."""
    def unpool(y, parent, transport_rad):
        out = y[parent].clone()
        c, s = torch.cos(-transport_rad)[:, None], torch.sin(-transport_rad)[:, None]
        a, b = out[..., pair[0]].clone(), out[..., pair[1]].clone()
        out[..., pair[0]], out[..., pair[1]] = a * c - b * s, a * s + b * c
        return out
    return unpool


def test_unpool_reference_of_these_tests_passes():
    assert exercises.check_unpool_vectors(_unpool_turning((1, 2)))


def test_unpool_without_transport_is_named():
    result = exercises.check_unpool_vectors(lambda y, parent, g: y[parent])
    _failed(result, "case 'a quarter turn, undone': the children got their parent's numbers unturned")
    assert result.n_passed == 1


def test_unpool_turning_the_scalar_is_named():
    result = exercises.check_unpool_vectors(_unpool_turning((0, 1)))
    _failed(result, "you turned features 0 and 1", "rho_0 never turns")
    assert result.hint.count("you turned features 0 and 1") == 2


def test_unpool_transport_looked_up_by_parent_is_named():
    result = exercises.check_unpool_vectors(lambda y, parent, g: rotate_features(y[parent], -g[parent]))
    _failed(result, "case 'random': transport_rad holds one angle per fine vertex (V,)",
            "transport_rad[parent] takes other vertices' angles")


def test_unpool_forward_turn_now_gets_its_diagnosis():
    result = exercises.check_unpool_vectors(lambda y, parent, g: rotate_features(y[parent], g))
    _failed(result, "you turned by +transport_rad", "going back turns by -transport")


# -- 08: the masked loss and the nearest-visible baseline -------------------------------------------

def test_masked_mse_over_the_visible_rays_is_named():
    def visible(prediction, target, hidden):
        return (prediction - target).square().mean(dim=2)[~hidden].mean()

    result = exercises.check_masked_mse(visible)
    _failed(result, "you scored the visible rays", "`hidden` is True where a ray was withheld")
    assert result.n_passed == 0


def test_masked_mse_zeroed_but_divided_by_every_ray_is_named():
    def zeroed(prediction, target, hidden):
        return ((prediction - target).square() * hidden[..., None]).mean()

    result = exercises.check_masked_mse(zeroed)
    _failed(result, "multiplying by the mask zeroes the visible rays",
            "but still divides by every ray's samples")


def test_masked_mse_sum_is_named():
    result = exercises.check_masked_mse(lambda p, t, h: (p - t).square()[h].sum())
    _failed(result, "you summed the squared errors where the loss averages them")
    per_ray = exercises.check_masked_mse(lambda p, t, h: (p - t).square().mean(dim=2)[h].sum())
    _failed(per_ray, "you summed the squared errors where the loss averages them")


def test_masked_mse_root_is_named():
    result = exercises.check_masked_mse(lambda p, t, h: (p - t).square().mean(dim=2)[h].mean().sqrt())
    _failed(result, "that is the root of the mean squared error")


def test_masked_mse_every_ray_now_gets_its_diagnosis():
    result = exercises.check_masked_mse(lambda p, t, h: (p - t).square().mean())
    _failed(result, "you averaged over every ray", "must not count")


def test_nearest_visible_slot_not_looked_up_in_visible_ids_is_named():
    def slot(rays, directions, visible_ids):
        return rays[(directions @ directions[visible_ids].T).argmax(dim=1)]

    result = exercises.check_nearest_visible(slot)
    _failed(result, "case '162 random directions, 9 visible': argmax gives each ray's slot among the K",
            "visible_ids[slot]")
    assert result.n_passed == 1                          # visible ids 0 and 1 hide the slip


def test_nearest_visible_among_every_ray_is_named():
    def every_ray(rays, directions, visible_ids):
        return rays[(directions @ directions.T).argmax(dim=1)]

    result = exercises.check_nearest_visible(every_ray)
    _failed(result, "every ray came back as it was, its own nearest", "directions[visible_ids]")
    assert result.n_passed == 0


def test_nearest_visible_mean_ray_is_named():
    result = exercises.check_nearest_visible(lambda r, d, v: r[v].mean(dim=0).expand_as(r))
    _failed(result, "every ray got the mean of the visible rays")
    assert result.hint.count("mean of the visible rays") == 2
