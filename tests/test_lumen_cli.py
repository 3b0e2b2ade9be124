"""`wof fit --task lumen` and `wof predict` with a lumen checkpoint: outputs, options and bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import wof_fails as fail
from test_train_lumen import vessel_subject
from wof_teach import cli, io, pipeline
from wof_teach.io.subject import Centerline
from wof_teach.surfaces import read_mesh
from wof_teach.train_lumen import LUMEN_EVIDENCE_STRIDE, LUMEN_PRIOR_WIDTH, LumenFitConfig, build_lumen_model


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Two vessel subjects (a 2 mm lumen with a side branch named 'D1 / diag', and a 1.6 mm one)."""
    root = tmp_path_factory.mktemp("lumen_subjects")
    train = vessel_subject(2.0)
    branch = Centerline("D1 / diag", np.stack([np.linspace(0, 6, 50), np.zeros(50), np.linspace(4, 16, 50)], 1))
    train = replace(train, centerlines=(*train.centerlines, branch))
    return (io.save_subject(train, root / "train"), io.save_subject(vessel_subject(1.6, bend=True), root / "test"))


@pytest.fixture(scope="module")
def model_path(folders, tmp_path_factory):
    out = tmp_path_factory.mktemp("lumen_model") / "lumen.pt"
    assert cli.main(["fit", "--task", "lumen", "--train", str(folders[0]), "--out", str(out),
                     "--model", "gat", "--prior", "cylinder", "--vessel", "LAD", "--steps", "2",
                     "--seed", "3", "--no-progress"]) == 0
    return out


def test_the_checkpoint_keeps_the_graph_prior_vessels_and_schedule(model_path, folders):
    fitted = pipeline.load_fitted(model_path)
    assert isinstance(fitted, pipeline.LumenFitted)
    assert fitted.record["task"] == "lumen" and fitted.record["model_spec"] == {
        "graph": "gat", "encoder": "conv-pos", "head": "boundary", "prior_width": LUMEN_PRIOR_WIDTH,
        "evidence_stride": LUMEN_EVIDENCE_STRIDE}
    assert fitted.model.head is not None and fitted.model.encoder.position
    assert fitted.config == LumenFitConfig(prior="cylinder", steps=2, seed=3)
    assert fitted.record["training"]["vessels"] == ["LAD"]          # --vessel: the paper's CL
    assert fitted.record["training"]["subjects"] == [str(folders[0])]
    assert len(fitted.record["training"]["losses"]) == 2
    assert not fitted.model.training


def test_predict_writes_one_mask_and_a_closed_mesh_per_vessel(model_path, folders, tmp_path):
    out = tmp_path / "pred"
    assert cli.main(["predict", "--model", str(model_path), "--subject", str(folders[0]),
                     "--out", str(out), "--format", ".vtp", ".stl", "--no-progress"]) == 0
    subject = io.load_subject(folders[0])
    mask = io.load_masks(out / "masks", subject.image_hu.shape, subject.affine)["lumen"]
    assert mask.shape == subject.image_hu.shape and mask.any()
    names = sorted(p.name for p in (out / "meshes").iterdir())
    # '/' and spaces in a vessel's name become '_' in its file name
    assert names == ["lumen_D1___diag.stl", "lumen_D1___diag.vtp", "lumen_LAD.stl", "lumen_LAD.vtp"]
    for line in subject.centerlines:
        stem = {"LAD": "lumen_LAD", "D1 / diag": "lumen_D1___diag"}[line.name]
        mesh = read_mesh(out / "meshes" / f"{stem}.vtp")
        faces = mesh.faces.numpy()
        undirected = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(undirected, axis=0, return_counts=True)
        assert (counts == 2).all(), f"{stem}: every edge of a closed mesh is shared by two faces"
        # the two cap centres (the last vertices) sit on the centerline's two ends
        ends = np.asarray(line.points_mm)[[0, -1]]
        centres = mesh.vertices[-2:].double().numpy()
        gaps = np.linalg.norm(centres[:, None] - ends[None], axis=2).min(axis=1)
        assert (gaps < 0.6).all(), gaps
    # the mask is what the meshes enclose: the voxel at the LAD's centre is inside
    centre = np.round(io.world_to_voxel(subject.affine, np.array([0.0, 0.0, 12.0]))).astype(int)
    assert mask[tuple(centre)]


def test_a_sphere_option_with_the_lumen_task_is_refused(folders, tmp_path, capsys):
    err = fail(capsys, ["fit", "--task", "lumen", "--train", str(folders[0]), "--out",
                        str(tmp_path / "m.pt"), "--level", "3"])
    assert "--level: not for --task lumen" in err
    err = fail(capsys, ["fit", "--task", "lumen", "--train", str(folders[0]), "--out",
                        str(tmp_path / "m.pt"), "--encoder", "mae"])
    assert "--encoder mae: not for --task lumen" in err and "conv-pos" in err
    err = fail(capsys, ["fit", "--task", "pericardium", "--train", str(folders[0]), "--out",
                        str(tmp_path / "m.pt"), "--prior", "tube"])
    assert "--prior: only for --task lumen" in err
    assert not (tmp_path / "m.pt").exists()


def test_fit_names_what_the_subject_lacks(folders, tmp_path, capsys):
    subject = io.load_subject(folders[0])
    no_lines = io.save_subject(replace(subject, centerlines=()), tmp_path / "no_lines")
    err = fail(capsys, ["fit", "--task", "lumen", "--train", str(no_lines), "--out", str(tmp_path / "m.pt")])
    assert "centerlines" in err and "no_lines" in err
    err = fail(capsys, ["fit", "--task", "lumen", "--train", str(folders[0]), "--out", str(tmp_path / "m.pt"),
                        "--vessel", "RCA"])
    assert "no vessel named ['RCA']" in err
    assert not (tmp_path / "m.pt").exists()


def test_predict_names_a_centerline_outside_the_image(model_path, folders, tmp_path, capsys):
    subject = io.load_subject(folders[1])
    line = subject.centerlines[0]
    moved = Centerline(line.name, np.asarray(line.points_mm) + np.array([0.0, 0.0, 40.0]))
    bad = io.save_subject(replace(subject, centerlines=(moved,)), tmp_path / "moved")
    out = tmp_path / "pred"
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(bad), "--out", str(out)])
    assert "vessel 'LAD'" in err and "outside the image" in err and "moved" in err
    assert not out.exists()


def test_predict_names_a_subject_without_centerlines(model_path, folders, tmp_path, capsys):
    subject = io.load_subject(folders[1])
    bare = io.save_subject(replace(subject, centerlines=()), tmp_path / "bare")
    out = tmp_path / "pred"
    err = fail(capsys, ["predict", "--model", str(model_path), "--subject", str(bare), "--out", str(out)])
    assert "centerlines.json" in err and "bare" in err
    assert not out.exists()


def test_a_lumen_checkpoint_with_broken_settings_is_named(model_path, tmp_path, capsys):
    record = torch.load(model_path, weights_only=True)
    record["model_spec"] = {"graph": "transformer"}
    broken = tmp_path / "broken.pt"
    torch.save(record, broken)
    err = fail(capsys, ["predict", "--model", str(broken), "--subject", str(tmp_path), "--out",
                        str(tmp_path / "pred")])
    assert "broken.pt: a lumen fit checkpoint with unreadable settings" in err


def test_a_checkpoint_from_before_the_encoder_and_head_options_reads_as_the_papers(model_path, tmp_path):
    """model_spec {"graph"} alone (fits before the options): the paper's encoder and linear read-out."""
    record = torch.load(model_path, weights_only=True)
    record["model_spec"] = {"graph": "gat"}
    record["weights"] = build_lumen_model("gat", encoder="conv", head="linear").state_dict()
    old = tmp_path / "old.pt"
    torch.save(record, old)
    fitted = pipeline.load_fitted(old)
    assert fitted.model.head is None and not fitted.model.encoder.position
