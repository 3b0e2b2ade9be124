"""The lumen task's rays, targets, loss, surfaces and masks against closed-form vessels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from wof_teach.io.subject import Centerline
from wof_teach.metrics import dice
from wof_teach.tasks.base import MaskRays
from wof_teach.tasks.lumen import (LUMEN, RAY_LENGTH_MM, TEMPLATE_RADIUS_MM, lumen_loss, lumen_mask,
                                   lumen_surface, lumen_targets_mm, mean_radius_mm,
                                   trivial_lumen_mask, vessel_rays)

SPACING_MM = 0.3


def grid(shape=(60, 60, 80), spacing=SPACING_MM, origin=(-9.0, -9.0, -2.0)):
    """An affine with a turned, anisotropic grid (z voxels 1.2x longer) and its voxel centres."""
    turn = torch.linalg.matrix_exp(torch.tensor([[0.0, -0.3, 0.1], [0.3, 0.0, -0.2],
                                                 [-0.1, 0.2, 0.0]], dtype=torch.float64)).numpy()
    affine = np.eye(4)
    affine[:3, :3] = turn @ np.diag([spacing, spacing, 1.2 * spacing])
    affine[:3, 3] = origin
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    centres = ijk @ affine[:3, :3].T + affine[:3, 3]
    return affine, centres, shape


def segment_mask(centres, shape, a, b, radius_mm):
    """Voxel centres within radius_mm of the segment a-b (a capsule without its round caps)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    u = (b - a) / np.linalg.norm(b - a)
    t = (centres - a) @ u
    d = np.linalg.norm(centres - a - t[:, None] * u, axis=1)
    return ((d <= radius_mm) & (t >= 0) & (t <= np.linalg.norm(b - a))).reshape(shape)


def straight(a, b, name="LAD", n=12):
    return Centerline(name, np.linspace(a, b, n))


A, B = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 20.0])


def test_targets_of_a_straight_lumen_are_its_radius():
    """1.5 mm lumen on 0.3 mm voxels: every in-plane ray reads 1.5 mm to within the staircase of
    the binary mask (half a voxel at most, 0.06 mm on average)."""
    affine, centres, shape = grid()
    mask = segment_mask(centres, shape, A - 5 * (B - A) / 20, B + 5 * (B - A) / 20, 1.5)
    rays = vessel_rays(straight(A, B))
    t = lumen_targets_mm(MaskRays.from_masks({LUMEN: mask}, affine), rays).numpy()
    assert abs(t.mean() - 1.5) < 0.06 and np.abs(t - 1.5).max() < 0.5 * 1.2 * SPACING_MM + 0.05
    assert rays.directions.shape == (rays.n_rings * 48, 3)
    assert rays.n_rings == math.floor(float(np.linalg.norm(B - A)) / 0.5 + 1e-9) + 1
    # every ray lies in its ring's plane, orthogonal to the centerline
    u = torch.as_tensor((B - A) / np.linalg.norm(B - A))
    assert (rays.directions @ u).abs().max() < 1e-9


def test_a_ray_that_enters_a_second_vessel_stops_at_the_first():
    """Two parallel 1 mm lumens 4 mm apart: a ray from the first one's centre towards the second
    leaves its own lumen at 1 mm (first exit) and the other at 5 mm (last exit)."""
    affine, centres, shape = grid()
    offset = np.array([4.0, 0.0, 0.0])
    offset = offset - (offset @ (B - A)) / ((B - A) @ (B - A)) * (B - A)   # in the ring plane
    offset = 4.0 * offset / np.linalg.norm(offset)
    mask = (segment_mask(centres, shape, A - 2, B + 2, 1.0)
            | segment_mask(centres, shape, A + offset - 2, B + offset + 2, 1.0))
    rays = vessel_rays(straight(A, B))
    casters = MaskRays.from_masks({LUMEN: mask}, affine)
    toward = rays.directions @ torch.as_tensor(offset / 4.0)                   # cos to the other vessel
    ring = rays.mesh.rings.ring
    mid = (ring == rays.n_rings // 2) & (toward > 0.999)
    assert int(mid.sum()) >= 1
    first = lumen_targets_mm(casters, rays)[mid]
    from wof_teach.raycast import exit_radii
    last = exit_radii(casters.casters[LUMEN], rays.origins_mm[mid], rays.directions[mid], RAY_LENGTH_MM,
                      0.05, which="last")
    assert torch.allclose(first, torch.full_like(first, 1.0), atol=0.2)
    assert torch.allclose(last, torch.full_like(last, 5.0), atol=0.2)
    with pytest.raises(ValueError, match="which"):
        exit_radii(casters.casters[LUMEN], rays.origins_mm, rays.directions, 6.4, 0.05, which="middle")


def test_cylinder_prior_is_the_tube_straightened():
    """Same rings, angles and faces; the cylinder's vertices on circles of the template radius
    about z, the tube's on circles about the (bent) centerline."""
    arc = np.linspace(0, np.pi / 2, 40)
    bent = Centerline("RCA", np.stack([30 * np.cos(arc), 30 * np.sin(arc), 5 * arc], 1))
    t, c = vessel_rays(bent, "tube"), vessel_rays(bent, "cylinder")
    assert t.graph is t.mesh
    assert torch.equal(c.graph.faces, t.mesh.faces) and c.graph.n_vertices == t.mesh.n_vertices
    v = c.graph.vertices.double()
    assert torch.allclose(v[:, :2].norm(dim=1), torch.full((len(v),), TEMPLATE_RADIUS_MM, dtype=v.dtype))
    assert torch.equal(c.origins_mm, t.origins_mm) and torch.equal(c.directions, t.directions)
    # the tube's vertex v is its ring origin + 6.4 mm along its ray
    expected = t.origins_mm + TEMPLATE_RADIUS_MM * t.directions
    assert torch.allclose(t.mesh.vertices.double(), expected, atol=1e-5)
    with pytest.raises(ValueError, match="prior"):
        vessel_rays(bent, "helix")


def test_surface_and_mask_from_the_true_radii_match_the_reference():
    """The reference radii through lumen_surface and lumen_mask give the reference mask back
    (DSC >= 0.98 on a 1.5 mm lumen; only the end caps and the staircase differ)."""
    affine, centres, shape = grid()
    mask = segment_mask(centres, shape, A, B, 1.5)
    rays = vessel_rays(straight(A, B))
    t = lumen_targets_mm(MaskRays.from_masks({LUMEN: mask}, affine), rays)
    predicted = lumen_mask([lumen_surface(rays, t)], affine, shape)
    assert dice(predicted, mask) >= 0.98
    # a surface 20 % too wide loses most of that overlap: the test can tell radii apart
    wide = lumen_mask([lumen_surface(rays, 1.2 * t)], affine, shape)
    assert dice(wide, mask) < dice(predicted, mask) - 0.05


def test_trivial_tube_has_the_mean_training_radius():
    affine, centres, shape = grid()
    rays = vessel_rays(straight(A, B))
    radius = mean_radius_mm([torch.full((10,), 1.0), torch.full((30,), 2.0)])
    assert radius == pytest.approx(1.75)
    tube_mask = trivial_lumen_mask(radius, [rays], affine, shape)
    length = (rays.n_rings - 1) * 0.5
    volume = tube_mask.sum() * abs(np.linalg.det(affine[:3, :3]))
    # a 48-gon of circumradius r holds 48/(2 pi) sin(2 pi/48) of the circle's area
    polygon = 48 / (2 * math.pi) * math.sin(2 * math.pi / 48)
    assert volume == pytest.approx(polygon * math.pi * radius ** 2 * length, rel=0.05)
    with pytest.raises(ValueError, match="no training rays"):
        mean_radius_mm([])


def test_union_of_two_vessels_counts_the_overlap_once():
    affine, centres, shape = grid()
    one = vessel_rays(straight(A, B, "LAD"))
    two = vessel_rays(straight(A, A + np.array([12.0, 0.0, 10.0]), "D1"))    # a branch from A
    s1, s2 = lumen_surface(one, torch.full((one.n_rings * 48,), 1.5)), lumen_surface(
        two, torch.full((two.n_rings * 48,), 1.5))
    union = lumen_mask([s1, s2], affine, shape)
    each = lumen_mask([s1], affine, shape), lumen_mask([s2], affine, shape)
    assert np.array_equal(union, each[0] | each[1]) and (each[0] & each[1]).any()


def test_loss_is_the_mean_squared_error():
    assert float(lumen_loss(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 0.0]))) == pytest.approx(2.5)


def test_bad_centerlines_name_the_vessel():
    with pytest.raises(ValueError, match="vessel 'LCx'.*coincide"):
        vessel_rays(Centerline("LCx", np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 5]])))
    with pytest.raises(ValueError, match="vessel 'LCx'.*N >= 2"):
        vessel_rays(Centerline("LCx", np.array([[0.0, 0, 0]])))


def _stenosed_radius(s_mm, centre_mm=10.0, length_mm=6.0, severity=0.6, healthy=lambda s: 2.0):
    """A healthy radius times 1 - severity cos^2 bump over the lesion (severity: diameter
    reduction at the centre); written here from the definition, not from data_synth."""
    u = (s_mm - centre_mm) / (length_mm / 2)
    bump = np.where(np.abs(u) < 1, np.cos(np.pi * u / 2) ** 2, 0.0)
    return healthy(s_mm) * (1 - severity * bump)


def test_stenosis_of_a_profile_is_its_severity():
    """Per-ray radii of a 60 % lesion on a 2 mm vessel: 60 %; on a vessel tapering from 2.4 to
    1.6 mm over 20 mm the reference from both sides still gives the severity within 1 point."""
    from wof_teach.tasks.lumen import diameter_stenosis_pct, ring_radii_mm
    rays = vessel_rays(straight(A, B))
    arc = rays.mesh.rings.arclength_mm
    per_ray = torch.as_tensor(_stenosed_radius(arc.numpy()))[rays.mesh.rings.ring]
    rings = ring_radii_mm(rays, per_ray)
    torch.testing.assert_close(rings, torch.as_tensor(_stenosed_radius(arc.numpy())), atol=1e-12, rtol=0)
    assert diameter_stenosis_pct(rings, arc, 10.0, 6.0) == pytest.approx(60.0, abs=1e-9)
    taper = _stenosed_radius(arc.numpy(), severity=0.45, healthy=lambda s: 2.4 - 0.04 * s)
    assert diameter_stenosis_pct(torch.as_tensor(taper), arc, 10.0, 6.0) == pytest.approx(45.0, abs=1.0)
    assert diameter_stenosis_pct(torch.full_like(arc, 2.0), arc, 10.0, 6.0) == 0.0
    with pytest.raises(ValueError, match="no reference ring"):
        diameter_stenosis_pct(rings, arc, 10.0, 40.0)


def test_stenosis_read_off_the_reference_mask_is_the_lesion_severity():
    """A 50 % lesion in a voxel mask (0.3 mm voxels, turned anisotropic grid): the rays' targets
    read it back within 3 percentage points (the voxels' share of 0.5 mm of a 1 mm radius)."""
    from wof_teach.tasks.lumen import diameter_stenosis_pct, ring_radii_mm
    affine, centres, shape = grid()
    u = (B - A) / np.linalg.norm(B - A)
    t = (centres - A) @ u
    d = np.linalg.norm(centres - A - t[:, None] * u, axis=1)
    mask = ((d <= _stenosed_radius(t, severity=0.5)) & (t >= 0) & (t <= np.linalg.norm(B - A))).reshape(shape)
    rays = vessel_rays(straight(A, B))
    radii = lumen_targets_mm(MaskRays.from_masks({LUMEN: mask}, affine), rays)
    grade = diameter_stenosis_pct(ring_radii_mm(rays, radii), rays.mesh.rings.arclength_mm, 10.0, 6.0)
    assert grade == pytest.approx(50.0, abs=3.0)


def test_a_lesion_is_graded_at_its_nearest_ring_or_not_at_all():
    from wof_teach.tasks.lumen import Lesion, diameter_stenosis_pct, lesion_grade, ring_radii_mm
    rays = vessel_rays(straight(A, B))
    arc = rays.mesh.rings.arclength_mm
    per_ray = torch.as_tensor(_stenosed_radius(arc.numpy()))[rays.mesh.rings.ring]
    u = (B - A) / np.linalg.norm(B - A)
    on = Lesion("LAD", A + 10.0 * u + np.array([0.3, 0.0, 0.0]), 6.0)       # 0.3 mm off the axis
    assert lesion_grade(rays, per_ray, on) == pytest.approx(60.0, abs=1e-9)
    assert lesion_grade(rays, per_ray, on) == diameter_stenosis_pct(ring_radii_mm(rays, per_ray), arc, 10.0, 6.0)
    assert lesion_grade(rays, per_ray, Lesion("LAD", A + 10.0 * u + np.array([2.0, 0, 0]), 6.0)) is None
    assert lesion_grade(rays, per_ray, Lesion("LAD", A + 18.0 * u, 6.0)) is not None     # one side left
    assert lesion_grade(rays, per_ray, Lesion("LAD", A + 10.0 * u, 30.0)) is None        # no reference
