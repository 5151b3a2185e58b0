"""The descriptor vocabularies beyond single words: word pairs and distance bins."""

from __future__ import annotations

import numpy as np

from . import N_WORDS

DISTANCE_EDGES = (0.5, 1.0, 1.5, 2.0, 2.5)
MAX_DISTANCE = 3.0
N_BINS = len(DISTANCE_EDGES) + 1
N_PAIRS = N_WORDS * (N_WORDS + 1) // 2  # unordered word pairs, i <= j
BOSWD_DIM = N_PAIRS * N_BINS  # 3570


def pair_index(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Index of the unordered word pair {i, j} in 0..594 (row-major upper triangle)."""
    lo = np.minimum(i, j).astype(np.int64)
    hi = np.maximum(i, j).astype(np.int64)
    return lo * N_WORDS - lo * (lo - 1) // 2 + (hi - lo)
