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


@njit(nogil=True, cache=True)
def _nearest(qc, cc, same, tol, r, t, mask, near):  # pragma: no cover
    """Move qc (M, 3) by r (3, 3), t (3,); per query object the nearest admissible
    candidate in units of tol (M, N) (the first on ties), and whether it is within 1.
    Fills mask (M,) and near (M,); returns how many are within."""
    m, n = qc.shape[0], cc.shape[0]
    x = np.empty(3)
    count = 0
    for i in range(m):
        for k in range(3):
            x[k] = r[k, 0] * qc[i, 0] + r[k, 1] * qc[i, 1] + r[k, 2] * qc[i, 2] + t[k]
        best, arg = np.inf, 0
        for j in range(n):
            if not same[i, j]:
                continue
            d2 = 0.0
            for k in range(3):
                e = x[k] - cc[j, k]
                d2 += e * e
            d = np.sqrt(d2) / tol[i, j]
            if np.isnan(d):  # as numpy's min / argmin: a NaN is the minimum
                best, arg = d, j
                break
            if d < best:
                best, arg = d, j
        mask[i] = best < 1.0
        near[i] = arg
        if mask[i]:
            count += 1
    return count


@njit(nogil=True, cache=True)
def _fit_yaw(qc, cc, mask, near, r, t):  # pragma: no cover
    """Least-squares yaw and translation ``cc[near] ~ r qc + t`` over the masked query
    objects (at least one), written into r (3, 3) and t (3,)."""
    k = 0
    mp, mq = np.zeros(3), np.zeros(3)
    for i in range(qc.shape[0]):
        if mask[i]:
            k += 1
            for a in range(3):
                mp[a] += qc[i, a]
                mq[a] += cc[near[i], a]
    mp /= k
    mq /= k
    cross, dot = 0.0, 0.0
    for i in range(qc.shape[0]):
        if mask[i]:
            ax, ay = qc[i, 0] - mp[0], qc[i, 1] - mp[1]
            bx, by = cc[near[i], 0] - mq[0], cc[near[i], 1] - mq[1]
            cross += ax * by - ay * bx
            dot += ax * bx + ay * by
    theta = np.arctan2(cross, dot)
    _yaw(theta, r)
    for a in range(3):
        t[a] = mq[a] - (r[a, 0] * mp[0] + r[a, 1] * mp[1] + r[a, 2] * mp[2])


@njit(nogil=True, cache=True)
def _yaw(theta, r):  # pragma: no cover
    c, s = np.cos(theta), np.sin(theta)
    r[:, :] = 0.0
    r[0, 0], r[0, 1], r[1, 0], r[1, 1], r[2, 2] = c, -s, s, c, 1.0


@njit(nogil=True, cache=True)
def ransac_yaw(qc, cc, qi, cj, a, b, same, tol, tol_k, min_span, tol_len):  # pragma: no cover
    """The 4-DoF search of :func:`semloc.matching.verify.verify` in one pass: a
    hypothesis (yaw, translation) per draw of two admissible pairs (qi[a], cj[a]) and
    (qi[b], cj[b]) of distinct objects whose horizontal spans agree within tol_len and
    reach min_span; the one with the most query objects within tolerance (tol_k (K,) per
    pair; the first on ties); refined twice by least squares on its inliers (nearest
    admissible candidate, tol (M, N)) while that does not lose inliers.

    qc (M, 3), cc (N, 3), same (M, N), qi/cj (K,) sorted by qi, a/b (H,) draws. Returns
    (found, r (3, 3), t (3,)); found is False when no draw makes a hypothesis. The same
    steps as the vectorised path, with its sums taken in loop order (the same pose up to
    rounding)."""
    h_n = a.shape[0]
    rs = np.empty((h_n, 3, 3))
    ts = np.empty((h_n, 3))
    n_ok = 0
    for h in range(h_n):
        p1, c1, p2, c2 = qi[a[h]], cj[a[h]], qi[b[h]], cj[b[h]]
        vqx, vqy = qc[p2, 0] - qc[p1, 0], qc[p2, 1] - qc[p1, 1]
        vcx, vcy = cc[c2, 0] - cc[c1, 0], cc[c2, 1] - cc[c1, 1]
        lq = np.sqrt(vqx * vqx + vqy * vqy)
        lc = np.sqrt(vcx * vcx + vcy * vcy)
        if p1 == p2 or c1 == c2 or not (lq >= min_span) or not (np.abs(lq - lc) < tol_len):
            continue
        _yaw(np.arctan2(vcy, vcx) - np.arctan2(vqy, vqx), rs[n_ok])
        for k in range(3):
            mq = (qc[p1, k] + qc[p2, k]) / 2
            mc = (cc[c1, k] + cc[c2, k]) / 2
            ts[n_ok, k] = mc - (rs[n_ok, k, 0] * ((qc[p1, 0] + qc[p2, 0]) / 2)
                                + rs[n_ok, k, 1] * ((qc[p1, 1] + qc[p2, 1]) / 2)
                                + rs[n_ok, k, 2] * mq)  # fmt: skip
        n_ok += 1
    r, t = np.eye(3), np.zeros(3)
    if n_ok == 0:
        return False, r, t
    counts = inlier_counts(rs[:n_ok], ts[:n_ok], qc, cc, qi, cj, tol_k)
    best = 0
    for h in range(1, n_ok):
        if counts[h] > counts[best]:
            best = h
    r[:, :], t[:] = rs[best], ts[best]
    m = qc.shape[0]
    mask, near = np.zeros(m, np.bool_), np.zeros(m, np.int64)
    new_mask, new_near = np.zeros(m, np.bool_), np.zeros(m, np.int64)
    rr, tt = np.empty((3, 3)), np.empty(3)
    count = _nearest(qc, cc, same, tol, r, t, mask, near)
    for _ in range(2):  # refine on the inliers, then re-collect them
        if count < 2:
            break
        _fit_yaw(qc, cc, mask, near, rr, tt)
        new_count = _nearest(qc, cc, same, tol, rr, tt, new_mask, new_near)
        if new_count < count:
            break
        mask[:], near[:], r[:, :], t[:] = new_mask, new_near, rr, tt
        count = new_count
    return True, r, t
