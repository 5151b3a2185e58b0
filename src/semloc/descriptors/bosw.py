"""BoSW and BoSWP.

* BoSW: ``bosw[w]`` = number of points of word ``w`` (34 bins).
* BoSWP: ``boswp[i, j]`` = number of ordered object pairs (A, B), A != B, A of word i,
  B of word j, with B's centre inside A's bounding sphere: ``|c_B - c_A| <= r_A``, where
  ``r_A`` is half of A's largest dimension. The relation is directed: a large table
  holds a chair's centre; the chair's small sphere need not hold the table's.
"""

from __future__ import annotations

import numpy as np

from ..errors import check_shape
from ..labels import N_WORDS
from ..types import Objects


def bosw(words: np.ndarray) -> np.ndarray:
    """(34,) int64 point count per word. words: (N,) word index, -1 = no word."""
    words = np.asarray(words)
    return np.bincount(words[words >= 0], minlength=N_WORDS).astype(np.int64)


def _contains(objects: Objects) -> np.ndarray:
    """(M, M) bool: ``[a, b]`` iff b's centre lies in a's bounding sphere, a != b."""
    c = np.asarray(objects.centers, dtype=np.float64)
    check_shape("objects.centers", c, (len(objects), 3))
    dist = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
    inside = dist <= np.asarray(objects.radii)[:, None]
    np.fill_diagonal(inside, False)
    return inside


def boswp(objects: Objects) -> np.ndarray:
    """(34, 34) int64 directed pair counts over the objects (rule in the module doc)."""
    out = np.zeros((N_WORDS, N_WORDS), dtype=np.int64)
    if len(objects) < 2:
        return out
    a, b = np.nonzero(_contains(objects))
    w = np.asarray(objects.words, dtype=np.int64)
    np.add.at(out, (w[a], w[b]), 1)
    return out


def pair_edges(objects: Objects) -> np.ndarray:
    """(E, 3) rows ``[a, b, distance]``, a < b, for object pairs linked either way."""
    if len(objects) < 2:
        return np.empty((0, 3))
    inside = _contains(objects)
    a, b = np.nonzero(np.triu(inside | inside.T))
    d = np.linalg.norm(objects.centers[a] - objects.centers[b], axis=1)
    return np.column_stack([a, b, d]).astype(np.float64)
