"""Imports run one way: every wof_teach module imports only modules below it (DESIGN.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "wof_teach"
# Low to high. A module may import modules of lower layers (and its own package's modules).
LAYERS = ["priors", "io", "raycast", "schedule", "checkpoint", "augment", "lesions", "surfaces", "sphere_functions",
          "baselines", "metrics", "nn", "mae", "model", "tasks", "train", "train_lumen", "voxel_cnn",
          "pretrain", "pretrain_run", "pipeline", "evaluate", "viz", "exercises", "cli"]


def top_module(path: Path) -> str:
    """wof_teach/nn/gem.py -> 'nn'; wof_teach/train.py -> 'train'."""
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imported(path: Path) -> set[str]:
    """The wof_teach top-level modules (and 'data_synth') that a file imports, at any depth."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + ([f"{node.module}.{a.name}" for a in node.names]
                                     if node.module == "wof_teach" else [])
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "data_synth":
                found.add("data_synth")
            elif parts[0] == "wof_teach" and len(parts) > 1:
                found.add(parts[1])
    return found


FILES = sorted(p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "__init__.py")


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_down(path):
    me = top_module(path)
    assert me in LAYERS, f"{me} is not placed in LAYERS: add it where it belongs"
    for other in imported(path) - {me}:
        assert other != "data_synth", f"{path.name} imports data_synth: the library must not need the phantoms"
        assert other in LAYERS, f"{path.name} imports unknown module {other}"
        assert LAYERS.index(other) < LAYERS.index(me), (
            f"{path.relative_to(PACKAGE)} ({me}) imports {other}, which is not below it in {LAYERS}")


def test_the_checker_catches_an_upward_import(tmp_path):
    bad = tmp_path / "raycast.py"
    bad.write_text("from wof_teach.train import fit\n")
    assert imported(bad) == {"train"}
