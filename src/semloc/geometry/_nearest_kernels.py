"""The compiled kernels of :mod:`semloc.geometry.nearest` (imported only when numba is
installed, ``semloc[fast]``).

They live at module level: numba's on-disk cache keys a closure by its free variables,
and a closure that calls other compiled functions (these helpers) gets a new key in
every process, so it was compiled again (about 3.5 s) on the first search of each one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# numba freezes these into the compiled code, and its disk cache is refreshed only when
# this file changes: they live here, not in nearest.py
SIDE = 1 << 16  # cubes per axis a grid can index (65 km at 1 m, 3.2 km at 5 cm)
_SIDE = SIDE
_LINEAR = 48  # a cube's points of a label are all read when there are no more than this


@njit(nogil=True, cache=True)
def build_table(keys, bits):  # pragma: no cover
    """Open-addressing table (2**bits slots) of the distinct sorted ``keys``:
    slot -> key (-1 empty) and slot -> position in ``keys``."""
    size = 1 << bits
    tk = np.full(size, -1, np.int64)
    tv = np.zeros(size, np.int64)
    mask = size - 1
    for u in range(keys.shape[0]):
        k = keys[u]
        h = (np.uint64(k) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits)
        s = np.int64(h)
        while tk[s] != -1:
            s = (s + 1) & mask
        tk[s] = k
        tv[s] = u
    return tk, tv


@njit(nogil=True, cache=True, inline="always")
def _gap(x, lo, h):  # pragma: no cover
    """Distance from x to the interval [lo, lo + h] (0 inside)."""
    if x < lo:
        return lo - x
    if x > lo + h:
        return x - lo - h
    return 0.0


@njit(nogil=True, cache=True, inline="always")
def _closer(p, x0, x1, x2, best, bj, pts, order):  # pragma: no cover
    """(best, bj) updated with point p (sorted position) when it is closer to x than
    ``best`` (squared), or as close with a lower original index."""
    d0 = pts[p, 0] - x0
    d1 = pts[p, 1] - x1
    d2 = pts[p, 2] - x2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    if dd < best or (dd == best and bj >= 0 and order[p] < bj):
        return dd, order[p]
    return best, bj


@njit(nogil=True, cache=True, inline="always")
def _scan(  # pragma: no cover
    a, b, c, x0, x1, x2, label, best, bj, n_labels, tk, tv, bits, starts, pts, order,
    axis, coord, box,
):  # fmt: skip
    """The nearest point of cube (a, b, c) and ``label`` closer than ``best``
    (squared), ties to the lower index: the updated (best, bj). A cube's points of a
    label are sorted along its longest extent (``coord``); beyond ``_LINEAR`` of
    them, the search starts where x falls on that axis (a binary search) and walks
    out both ways until the gap along the axis alone exceeds ``best`` (exact: every
    point it skips is farther, ties included)."""
    side = np.int64(_SIDE)
    if a < 0 or b < 0 or c < 0 or a >= side or b >= side or c >= side:
        return best, bj
    key = ((a * side + b) * side + c) * n_labels + label
    mask = (1 << bits) - 1
    s = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
    while tk[s] != -1 and tk[s] != key:
        s = (s + 1) & mask
    if tk[s] == -1:
        return best, bj
    u = tv[s]
    # the box of the cube's points of the label: skipped whole when farther than the
    # best partner so far (a slack for rounding: pruning less is always exact)
    g = _gap(x0, box[u, 0], box[u, 3]) ** 2
    g += _gap(x1, box[u, 1], box[u, 4]) ** 2
    g += _gap(x2, box[u, 2], box[u, 5]) ** 2
    if g > best * (1 + 1e-9) + 1e-12:
        return best, bj
    lo = starts[u]
    hi = starts[u + 1]
    if hi - lo <= _LINEAR:
        for p in range(lo, hi):
            best, bj = _closer(p, x0, x1, x2, best, bj, pts, order)
        return best, bj
    ax = axis[u]
    xa = x0 if ax == 0 else (x1 if ax == 1 else x2)
    left = lo
    right = hi
    while left < right:  # the first point at or beyond x along the axis
        mid = (left + right) >> 1
        if coord[mid] < xa:
            left = mid + 1
        else:
            right = mid
    p = left
    while p < hi:
        da = coord[p] - xa
        if da * da > best:
            break
        best, bj = _closer(p, x0, x1, x2, best, bj, pts, order)
        p += 1
    p = left - 1
    while p >= lo:
        da = xa - coord[p]
        if da * da > best:
            break
        best, bj = _closer(p, x0, x1, x2, best, bj, pts, order)
        p -= 1
    return best, bj


@njit(nogil=True, cache=True)
def query(  # pragma: no cover
    x, lab, origin, inv_h, r, n_labels, tk, tv, bits, starts, pts, order, axis, coord, r2,
    n, box,
):  # fmt: skip
    m = x.shape[0]
    h = 1.0 / inv_h
    dist = np.full(m, np.inf)
    idx = np.full(m, n, np.int64)
    side = np.int64(_SIDE)
    for i in range(m):
        if lab[i] < 0:
            continue  # a label the grid holds no point of
        x0, x1, x2 = x[i, 0], x[i, 1], x[i, 2]
        # the cubes (side 2 r) the ball of radius r about x meets: 1-2 per axis
        a0 = np.int64(np.floor((x0 - r - origin[0]) * inv_h))
        a1 = np.int64(np.floor((x0 + r - origin[0]) * inv_h))
        b0 = np.int64(np.floor((x1 - r - origin[1]) * inv_h))
        b1 = np.int64(np.floor((x1 + r - origin[1]) * inv_h))
        c0 = np.int64(np.floor((x2 - r - origin[2]) * inv_h))
        c1 = np.int64(np.floor((x2 + r - origin[2]) * inv_h))
        best = r2
        bj = -1
        # the cube holding x first: its partner, usually close, lets the other
        # cubes be skipped when they lie further away (exact: ties are kept)
        ha = np.int64(np.floor((x0 - origin[0]) * inv_h))
        hb = np.int64(np.floor((x1 - origin[1]) * inv_h))
        hc = np.int64(np.floor((x2 - origin[2]) * inv_h))
        best, bj = _scan(ha, hb, hc, x0, x1, x2, lab[i], best, bj, n_labels,
                         tk, tv, bits, starts, pts, order, axis, coord, box)  # fmt: skip
        for a in range(max(a0, 0), min(a1, side - 1) + 1):
            ga = _gap(x0, origin[0] + a * h, h) ** 2
            for b in range(max(b0, 0), min(b1, side - 1) + 1):
                gb = ga + _gap(x1, origin[1] + b * h, h) ** 2
                for c in range(max(c0, 0), min(c1, side - 1) + 1):
                    if a == ha and b == hb and c == hc:
                        continue
                    # (a slack for rounding: pruning less is always exact)
                    if gb + _gap(x2, origin[2] + c * h, h) ** 2 > best * (1 + 1e-9) + 1e-12:
                        continue
                    best, bj = _scan(a, b, c, x0, x1, x2, lab[i], best, bj, n_labels,
                                     tk, tv, bits, starts, pts, order,
                                     axis, coord, box)  # fmt: skip
        if bj >= 0:
            dist[i] = np.sqrt(best)
            idx[i] = bj
    return dist, idx


@njit(nogil=True, cache=True)
def cube_keys(pts, lab, origin, inv_h, n_labels):  # pragma: no cover
    """(keys (N,) of each point's (cube, label), the largest cube index on any axis)."""
    n = pts.shape[0]
    keys = np.empty(n, np.int64)
    top = np.int64(0)
    side = np.int64(_SIDE)
    for i in range(n):
        a = np.int64(np.floor((pts[i, 0] - origin[0]) * inv_h))
        b = np.int64(np.floor((pts[i, 1] - origin[1]) * inv_h))
        c = np.int64(np.floor((pts[i, 2] - origin[2]) * inv_h))
        top = max(top, a, b, c)
        keys[i] = ((a * side + b) * side + c) * n_labels + lab[i]
    return keys, top


@njit(nogil=True, cache=True)
def sort_buckets(sp, starts, axis):  # pragma: no cover
    """Within each bucket u (rows starts[u]:starts[u + 1] of sp (N, 3)), the order of
    its points along ``axis[u]``: (permutation (N,) of the rows, the sorted coordinate
    (N,))."""
    n = sp.shape[0]
    within = np.empty(n, np.int64)
    coord = np.empty(n)
    for u in range(starts.shape[0] - 1):
        lo = starts[u]
        hi = starts[u + 1]
        seg = sp[lo:hi, axis[u]].copy()
        perm = np.argsort(seg, kind="mergesort")
        for k in range(hi - lo):
            within[lo + k] = lo + perm[k]
            coord[lo + k] = seg[perm[k]]
    return within, coord
