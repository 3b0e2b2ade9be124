"""Every checker whose exercise takes arrays catches a right answer that writes into its input.

The answers are the chapters' own hidden solutions, read from the notebooks; each is wrapped so
that it returns its (right) result and then changes its first array argument in place, as
`x -= y` in a reader's function would. The checker must fail and say so, for every chapter.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from wof_teach import exercises

BOOK = Path(__file__).resolve().parents[1] / "book"
CHECK_CALL = re.compile(r"exercises\.(check_\w+)\((\w+)\)")


def solutions() -> list[tuple[str, str, str, str]]:
    """(notebook, checker, function name, source) for every exercise in the book: the chapter's
    set-up cell, then its hidden solution."""
    found = []
    for path in sorted(BOOK.glob("*.ipynb")):
        cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
        sources = ["".join(c["source"]) if isinstance(c["source"], list) else c["source"] for c in cells]
        setup = sources[0]                      # the chapter's imports and seed
        for checker, name in sorted({m.groups() for s in sources for m in CHECK_CALL.finditer(s)}):
            solved = [s for s in sources if f"def {name}(" in s and "NotImplementedError" not in s]
            if solved:
                found.append((path.name, checker, name, setup + "\n" + solved[0]))
    return found


def writes_into_its_input(fn):
    """fn's answer on copies, then its first array argument changed in place."""
    def wrapped(*args):
        out = fn(*[a.copy() if isinstance(a, np.ndarray) else a.clone() if torch.is_tensor(a) else a
                   for a in args])
        arrays = [a for a in args if isinstance(a, np.ndarray) or torch.is_tensor(a)]
        if arrays:
            target = arrays[0]
            if target.dtype in (np.bool_, torch.bool):
                target[...] = ~target
            else:
                target[...] = target + 1
        return out
    return wrapped


CASES = solutions()


def test_the_book_has_its_exercises():
    assert len(CASES) >= 20, [c[:3] for c in CASES]


@pytest.mark.parametrize("notebook, checker, name, source", CASES, ids=[f"{c[0]}:{c[2]}" for c in CASES])
def test_checker_names_an_input_changed_in_place(notebook, checker, name, source):
    namespace = {"np": np, "torch": torch, "exercises": exercises}
    exec(compile(source.split("\nresult = exercises.")[0].split("\nexercises.")[0], name, "exec"), namespace)
    solution = namespace[name]
    check = getattr(exercises, checker)
    assert check(solution), f"{notebook}: the hidden solution of {name} fails its own checker"
    probe = {"called_with_arrays": False}

    def spy(*args):
        probe["called_with_arrays"] |= any(isinstance(a, np.ndarray) or torch.is_tensor(a) for a in args)
        return solution(*args)

    check(spy)
    if not probe["called_with_arrays"]:
        pytest.skip(f"{name} takes no arrays")
    result = check(writes_into_its_input(solution))
    assert not result, f"{checker} passed a solution that writes into its input"
    assert "changed its input" in result.hint and "in place" in result.hint, result.hint
