"""data_synth: exact shapes, anatomy within the literature's ranges, reproducible subjects."""

from __future__ import annotations

import filecmp
from pathlib import Path

import numpy as np
import pytest

from data_synth import cohort, coronary, heart, render, shapes
from data_synth.__main__ import main as data_synth_main
from data_synth.phantom import MASK_STRUCTURES, Phantom
from wof_teach import io, raycast

N_SEEDS = 20
RAY_STEP_MM = 0.25


@pytest.fixture(scope="module")
def phantoms() -> list[Phantom]:
    return [Phantom.draw(seed) for seed in range(N_SEEDS)]


def _fibonacci(n: int) -> np.ndarray:
    return heart._fibonacci_sphere(n)


def _exit_radius(shape: shapes.Shape, origin: np.ndarray, directions: np.ndarray,
                 max_mm: float = 160.0) -> np.ndarray:
    """Distance along each ray to where it leaves `shape` (exact root finding)."""
    return raycast.radii_from_implicit(shape.sdf, origin, directions, max_mm)


# --- shapes: hand-checkable values -------------------------------------------------------------

def test_tube_value_is_distance_minus_radius_for_a_straight_tube():
    line = np.stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)], axis=1)
    tube = shapes.Tube(line, np.full(101, 2.0))
    values = tube.sdf(np.array([[5.0, 3.0, 0.0], [5.0, 0.0, 1.0], [5.0, 0.0, 2.0]]))
    np.testing.assert_allclose(values, [1.0, -1.0, 0.0], atol=1e-12)


def test_ellipsoid_zero_set_is_the_exact_surface():
    rot = shapes.rotation_from_axis(np.array([1.0, 2.0, 3.0]), roll_rad=0.3)
    ell = shapes.Ellipsoid(np.array([1.0, -2.0, 0.5]), rot, np.array([30.0, 20.0, 10.0]))
    u = np.random.default_rng(0).normal(size=(100, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    on_surface = ell.center_mm + (u * ell.semi_axes_mm) @ rot.T
    np.testing.assert_allclose(ell.sdf(on_surface), 0.0, atol=1e-9)
    assert np.all(ell.sdf(ell.center_mm + 0.99 * (on_surface - ell.center_mm)) < 0)
    assert np.all(ell.sdf(ell.center_mm + 1.01 * (on_surface - ell.center_mm)) > 0)


def test_ellipsoid_bounds_hold_the_whole_ellipsoid():
    rot = shapes.rotation_from_axis(np.array([1.0, 1.0, 0.2]))
    ell = shapes.Ellipsoid(np.zeros(3), rot, np.array([30.0, 12.0, 5.0]))
    u = np.random.default_rng(1).normal(size=(5000, 3))
    surface = (u / np.linalg.norm(u, axis=1, keepdims=True) * ell.semi_axes_mm) @ rot.T
    lo, hi = ell.bounds_mm()
    assert np.all(surface >= lo - 1e-9) and np.all(surface <= hi + 1e-9)
    np.testing.assert_allclose(surface.max(axis=0), hi, atol=0.5)       # and tight


def test_star_shape_horner_equals_the_monomial_sum():
    rng = np.random.default_rng(2)
    coeffs = rng.normal(size=len(shapes.monomial_exponents(heart.SAC_DEGREE)))
    star = shapes.StarShape(np.zeros(3), coeffs, heart.SAC_DEGREE)
    d = _fibonacci(300)
    np.testing.assert_allclose(star.radius_mm(d), shapes.monomials(d, heart.SAC_DEGREE) @ coeffs,
                               rtol=0, atol=1e-12)


# --- anatomy in the literature's ranges, 20 seeds ----------------------------------------------

def test_sac_volume_and_size(phantoms):
    for ph in phantoms:
        d = _fibonacci(6000)
        r = ph.sac().radius_mm(d)
        volume_ml = float(np.mean(r**3) * 4 / 3 * np.pi / 1000)      # exact for a star shape, up to sampling
        assert 400 <= volume_ml <= 900, f"seed {ph.seed}: sac {volume_ml:.0f} ml"
        surface = ph.sac_surface_mm(6000)
        centered = surface - surface.mean(axis=0)
        _, _, vt = np.linalg.svd(centered, full_matrices=False)
        extent = np.sort(np.ptp(centered @ vt.T, axis=0))           # short, middle, long (mm)
        assert 70 <= extent[0] and extent[2] <= 150, f"seed {ph.seed}: sac extents {extent.round()} mm"
        assert 90 <= extent[1] <= 130, f"seed {ph.seed}: sac middle extent {extent[1]:.0f} mm"


def test_lv_cavity_and_wall_dimensions(phantoms):
    for ph in phantoms:
        h = ph.build_heart()
        e1, e2, e3 = ph.heart.lv_frame.T
        o = ph.heart.lv_center_mm
        along = _exit_radius(h.lv_cavity, o, np.stack([e1, -e1]))
        length = along.sum()
        assert 70 - 0.01 <= length <= 90 + 0.01, f"seed {ph.seed}: cavity long axis {length:.1f} mm"
        across = _exit_radius(h.lv_cavity, o, np.stack([e2, -e2, e3, -e3]))
        assert 40 - 0.01 <= across[:2].sum() <= 55 + 0.01, f"seed {ph.seed}: short axis {across[:2].sum():.1f}"
        wall = _exit_radius(h.lv_outer, o, np.stack([e2, -e2, e3, -e3])) - across
        assert np.all((8 - 1e-3 <= wall) & (wall <= 12 + 1e-3)), f"seed {ph.seed}: wall {wall.round(2)} mm"


# Proximal lumen radii, mm: half of Dodge et al.'s diameters (LM 4.5, LAD 3.7, LCx 3.4, RCA 3.9 mm).
PROXIMAL_RADIUS_MM = {"LM": (2.0, 2.3), "LAD": (1.65, 2.1), "LCx": (1.45, 1.85), "RCA": (1.85, 2.1)}


def test_coronary_radii_taper_and_stenoses_narrow(phantoms):
    for ph in phantoms:
        for v in ph.vessels:
            lo, hi = PROXIMAL_RADIUS_MM[v.name]
            assert lo <= v.healthy_radii_mm[0] <= hi, f"{v.name}: proximal {v.healthy_radii_mm[0]:.2f} mm"
            if v.name != "LM":
                assert 0.75 <= v.healthy_radii_mm[-1] <= 0.95, f"{v.name}: distal {v.healthy_radii_mm[-1]:.2f}"
            assert np.all(np.diff(v.healthy_radii_mm) <= 1e-12), f"{v.name}: radius must taper"
        for st in ph.stenoses:
            v = ph.vessel(st.vessel)
            window = np.abs(v.arc_mm - st.center_mm) <= st.length_mm / 2
            ratio = (v.lumen_radii_mm[window] / v.healthy_radii_mm[window]).min()
            assert 0.3 <= st.severity <= 0.9
            assert ratio == pytest.approx(1 - st.severity, abs=0.01), "lumen narrows by the severity"


OSTIAL_SEGMENT_MM = 25.0   # near the aorta the LM and the RCA's lead may graze the atria


def test_coronaries_lie_in_the_fat_on_the_heart(phantoms):
    for ph in phantoms:
        h = ph.build_heart()
        for v in ph.vessels:
            if v.name == "LM":
                continue
            beyond = v.arc_mm > (OSTIAL_SEGMENT_MM if v.name == "RCA" else 0.0)
            gap = coronary._distance_to_solids(v.points_mm[beyond], h.solids()) - v.healthy_radii_mm[beyond]
            assert gap.min() > 0, f"seed {ph.seed} {v.name}: lumen enters a chamber ({gap.min():.2f} mm)"
            assert np.median(gap) < 4.0, f"seed {ph.seed} {v.name}: vessel floats off the heart"
            assert np.all(ph.sac().sdf(v.points_mm) < 0), f"{v.name} leaves the pericardial sac"


def test_a_blood_pool_runs_next_to_the_rca(phantoms):
    for ph in phantoms[:5]:
        h = ph.build_heart()
        rca = ph.vessel("RCA")
        pools = shapes.Union((h.ra_blood, h.rv_cavity))
        gap = pools.sdf(rca.points_mm) - rca.lumen_radii_mm
        assert gap.min() < 4.0, f"seed {ph.seed}: nearest blood pool {gap.min():.1f} mm from the RCA lumen"


# --- star-convexity and nesting ----------------------------------------------------------------

def test_sac_is_star_convex_from_its_landmark(phantoms):
    directions = _fibonacci(2000)
    t = np.arange(RAY_STEP_MM, 160.0, RAY_STEP_MM)
    for ph in phantoms:
        seed_mm = render.draw_landmarks(ph, np.random.default_rng(ph.seed))["pericardium_center"]
        pts = seed_mm + t[None, :, None] * directions[:, None]
        inside = ph.sac().sdf(pts.reshape(-1, 3)).reshape(len(directions), -1) < 0
        crossings = np.count_nonzero(np.diff(inside.astype(np.int8), axis=1), axis=1)
        assert inside[:, 0].all(), f"seed {ph.seed}: landmark outside the sac"
        assert np.all(crossings == 1), f"seed {ph.seed}: {np.sum(crossings != 1)} rays cross the sac surface more than once"


def test_lv_myocardium_is_nested_and_open_at_the_valve_plane(phantoms):
    directions = _fibonacci(1500)
    for ph in phantoms[:8]:
        h = ph.build_heart()
        o = ph.heart.lv_center_mm
        inner = _exit_radius(h.lv_cavity, o, directions)
        outer = _exit_radius(h.lv_outer, o, directions)
        assert np.all(outer >= inner - 1e-6), "the cavity pokes through the myocardium"
        through_base = h.base_plane.sdf(o + inner[:, None] * directions) > -1e-4
        assert through_base.any() and (~through_base).any()
        np.testing.assert_allclose(outer[through_base], inner[through_base], atol=1e-5,
                                   err_msg="myocardium must be 0 mm thick through the valve plane")
        thickness = outer - inner
        assert np.all(thickness[~through_base] > 1e-3), "the wall is closed away from the valve plane"
        apical = directions @ ph.heart.lv_frame[:, 0] > 0.0
        assert np.all(thickness[apical] > 4.0), "the apical half keeps most of its wall"


# --- subjects on disk --------------------------------------------------------------------------

COARSE_MM = np.array([2.0, 2.0, 2.5])


@pytest.fixture(scope="module")
def heart_folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "heart"
    cohort.write_subject(out, "heart", 11, spacing_mm=COARSE_MM)
    return out


@pytest.fixture(scope="module")
def coronary_folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "coronary"
    cohort.write_subject(out, "coronary", 12, spacing_mm=np.array([0.5, 0.5, 0.6]))
    return out


def _voxel_centres_mm(subject: io.Subject) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in subject.shape], indexing="ij"), -1).reshape(-1, 3)
    return io.voxel_to_world(subject.affine, ijk.astype(np.float64))


@pytest.mark.parametrize("folder_name", ["heart_folder", "coronary_folder"])
def test_masks_equal_the_implicit_functions_at_voxel_centres(folder_name, request):
    folder = request.getfixturevalue(folder_name)
    subject = io.load_subject(folder)
    phantom, _ = cohort.load_truth(folder)
    centres = _voxel_centres_mm(subject)
    expected = set(MASK_STRUCTURES) if "heart" in folder.name else {"lumen"}
    assert set(subject.masks) == expected
    for name in expected:
        exact = phantom.inside(name, centres).reshape(subject.shape)
        mismatch = int(np.count_nonzero(subject.masks[name] != exact))
        assert mismatch == 0, f"{name}: {mismatch} voxels differ from the implicit shape"


def test_heart_subject_has_landmarks_inside_their_structures(heart_folder):
    subject = io.load_subject(heart_folder, require=["pericardium_center", "lv_center", "centerlines"])
    phantom, scan = cohort.load_truth(heart_folder)
    assert phantom.inside("pericardium", subject.landmarks_mm["pericardium_center"][None])[0]
    assert phantom.inside("lv_cavity", subject.landmarks_mm["lv_center"][None])[0]
    assert {c.name for c in subject.centerlines} == {"LM", "LAD", "LCx", "RCA"}
    assert not np.allclose(subject.affine[:3, :3], np.diag(np.diag(subject.affine[:3, :3]))), \
        "heart scans have rotated affines"


def test_centerline_points_lie_on_the_exact_centerline(coronary_folder):
    subject = io.load_subject(coronary_folder, require=["centerlines"])
    phantom, scan = cohort.load_truth(coronary_folder)
    assert scan.vessel in {c.name for c in subject.centerlines}
    for line in subject.centerlines:
        exact = phantom.vessel(line.name)
        d, r, _ = exact.lumen().closest(line.points_mm)
        assert d.max() < 1e-5, f"{line.name}: points off the centerline by {d.max():.2e} mm"
        np.testing.assert_allclose(line.radii_mm, r, atol=2e-6)


def test_rendered_contrast_and_noise_are_in_range(tmp_path):
    subject, truth = cohort.make_subject("heart", 21, spacing_mm=np.array([1.0, 1.0, 1.0]))
    from scipy import ndimage

    core = ndimage.binary_erosion(subject.masks["lv_cavity"], iterations=4)
    blood = subject.image_hu[core]
    tissues, scan = truth["phantom"]["tissues"], truth["scan"]
    assert 300 <= blood.mean() <= 500 and abs(blood.mean() - tissues["lv_blood"]) < 5
    assert 15 <= scan["noise_hu"] <= 40
    assert blood.std() == pytest.approx(scan["noise_hu"], rel=0.15)
    myo = subject.image_hu[ndimage.binary_erosion(subject.masks["lv_myocardium"], iterations=2)]
    assert 80 <= np.median(myo) <= 150


def test_same_seed_gives_identical_bytes(tmp_path):
    for kind, spacing in (("heart", COARSE_MM), ("coronary", np.array([0.6, 0.6, 0.6]))):
        a = cohort.write_subject(tmp_path / f"{kind}_a", kind, 7, spacing_mm=spacing)
        b = cohort.write_subject(tmp_path / f"{kind}_b", kind, 7, spacing_mm=spacing)
        files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
        assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
        _, mismatch, errors = filecmp.cmpfiles(a, b, [str(f) for f in files], shallow=False)
        assert mismatch == [] and errors == []


def test_different_seeds_give_different_anatomy(phantoms):
    lengths = {round(ph.heart.lv_cavity_length_mm, 6) for ph in phantoms}
    assert len(lengths) == len(phantoms)


def test_affine_round_trip_is_exact(tmp_path):
    subject, _ = cohort.make_subject("coronary", 3, spacing_mm=np.array([0.6, 0.6, 0.7]))
    io.save_subject(subject, tmp_path / "s")
    loaded = io.load_subject(tmp_path / "s")
    assert np.array_equal(loaded.affine, subject.affine)
    ijk = np.array([[0.0, 0.0, 0.0], [3.0, 5.0, 7.0]])
    np.testing.assert_allclose(io.world_to_voxel(loaded.affine, io.voxel_to_world(subject.affine, ijk)),
                               ijk, atol=1e-9)


def test_cohort_command_writes_n_subjects(tmp_path, capsys):
    assert data_synth_main(["cohort", "--kind", "coronary", "--n", "2", "--seed", "4",
                            "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coronary_000", "coronary_001"]
    for folder in tmp_path.iterdir():
        io.load_subject(folder, require=["lumen", "centerlines"])


def test_cohort_command_refuses_to_overwrite(tmp_path, capsys):
    args = ["cohort", "--kind", "coronary", "--n", "1", "--seed", "4", "--out", str(tmp_path)]
    assert data_synth_main(args) == 0
    assert data_synth_main(args) == 2
    assert "exists; pass overwrite=True" in capsys.readouterr().err


def test_cohort_command_rejects_zero_subjects(tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        data_synth_main(["cohort", "--kind", "heart", "--n", "0", "--out", str(tmp_path)])
    assert exit_info.value.code == 2


def test_unknown_kind_is_a_clear_error():
    with pytest.raises(ValueError, match="kind 'lung': expected one of"):
        cohort.make_subject("lung", 0)


def test_truth_of_a_folder_without_truth_names_the_file(tmp_path):
    with pytest.raises(io.SubjectError, match=r"truth/phantom.json: missing"):
        cohort.load_truth(tmp_path)


def test_ellipsoid_centre_is_inside():
    ell = shapes.Ellipsoid(np.array([1.0, 2.0, 3.0]), np.eye(3), np.array([5.0, 4.0, 3.0]))
    assert ell.sdf(np.array([[1.0, 2.0, 3.0]]))[0] < 0
