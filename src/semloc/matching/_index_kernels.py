"""The compiled kernel of :mod:`semloc.matching.index` (imported only when numba is
installed, ``semloc[fast]``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def column_dots(indptr, indices, data, cols, w, m):  # pragma: no cover
    """(m,) ``sum_j A[:, j] * w[j]`` over the columns ``cols`` of a csc matrix A
    (indptr, indices, data; m rows): the postings of each column walked in turn, the
    same additions in the same order as slicing the columns out and multiplying (so the
    same numbers, bit for bit), without the sliced copy."""
    out = np.zeros(m, np.float64)
    for c in cols:
        wc = w[c]
        for k in range(indptr[c], indptr[c + 1]):
            out[indices[k]] += data[k] * wc
    return out
