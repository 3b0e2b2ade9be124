"""How good is a segmentation: overlap of masks (and, in later chapters, surface distances).

Chapter "Message passing" and the evaluation chapters. Masks are bool arrays on one image grid.
"""

from __future__ import annotations

import numpy as np


def dice(prediction: np.ndarray, reference: np.ndarray) -> float:
    """Dice similarity coefficient 2 |A n B| / (|A| + |B|) of two masks on the same grid.

    Raises:
        ValueError: the masks differ in shape, or both are empty (the score is undefined).
    """
    a, b = np.asarray(prediction, dtype=bool), np.asarray(reference, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks must share a grid: prediction {a.shape}, reference {b.shape}")
    total = int(a.sum()) + int(b.sum())
    if total == 0:
        raise ValueError("both masks are empty: Dice is undefined")
    return 2.0 * int(np.logical_and(a, b).sum()) / total
