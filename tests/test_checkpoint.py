"""One checkpoint format: atomic writes, weights-only reads, a clear error for the wrong kind."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from wof_teach import checkpoint, mae
from wof_teach.schedule import cycles_steps, lr_factor


def test_a_record_reads_back_as_written(tmp_path):
    record = {"format": checkpoint.FORMATS["fit"], "weights": {"w": torch.arange(3.0)}, "losses": [1.0, 0.5]}
    checkpoint.save_checkpoint(record, tmp_path / "m.pt")
    back = checkpoint.read_checkpoint(tmp_path / "m.pt", "fit")
    assert torch.equal(back["weights"]["w"], torch.arange(3.0)) and back["losses"] == [1.0, 0.5]


def test_the_wrong_kind_names_both_kinds_and_the_command_that_makes_each():
    with pytest.raises(ValueError, match=r"mae_teach.pt: is a mae checkpoint \(made by wof pretrain\); "
                                         r"expected a fit checkpoint \(made by wof fit\)"):
        checkpoint.read_checkpoint(mae.pretrained_path("teach"), "fit")


def test_a_foreign_torch_file_is_not_a_wof_checkpoint(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt: is not a wof checkpoint"):
        checkpoint.read_checkpoint(tmp_path / "other.pt", "fit")


def test_a_truncated_file_is_one_line(tmp_path):
    (tmp_path / "cut.pt").write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(ValueError, match="cut.pt: not a readable torch checkpoint") as info:
        checkpoint.read_checkpoint(tmp_path / "cut.pt", "fit")
    assert "\n" not in str(info.value)


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "m.pt"
    checkpoint.save_checkpoint({"format": checkpoint.FORMATS["fit"], "step": 1}, path)

    def broken(obj, f):
        Path(f).write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save_checkpoint({"format": checkpoint.FORMATS["fit"], "step": 2}, path)
    assert checkpoint.read_checkpoint(path, "fit")["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]


def test_the_paper_schedule_by_hand():
    # appendix A.3: 10 warm-up epochs, then cycles of 90 and 180 (T_0 90, T_mult 2, 2 cycles)
    assert cycles_steps(90, 2, 2) == 270
    assert lr_factor(0, 10, 90, 2) == pytest.approx(0.1) and lr_factor(9, 10, 90, 2) == 1.0
    assert lr_factor(10, 10, 90, 2) == 1.0                      # a cycle starts at the peak
    assert lr_factor(10 + 45, 10, 90, 2) == pytest.approx(0.5)  # half way down the first cycle
    assert lr_factor(10 + 90, 10, 90, 2) == 1.0                 # warm restart
    assert lr_factor(10 + 90 + 90, 10, 90, 2) == pytest.approx(0.5)
