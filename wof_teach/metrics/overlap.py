"""How much two masks overlap: the Dice similarity coefficient.

Chapter "Measuring a segmentation". Masks are bool arrays on one image grid; no geometry is used,
so the affine does not matter here (it does for surface distances, see surface.py)."""

from __future__ import annotations

import numpy as np

EMPTY_PAIR_DICE = 1.0  # two empty masks agree perfectly (and 2|A n B| / (|A| + |B|) is 0 / 0)


def dice(prediction: np.ndarray, reference: np.ndarray) -> float:
    """Dice similarity coefficient 2 |A n B| / (|A| + |B|) of two masks on the same grid.

    Defined for empty masks: both empty gives 1.0 (they agree that the structure is absent; the
    convention of MONAI's `DiceMetric(ignore_empty=False)` and of the Medical Segmentation
    Decathlon), one empty and the other not gives 0.0.

    Args:
        prediction: (I, J, K) bool or 0/1, True = inside.
        reference: (I, J, K) bool or 0/1 on the same grid.

    Returns:
        DSC in [0, 1].

    Raises:
        ValueError: the masks differ in shape.
    """
    a, b = np.asarray(prediction, dtype=bool), np.asarray(reference, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks must share a grid: prediction {a.shape}, reference {b.shape}")
    total = int(a.sum()) + int(b.sum())
    if total == 0:
        return EMPTY_PAIR_DICE
    return 2.0 * int(np.logical_and(a, b).sum()) / total
