"""Pretraining the spherical MAE: schedule, views, resuming, data parallel, the command, the shipped checkpoint.

Run as a script under torchrun, this file is the data-parallel worker of test_two_processes_end_identical.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from wof_teach import cli, io, mae, pretrain

TINY = mae.MAEConfig("tiny", n_samples=16, width=32, depth=2, heads=2, head_width=16,
                     decoder_width=16, decoder_depth=1, decoder_heads=2, decoder_head_width=8)
TINY_RUN = pretrain.PretrainConfig(steps=4, batch_size=4, learning_rate=1e-3, warmup_steps=1, t0_steps=2,
                                   mask_ratio=0.75, level=1, n_samples=16, step_mm=2.0, shift_mm=4.0)
SHELL_MM = 12.0
BIN = Path(sys.executable).parent


def shell_subject(seed: int = 0) -> io.Subject:
    """A 2 mm grid with a bright shell of radius 12 mm around the landmark, plus noise (HU)."""
    ijk = np.stack(np.meshgrid(*[np.arange(24)] * 3, indexing="ij"), -1).astype(np.float64)
    r_mm = np.linalg.norm(ijk * 2.0 - 23.0, axis=-1)
    noise = np.random.default_rng(seed).normal(0, 50, r_mm.shape)
    image = np.where(np.abs(r_mm - SHELL_MM) < 1.5, 800.0, -200.0) + noise
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    return io.Subject(image.astype(np.float32), affine, {}, {"pericardium_center": np.full(3, 23.0)}, ())


def tiny_sources() -> list[pretrain.RaySource]:
    return [pretrain.ray_source(shell_subject(s)) for s in (0, 1)]


def tiny_model(seed: int = 0) -> mae.SphereMAE:
    torch.manual_seed(seed)
    return mae.SphereMAE(TINY)


# --- schedule and views -------------------------------------------------------------------------

def test_lr_factor_by_hand():
    got = [pretrain.lr_factor(s, warmup_steps=2, t0_steps=4, t_mult=2) for s in range(8)]
    c = math.cos(math.pi / 4)
    want = [0.5, 1.0, 1.0, 0.5 * (1 + c), 0.5, 0.5 * (1 - c), 1.0, 0.5 * (1 + math.cos(math.pi / 8))]
    assert got == pytest.approx(want)


def test_paper_schedule_in_steps():
    config = pretrain.paper_config(200)                  # 13 steps an epoch at batch 16
    assert (config.batch_size, config.learning_rate) == (16, 1.5e-4)
    assert (config.warmup_steps, config.t0_steps, config.t_mult) == (520, 520, 2)
    assert config.steps == 520 + 520 * 127               # 7 cycles: 1 + 2 + ... + 64 = 127 T_0


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="mask_ratio must be in"):
        replace(TINY_RUN, mask_ratio=1.0)
    with pytest.raises(ValueError, match="batch_size must be at least 1"):
        replace(TINY_RUN, batch_size=0)


def test_scale_zooms_the_image_by_stretching_the_step():
    source = pretrain.ray_source(shell_subject())
    d = torch.tensor([[1.0, 0.0, 0.0]])
    eye, zero = torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    for scale, k in [(1.0, 6), (1.5, 4)]:                # the shell at 12 mm = sample k * 2 mm * scale
        rays = pretrain.cast_view(source, d, eye, zero, scale, TINY_RUN)
        assert rays.shape == (1, 16) and int(rays[0].argmax()) + 1 == k


def test_views_do_not_depend_on_how_ranks_split_the_batch():
    sources, d = tiny_sources(), mae_directions()
    whole = pretrain.draw_batch(sources, d, TINY_RUN, step=3, indices=range(4))
    halves = [pretrain.draw_batch(sources, d, TINY_RUN, step=3, indices=range(i, i + 2)) for i in (0, 2)]
    assert torch.equal(whole[0], torch.cat([h[0] for h in halves]))
    assert torch.equal(whole[1], torch.cat([h[1] for h in halves]))
    other = pretrain.draw_batch(sources, d, TINY_RUN, step=4, indices=range(4))
    assert not torch.equal(whole[0], other[0])           # a new step draws new views


def mae_directions() -> torch.Tensor:
    from wof_teach.priors import icosphere
    return icosphere(TINY_RUN.level).sphere.directions


def test_nearest_visible_baseline_by_hand():
    d = torch.tensor([[1.0, 0, 0], [0.9, 0.1, 0], [0, 0, 1.0]])
    d = d / d.norm(dim=1, keepdim=True)
    rays = torch.arange(3.0)[None, :, None].expand(1, 3, 2)        # ray r holds the value r
    out = pretrain.nearest_visible(rays, d, torch.tensor([[0, 2]]))
    assert out[0, :, 0].tolist() == [0.0, 0.0, 2.0]                 # ray 1 copies its neighbour 0


# --- resuming -----------------------------------------------------------------------------------

def test_resume_gives_the_same_result_as_not_stopping(tmp_path):
    straight = tiny_model()
    log = pretrain.fit_mae(straight, tiny_sources(), TINY_RUN, progress=False)
    path = tmp_path / "mae.pt"
    stopped = tiny_model()
    pretrain.fit_mae(stopped, tiny_sources(), replace(TINY_RUN, steps=2), path, progress=False)
    resumed = tiny_model(seed=99)                                   # different start: the file must set it
    log2 = pretrain.fit_mae(resumed, tiny_sources(), TINY_RUN, path, resume=True, progress=False)
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    assert log2.losses == log.losses
    record = torch.load(path, weights_only=True)
    assert record["step"] == 4 and record["config_name"] == "tiny" and record["pretrain"]["mask_ratio"] == 0.75


def test_resume_with_other_settings_names_file_and_field(tmp_path):
    path = tmp_path / "mae.pt"
    pretrain.fit_mae(tiny_model(), tiny_sources(), replace(TINY_RUN, steps=1), path, progress=False)
    with pytest.raises(ValueError) as err:
        pretrain.fit_mae(tiny_model(), tiny_sources(), replace(TINY_RUN, mask_ratio=0.5), path, resume=True)
    assert str(err.value) == f"{path}: cannot resume with different settings: mask_ratio=0.75 in the file, 0.5 now"


def test_checkpoint_write_is_all_or_nothing(tmp_path, monkeypatch):
    path = tmp_path / "mae.pt"
    pretrain.save_checkpoint({"step": 1}, path)

    def broken(obj, f):
        Path(f).write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        pretrain.save_checkpoint({"step": 2}, path)
    assert torch.load(path, weights_only=True) == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["mae.pt"]


# --- data parallel ------------------------------------------------------------------------------

def ddp_worker(out_dir: str) -> None:
    """One torchrun process: pretrain TINY on its share of each batch, then save its weights."""
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo")
    model = tiny_model(seed=dist.get_rank())       # different starts: DDP must broadcast rank 0's
    pretrain.fit_mae(model, tiny_sources(), replace(TINY_RUN, steps=3), progress=False)
    torch.save(model.state_dict(), Path(out_dir) / f"rank{dist.get_rank()}.pt")
    dist.destroy_process_group()


def torchrun(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([str(BIN / "torchrun"), "--standalone", "--nproc_per_node", "2", *args],
                          capture_output=True, text=True, timeout=timeout, env=env)


def test_two_processes_end_identical_and_equal_one_process(tmp_path):
    run = torchrun(__file__, str(tmp_path))
    assert run.returncode == 0, run.stderr[-3000:]
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    single = tiny_model(seed=0)
    pretrain.fit_mae(single, tiny_sources(), replace(TINY_RUN, steps=3), progress=False)
    for name, w in single.state_dict().items():
        assert torch.equal(ranks[0][name], ranks[1][name]), name
        # gloo's all-reduce sums the two halves' gradients in another order than one process does,
        # and Adam divides by sqrt(v): on a gradient near zero a 1e-7 rounding difference becomes
        # up to ~1e-5 after three steps (1.26e-5 on 1 of 48 elements on one machine), so atol 3e-5
        torch.testing.assert_close(ranks[0][name], w, atol=3e-5, rtol=1e-4)
    assert not torch.equal(ranks[0]["encoder.embed.weight"], tiny_model(0).state_dict()["encoder.embed.weight"])


# --- the command --------------------------------------------------------------------------------

@pytest.fixture
def data_dir(tmp_path) -> Path:
    for s in (0, 1):
        io.save_subject(shell_subject(s), tmp_path / "data" / f"s{s}")
    return tmp_path / "data"


FAST = ["--level", "1", "--steps", "2", "--batch-size", "2", "--no-progress"]


def test_pretrain_command_writes_a_checkpoint(data_dir, tmp_path, capsys):
    out = tmp_path / "mae.pt"
    assert cli.main(["pretrain", "--data", str(data_dir), "--out", str(out), *FAST]) == cli.EXIT_OK
    assert "wof pretrain: teach MAE, 2 subjects, step 2" in capsys.readouterr().out
    record = torch.load(out, weights_only=True)
    assert record["step"] == 2 and record["world_size"] == 1 and record["config"]["width"] == 128
    more = ["--level", "1", "--steps", "4", "--batch-size", "2", "--no-progress", "--resume"]
    assert cli.main(["pretrain", "--data", str(data_dir / "s0"), "--out", str(out), *more]) == cli.EXIT_OK
    assert torch.load(out, weights_only=True)["step"] == 4


@pytest.mark.parametrize("args, message", [
    (["--data", "{tmp}/nowhere"], "nowhere: no such folder"),
    (["--data", "{tmp}"], "holds no image.nii.gz and no subject folders"),
    (["--data", "{data}/s0/image.nii.gz"], "image.nii.gz: is a file; --data takes subject folders"),
    (["--data", "{data}", "--mask-ratio", "1.5"], "mask_ratio must be in (0, 1), got 1.5"),
    (["--data", "{data}", "--steps", "0"], "steps must be at least 1, got 0"),
    (["--data", "{data}", "--resume"], "--resume needs this checkpoint, and there is none"),
])
def test_pretrain_bad_input_is_one_line_and_exit_2(args, message, data_dir, tmp_path, capsys):
    out = tmp_path / "mae.pt"
    args = [a.format(tmp=tmp_path / "empty", data=data_dir) for a in args]
    (tmp_path / "empty").mkdir()
    assert cli.main(["pretrain", *args, "--out", str(out), *FAST[:2]]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("wof pretrain: error: ") and message in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".mae.pt*"))


def test_pretrain_resume_of_another_config_names_file_and_field(data_dir, tmp_path, capsys):
    out = tmp_path / "mae.pt"
    torch.save(mae.model_record(tiny_model()), out)
    assert cli.main(["pretrain", "--data", str(data_dir), "--out", str(out), "--resume", *FAST]) == 2
    err = capsys.readouterr().err
    assert f"{out}: checkpoint config 'tiny' does not match: n_samples=16 in the file, 256 in config 'teach'" in err


def test_pretrain_command_under_torchrun(data_dir, tmp_path):
    out = tmp_path / "mae.pt"
    run = torchrun("-m", "wof_teach.cli", "pretrain", "--data", str(data_dir), "--out", str(out), *FAST)
    assert run.returncode == 0, run.stderr[-3000:]
    assert torch.load(out, weights_only=True)["world_size"] == 2


# --- the shipped checkpoint ---------------------------------------------------------------------

def checkpoint_script():
    """tools/make_mae_checkpoint.py as a module (its constants say how the checkpoint was scored)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tools" / "make_mae_checkpoint.py"
    if str(path.parent) not in sys.path:              # it imports its sibling one_shot_folds
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location("make_mae_checkpoint", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_shipped_checkpoint_beats_both_baselines_on_held_out_phantoms():
    from data_synth.cohort import make_subject, subject_seeds
    from wof_teach.priors import icosphere

    script = checkpoint_script()
    record = mae.read_checkpoint(mae.pretrained_path("teach"))
    data = record["data"]
    seeds = subject_seeds(script.HELDOUT_COHORT_SEED, 4)
    assert not {str(s) for s in seeds} & set(data["train_seeds"])
    spacing = None if data["spacing_mm"] is None else np.full(3, data["spacing_mm"])
    styles = data.get("styles", ["fatty"])            # the script makes 4 held-out phantoms per style
    sources = [pretrain.ray_source(make_subject("heart", s, spacing_mm=spacing, style=style)[0])
               for style in styles for s in seeds]
    config = pretrain.settings_from_record(record)
    views = pretrain.landmark_views(sources, config, script.HELDOUT_VIEWS_PER_SUBJECT * len(sources),
                                    script.EVAL_SEED)
    model, mean = mae.load_pretrained("teach"), record["mean_ray"]
    errors = pretrain.reconstruction_errors(model, views, mean, config.mask_ratio, seed=script.EVAL_SEED)
    # The same three scores by hand: the visible sets drawn from the same seed, every hidden ray's
    # squared error averaged over its samples, the nearest visible ray found by the largest cosine.
    masking = mae.random_masking(len(views), views.shape[1], config.mask_ratio,
                                 torch.Generator().manual_seed(script.EVAL_SEED))
    directions = icosphere(config.level).sphere.directions
    with torch.no_grad():
        pred = model.eval()(views, directions, masking.visible_ids)
    nearest = torch.stack([v[vis[(directions @ directions[vis].T).argmax(dim=1)]]
                           for v, vis in zip(views, masking.visible_ids)])
    by_hand = {name: float(((p - views)[masking.hidden] ** 2).mean())
               for name, p in [("mae", pred), ("nearest_visible", nearest), ("mean_ray", mean.expand_as(views))]}
    assert errors._asdict() == pytest.approx(by_hand, rel=1e-5)
    assert errors.mae == pytest.approx(record["heldout_mse"]["mae"], rel=1e-3)    # the record's figure
    assert errors.mae < errors.nearest_visible, errors
    assert errors.mae <= 0.5 * errors.mean_ray, errors


if __name__ == "__main__":
    ddp_worker(sys.argv[1])
