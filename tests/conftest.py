"""Shared test set-up: every test starts from the same seeds and draws off screen; tolerances.

Tolerances per dtype (STYLE.md): float32 geometry to ATOL32, equivariance and exact identities in
float64 to ATOL64. Test modules import them: `from conftest import ATOL64, assert_close64`.
"""

from __future__ import annotations

import functools
import os
import random

import numpy as np
import pytest

try:
    import torch
except ImportError:  # torch is a requirement; tests that need it import it themselves
    torch = None

os.environ.setdefault("WOF_VIZ", "static")

SEED = 0
ATOL32 = 1e-6   # float32 geometry
ATOL64 = 1e-10  # float64 equivariance and identities
if torch is not None:
    assert_close32 = functools.partial(torch.testing.assert_close, atol=ATOL32, rtol=0)
    assert_close64 = functools.partial(torch.testing.assert_close, atol=ATOL64, rtol=0)


@pytest.fixture(autouse=True)
def _seed_everything():
    """Seed Python, NumPy and torch before each test, so a failure reproduces."""
    random.seed(SEED)
    np.random.seed(SEED)
    if torch is not None:
        torch.manual_seed(SEED)


def wof_fails(capsys, argv: list[str]) -> str:
    """Run `wof argv`, assert exit 2 with one line on stderr, and return that line."""
    from wof_teach import cli

    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err
