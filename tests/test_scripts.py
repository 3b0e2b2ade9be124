"""The experiment scripts and benchmarks run end to end in a tiny setting, so they cannot rot."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from wof_teach.train_lumen import LUMEN_PRIOR_WIDTH

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def run(args: list[str], cwd: Path = ROOT) -> str:
    done = subprocess.run([sys.executable, *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_one_shot_folds_quick_writes_its_table(tmp_path):
    out = tmp_path / "folds.json"
    run(["tools/one_shot_folds.py", "--quick", "--task", "lv-myo", "--styles", "fatty", "lean",
         "--threads", "1", "--cache", str(tmp_path / "cache"), "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["commit"] and result["settings"]["steps"] == 2
    shipped = ROOT / "wof_teach" / "checkpoints" / "mae_teach.pt"        # the MAE the rows loaded
    assert result["runs"][0]["mae"] == {"sha256": hashlib.sha256(shipped.read_bytes()).hexdigest()[:12],
                                        "styles": ["fatty", "lean"]}
    fold = result["styles"]["lean"]["gem-unet:mae:boundary"][0]          # the default row
    assert set(fold["test"][0]) == {"lv_cavity", "lv_myocardium"}
    assert set(fold["trivial"][0]["lv_cavity"]) == {"dsc", "assd_mm", "hd95_mm"}
    table = out.with_suffix(".md").read_text()
    assert "trivial ball" in table and "own training scan" in table and "rays_inner_outside_outer total 0" in table


def test_one_shot_folds_mae_option_names_its_rows_after_the_file_and_records_its_digest(tmp_path):
    import torch

    from wof_teach import checkpoint, mae

    torch.manual_seed(3)
    mine = tmp_path / "mine.pt"
    checkpoint.save_checkpoint(mae.model_record(mae.SphereMAE(mae.get_config("teach"))), mine)
    out = tmp_path / "folds.json"
    run(["tools/one_shot_folds.py", "--quick", "--task", "lv-myo", "--styles", "fatty", "--models",
         "gem-unet:mae:boundary", "gat:conv", "--mae", str(mine), "--threads", "1",
         "--cache", str(tmp_path / "cache"), "--out", str(out)])
    result = json.loads(out.read_text())
    assert sorted(result["styles"]["fatty"]) == ["gat:conv", "gem-unet:mae:boundary@mine"]
    assert result["runs"][0]["mae"] == {"sha256": hashlib.sha256(mine.read_bytes()).hexdigest()[:12],
                                        "styles": ["styles not recorded"]}
    assert "MAE `" in out.with_suffix(".md").read_text()


def test_one_shot_folds_quick_runs_the_voxel_cnn_beside_a_sphere_model(tmp_path):
    out = tmp_path / "folds.json"
    run(["tools/one_shot_folds.py", "--quick", "--task", "pericardium", "--styles", "fatty",
         "--models", "voxel-cnn", "gat:conv", "gat:conv:boundary:harmonic", "--threads", "1",
         "--cache", str(tmp_path / "cache"), "--out", str(out)])
    styles = json.loads(out.read_text())["styles"]["fatty"]
    harmonic = styles["gat:conv:boundary:harmonic"][0]                 # the default row, filter named
    assert len(harmonic["harmonic_degrees"]) == 1 and len(harmonic["test_unfiltered"]) == 2
    assert "test_unfiltered" not in styles["gat:conv"][0]
    voxel = styles["voxel-cnn"][0]
    assert voxel["voxel_config"]["structures"] == ["pericardium"] and len(voxel["test"]) == 2
    assert 0.0 <= voxel["test"][0]["pericardium"]["dsc"] <= 1.0
    table = out.with_suffix(".md").read_text()
    assert "| fatty | voxel-cnn | unseen | pericardium |" in table and "unseen, no harmonic filter" in table


def test_lumen_folds_quick_grades_stenoses_and_leaks_beside_the_trivial_tube(tmp_path):
    out = tmp_path / "lumen.json"
    options = ["--paint-copies", "2", "--evidence-weight", "0.1", "--evidence-stride", "1",
               "--evidence-channels", "4"]
    run(["tools/lumen_folds.py", "--quick", "--modes", "cl", "--models", "gat:cylinder", "--threads", "1",
         "--cache", str(tmp_path / "cache"), "--out", str(out), "--save-fits", str(tmp_path / "fits"), *options])
    result = json.loads(out.read_text())
    assert result["runs"][0]["commit"] and result["settings"]["steps"] == 2
    label = "gat:cylinder conv-pos+boundary x2 evidence 0.1 stride 1 4 channels"   # the default encoder and head
    fold = result["modes"]["cl"][label][0]
    assert fold["evidence_channels"] == 4
    from wof_teach import pipeline         # the fold's fit, kept: its head, settings and training vessel

    fitted = pipeline.load_fitted(tmp_path / "fits" / "cl_gat_cylinder_fold0.pt")
    assert fitted.model.head.local.channels == 4 and fitted.model.head.local.stride == 1
    assert fitted.config.paint_copies == 2 and fitted.config.prior == "cylinder"
    assert fitted.record["training"]["vessels"] == fold["vessels"] and fitted.record["provenance"]["commit"]
    assert fold["encoder"] == "conv-pos" and fold["head"] == "boundary" and fold["paint_every_mm"] == 10.0
    assert fold["paint_copies"] == 2 and fold["evidence_weight"] == 0.1 and fold["grading_patches"] == 3
    assert fold["prior_width"] == LUMEN_PRIOR_WIDTH and fold["evidence_stride"] == 1
    assert len(fold["vessels"]) == 1 and len(fold["test"]) == 2 == len(fold["trivial"])
    assert set(fold["test"][0]) == {"lumen", "lumen_in_reach"}
    assert set(fold["test"][0]["lumen"]) == {"dsc", "assd_mm", "hd95_mm"}
    assert fold["test"][0]["lumen_in_reach"]["hd95_mm"] <= fold["test"][0]["lumen"]["hd95_mm"] + 1e-9
    for grade in fold["stenoses"]:
        assert 30 <= grade["true_pct"] <= 90 and abs(grade["reference_mask_pct"] - grade["true_pct"]) < 15
    table = out.with_suffix(".md").read_text()
    assert f"| CL | {label} | trivial tube |" in table and "stenosis" in table
    gap = subprocess.run([sys.executable, "tools/lumen_folds.py", "--quick", "--modes", "cl", "--models",
                          "gat:cylinder", "--merge", "--first-fold", "2", "--out", str(out), *options],
                         cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600)
    assert gap.returncode != 0 and f"holds 1 folds of cl {label}" in gap.stderr


def test_bench_oneshot_prints_both_networks():
    out = run([str(ROOT / "bench" / "bench_oneshot.py"), "--fit-steps", "1", "--repeat", "1", "--level", "2", "--threads", "1"],
              cwd=ROOT / "bench")
    assert "gat+conv+boundary |" in out and "gat+conv |" in out and "goal 2" in out   # default, GAT


def test_bench_lumen_prints_both_networks():
    out = run([str(ROOT / "bench" / "bench_lumen.py"), "--fit-steps", "1", "--repeat", "1", "--threads", "1"],
              cwd=ROOT / "bench")
    assert "  gem-unet |" in out and "       gat |" in out and "4 vessels" in out and "goal 2" in out


def test_make_lumen_checkpoint_quick_stores_its_unseen_scores_and_commit(tmp_path):
    from wof_teach import pipeline

    out = tmp_path / "lumen.pt"
    run(["tools/make_lumen_checkpoint.py", "--quick", "--threads", "1", "--cache", str(tmp_path / "cache"),
         "--out", str(out)])
    fitted = pipeline.load_fitted(out)
    assert isinstance(fitted, pipeline.LumenFitted) and fitted.config.steps == 2
    made = fitted.record["provenance"]
    assert made["script"] == "tools/make_lumen_checkpoint.py" and made["commit"] and made["train_radius_mm"] > 0
    assert set(made["unseen"][0]["trivial"]["lumen_in_reach"]) == {"dsc", "assd_mm", "hd95_mm"}


def test_stenosis_readouts_quick_grades_each_part_of_the_shipped_lumen_fit(tmp_path):
    out = tmp_path / "readouts.json"
    printed = run(["tools/stenosis_readouts.py", "--quick", "--threads", "1", "--cache", str(tmp_path / "cache"),
                   "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["commit"] and result["test"] and result["train"]
    for row in result["test"]:         # the read-out on the exact mask recovers the phantom's severity
        assert set(row) >= {"model", "prior", "evidence", "reference", "truth"}
        assert abs(row["reference"] - row["truth"]) <= 10, row
    for row in result["train"]:        # a painted plaque narrows the lumen, at most by its severity
        assert 0 < row["truth"] <= row["painted_severity_pct"] + 5, row
    assert "painted plaques of its own training patch" in printed and "evidence" in printed


def test_make_fit_checkpoints_quick_stores_its_unseen_scores_and_commit(tmp_path):
    from wof_teach import checkpoint

    run(["tools/make_fit_checkpoints.py", "--quick", "--tasks", "pericardium", "--threads", "1",
         "--cache", str(tmp_path / "cache"), "--out-dir", str(tmp_path)])
    record = checkpoint.read_checkpoint(tmp_path / "fit_pericardium.pt", "fit")
    provenance = record["provenance"]
    assert provenance["script"] == "tools/make_fit_checkpoints.py" and provenance["commit"]
    assert provenance["settings"]["steps"] == 2 and set(provenance["unseen"]) == {"fatty", "lean"}
    assert record["config"]["harmonic_mm"] > 0 and len(record["config"]["harmonic_degrees"]) == 1
    row = provenance["unseen"]["lean"][0]
    assert set(row["model"]["pericardium"]) == {"dice", "assd_mm", "hd95_mm"}
    assert 0.0 < row["trivial"]["pericardium"]["dice"] < 1.0


def test_mesh_quality_table_quick_puts_every_row_beside_the_paper(tmp_path):
    out = tmp_path / "quality.json"
    run(["tools/mesh_quality_table.py", "--quick", "--threads", "1", "--cache", str(tmp_path / "cache"),
         "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["commit"] and set(result["rows"]) == {"pericardium", "lv_myocardium", "lumen"}
    assert set(result["rows"]["lumen"]) == {"proposed (right)", "proposed (equilateral)"}
    angle = result["columns"].index("min_angle_mean_deg")
    assert all(0 < row[angle][0] < 60 for row in result["rows"]["lumen"].values())
    assert set(result["lumen_accuracy"]) == {"right", "equilateral"}
    assert {"MC", "MC + R", "template", "proposed"} <= set(result["rows"]["pericardium"])
    pairs = result["columns"].index("self_intersecting_pairs")
    assert result["rows"]["pericardium"]["proposed"][pairs][0] == 0          # a star-shaped mesh cannot cut itself
    table = out.with_suffix(".md").read_text()
    assert "*paper: MC + R*" in table and "proposed (epicardium)" in table
    assert "*paper: proposed (equilateral)*" in table and "lumen, equilateral tube: DSC" in table
