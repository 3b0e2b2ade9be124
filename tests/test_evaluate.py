"""`wof evaluate`: scores per structure, cohorts with mean/std rows, and its error paths."""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest
import torch

from wof_teach import cli, io, metrics
from wof_teach import evaluate as scoring

SHAPE = (24, 22, 20)
AFFINE = np.diag([1.0, 0.8, 1.2, 1.0])


def _ball(center_vox, radius_vox) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), -1)
    return np.linalg.norm(ijk - np.asarray(center_vox), axis=-1) < radius_vox


def _subject(path, masks: dict) -> None:
    io.save_subject(io.Subject(np.zeros(SHAPE, np.float32), AFFINE, masks, {}, ()), path)


def _mask_file(path, mask: np.ndarray, affine=AFFINE) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    nib.save(nib.Nifti1Image(mask.astype(np.uint8), affine), path)


@pytest.fixture
def reference(tmp_path):
    ref = tmp_path / "ref" / "case1"
    _subject(ref, {"pericardium": _ball((12, 11, 10), 7), "lv_cavity": _ball((12, 11, 10), 3)})
    return ref


@pytest.fixture
def prediction(tmp_path):
    pred = tmp_path / "pred" / "case1"
    _mask_file(pred / "masks" / "pericardium.nii.gz", _ball((13, 11, 10), 7))
    return pred


def test_scores_equal_the_metrics_and_a_missing_structure_gets_a_row(reference, prediction):
    (subject,) = scoring.evaluate(prediction, reference)
    peri, lv = subject.scores
    expected = metrics.surface_distances(_ball((13, 11, 10), 7), _ball((12, 11, 10), 7), AFFINE)
    assert peri.dice == pytest.approx(metrics.dice(_ball((13, 11, 10), 7), _ball((12, 11, 10), 7)))
    assert (peri.assd_mm, peri.hd95_mm) == pytest.approx((expected.assd_mm, expected.hd95_mm))
    assert lv.dice is None and lv.note == scoring.MISSING


def test_json_output_parses(reference, prediction, capsys):
    assert cli.main(["evaluate", "--pred", str(prediction), "--ref", str(reference), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["subjects"]["case1"]["lv_cavity"]["note"] == scoring.MISSING
    assert 0.0 < report["subjects"]["case1"]["pericardium"]["dice"] < 1.0


def test_table_names_the_missing_structure(reference, prediction, capsys):
    assert cli.main(["evaluate", "--pred", str(prediction), "--ref", str(reference)]) == 0
    out = capsys.readouterr().out
    assert "lv_cavity" in out and scoring.MISSING in out


def test_a_cohort_gets_mean_and_std_rows(reference, prediction, tmp_path, capsys):
    _subject(tmp_path / "ref" / "case2", {"pericardium": _ball((11, 11, 10), 6)})
    _mask_file(tmp_path / "pred" / "case2" / "masks" / "pericardium.nii.gz", _ball((11, 11, 10), 6))
    results = scoring.evaluate(tmp_path / "pred", tmp_path / "ref")
    dices = [s.scores[0].dice for s in results]
    summary = scoring.summary(results)["pericardium"]["dice"]
    assert summary["mean"] == pytest.approx(np.mean(dices)) and summary["std"] == pytest.approx(np.std(dices))
    assert cli.main(["evaluate", "--pred", str(tmp_path / "pred"), "--ref", str(tmp_path / "ref")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("mean") for line in lines) and any(line.startswith("std") for line in lines)


def _fails_with(capsys, pred, ref, message: str) -> None:
    assert cli.main(["evaluate", "--pred", str(pred), "--ref", str(ref)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_a_prediction_on_another_grid_exits_2(reference, tmp_path, capsys):
    pred = tmp_path / "other"
    _mask_file(pred / "masks" / "pericardium.nii.gz", _ball((13, 11, 10), 7), np.diag([1.0, 1.0, 1.0, 1.0]))
    _fails_with(capsys, pred, reference, "differs from the image grid")


def test_an_empty_predicted_mask_exits_2(reference, tmp_path, capsys):
    pred = tmp_path / "empty"
    _mask_file(pred / "masks" / "pericardium.nii.gz", np.zeros(SHAPE, bool))
    _fails_with(capsys, pred, reference, "empty mask")


def test_a_missing_prediction_folder_exits_2(reference, tmp_path, capsys):
    _fails_with(capsys, tmp_path / "nowhere", reference, "no such folder")


def test_a_missing_reference_subject_exits_2(prediction, tmp_path, capsys):
    _fails_with(capsys, prediction, tmp_path / "nowhere", "no such folder")


def test_a_predicted_structure_without_reference_exits_2(reference, prediction, capsys):
    _mask_file(prediction / "masks" / "lumen.nii.gz", _ball((13, 11, 10), 2))
    _fails_with(capsys, prediction, reference, "have no reference mask")


def test_a_cohort_prediction_without_its_subject_exits_2(reference, prediction, tmp_path, capsys):
    _mask_file(tmp_path / "pred" / "case9" / "masks" / "pericardium.nii.gz", _ball((13, 11, 10), 7))
    _fails_with(capsys, tmp_path / "pred", tmp_path / "ref", "no subject folder for the predictions ['case9']")


def test_mesh_quality_is_scored_where_a_mesh_exists(reference, prediction):
    pv = pytest.importorskip("pyvista")
    from wof_teach import baselines

    vertices, faces = baselines.marching_cubes(_ball((13, 11, 10), 7), AFFINE)
    (prediction / "meshes").mkdir()
    pv.PolyData(vertices, np.hstack([np.full((len(faces), 1), 3), faces]).ravel()).save(
        prediction / "meshes" / "pericardium.vtp")
    (subject,) = scoring.evaluate(prediction, reference)
    assert subject.scores[0].quality.n_faces == len(faces)
    assert subject.scores[0].quality.self_intersecting_pairs == 0


def test_the_lumen_is_scored_over_its_vessel_meshes_counting_crossings_within_each(tmp_path):
    # wof predict writes the lumen as one closed mesh per vessel; two overlapping balls stand in for
    # two vessels that meet at a bifurcation: they cut through each other, neither through itself
    from wof_teach.priors import Mesh, icosphere
    from wof_teach.surfaces import write_mesh

    ref, pred = tmp_path / "ref", tmp_path / "pred"
    _subject(ref, {"lumen": _ball((12, 11, 10), 4)})
    _mask_file(pred / "masks" / "lumen.nii.gz", _ball((12, 11, 10), 4))
    sphere = icosphere(2)
    a = Mesh(sphere.vertices.double() * 3.0 + 10.0, sphere.faces)
    b = Mesh(a.vertices + torch.tensor([2.0, 0.5, 0.0], dtype=torch.float64), a.faces)
    (pred / "meshes").mkdir()
    write_mesh(a, pred / "meshes" / "lumen_LAD.vtp")
    write_mesh(b, pred / "meshes" / "lumen_LCX.vtp")
    stacked = Mesh(torch.cat([a.vertices, b.vertices]), torch.cat([a.faces, b.faces + a.n_vertices]))
    assert len(metrics.self_intersections(stacked).pairs) > 0        # the union does cross
    (subject,) = scoring.evaluate(pred, ref)
    quality = subject.scores[0].quality
    assert quality.n_faces == 2 * a.n_faces and quality.n_vertices == 2 * a.n_vertices
    assert quality.self_intersecting_pairs == 0 == quality.self_intersecting_faces
    angles = torch.cat([metrics.min_angle_deg(a), metrics.min_angle_deg(b)])
    assert quality.min_angle_mean_deg == pytest.approx(float(angles.mean()), abs=1e-3)
    assert quality.min_angle_min_deg == pytest.approx(float(angles.min()), abs=1e-3)
    # a mesh that does cut itself still counts: the union of both written as one vessel
    (pred / "meshes" / "lumen_LCX.vtp").unlink()
    write_mesh(stacked, pred / "meshes" / "lumen_LAD.vtp")
    (subject,) = scoring.evaluate(pred, ref)
    assert subject.scores[0].quality.self_intersecting_pairs == len(metrics.self_intersections(stacked).pairs)
