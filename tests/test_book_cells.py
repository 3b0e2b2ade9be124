"""Code cells of the book fit the page, and its figures can be read without seeing them.

Lines of at most 88 characters, at most 15 lines a cell: longer lines hide behind a scrollbar in
the built book, and book/CONTRIBUTING.md allows about 15 visible lines per code cell. A cell that
cannot meet a limit is listed in ALLOWED with its reason; an entry that no longer matches a cell
over the limit fails too, so the list stays short.

A cell that draws a matplotlib figure carries MyST-NB's cell metadata for a caption and alt text,
``{"mystnb": {"figure": {"caption": ..., "name": "fig-..."}, "image": {"alt": ...}}}``; every 3D
view (``viz.show``) passes a ``title=``, which it shows as caption and accessible name; and no
colour map is a rainbow (they are not perceptually uniform: viridis or cividis for magnitudes,
RdBu_r or coolwarm for signed values, gray for CT).
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHAPTERS = sorted((ROOT / "book").glob("*.ipynb"))
MAX_CHARS = 88
MAX_LINES = 15

# (notebook, cell id, "chars" or "lines"): why this cell may exceed the limit.
ALLOWED = {
    ("intro.ipynb", "c03d", "lines"):
        "one matplotlib figure of three panels, drawn in one cell (the inline backend shows "
        "a figure at the end of the cell that made it); remove-input, so not shown in the page",
    ("10_one_shot_pericardium.ipynb", "c21b", "lines"):
        "one loop lays the worst, median and best meshes side by side and prints a line for "
        "each; a loop cannot be split across cells (its viz.show is the next cell)",
    ("10_one_shot_pericardium.ipynb", "c24-boundary-1c", "lines"):
        "one matplotlib figure of two rays, drawn and printed by one loop, in one cell (the "
        "inline backend shows a figure at the end of the cell that made it)",
    ("11_one_shot_lv_myo.ipynb", "c25c", "lines"):
        "one loop over styles and structures (goal from the fold table, else from the shipped "
        "checkpoint, then the report); a loop cannot be split across cells",
}


def _cells(path: Path):
    """(id, source, metadata) of every code cell."""
    for cell in json.loads(path.read_text(encoding="utf-8"))["cells"]:
        if cell["cell_type"] == "code":
            source = cell["source"]
            yield (cell.get("id", "?"), "".join(source) if isinstance(source, list) else source,
                   cell.get("metadata", {}))


def _code_cells(path: Path):
    for cell_id, source, _ in _cells(path):
        yield cell_id, source


def _violations(path: Path) -> dict[tuple[str, str, str], list[str]]:
    found: dict[tuple[str, str, str], list[str]] = {}
    for cell_id, source in _code_cells(path):
        lines = source.splitlines()
        if len(lines) > MAX_LINES:
            found.setdefault((path.name, cell_id, "lines"), []).append(
                f"{path.name}, cell {cell_id}: {len(lines)} lines (at most {MAX_LINES})")
        for number, line in enumerate(lines, start=1):
            if len(line) > MAX_CHARS:
                found.setdefault((path.name, cell_id, "chars"), []).append(
                    f"{path.name}, cell {cell_id}, line {number}: {len(line)} characters "
                    f"(at most {MAX_CHARS}): {line.strip()[:60]}")
    return found


@pytest.mark.parametrize("path", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_code_cells_fit_the_page(path):
    problems = [message for key, messages in _violations(path).items() if key not in ALLOWED
                for message in messages]
    assert not problems, "code cells over the limits:\n" + "\n".join(problems)


def test_every_allowed_cell_still_needs_its_exception():
    cells = {(p.name, cell_id) for p in CHAPTERS for cell_id, _ in _code_cells(p)}
    found = {key for path in CHAPTERS for key in _violations(path)}
    stale = [f"{name}, cell {cell_id} ({rule}): "
             + ("within the limit now" if (name, cell_id) in cells else "no such code cell")
             for name, cell_id, rule in ALLOWED if (name, cell_id, rule) not in found]
    assert not stale, "remove these entries from ALLOWED:\n" + "\n".join(stale)


# A code cell that calls one of these draws a matplotlib figure (the inline backend shows it).
FIGURE_CALLS = ("plt.show()", "viz.mid_slices(")
# Colour maps that are not perceptually uniform (their reversed "_r" forms too).
NON_UNIFORM_CMAPS = {"jet", "rainbow", "gist_rainbow", "hsv", "seismic", "spectral",
                     "nipy_spectral", "gist_ncar"}
# cmap="name", plt.get_cmap("name"), matplotlib.colormaps["name"]
CMAP_NAME = re.compile(r"""(?:cmap\s*=\s*|get_cmap\(\s*|colormaps\[\s*)["']([\w.]+)["']""")


def _figure_cells(path: Path):
    for cell_id, source, metadata in _cells(path):
        if any(call in source for call in FIGURE_CALLS):
            yield cell_id, source, metadata


def _tree(source: str) -> ast.Module:
    """The cell's Python; where it has IPython magics or shell lines (%, !), those read as pass."""
    try:
        return ast.parse(source)
    except SyntaxError:
        lines = [re.sub(r"^(\s*)(?:%%?\w|!(?!=)).*", r"\1pass", line)
                 for line in source.splitlines()]
        return ast.parse("\n".join(lines))


def _shows_a_value(source: str) -> bool:
    """True when the cell ends with an expression whose value Jupyter displays: MyST-NB puts
    every displayed output of a captioned cell into the figure, so it would appear twice."""
    last = _tree(source).body[-1:]
    if not last or not isinstance(last[0], ast.Expr) or source.rstrip().endswith(";"):
        return False
    call = last[0].value
    return not (isinstance(call, ast.Call) and ast.unparse(call.func) == "plt.show")


@pytest.mark.parametrize("path", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_figures_have_a_caption_and_alt_text(path):
    problems = []
    for cell_id, source, metadata in _figure_cells(path):
        mystnb = metadata.get("mystnb", {})
        figure, image = mystnb.get("figure", {}), mystnb.get("image", {})
        where = f"{path.name}, cell {cell_id}"
        if not str(figure.get("caption", "")).strip():
            problems.append(f"{where}: no metadata.mystnb.figure.caption")
        if not str(image.get("alt", "")).strip():
            problems.append(f"{where}: no metadata.mystnb.image.alt")
        if not str(figure.get("name", "")).startswith("fig-"):
            problems.append(f"{where}: metadata.mystnb.figure.name should be fig-<chapter>-<what>")
        if _shows_a_value(source):
            problems.append(f"{where}: ends with a displayed value, which MyST-NB would put in the "
                            "figure too (show it in a cell of its own, or end the line with ;)")
    assert not problems, "figures without caption or alt text:\n" + "\n".join(problems)


def test_figure_names_are_unique_across_the_book():
    seen: dict[str, list[str]] = {}
    for path in CHAPTERS:
        for cell_id, _, metadata in _figure_cells(path):
            name = metadata.get("mystnb", {}).get("figure", {}).get("name")
            if name:
                seen.setdefault(name, []).append(f"{path.name}, cell {cell_id}")
    twice = [f"{name}: " + "; ".join(cells) for name, cells in seen.items() if len(cells) > 1]
    assert not twice, "figure names used more than once:\n" + "\n".join(twice)


@pytest.mark.parametrize("path", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_3d_views_have_a_title(path):
    problems = []
    for cell_id, source, _ in _cells(path):
        for node in ast.walk(_tree(source)):
            if isinstance(node, ast.Call) and ast.unparse(node.func) == "viz.show":
                title = next((k.value for k in node.keywords if k.arg == "title"), None)
                if title is None or (isinstance(title, ast.Constant)
                                     and str(title.value).strip() in ("", "3D view")):
                    problems.append(f"{path.name}, cell {cell_id}, line {node.lineno}: "
                                    "viz.show(...) without a title= saying what it shows")
    assert not problems, "3D views without a title:\n" + "\n".join(problems)


@pytest.mark.parametrize("path", CHAPTERS, ids=[p.name for p in CHAPTERS])
def test_colour_maps_are_perceptually_uniform(path):
    problems = [f"{path.name}, cell {cell_id}: colour map {name!r} is not perceptually uniform "
                "(viridis/cividis for magnitudes, RdBu_r/coolwarm for signed values)"
                for cell_id, source, _ in _cells(path) for name in CMAP_NAME.findall(source)
                if name.lower().removesuffix("_r") in NON_UNIFORM_CMAPS]
    assert not problems, "\n".join(problems)
