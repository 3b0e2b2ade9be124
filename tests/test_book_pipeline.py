"""The book pipeline of tools/book.py: committed chapters are clean, and a failing cell fails it.

These run the very steps `make book` and `make test` run, on a throwaway copy of a chapter.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import nbformat
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CHAPTERS = sorted((ROOT / "book").glob("*.ipynb"))


def _load_book_tool():
    spec = importlib.util.spec_from_file_location("book_tool", ROOT / "tools" / "book.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


book_tool = _load_book_tool()


def _throwaway_book(tmp_path: Path, extra_cell: str) -> Path:
    """A one-chapter book: the intro chapter with `extra_cell` appended, and the real config."""
    src = tmp_path / "src"
    (src / "book").mkdir(parents=True)
    shutil.copy2(ROOT / "_config.yml", src / "_config.yml")
    (src / "_toc.yml").write_text("format: jb-book\nroot: book/intro\n")
    shutil.copytree(ROOT / "book" / "_ext", src / "book" / "_ext")
    (src / "book" / "widgets_static").symlink_to(ROOT / "book" / "widgets_static")
    nb = nbformat.read(ROOT / "book" / "intro.ipynb", as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(extra_cell))
    nbformat.write(nb, src / "book" / "intro.ipynb")
    return src


@pytest.mark.parametrize("path", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_chapters_are_committed_without_outputs(path):
    nb = json.loads(path.read_text())
    dirty = [i for i, c in enumerate(nb["cells"])
             if c["cell_type"] == "code" and (c.get("outputs") or c.get("execution_count"))]
    assert dirty == [], f"{path.name}: cells {dirty} carry outputs; clear them before committing"
    assert "allow_errors" not in nb["metadata"].get("execution", {}), \
        f"{path.name}: execution.allow_errors would hide failing cells"


def test_every_chapter_is_in_the_table_of_contents():
    toc = (ROOT / "_toc.yml").read_text()
    missing = [p.name for p in CHAPTERS if f"book/{p.stem}" not in toc]
    assert missing == [], f"chapters not in _toc.yml: {missing}"


def test_stage_copies_sources_and_switches_execution_off(tmp_path):
    staged = book_tool.stage(ROOT, tmp_path / "stage")
    assert [p.name for p in staged] == [p.name for p in CHAPTERS]
    config = yaml.safe_load((tmp_path / "stage" / "_config.yml").read_text())
    assert config["execute"]["execute_notebooks"] == "off"
    original = yaml.safe_load((ROOT / "_config.yml").read_text())
    assert original["execute"]["execute_notebooks"] == "force"


def test_stage_names_a_folder_that_is_not_a_book(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a book source folder"):
        book_tool.stage(tmp_path, tmp_path / "stage")


def test_a_failing_cell_fails_the_execute_step(tmp_path, capfd):
    src = _throwaway_book(tmp_path, 'raise RuntimeError("deliberate failure in a chapter")')
    book_tool.stage(src, tmp_path / "stage")
    code = book_tool.execute(tmp_path / "stage", workers=1)
    out = capfd.readouterr().out
    assert code != 0
    assert "deliberate failure in a chapter" in out


def test_stderr_in_a_page_fails_the_strict_render(tmp_path, capfd):
    src = _throwaway_book(tmp_path, 'import sys; print("noise", file=sys.stderr)')
    book_tool.stage(src, tmp_path / "stage")
    assert book_tool.execute(tmp_path / "stage", workers=1) == 0
    code = book_tool.render(tmp_path / "stage", tmp_path)
    out = capfd.readouterr().out
    assert code != 0, "a chapter that writes to stderr must fail the strict build"
    assert "stderr" in out.lower()
