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
import scipy.sparse as sp

from ..labels.vocab import BOSWD_DIM, DISTANCE_EDGES, MAX_DISTANCE, N_BINS, pair_index
from ..types import Objects

__all__ = [
    "BOSWD_DIM",
    "DISTANCE_EDGES",
    "MAX_DISTANCE",
    "N_BINS",
    "boswd",
    "boswd_many",
    "pair_index",
]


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


_PAIR_BLOCK = 32  # places per block in the pair distance computation


def boswd_many(indptr: np.ndarray, words: np.ndarray, centers: np.ndarray) -> sp.csr_matrix:
    """BoSWD of many places at once: (n, BOSWD_DIM) int64 csr.

    indptr (n+1,), words (T,), centers (T, 3) float64: the objects of n places. Row i
    equals :func:`boswd` of place i's objects (same pairs, same float64
    arithmetic: the norm of the centre difference, ``< MAX_DISTANCE``, ``np.digitize``
    into ``DISTANCE_EDGES``). Places are processed in blocks of similar object counts
    as dense (block, k, k) distance arrays.
    """
    indptr = np.asarray(indptr, dtype=np.int64)
    words = np.asarray(words, dtype=np.int64)
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    n = indptr.size - 1
    k = np.diff(indptr)
    by_size = np.argsort(k, kind="stable")
    parts = []
    for lo in range(0, n, _PAIR_BLOCK):
        block = by_size[lo : lo + _PAIR_BLOCK]
        kk = k[block]
        width = int(kk.max()) if block.size else 0
        if width < 2:
            parts.append(sp.csr_matrix((block.size, BOSWD_DIM), dtype=np.int64))
            continue
        slot = np.arange(width)
        valid = slot[None, :] < kk[:, None]
        obj = np.where(valid, indptr[block, None] + slot[None, :], 0)
        far = 1e9 + 1e7 * slot  # padding slots: far from everything and from each other
        d2 = np.zeros((block.size, width, width))
        for axis in range(3):
            c = np.where(valid, centers[obj, axis], far)
            diff = c[:, :, None] - c[:, None, :]
            d2 += diff * diff
        # d < MAX_DISTANCE implies d2 < MAX_DISTANCE**2 (sqrt is monotonic): prefilter on
        # d2, then the exact test on the norm itself, as descriptors.boswd computes it
        keep = d2 <= MAX_DISTANCE * MAX_DISTANCE * (1 + 1e-12)
        keep &= np.triu(np.ones((width, width), dtype=bool), 1)[None]
        flat = np.flatnonzero(keep)
        d = np.sqrt(d2.ravel()[flat])
        exact = d < MAX_DISTANCE
        flat, d = flat[exact], d[exact]
        r, ab = np.divmod(flat, width * width)
        a, b = np.divmod(ab, width)
        bins = np.zeros(d.size, dtype=np.int64)  # np.digitize(d, DISTANCE_EDGES), cheaper
        for edge in DISTANCE_EDGES:
            bins += d >= edge
        key = pair_index(words[obj[r, a]], words[obj[r, b]]) * N_BINS + bins
        dense = np.bincount(r * BOSWD_DIM + key, minlength=block.size * BOSWD_DIM)
        nz = np.flatnonzero(dense)  # row-major: rows in order, columns sorted
        row_ptr = np.zeros(block.size + 1, dtype=np.int64)
        np.cumsum(np.bincount(nz // BOSWD_DIM, minlength=block.size), out=row_ptr[1:])
        parts.append(
            sp.csr_matrix((dense[nz], nz % BOSWD_DIM, row_ptr), shape=(block.size, BOSWD_DIM))
        )
    if not parts:
        return sp.csr_matrix((n, BOSWD_DIM), dtype=np.int64)
    stacked = sp.vstack(parts, format="csr")
    inverse = np.empty(n, dtype=np.int64)
    inverse[by_size] = np.arange(n)
    return stacked[inverse].astype(np.int64)
