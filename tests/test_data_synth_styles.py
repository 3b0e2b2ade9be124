"""data_synth styles: the default (fatty) style is unchanged, the lean style differs along every axis."""

from __future__ import annotations

import filecmp
import hashlib
import json
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest

from data_synth import cohort, convex, ct, lean_render, render, styles
from data_synth.__main__ import main as data_synth_main
from data_synth.heart import _fibonacci_sphere
from data_synth.lean_phantom import LeanPhantom
from data_synth.phantom import AIR_HU, Phantom
from wof_teach import io, raycast

N_SEEDS = 16
RAY_STEP_MM = 0.25
COARSE_MM = np.array([1.6, 1.6, 2.0])

# Digests of what the generator wrote before styles existed (commit c49f026), seed 7: sha256 of
# each JSON file's bytes and of each NIfTI's decompressed voxel data (gzip-independent);
# truth/phantom.json's digest is of its floats to 7 digits (`_rounded_json`), taken in session 14
# (10 digits, session 5, still differed on a new machine whose voxels were the same bytes).
GOLDEN_SEED = 7
GOLDEN_SPACING_MM = {"heart": [2.0, 2.0, 2.5], "coronary": [0.6, 0.6, 0.6]}
GOLDEN = {
    "heart/centerlines.json": "0305a3cddad41594ebd25edc735766736503acd1c2c4260edb2d5e8adf039f06",
    "heart/image.nii.gz": "c8384b6c4457a40aa82b973ddbdbd5f3c2328ba4840aa3c14a1dd953520d7a6a int16",
    "heart/landmarks.json": "bf080bbae160b2dd17e62b3187ef243d663ae7a70872a3061a91467f76e30b18",
    "heart/masks/lumen.nii.gz": "cb5417eee478a2a8c254b20535158f321b27bb0813325ceb6c296085a6c52a79 uint8",
    "heart/masks/lv_cavity.nii.gz": "29d86dcf7ba08a99f14969e1c4bde6837d3d408233e6c886e83a7ac1d8557a6f uint8",
    "heart/masks/lv_myocardium.nii.gz": "0a2cfb5d08eca8b742ed4b3fe7051a138fe366d0cfab19d1660c8be973017a7b uint8",
    "heart/masks/pericardium.nii.gz": "91b75f1db7909ce2080a057b872273845003d22afe5b5302349a5e9a52ca19e6 uint8",
    "heart/truth/phantom.json": "10175312fe7757cc3891580b2f5f210103cd1bdd15fca0c3281bff62e22c75d7",
    "coronary/centerlines.json": "ddadfd2a624b55928d6e9d22058625e510e4986968eef3df3b68ef492024d9c1",
    "coronary/image.nii.gz": "48c115fbc7b8a07b2a7a6494b2dd9b5f900a3becf4c192118c38688cd01e677c int16",
    "coronary/masks/lumen.nii.gz": "64d3df30f83d5df145b0c1b5ae667e0d4a7929d7c1202396dd9b717578975a9e uint8",
    "coronary/truth/phantom.json": "bda6734a9569f941679c7cdfacdcb917eac3f8334165ec8072a77026b7f82d4f",
}


def _digests(folder: Path, prefix: str) -> dict[str, str]:
    out = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        key = f"{prefix}/{path.relative_to(folder)}"
        if path.name.endswith(".nii.gz"):
            img = nib.load(path)
            data = np.asarray(img.dataobj)
            out[key] = f"{hashlib.sha256(data.tobytes()).hexdigest()} {img.get_data_dtype()}"
        elif path.name == "phantom.json":
            out[key] = hashlib.sha256(_rounded_json(path).encode()).hexdigest()
        else:
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _rounded_json(path: Path) -> str:
    """truth/phantom.json with every float to 7 significant digits: the anatomy is pinned, the
    last digits of full-precision floats are not (they differ between CPUs in libm's trigonometry
    while every image and mask byte agrees). 10 digits were not enough: of its ~18,000 floats,
    values carried through long chains (smoothed centerlines) differ by ~1e-13 relative, and some
    straddled a 10th-digit rounding boundary on a new machine (session 14)."""
    record = json.loads(path.read_text(), parse_float=lambda text: float(f"{float(text):.7g}"))
    return json.dumps(record, sort_keys=True)


@pytest.fixture(scope="module")
def lean_phantoms() -> list[LeanPhantom]:
    return [LeanPhantom.draw(seed) for seed in range(N_SEEDS)]


@pytest.fixture(scope="module")
def lean_folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lean") / "heart"
    cohort.write_subject(out, "heart", 11, spacing_mm=COARSE_MM, style="lean")
    return out


def _crossings(sdf, origin_mm: np.ndarray, directions: np.ndarray, max_mm: float) -> np.ndarray:
    """(R,) how often each ray from `origin_mm` changes between inside and outside."""
    t = np.arange(RAY_STEP_MM, max_mm, RAY_STEP_MM)
    pts = origin_mm + t[None, :, None] * directions[:, None]                       # (R, S, 3)
    inside = sdf(pts.reshape(-1, 3)).reshape(len(directions), -1) < 0
    assert inside[:, 0].all(), "the landmark lies outside the structure"
    return np.count_nonzero(np.diff(inside.astype(np.int8), axis=1), axis=1)


def _clean_image(ph, style: str) -> tuple[np.ndarray, ct.Grid]:
    """The painted volume before blur and noise, on a coarse grid of the style's own pose."""
    rng = np.random.default_rng(0)
    if style == "lean":
        scan = lean_render.draw_scan(ph, rng, COARSE_MM)
        grid, layers = lean_render.lean_grid(ph, scan), lean_render.tissue_layers(ph)
    else:
        scan = render.draw_scan("heart", rng, COARSE_MM)
        grid, layers = render.heart_grid(ph, scan, rng), render.tissue_layers(ph)
    return ct.paint(grid, layers, AIR_HU)[0], grid


# --- the default style is what it was --------------------------------------------------------

def test_default_style_writes_the_same_bytes_as_before_styles(tmp_path):
    got = {}
    for kind, spacing in GOLDEN_SPACING_MM.items():
        folder = cohort.write_subject(tmp_path / kind, kind, GOLDEN_SEED, spacing_mm=np.array(spacing))
        got |= _digests(folder, kind)
    assert got == GOLDEN


def test_naming_the_default_style_changes_nothing(tmp_path):
    a = cohort.write_subject(tmp_path / "a", "heart", 3, spacing_mm=COARSE_MM)
    b = cohort.write_subject(tmp_path / "b", "heart", 3, spacing_mm=COARSE_MM, style=styles.DEFAULT_STYLE)
    files = [str(p.relative_to(a)) for p in a.rglob("*") if p.is_file()]
    assert filecmp.cmpfiles(a, b, files, shallow=False)[1:] == ([], [])


# --- choosing a style ------------------------------------------------------------------------

def test_unknown_style_is_a_value_error_naming_the_choices():
    with pytest.raises(ValueError, match=r"style 'obese': expected one of \('fatty', 'lean'\)"):
        cohort.make_subject("heart", 0, style="obese")


def test_lean_coronary_patches_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="style 'lean' with kind 'coronary'"):
        cohort.make_subject("coronary", 0, style="lean")
    with pytest.raises(ValueError, match="style 'lean' with kind 'coronary'"):
        next(cohort.write_cohort(tmp_path, "coronary", 1, 0, style="lean"))
    assert not any(tmp_path.iterdir()), "nothing is written before the error"


def test_cohort_command_writes_lean_subjects(tmp_path, monkeypatch):
    monkeypatch.setattr(lean_render, "MAX_VOXELS", 200_000)          # a coarse grid: a fast test
    assert data_synth_main(["cohort", "--kind", "heart", "--n", "2", "--seed", "4", "--style", "lean",
                            "--out", str(tmp_path)]) == 0
    for folder in sorted(tmp_path.iterdir()):
        io.load_subject(folder, require=["pericardium", "lv_cavity", "lv_myocardium", "pericardium_center",
                                         "lv_center"])
        phantom, scan = cohort.load_truth(folder)
        assert isinstance(phantom, LeanPhantom) and isinstance(scan, lean_render.LeanScanParams)


def test_cohort_command_rejects_an_unknown_style(tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        data_synth_main(["cohort", "--kind", "heart", "--n", "1", "--style", "obese", "--out", str(tmp_path)])
    assert exit_info.value.code == 2


def test_fatty_phantom_reader_refuses_a_lean_record():
    with pytest.raises(ValueError, match="phantom style 'lean': Phantom reads the fatty style only"):
        Phantom.from_dict(LeanPhantom.draw(0).to_dict())


# --- the lean subject on disk ----------------------------------------------------------------

def test_lean_same_seed_gives_identical_bytes(tmp_path):
    a = cohort.write_subject(tmp_path / "a", "heart", 5, spacing_mm=COARSE_MM, style="lean")
    b = cohort.write_subject(tmp_path / "b", "heart", 5, spacing_mm=COARSE_MM, style="lean")
    files = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    assert files == sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    assert filecmp.cmpfiles(a, b, files, shallow=False)[1:] == ([], [])


def test_lean_folder_follows_the_subject_layout(lean_folder):
    names = sorted(str(p.relative_to(lean_folder)) for p in lean_folder.rglob("*") if p.is_file())
    assert names == ["image.nii.gz", "landmarks.json", "masks/lv_cavity.nii.gz", "masks/lv_myocardium.nii.gz",
                     "masks/pericardium.nii.gz", "truth/phantom.json"]
    assert nib.load(lean_folder / "image.nii.gz").get_data_dtype() == np.int16
    for name in ("pericardium", "lv_cavity", "lv_myocardium"):
        assert nib.load(lean_folder / "masks" / f"{name}.nii.gz").get_data_dtype() == np.uint8


def test_lean_masks_equal_the_implicit_functions_at_voxel_centres(lean_folder):
    subject = io.load_subject(lean_folder)
    phantom, _ = cohort.load_truth(lean_folder)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in subject.shape], indexing="ij"), -1).reshape(-1, 3)
    centres = io.voxel_to_world(subject.affine, ijk.astype(np.float64))
    for name, mask in subject.masks.items():
        exact = phantom.inside(name, centres).reshape(subject.shape)
        assert mask.any(), f"{name}: empty mask"
        assert np.count_nonzero(mask != exact) == 0, f"{name}: voxels differ from the implicit shape"


def test_lean_truth_rebuilds_the_exact_shapes(lean_folder):
    phantom, _ = cohort.load_truth(lean_folder)
    drawn = LeanPhantom.draw(11)
    pts = drawn.sac_center_mm + np.random.default_rng(0).uniform(-80, 80, (2000, 3))
    for name in ("pericardium", "lv_cavity", "lv_myocardium"):
        np.testing.assert_array_equal(phantom.structure(name).sdf(pts), drawn.structure(name).sdf(pts))


def test_lean_affine_is_oblique_with_permuted_anisotropic_axes():
    ph = LeanPhantom.draw(2)
    for seed in range(6):
        scan = lean_render.draw_scan(ph, np.random.default_rng(seed))
        grid = lean_render.lean_grid(ph, scan)
        linear = grid.affine[:3, :3] / grid.spacing_mm                                 # unit columns
        # turned at least 10 degrees: at most one voxel axis can stay on a world axis
        assert np.abs(linear).max(axis=0).min() < np.cos(np.deg2rad(lean_render.TILT_DEG[0])) + 1e-6, \
            "the grid is axis-aligned"
        assert grid.spacing_mm.max() / grid.spacing_mm.min() >= lean_render.SLICE_RATIO[0] - 1e-9
        assert np.prod(grid.shape) <= lean_render.MAX_VOXELS
    slice_axes = {int(np.argmax(lean_render.draw_scan(ph, np.random.default_rng(s)).spacing_mm)) for s in range(12)}
    assert len(slice_axes) > 1, "the slice axis is always the same voxel axis"


def test_lean_landmarks_are_1_to_5_mm_off_the_true_centres(lean_folder):
    subject = io.load_subject(lean_folder, require=["pericardium_center", "lv_center"])
    phantom, _ = cohort.load_truth(lean_folder)
    for name, truth in (("pericardium_center", phantom.sac_center_mm), ("lv_center", phantom.heart.lv_center_mm)):
        off_mm = np.linalg.norm(subject.landmarks_mm[name] - truth)
        assert 1.0 - 1e-6 <= off_mm <= 5.0 + 1e-6, f"{name} {off_mm:.2f} mm off"


# --- how the lean style differs --------------------------------------------------------------

@pytest.mark.parametrize("style", styles.STYLES)
def test_fat_outside_the_sac_only_in_the_fatty_style(style):
    ph = styles.draw_phantom(style, 5)
    clean, grid = _clean_image(ph, style)
    value = ph.sac().sdf(grid.centers_mm(np.zeros(3, int), np.array(grid.shape))).reshape(grid.shape)
    pericardium_mm = ph.sac_params.pericardium_mm if style == "lean" else ph.heart.pericardium_mm
    outside = (value > pericardium_mm + 2.0) & (value < 10.0)              # beyond the pericardium line
    fraction = ((clean > -150.0) & (clean < -30.0))[outside].mean()        # fat-like HU
    if style == "lean":
        assert fraction < 0.02, f"lean: {fraction:.1%} of the band outside the sac looks like fat"
    else:
        assert fraction > 0.5, f"fatty: only {fraction:.1%} of the band outside the sac is fat"


def test_lean_epicardial_fat_fills_the_sac_around_the_heart():
    ph = LeanPhantom.draw(5)
    clean, grid = _clean_image(ph, "lean")
    centres = grid.centers_mm(np.zeros(3, int), np.array(grid.shape))
    off_heart_mm = np.min([s.sdf(centres) for s in ph.build_heart().intrapericardial_solids()], axis=0)
    between = (ph.sac().sdf(centres) < -ph.sac_params.fluid_mm - 2.0) & (off_heart_mm > 2.0)
    assert between.sum() > 1000
    assert np.median(clean.reshape(-1)[between]) == pytest.approx(ph.tissues.fat, abs=1.0)


def test_lean_blood_is_diluted_and_the_myocardium_darker():
    subject, truth = cohort.make_subject("heart", 21, spacing_mm=np.array([1.2, 1.2, 1.2]), style="lean")
    from scipy import ndimage

    tissues, scan = truth["phantom"]["tissues"], truth["scan"]
    core = ndimage.binary_erosion(subject.masks["lv_cavity"], iterations=4)
    blood = subject.image_hu[core]
    assert 320 <= blood.mean() <= 380 and abs(blood.mean() - tissues["lv_blood"]) < 5
    assert 30 <= scan["noise_hu"] <= 55
    assert blood.std() == pytest.approx(scan["noise_hu"], rel=0.15)
    phantom = LeanPhantom.from_dict(truth["phantom"])
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in subject.shape], indexing="ij"), -1).reshape(-1, 3)
    rv_sdf = phantom.build_heart().rv_cavity.sdf(io.voxel_to_world(subject.affine, ijk.astype(np.float64)))
    right = subject.image_hu[ndimage.binary_erosion((rv_sdf < 0).reshape(subject.shape), iterations=3)]
    assert right.mean() == pytest.approx(tissues["rv_blood"], abs=6.0)
    assert -70 - 6 <= right.mean() - blood.mean() <= 10 + 6, "the right heart is at most a little brighter"
    myo = subject.image_hu[ndimage.binary_erosion(subject.masks["lv_myocardium"], iterations=1)]
    assert 70 - 15 <= np.median(myo) <= 110 + 15


def test_bandpass_noise_has_no_power_at_zero_frequency():
    noise = ct.bandpass_noise((64, 64, 64), np.ones(3), 40.0, 0.4, 1.0, np.random.default_rng(0))
    assert noise.std() == pytest.approx(40.0, rel=1e-4)
    power = np.abs(np.fft.fftn(noise)) ** 2
    assert power[0, 0, 0] < 1e-3 * power.mean()


def test_bandpass_noise_needs_fine_below_coarse():
    with pytest.raises(ValueError, match="need 0 < fine_mm < coarse_mm"):
        ct.bandpass_noise((8, 8, 8), np.ones(3), 40.0, 1.0, 0.5, np.random.default_rng(0))


# --- lean anatomy: star shapes, nesting, sizes -----------------------------------------------

def test_lean_sac_and_lv_are_star_shaped_from_their_landmarks(lean_phantoms):
    directions = _fibonacci_sphere(1000)
    for ph in lean_phantoms:
        marks = lean_render.draw_landmarks(ph, np.random.default_rng(ph.seed))
        h = ph.build_heart()
        for name, sdf, origin in (("sac", ph.sac().sdf, marks["pericardium_center"]),
                                  ("lv cavity", h.lv_cavity.sdf, marks["lv_center"]),
                                  ("epicardium", h.lv_outer.sdf, marks["lv_center"])):
            crossings = _crossings(sdf, origin, directions, 170.0)
            assert np.all(crossings == 1), f"seed {ph.seed} {name}: {np.sum(crossings != 1)} rays cross twice"


def test_lean_myocardium_is_a_shell_open_only_at_the_valve_plane(lean_phantoms):
    directions = _fibonacci_sphere(1500)
    for ph in lean_phantoms[:8]:
        h = ph.build_heart()
        o = lean_render.draw_landmarks(ph, np.random.default_rng(ph.seed))["lv_center"]
        inner = raycast.radii_from_implicit(h.lv_cavity.sdf, o, directions, 150.0)
        outer = raycast.radii_from_implicit(h.lv_outer.sdf, o, directions, 150.0)
        through_valves = h.base_plane.sdf(o + inner[:, None] * directions) > -1e-4
        assert through_valves.any() and (~through_valves).any()
        np.testing.assert_allclose(outer[through_valves], inner[through_valves], atol=1e-5,
                                   err_msg="rays through the valve plane must see no myocardium")
        thickness = outer - inner
        assert np.all(thickness[~through_valves] > 1e-3), f"seed {ph.seed}: the wall has a hole"
        apical = directions @ ph.heart.lv_frame[:, 0] > 0.5
        assert np.all(thickness[apical] > 2.5), f"seed {ph.seed}: apex thinner than 2.5 mm"


def test_lean_valve_openings_lie_inside_the_cavity_base(lean_phantoms):
    from data_synth.lean_heart import valve_openings_mm

    for ph in lean_phantoms:
        h = ph.build_heart()
        e1 = ph.heart.lv_frame[:, 0]
        mitral, r_mv, aortic, r_av = valve_openings_mm(ph.heart)
        for centre, radius in ((mitral, r_mv), (aortic, r_av)):
            rim = centre + radius * np.array([np.cos(a) * ph.heart.lv_frame[:, 1] + np.sin(a) * ph.heart.lv_frame[:, 2]
                                              for a in np.linspace(0, 2 * np.pi, 64)])
            assert np.all(h.lv_cavity.sdf(rim + 0.01 * e1) < 0), f"seed {ph.seed}: an opening leaves the cavity"


def test_lean_sac_holds_the_whole_heart(lean_phantoms):
    rng = np.random.default_rng(3)
    for ph in lean_phantoms:
        pts = ph.sac_center_mm + rng.uniform(-110, 110, (300_000, 3))
        solid = np.min([s.sdf(pts) for s in ph.build_heart().intrapericardial_solids()], axis=0) < 0
        assert np.all(ph.sac().sdf(pts[solid]) < 0), f"seed {ph.seed}: heart outside the sac"


def test_lean_lv_sizes_are_in_the_literature_ranges(lean_phantoms):
    for ph in lean_phantoms:
        h, p = ph.build_heart(), ph.heart
        e1, e2, e3 = p.lv_frame.T
        widest = p.base_mm + h.lv_cavity.widest_mm * e1
        across = raycast.radii_from_implicit(h.lv_cavity.sdf, widest, np.stack([e2, -e2]), 80.0).sum()
        assert 38 - 1e-6 <= across <= 58 + 1e-6, f"seed {ph.seed}: diameter {across:.1f} mm"
        along = raycast.radii_from_implicit(h.lv_cavity.sdf, widest, np.stack([e1, -e1]), 150.0).sum()
        assert 1.4 - 1e-6 <= along / across <= 1.75 + 1e-6, f"seed {ph.seed}: long/short {along / across:.2f}"
        lateral = raycast.radii_from_implicit(h.lv_outer.sdf, widest, -e2[None], 80.0)[0] - across / 2
        septal = raycast.radii_from_implicit(h.lv_outer.sdf, widest, e2[None], 80.0)[0] - across / 2
        assert 4.0 <= lateral <= 10.0 and septal == pytest.approx(lateral + 2 * p.septal_shift_mm, abs=1e-6)


def test_lean_sac_volume(lean_phantoms):
    directions = _fibonacci_sphere(4000)
    for ph in lean_phantoms:
        r = convex.exit_radius_mm(ph.sac().sdf, ph.sac_center_mm, directions, 200.0)
        volume_ml = float(np.mean(r**3) * 4 / 3 * np.pi / 1000)
        assert 350 <= volume_ml <= 900, f"seed {ph.seed}: sac {volume_ml:.0f} ml"


# --- the convex shapes, by hand --------------------------------------------------------------

def test_smooth_polytope_of_a_cube_is_the_face_distance_at_face_centres():
    normals = np.concatenate([np.eye(3), -np.eye(3)])
    cube = convex.SmoothPolytope(np.zeros(3), normals, np.full(6, 10.0), rounding_mm=0.5)
    values = cube.sdf(np.array([[15.0, 0.0, 0.0], [0.0, 0.0, 8.0]]))
    # plane distances (5, -10, -10, -25, -10, -10) and (-10, -10, -2, -10, -10, -18): the nearest
    # plane plus 0.5 log(1 + sum exp(-gap / 0.5)) over the others
    expected = [5.0 + 0.5 * np.log1p(4 * np.exp(-30.0) + np.exp(-60.0)),
                -2.0 + 0.5 * np.log1p(4 * np.exp(-16.0) + np.exp(-32.0))]
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-12)
    assert cube.sdf(np.array([[9.9, 9.9, 0.0]]))[0] > 0, "the edges are rounded off"


def test_smooth_polytope_value_does_not_depend_on_the_batch():
    ph = LeanPhantom.draw(1)
    pts = ph.sac_center_mm + np.random.default_rng(0).uniform(-90, 90, (10_000, 3))
    full = ph.sac().sdf(pts)
    np.testing.assert_array_equal(ph.sac().sdf(pts[1234:5678]), full[1234:5678])


def test_tapered_body_has_its_drawn_sections():
    body = convex.TaperedBody(np.zeros(3), np.eye(3), 60.0, np.array([20.0, 15.0]), np.zeros(2),
                              widest_fraction=0.25, base_ratio=0.8, tip_exponent=2.0)
    s_w = 15.0
    on_widest = np.array([[s_w, 20.0, 0.0], [s_w, 0.0, -15.0], [60.0, 0.0, 0.0], [0.0, 16.0, 0.0]])
    np.testing.assert_allclose(body.sdf(on_widest), 0.0, atol=1e-9)    # widest, tip, base rim (0.8 * 20)
    assert body.sdf(np.array([[-0.5, 0.0, 0.0]]))[0] == pytest.approx(0.5), "cut flat at the base"
    assert body.sdf(np.array([[65.0, 0.0, 0.0]]))[0] == pytest.approx(5.0), "past the tip: distance to it"
