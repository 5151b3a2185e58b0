"""The compiled kernel of :mod:`semloc.matching.verify` (imported only when numba is
installed, ``semloc[fast]``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def inlier_counts(r, t, qc, cc, qi, cj, tol):  # pragma: no cover
    """(H,) for each hypothesis (r (H, 3, 3), t (H, 3)): how many query objects have an
    admissible pair (qi (K,) sorted, cj (K,), tolerance tol (K,)) within tolerance once
    moved, ``|r qc[qi] + t - cc[cj]| < tol``; the same numbers as the vectorised count,
    without its (H, K, 3) temporaries (and a query object's further pairs are skipped
    once one is in)."""
    h_n = r.shape[0]
    k_n = qi.shape[0]
    out = np.zeros(h_n, np.int64)
    for h in range(h_n):
        count = 0
        last = -1
        got = False
        for k in range(k_n):
            q = qi[k]
            if q != last:
                if got:
                    count += 1
                got = False
                last = q
            if got:
                continue
            c = cj[k]
            d2 = 0.0
            for i in range(3):
                m = r[h, i, 0] * qc[q, 0] + r[h, i, 1] * qc[q, 1] + r[h, i, 2] * qc[q, 2]
                e = (m + t[h, i]) - cc[c, i]
                d2 += e * e
            if np.sqrt(d2) < tol[k]:
                got = True
        if got:
            count += 1
        out[h] = count
    return out


@njit(nogil=True, cache=True)
def scaled_distances(x, cand, same, tol):  # pragma: no cover
    """(M, N) ``|x[i] - cand[j]| / tol[i, j]`` where ``same[i, j]``, else inf: x (M, 3)
    moved query centres, cand (N, 3); the numbers of the vectorised norm (the squares
    summed in the same order), without its (M, N, 3) temporaries."""
    m, n = x.shape[0], cand.shape[0]
    out = np.empty((m, n), np.float64)
    for i in range(m):
        for j in range(n):
            if not same[i, j]:
                out[i, j] = np.inf
                continue
            d2 = 0.0
            for k in range(3):
                e = x[i, k] - cand[j, k]
                d2 += e * e
            out[i, j] = np.sqrt(d2) / tol[i, j]
    return out
