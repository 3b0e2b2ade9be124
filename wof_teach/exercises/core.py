"""Run a reader's function on cases worked out by hand and say specifically what is wrong.

Every chapter's exercises: the modules beside this one hold each chapter's checkers. Answers are
compared numerically (positions in world mm, like the rest of the library); a checker returns a
:class:`CheckResult` that shows as ``4/4 cases pass`` or as the failing cases with their hints."""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

RTOL = 1e-5
ATOL_MM = 1e-5
GRADE_LOG = "WOF_GRADE_LOG"     # set by tools/course.py grade: a file each verdict is appended to


@dataclass(frozen=True)
class CheckResult:
    """What a checker found. True when every case passed; its repr is the message to the reader.

    Attributes:
        exercise: the function the reader writes, e.g. ``"ray_sphere_radius"``.
        n_passed: cases that gave the expected answer.
        n_cases: cases run.
        hint: for every failing case, what went wrong and a likely cause (one line each);
            "" when all pass.
    """

    exercise: str
    n_passed: int
    n_cases: int
    hint: str = ""

    def __bool__(self) -> bool:
        return self.n_cases > 0 and self.n_passed == self.n_cases

    def __repr__(self) -> str:
        head = f"{self.exercise}: {self.n_passed}/{self.n_cases} cases pass"
        return head if self else f"{head}\n  {self.hint}"


def checker(check: Callable[..., CheckResult]) -> Callable[..., CheckResult]:
    """Mark `check` as an exercise checker: when the environment names a grading log
    (WOF_GRADE_LOG, set by tools/course.py grade), each verdict is appended to it as one JSON line
    {"checker", "exercise", "passed", "message"}; otherwise the checker runs unchanged."""

    @functools.wraps(check)
    def logged(*args: Any, **kwargs: Any) -> CheckResult:
        result = check(*args, **kwargs)
        log = os.environ.get(GRADE_LOG)
        if log:
            with open(log, "a") as f:
                f.write(json.dumps({"checker": check.__name__, "exercise": result.exercise,
                                    "passed": bool(result), "message": repr(result)}) + "\n")
        return result

    return logged


class Case(NamedTuple):
    """One checked call: ``view(fn(*args))`` must equal ``expected`` (numerically close).

    `view` picks the part of the answer this case is about (default: all of it). `known_wrong`
    holds (answer, diagnosis) pairs of plausible mistakes: an answer equal to one of them gets that
    diagnosis instead of the generic hint. A mistake may have another shape than `expected` (one
    sample too few) or NaN where the right answer has none (0 / 0); the first that matches is named.
    """

    name: str
    args: tuple
    expected: np.ndarray
    hint: str
    view: Callable[[Any], Any] | None = None
    known_wrong: tuple[tuple[Any, str], ...] = ()


def run_cases(exercise: str, fn: Callable[..., Any], cases: list[Case]) -> CheckResult:
    """Call `fn` on every case and compare with the expected array (shape first, then values).

    A stub that raises ``NotImplementedError`` is reported as not attempted, not as a crash.
    """
    n_passed, problems = 0, []
    for case in cases:
        try:
            got = fn(*case.args)
            if got is None:
                problem = f"case '{case.name}': your function returned None; did it miss a `return`? {case.hint}"
            else:
                problem = _compare(case, case.view(got) if case.view is not None else got)
        except NotImplementedError:
            return CheckResult(exercise, 0, len(cases),
                               "not attempted yet: replace the `raise NotImplementedError` with your code")
        except Exception as err:  # the reader's code: report, don't crash the notebook
            problem = f"case '{case.name}' raised {type(err).__name__}: {err}. {case.hint}"
        if problem:
            problems.append(problem)
        else:
            n_passed += 1
    return CheckResult(exercise, n_passed, len(cases), "\n  ".join(problems))


def _scalar(value: Any) -> Any:
    """A reader's scalar answer as a 0-d array, None passed through (run_cases explains it)."""
    return None if value is None else np.array(float(value))


def _compare(case: Case, got: Any) -> str:
    """'' when `got` matches the case, else a sentence saying how it differs."""
    if hasattr(got, "detach"):  # a torch tensor
        got = got.detach().cpu().numpy()
    got = np.asarray(got, dtype=float)
    expected = np.asarray(case.expected, dtype=float)
    if np.all(np.isfinite(got)) and _close(got, expected):
        return ""
    diagnosis = _known_mistake(case, got)
    if diagnosis:
        return f"case '{case.name}': {diagnosis}"
    if got.shape != expected.shape:
        return f"case '{case.name}': expected shape {expected.shape}, got {got.shape}. {case.hint}"
    if not np.all(np.isfinite(got)):
        return f"case '{case.name}': the answer contains NaN or inf. {case.hint}"
    worst = int(np.argmax(np.abs(got - expected).ravel()))
    return (f"case '{case.name}': expected {expected.ravel()[worst]:.4f}, "
            f"got {got.ravel()[worst]:.4f} at element {worst}. {case.hint}")


def _close(got: np.ndarray, wanted: np.ndarray) -> bool:
    """Same shape and numerically close, NaN matching NaN (a known mistake may divide 0 by 0)."""
    return got.shape == wanted.shape and np.allclose(got, wanted, rtol=RTOL, atol=ATOL_MM, equal_nan=True)


def _known_mistake(case: Case, got: np.ndarray) -> str:
    """The diagnosis of the first of the case's known mistakes that `got` equals, else ''."""
    for wrong, diagnosis in case.known_wrong:
        if _close(got, np.asarray(wrong, dtype=float)):
            return diagnosis
    return ""
