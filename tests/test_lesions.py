"""Painted lesions: the narrowing, its eccentricity, calcium blooming and a pool beyond the wall,
checked against the closed-form lumen they were painted on (a straight 2 mm tube)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wof_teach import lesions, raycast
from wof_teach.io.subject import Centerline
from wof_teach.lesions import PaintedLesion, draw_lesions, paint_lesions
from wof_teach.tasks.base import MaskRays
from wof_teach.tasks.lumen import LUMEN, diameter_stenosis_pct, lumen_targets_mm, ring_radii_mm, vessel_rays

SPACING_MM, RADIUS_MM, LUMEN_HU, TISSUE_HU = 0.2, 2.0, 400.0, 40.0
SHAPE = (60, 60, 120)                                   # 12 x 12 x 24 mm
ORIGIN_MM = np.array([-6.0, -6.0, 0.0])


@pytest.fixture(scope="module")
def straight():
    """A 2 mm lumen of 400 HU in 40 HU tissue along z (x = y = 0), 0.2 mm voxels, no blur."""
    affine = np.diag([SPACING_MM] * 3 + [1.0])
    affine[:3, 3] = ORIGIN_MM
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), -1)
    xyz = ijk * SPACING_MM + ORIGIN_MM                                   # (I, J, K, 3)
    mask = np.hypot(xyz[..., 0], xyz[..., 1]) <= RADIUS_MM
    image = np.where(mask, LUMEN_HU, TISSUE_HU).astype(np.float32)
    points = np.stack([np.zeros(47), np.zeros(47), 0.5 * np.arange(47)], 1)   # rings 0.5 mm apart, 23 mm
    return image, mask, affine, points, xyz


def lesion(kind: str, **changes) -> PaintedLesion:
    base = dict(vessel=0, kind=kind, centre_mm=12.0, length_mm=6.0, severity=0.5, eccentricity=0.0,
                hu=1000.0 if kind == "calcified" else (80.0 if kind == "soft" else 1.0), gap_mm=0.6,
                side=(1.0, 0.0, 0.0), blur_mm=0.3)
    return PaintedLesion(**{**base, **changes})


def ring_profile(mask: np.ndarray, affine: np.ndarray, points: np.ndarray):
    """(rays, each ray's first exit (V,) mm, each ring's radius (R,) mm, each ring's arc length (R,))."""
    rays = vessel_rays(Centerline(LUMEN, points))
    radii = lumen_targets_mm(MaskRays.from_masks({LUMEN: mask}, affine), rays)
    arc = torch.as_tensor(0.5 * np.arange(rays.n_rings), dtype=torch.float64)
    return rays, radii, ring_radii_mm(rays, radii), arc


def test_a_concentric_plaque_is_the_stenosis_it_was_drawn(straight):
    """severity 0.5 at the centre: the painted mask grades 50 % (+- one voxel's worth), the lumen
    beyond the lesion is untouched, and soft plaque darkens the narrowed ring."""
    image, mask, affine, points, xyz = straight
    painted, new_mask = paint_lesions(image, mask, affine, [points], [np.full(len(points), RADIUS_MM)],
                                      [lesion("soft")])
    _, _, rings, arc = ring_profile(new_mask, affine, points)
    assert diameter_stenosis_pct(rings, arc, 12.0, 6.0) == pytest.approx(50.0, abs=6.0)
    far = np.abs(xyz[..., 2] - 12.0) > 3.0 + 1e-6
    assert np.array_equal(new_mask[far], mask[far])
    assert not (new_mask & ~mask).any()                 # plaque only takes lumen away
    at_centre = (np.abs(xyz[..., 2] - 12.0) < 0.3) & (np.hypot(xyz[..., 0], xyz[..., 1]) > 1.5) & mask
    assert painted[at_centre].mean() < 0.5 * (LUMEN_HU + 80.0)     # mostly plaque HU now


def test_an_eccentric_plaque_leaves_the_far_side(straight):
    """eccentricity 1 puts all of it on `side` (+x): at the centre the +x ray exits at 1 mm
    (2 mm * (1 - 0.5)), the -x ray still at 2 mm."""
    image, mask, affine, points, _ = straight
    _, new_mask = paint_lesions(image, mask, affine, [points], [np.full(len(points), RADIUS_MM)],
                                [lesion("calcified", eccentricity=1.0, severity=0.5)])
    rays, radii, _, _ = ring_profile(new_mask, affine, points)
    centre = rays.mesh.rings.ring == 24
    directions, r = rays.directions[centre], radii[centre]
    plus, minus = int(torch.argmax(directions[:, 0])), int(torch.argmin(directions[:, 0]))
    assert float(r[plus]) == pytest.approx(1.0, abs=0.25)
    assert float(r[minus]) == pytest.approx(2.0, abs=0.25)


def test_calcium_blooms_into_the_narrowed_lumen(straight):
    """1000 HU plaque (1-2 mm from the axis) blurred by 0.4 mm: 0.2 mm inside the new 1 mm wall
    the image is brighter than the unpainted lumen by the Gaussian tail of the 600 HU band. Worked
    by hand for a flat band: 600 * (Phi(1.2 / 0.4) - Phi(0.2 / 0.4)) = 600 * (0.999 - 0.691) ~ 184
    HU; the band wrapping round the axis adds to that, and no blur can lift it past the band's
    own 600 HU, so: between 100 and 600 HU brighter, and brighter than at the axis."""
    image, mask, affine, points, xyz = straight
    painted, _ = paint_lesions(image, mask, affine, [points], [np.full(len(points), RADIUS_MM)],
                               [lesion("calcified", blur_mm=0.4, length_mm=8.0)])
    caster = raycast.image_caster(painted, affine)
    hu = caster.sample(torch.tensor([[0.0, 0.0, 12.0]]), torch.tensor([[1.0, 0.0, 0.0]]), 10, 0.1)[0]
    inside = float(hu[7])                   # 0.8 mm out: 0.2 mm inside the 1 mm lumen
    assert LUMEN_HU + 100.0 < inside < LUMEN_HU + 600.0
    assert float(hu[0]) < inside            # the bloom fades towards the centre


def test_a_pool_fills_beyond_the_gap_and_keeps_the_mask(straight):
    """A pool on +x past a 0.6 mm gap: the lumen mask is unchanged, the image 3 mm beyond the
    wall reads the lumen's HU (hu = 1.0 of it), the gap stays darker, -x is untouched."""
    image, mask, affine, points, xyz = straight
    painted, new_mask = paint_lesions(image, mask, affine, [points], [np.full(len(points), RADIUS_MM)],
                                      [lesion("pool", blur_mm=0.2)])
    assert np.array_equal(new_mask, mask)
    caster = raycast.image_caster(painted, affine)
    hu = caster.sample(torch.tensor([[0.0, 0.0, 12.0]] * 2), torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]),
                       50, 0.1)
    assert float(hu[0, 49]) == pytest.approx(LUMEN_HU, abs=20.0)          # x = 5 mm: in the pool
    assert float(hu[0, 22]) < 0.5 * (LUMEN_HU + TISSUE_HU)                 # x = 2.3 mm: the gap
    before = raycast.image_caster(image, affine).sample(torch.tensor([[0.0, 0.0, 12.0]]),
                                                        torch.tensor([[-1.0, 0.0, 0.0]]), 50, 0.1)
    assert torch.equal(hu[1], before[0])                                   # -x: as it was
    untouched = xyz[..., 0] < -0.5
    assert np.array_equal(painted[untouched], image[untouched])


def test_draw_lesions_spaces_them_and_repeats_with_the_seed():
    drawn = draw_lesions([60.0, 25.0], 10.0, np.random.default_rng(4))
    again = draw_lesions([60.0, 25.0], 10.0, np.random.default_rng(4))
    assert drawn == again and {d.vessel for d in drawn} == {0, 1}
    for v, arc in ((0, 60.0), (1, 25.0)):
        mine = sorted((d for d in drawn if d.vessel == v), key=lambda d: d.centre_mm)
        for d in mine:
            assert d.centre_mm - d.length_mm / 2 >= lesions.END_MARGIN_MM - 1e-9
            assert d.centre_mm + d.length_mm / 2 <= arc - lesions.END_MARGIN_MM + 1e-9
        for a, b in zip(mine, mine[1:]):
            assert a.centre_mm + a.length_mm / 2 < b.centre_mm - b.length_mm / 2
    many = draw_lesions([1000.0], 5.0, np.random.default_rng(0))
    assert {d.kind for d in many} == set(lesions.KINDS)
    with pytest.raises(ValueError, match="every_mm"):
        draw_lesions([10.0], 0.0, np.random.default_rng(0))


def test_severity_range_and_concentric_share():
    """max_severity widens the plaques' severities; concentric_share makes that share concentric
    (pools keep their zero severity); the defaults keep the draws of earlier fits (the stream
    draws no extra coin)."""
    plain = draw_lesions([2000.0], 5.0, np.random.default_rng(3))
    wide = draw_lesions([2000.0], 5.0, np.random.default_rng(3), max_severity=0.95)
    plaques = [d for d in wide if d.kind != "pool"]
    assert [d.centre_mm for d in wide] == [d.centre_mm for d in plain]   # same stream, other scale
    assert max(d.severity for d in plaques) > lesions.SEVERITY[1]
    assert all(lesions.SEVERITY[0] <= d.severity <= 0.95 for d in plaques)
    assert all(d.severity == 0.0 for d in wide if d.kind == "pool")
    half = [d for d in draw_lesions([2000.0], 5.0, np.random.default_rng(3), concentric_share=0.5)
            if d.kind != "pool"]
    share = np.mean([d.eccentricity == 0.0 for d in half])
    assert 0.4 < share < 0.6, share                  # ~130 plaques: 0.5 +- 0.09 at 2 sigma
    assert np.mean([d.eccentricity == 0.0 for d in plain if d.kind != "pool"]) == 0.0
    with pytest.raises(ValueError, match="max_severity"):
        draw_lesions([10.0], 5.0, np.random.default_rng(0), max_severity=1.0)
    with pytest.raises(ValueError, match="concentric_share"):
        draw_lesions([10.0], 5.0, np.random.default_rng(0), concentric_share=1.5)


def test_bad_input_names_it(straight):
    image, mask, affine, points, _ = straight
    with pytest.raises(ValueError, match="empty"):
        paint_lesions(image, np.zeros_like(mask), affine, [points], [np.full(len(points), 2.0)], [])
    with pytest.raises(ValueError, match="differ in shape"):
        paint_lesions(image[:-1], mask, affine, [points], [np.full(len(points), 2.0)], [])
