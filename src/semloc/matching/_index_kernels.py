"""The compiled kernel of :mod:`semloc.matching.index` (imported only when numba is
installed, ``semloc[fast]``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def column_dots_rows(indptr, indices, data, cols, w, lo, hi, out):  # pragma: no cover
    """``out[i] += sum_j A[i, j] * w[j]`` over the columns ``cols`` of a csc matrix A
    (indptr, indices, data) for the rows ``lo <= i < hi``: the postings of each column
    walked in turn, the same additions in the same order as slicing the columns out and
    multiplying (so the same numbers, bit for bit), without the sliced copy. Each
    column's postings (sorted by row) are cut to the range by binary search, so two calls
    on disjoint ranges, on two threads, touch disjoint entries of ``out``."""
    for c in cols:
        start, end = indptr[c], indptr[c + 1]
        a = start + np.searchsorted(indices[start:end], lo)
        b = start + np.searchsorted(indices[start:end], hi)
        wc = w[c]
        for k in range(a, b):
            out[indices[k]] += data[k] * wc
