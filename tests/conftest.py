"""Shared test set-up: every test starts from the same seeds and draws off screen."""

from __future__ import annotations

import os
import random

import numpy as np
import pytest

os.environ.setdefault("WOF_VIZ", "static")

SEED = 0


@pytest.fixture(autouse=True)
def _seed_everything():
    """Seed Python, NumPy and torch before each test, so a failure reproduces."""
    random.seed(SEED)
    np.random.seed(SEED)
    try:
        import torch
    except ImportError:  # torch is a requirement; tests that need it import it themselves
        return
    torch.manual_seed(SEED)
