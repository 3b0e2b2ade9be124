"""The course tools: a student edition without solutions, and grading completed notebooks."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import course  # noqa: E402


def md(text):
    return {"cell_type": "markdown", "metadata": {}, "source": text}


def code(text):
    return {"cell_type": "code", "metadata": {}, "source": text, "outputs": [], "execution_count": None}


def test_strip_solutions_removes_the_block_and_keeps_the_text_around_it():
    nb = {"cells": [md("intro"), code("def f(): raise NotImplementedError"),
                    md("Before.\n\n:::{solution-start} ex-f\n:class: dropdown\n:::\n\nThe idea in words."),
                    code("def f(): return 42"),
                    md(":::{solution-end}\n:::\n\n## Next section"), code("print('after')")]}
    out = course.strip_solutions(nb)
    texts = ["".join(c["source"]) for c in out["cells"]]
    assert texts == ["intro", "def f(): raise NotImplementedError", "Before.", "## Next section", "print('after')"]


def test_strip_solutions_names_an_unclosed_solution():
    nb = {"cells": [md(":::{solution-start} ex\n:class: dropdown\n:::\n"), code("x = 1")]}
    with pytest.raises(ValueError, match="chapter.ipynb: a solution-start without its solution-end"):
        course.strip_solutions(nb, "chapter.ipynb")


def solution_code(notebook):
    """The code cells inside the book notebook's solution blocks."""
    inside, found = False, []
    for cell in notebook["cells"]:
        text = "".join(cell["source"])
        if cell["cell_type"] == "markdown":
            inside = (inside or "{solution-start}" in text) and "{solution-end}" not in text
        elif inside:
            found.append(text)
    return found


def test_the_student_edition_of_the_book_has_every_exercise_and_no_solution(tmp_path):
    written = course.write_student_edition(ROOT / "book", tmp_path / "student")
    assert len(written) == len(list((ROOT / "book").glob("*.ipynb")))
    for path in written:
        book = json.loads((ROOT / "book" / path.name).read_text())
        student = json.loads(path.read_text())
        text = "\n".join("".join(c["source"]) for c in student["cells"])
        assert "solution-start" not in text and "solution-end" not in text, path.name
        for snippet in solution_code(book):
            assert snippet.strip() not in text, f"{path.name}: solution code left in the student edition"
        exercises = sum("{exercise}" in "".join(c["source"]) for c in book["cells"])
        assert text.count("{exercise}") == exercises >= 1, path.name
        assert course.exercises_in(student) == course.exercises_in(book), path.name


def test_grading_one_correct_and_one_wrong_notebook_gives_the_right_table(tmp_path):
    """Two students fill in chapter 03's exercise (the student edition's set-up and starter cells):
    one right, one with sample k at (k - 1) * step_mm; a third drops the checker call."""
    student = course.strip_solutions(json.loads((ROOT / "book" / "03_ray_casting.ipynb").read_text()))
    setup = next(c for c in student["cells"] if c["cell_type"] == "code" and "import" in "".join(c["source"]))
    answers = {
        "ada": "t_mm = step_mm * torch.arange(1, n_samples + 1, dtype=origins.dtype)",
        "bob": "t_mm = step_mm * torch.arange(0, n_samples, dtype=origins.dtype)",
    }
    for name, line in answers.items():
        body = (f"def ray_points_mm(origins, directions, n_samples, step_mm):\n    {line}\n"
                "    return origins[:, None] + t_mm[None, :, None] * directions[:, None]\n\n"
                "exercises.check_ray_points(ray_points_mm)")
        folder = tmp_path / "submissions" / name
        folder.mkdir(parents=True)
        (folder / "03_ray_casting.ipynb").write_text(json.dumps({**student, "cells": [setup, code(body)]}))
    (tmp_path / "submissions" / "cy").mkdir()
    (tmp_path / "submissions" / "cy" / "03_ray_casting.ipynb").write_text(
        json.dumps({**student, "cells": [setup, code("1 / 0")]}))
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "course.py"), "grade", str(tmp_path / "submissions"),
                          "--out", str(tmp_path / "grades.csv"), "--src", str(ROOT / "book")],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    table = list(csv.DictReader((tmp_path / "grades.csv").open()))
    rows = {r["student"]: r for r in table if r["exercise"] == "check_ray_points"}
    assert set(rows) == {"ada", "bob", "cy"}
    # the chapter's second exercise, which no submission reached, is listed as not run for each
    assert [r["student"] for r in table if r["exercise"] == "check_trilinear"
            and r["passed"] == "fail" and r["message"].startswith("not run")] == ["ada", "bob", "cy"]
    assert rows["ada"]["passed"] == "pass" and rows["ada"]["message"] == "ray_points_mm: 2/2 cases pass"
    assert rows["bob"]["passed"] == "fail" and "the samples start at the origin" in rows["bob"]["message"]
    assert rows["cy"]["passed"] == "fail" and rows["cy"]["message"].startswith("not run")
    assert rows["ada"]["exercise"] == "check_ray_points"
    assert "graded 3 notebooks: 1/6 exercises pass" in run.stdout


def test_grading_an_empty_folder_is_one_clear_error(tmp_path):
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "course.py"), "grade", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and f"{tmp_path}: no .ipynb notebooks to grade" in run.stderr
