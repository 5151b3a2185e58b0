"""BoSWD: Bag of Semantic Word pairs by Distance (an addition to the paper's descriptors).

``boswd[pair(i, j), k]`` counts unordered object pairs {A, B}, A != B, of words i <= j,
whose centres lie ``d = |c_A - c_B|`` apart with ``d`` in distance bin ``k``
(``DISTANCE_EDGES``, metres; pairs further than ``MAX_DISTANCE`` are not
counted). Where BoSWP says which objects touch, BoSWD says how the room is laid out: a
chair 0.5 m from a desk and a sofa 2.5 m from a television. Distances between object
centres do not change under a rigid motion of the scan, a partial scan keeps the pairs
it saw, and two rooms holding the same furniture arranged differently ("twins") differ.
"""

from __future__ import annotations

import numpy as np

from ..labels.vocab import BOSWD_DIM, DISTANCE_EDGES, MAX_DISTANCE, N_BINS, pair_index
from ..types import Objects

__all__ = ["BOSWD_DIM", "DISTANCE_EDGES", "MAX_DISTANCE", "N_BINS", "boswd", "pair_index"]

def boswd(objects: Objects) -> np.ndarray:
    """(3570,) int64 counts: index ``pair_index(i, j) * N_BINS + bin``."""
    out = np.zeros(BOSWD_DIM, dtype=np.int64)
    m = len(objects)
    if m < 2:
        return out
    c = np.asarray(objects.centers, dtype=np.float64)
    a, b = np.triu_indices(m, k=1)
    d = np.linalg.norm(c[a] - c[b], axis=1)
    near = d < MAX_DISTANCE
    w = np.asarray(objects.words, dtype=np.int64)
    idx = pair_index(w[a[near]], w[b[near]]) * N_BINS + np.digitize(d[near], DISTANCE_EDGES)
    return np.bincount(idx, minlength=BOSWD_DIM).astype(np.int64)
