"""`wof fit` and `wof predict` end to end on a small phantom: outputs, invariances and bad input."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import torch

from conftest import wof_fails as fail
from data_synth import cohort
from wof_teach import checkpoint, cli, io, mae, metrics, pipeline, train
from wof_teach.priors import icosphere
from wof_teach.surfaces import read_mesh


@pytest.fixture(scope="module")
def subjects(tmp_path_factory):
    """Two heart phantoms at 2 mm (train, test) written as subject folders."""
    root = tmp_path_factory.mktemp("subjects")
    return [cohort.write_subject(root / name, "heart", seed, spacing_mm=np.array([2.0, 2.0, 2.0]))
            for name, seed in (("train", 41), ("test", 42))]


@pytest.fixture(scope="module")
def model_path(subjects, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "lv.pt"
    assert cli.main(["fit", "--task", "lv-myo", "--train", str(subjects[0]), "--out", str(out),
                     "--model", "gat", "--encoder", "conv", "--head", "boundary", "--level", "1",
                     "--steps", "3", "--no-progress"]) == 0
    return out


def test_checkpoint_holds_everything_predict_needs(model_path, subjects):
    fitted = pipeline.load_fitted(model_path)
    assert fitted.task.name == "lv-myo" and fitted.config.level == 1 and fitted.config.steps == 3
    assert fitted.record["model_spec"]["head"] == "boundary" and fitted.model.head.nested
    assert fitted.record["training"]["subjects"] == [str(subjects[0])]
    assert len(fitted.record["training"]["losses"]) == 3


def test_predict_writes_masks_on_the_subjects_grid_and_meshes_in_world_mm(model_path, subjects, tmp_path):
    out = tmp_path / "pred"
    assert cli.main(["predict", "--model", str(model_path), "--subject", str(subjects[1]),
                     "--out", str(out), "--format", ".vtp", ".stl", "--no-progress"]) == 0
    subject = io.load_subject(subjects[1])
    for structure in ("lv_cavity", "lv_myocardium"):
        img = nib.load(out / "masks" / f"{structure}.nii.gz")
        np.testing.assert_allclose(img.affine, subject.affine, atol=1e-5)
        assert img.shape == subject.shape and set(np.unique(np.asarray(img.dataobj))) <= {0, 1}
    endo = read_mesh(out / "meshes" / "lv_endocardium.vtp")
    epi = read_mesh(out / "meshes" / "lv_epicardium.vtp")
    seed = subject.landmarks_mm["lv_center"]
    r_endo = np.linalg.norm(endo.vertices.numpy() - seed, axis=1)
    r_epi = np.linalg.norm(epi.vertices.numpy() - seed, axis=1)
    assert np.all(r_epi >= r_endo - 1e-5)                                         # nested, ray by ray
    assert (out / "meshes" / "lv_epicardium.stl").stat().st_size == 84 + 50 * epi.n_faces


def test_several_subjects_get_one_folder_each(model_path, subjects, tmp_path):
    out = tmp_path / "pred"
    assert cli.main(["predict", "--model", str(model_path), "--subject", *map(str, subjects),
                     "--out", str(out), "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["test", "train"]
    assert (out / "train" / "masks" / "lv_cavity.nii.gz").is_file()


def _permuted_flipped(subject: io.Subject) -> io.Subject:
    """The same physical image with voxel axes permuted (k, i, j) and the new first axis flipped."""
    def move(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.transpose(a, (2, 0, 1))[::-1])
    perm = np.zeros((4, 4))
    perm[[0, 1, 2], [2, 0, 1]] = 1.0                       # new index (k, i, j) <- old (i, j, k)
    perm[3, 3] = 1.0
    n_k = subject.shape[2]
    flip = np.diag([-1.0, 1.0, 1.0, 1.0])
    flip[0, 3] = n_k - 1                                   # new k' = n_k - 1 - k
    new_to_old = np.linalg.inv(flip @ perm)                # new voxel index -> old voxel index
    return replace(subject, image_hu=move(subject.image_hu), affine=subject.affine @ new_to_old,
                   masks={k: move(v) for k, v in subject.masks.items()})


def test_the_same_physical_image_in_another_voxel_order_gives_the_same_prediction(model_path, subjects):
    fitted = pipeline.load_fitted(model_path)
    subject = io.load_subject(subjects[1])
    a = train.predict(fitted.model, fitted.task, subject, fitted.config)
    b = train.predict(fitted.model, fitted.task, _permuted_flipped(subject), fitted.config)
    for name in a.radii_mm:
        torch.testing.assert_close(a.radii_mm[name], b.radii_mm[name], atol=1e-3, rtol=0)
    moved = _permuted_flipped(replace(subject, masks=a.masks)).masks
    for structure in a.masks:
        assert metrics.dice(moved[structure], b.masks[structure]) > 0.99


def test_an_int16_copy_gives_the_same_prediction(model_path, subjects):
    fitted = pipeline.load_fitted(model_path)
    subject = io.load_subject(subjects[1])
    as_int16 = replace(subject, image_hu=np.round(subject.image_hu).astype(np.int16))
    a = train.predict(fitted.model, fitted.task, subject, fitted.config)
    b = train.predict(fitted.model, fitted.task, as_int16, fitted.config)
    for structure in a.masks:
        assert metrics.dice(a.masks[structure], b.masks[structure]) > 0.99


# --- bad input -------------------------------------------------------------------------------

def test_fit_names_a_missing_mask(subjects, tmp_path, capsys):
    bare = tmp_path / "bare"
    shutil.copytree(subjects[0], bare)
    (bare / "masks" / "lv_myocardium.nii.gz").unlink()
    err = fail(capsys, ["fit", "--task", "lv-myo", "--train", str(bare), "--out", str(tmp_path / "m.pt")])
    assert "lv_myocardium" in err and str(bare) in err
    assert not (tmp_path / "m.pt").exists()


def test_fit_names_a_missing_landmark(subjects, tmp_path, capsys):
    bare = tmp_path / "bare"
    shutil.copytree(subjects[0], bare)
    (bare / "landmarks.json").unlink()
    err = fail(capsys, ["fit", "--task", "pericardium", "--train", str(bare), "--out", str(tmp_path / "m.pt")])
    assert "pericardium_center" in err


def test_predict_names_a_missing_image(model_path, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(tmp_path / "empty"),
                        "--out", str(tmp_path / "out")])
    assert "image.nii.gz: missing" in err
    assert not (tmp_path / "out").exists()


def test_predict_names_a_landmark_outside_the_image(model_path, subjects, tmp_path, capsys):
    moved = tmp_path / "moved"
    shutil.copytree(subjects[1], moved)
    landmarks = json.loads((moved / "landmarks.json").read_text())
    landmarks["lv_center"] = [5000.0, 0.0, 0.0]
    (moved / "landmarks.json").write_text(json.dumps(landmarks))
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(moved), "--out", str(tmp_path / "out")])
    assert "lv_center" in err and "outside" in err


def test_predict_names_nan_voxels(model_path, subjects, tmp_path, capsys):
    broken = tmp_path / "nan"
    shutil.copytree(subjects[1], broken)
    img = nib.load(broken / "image.nii.gz")
    data = np.asarray(img.dataobj, dtype=np.float32)
    data[0, 0, 0] = np.nan
    nib.save(nib.Nifti1Image(data, img.affine), broken / "image.nii.gz")
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(broken), "--out", str(tmp_path / "out")])
    assert "not finite" in err


def test_predict_refuses_a_checkpoint_of_another_kind(subjects, tmp_path, capsys):
    from wof_teach import mae
    err = fail(capsys, ["predict", "--model", str(mae.pretrained_path("teach")), "--subject", str(subjects[1]),
                        "--out", str(tmp_path / "out")])
    assert "is a mae checkpoint" in err and "wof fit" in err


def test_predict_refuses_an_output_under_a_file(model_path, subjects, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(subjects[1]),
                        "--out", str(tmp_path / "file" / "out")])
    assert "is a file" in err


def test_an_interrupted_predict_leaves_nothing_behind(model_path, subjects, tmp_path, monkeypatch):
    calls = []

    def interrupted(mesh, path):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        Path(path).write_text("partial")

    monkeypatch.setattr(pipeline, "write_mesh", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pipeline.predict_folders(model_path, subjects, tmp_path / "out", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_pericardium_fit_reads_its_harmonic_degree_off_the_training_scan(subjects, tmp_path):
    from wof_teach.sphere_functions import harmonic_filter

    out = tmp_path / "peri.pt"
    assert cli.main(["fit", "--task", "pericardium", "--train", str(subjects[0]), "--out", str(out),
                     "--level", "2", "--steps", "2", "--no-progress"]) == 0
    fitted = pipeline.load_fitted(out)
    assert fitted.config.harmonic_mm == pipeline.HARMONIC_MM
    (degree,) = fitted.config.harmonic_degrees
    # the defining property, on the training scan's reference radii: the chosen degree changes
    # at most 1% of them, one degree less changes more
    task, config = fitted.task, fitted.config
    origins, directions, _ = train.subject_rays(task, io.load_subject(subjects[0]), config)
    scan = train.training_scan(io.load_subject(subjects[0]), task)
    reference = task.targets_mm(scan.masks, origins, directions, config.length_mm, train.TARGET_STEP_MM)[:, 0]
    template = pipeline.icosphere(config.level, dtype=torch.float64)

    def changed(d: int) -> float:
        return float((harmonic_filter(reference, template, d, config.harmonic_mm) != reference).double().mean())

    assert changed(degree) <= config.harmonic_max_replaced and (degree == 2 or changed(degree - 1) > 0.01)
    # prediction: the filter applied to the unfiltered radii
    subject = io.load_subject(subjects[1])
    _, _, rays = train.subject_rays(task, subject, config)
    plain = train.predicted_radii(fitted.model, task, rays, pipeline.icosphere(config.level), replace(config, harmonic_mm=0.0))
    filtered = train.predicted_radii(fitted.model, task, rays, pipeline.icosphere(config.level), config)
    expected = harmonic_filter(plain["pericardium"], pipeline.icosphere(config.level), degree, config.harmonic_mm)
    torch.testing.assert_close(filtered["pericardium"], expected.clamp(min=0.0))


def test_a_harmonic_filter_without_its_degrees_is_refused_not_skipped(model_path, subjects):
    fitted = pipeline.load_fitted(model_path)
    config = replace(fitted.config, harmonic_mm=3.0, harmonic_degrees=())
    with pytest.raises(ValueError, match="with_harmonic_degrees"):
        train.predict(fitted.model, fitted.task, io.load_subject(subjects[1]), config)


def test_fit_harmonic_mm_turns_the_filter_off_or_names_a_bad_value(subjects, tmp_path, capsys):
    out = tmp_path / "peri_off.pt"
    assert cli.main(["fit", "--task", "pericardium", "--train", str(subjects[0]), "--out", str(out),
                     "--level", "2", "--steps", "1", "--harmonic-mm", "0", "--no-progress"]) == 0
    config = pipeline.load_fitted(out).config
    assert config.harmonic_mm == 0.0 and config.harmonic_degrees == ()
    err = fail(capsys, ["fit", "--task", "pericardium", "--train", str(subjects[0]),
                        "--out", str(tmp_path / "bad.pt"), "--harmonic-mm", "-1", "--no-progress"])
    assert "--harmonic-mm -1" in err and not (tmp_path / "bad.pt").exists()


# --- wof fit --mae: the rays encoded by a pretrained MAE of one's own ------------------------------

@pytest.fixture(scope="module")
def own_mae(tmp_path_factory):
    """A teach-config MAE of fresh random weights (seed 5) saved in the MAE checkpoint format, as
    `wof pretrain` saves one: what a reader's own pretraining hands `wof fit --mae`."""
    torch.manual_seed(5)
    model = mae.SphereMAE(mae.get_config("teach")).eval()
    path = tmp_path_factory.mktemp("mae") / "mine.pt"
    checkpoint.save_checkpoint(mae.model_record(model), path)
    return path, model


def test_fit_encodes_the_rays_with_the_mae_it_is_given_and_predict_needs_no_mae_file(subjects, own_mae,
                                                                                       tmp_path):
    given, model = own_mae
    path = tmp_path / given.name
    shutil.copy(given, path)
    out = tmp_path / "lv.pt"
    assert cli.main(["fit", "--task", "lv-myo", "--train", str(subjects[0]), "--out", str(out), "--model",
                     "gat", "--encoder", "mae", "--mae", str(path), "--level", "1", "--steps", "2",
                     "--no-progress"]) == 0
    path.unlink()                                   # the fit checkpoint holds the encoder's weights
    fitted = pipeline.load_fitted(out)
    assert fitted.record["training"]["mae"] == str(path.resolve())
    rays = torch.rand(42, mae.get_config("teach").n_samples) * 2 - 1            # level 1: 42 rays
    directions = icosphere(1).sphere.directions
    with torch.no_grad():
        embedded = fitted.model.encoder(rays)
        mine = mae.FrozenMAEEncoder(model, directions)(rays)
        shipped = mae.FrozenMAEEncoder(mae.load_pretrained("teach"), directions)(rays)
    torch.testing.assert_close(embedded, mine)
    assert (embedded - shipped).abs().max() > 0.1                # not the shipped MAE's embedding
    assert cli.main(["predict", "--model", str(out), "--subject", str(subjects[1]), "--out",
                     str(tmp_path / "pred"), "--no-progress"]) == 0


def test_fit_mae_names_the_wrong_file_or_the_wrong_encoder(subjects, own_mae, model_path, tmp_path, capsys):
    given, _ = own_mae
    base = ["fit", "--task", "lv-myo", "--train", str(subjects[0]), "--out", str(tmp_path / "lv.pt"),
            "--level", "1", "--steps", "1", "--no-progress"]
    err = fail(capsys, [*base, "--mae", str(model_path)])            # a fit checkpoint, not an MAE
    assert str(model_path) in err and "mae" in err
    err = fail(capsys, [*base, "--encoder", "conv", "--mae", str(given)])
    assert "--mae" in err and "--encoder mae" in err and "conv" in err
    err = fail(capsys, [*base, "--mae", str(tmp_path / "missing.pt")])
    assert "missing.pt" in err
    err = fail(capsys, ["fit", "--task", "lumen", "--train", str(subjects[0]), "--out",
                        str(tmp_path / "l.pt"), "--mae", str(given)])
    assert "--mae" in err and "lumen" in err
    assert not (tmp_path / "lv.pt").exists() and not (tmp_path / "l.pt").exists()
