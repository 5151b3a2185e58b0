"""The compiled kernels of :mod:`semloc.regularise.kernels` (imported only when numba
is; see there). Shapes and dtypes are in each kernel's docstring."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# fast-math without the no-NaN/no-inf promises: reductions may be reordered
_FM = {"contract", "arcp", "nsz", "reassoc", "afn"}


@njit(inline="always", fastmath=_FM)
def _exp_shifted(src, shift, dst, bits, fb):
    """dst[c] = exp(src[c] - shift) for the A values of src (A,) float32, 0 below e^-87,
    and returns their sum; dst may be src. A polynomial on [-ln2/2, ln2/2] (Cephes'
    expf, relative error < 2e-7) times 2^n built in the exponent bits, which the
    compiler vectorises, unlike a call to expf. bits (A,) int32 and fb, its float32
    view, are scratch. The values must not exceed shift by more than 88."""
    a = src.shape[0]
    for c in range(a):
        v = src[c] - shift
        x = min(max(v, np.float32(-87.0)), np.float32(88.0))
        nf = np.floor(x * np.float32(1.4426950408889634) + np.float32(0.5))
        r = x - nf * np.float32(0.693359375) + nf * np.float32(2.12194440e-4)
        p = np.float32(1.9875691500e-4)
        p = p * r + np.float32(1.3981999507e-3)
        p = p * r + np.float32(8.3334519073e-3)
        p = p * r + np.float32(4.1665795894e-2)
        p = p * r + np.float32(1.6666665459e-1)
        p = p * r + np.float32(5.0000001201e-1)
        dst[c] = p * r * r + r + np.float32(1.0)
        e2 = (np.int32(nf) + np.int32(127)) << np.int32(23)
        bits[c] = e2 if v >= np.float32(-87.0) else np.int32(0)
    z = np.float32(0.0)
    for c in range(a):
        e = dst[c] * fb[c]
        dst[c] = e
        z += e
    return z


@njit(parallel=True, cache=True, fastmath=_FM)
def mean_field_step(ua, rest, has_rest, send, w, nb, q, seg, seg_sum, seg_scale,
                    logits, q_new, labels, soft, chunks):  # fmt: skip
    """One mean-field update. ua: (N, A) float32 unary on the active classes; rest:
    (N,) log of the inactive classes' mass (read when has_rest); send: (N,) float32
    1/0; w: (N, k) float32; nb: (N, k) int; q: (N, A) float32 current Q (0 on
    non-senders); seg: (N,) int segment ids (-1: none); seg_sum: (G, A) float32 sums
    of q per segment; seg_scale: (N,) float32 ``w_s / (|S_i| - 1)``. Writes the
    logits ``ua + message`` (N, A) into ``logits``, their softmax times ``send``
    into ``q_new`` (only when ``soft``), the argmax into ``labels`` (N,); returns
    how many labels changed. The rows go in ``chunks`` parallel pieces."""
    n, a = ua.shape
    k = nb.shape[1]
    changed = 0
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        bits = np.empty(a, np.int32)
        fb = bits.view(np.float32)
        for i in range(ch * step, min(n, (ch + 1) * step)):
            row = logits[i]
            for c in range(a):
                row[c] = 0.0
            for t in range(k):
                wt = w[i, t]
                if wt != 0.0:
                    qj = q[nb[i, t]]
                    for c in range(a):
                        row[c] += wt * qj[c]
            g = seg[i]
            if g >= 0:
                s = seg_scale[i]
                for c in range(a):
                    row[c] += (seg_sum[g, c] - q[i, c]) * s
            for c in range(a):
                row[c] += ua[i, c]
            best = 0
            top = row[0]
            for c in range(1, a):
                if row[c] > top:
                    top = row[c]
                    best = c
            if best != labels[i]:
                changed += 1
                labels[i] = best
            if not soft:
                continue
            out = q_new[i]
            if send[i] == 0.0:
                for c in range(a):
                    out[c] = 0.0
                continue
            m = top
            if has_rest and rest[i] > m:
                m = rest[i]
            z = _exp_shifted(row, m, out, bits, fb)
            if has_rest:
                z += np.exp(rest[i] - m)
            inv = np.float32(1.0) / z
            for c in range(a):
                out[c] *= inv
    return changed


@njit(cache=True)
def segment_sums(q, seg, g):
    """(G, A) float32 sums of the rows of q (N, A) per segment id of seg (N,) (-1: none).
    One pass; it is memory-bound, and two threads gain nothing on it."""
    n, a = q.shape
    out = np.zeros((g, a), np.float32)
    for i in range(n):
        s = seg[i]
        if s >= 0:
            for c in range(a):
                out[s, c] += q[i, c]
    return out


@njit(parallel=True, cache=True, fastmath=_FM)
def per_observation_log(probs, counts, weight, out, chunks):
    """``weight * log-softmax(log max(P, 1e-30) / max(n, 1))`` of each row of probs (N, C)
    float32 with counts (N,), into out (N, C) float32."""
    n, c = probs.shape
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        bits = np.empty(c, np.int32)
        fb = bits.view(np.float32)
        tmp = np.empty(c, np.float32)
        for i in range(ch * step, min(n, (ch + 1) * step)):
            row = out[i]
            inv = np.float32(1.0) / np.float32(max(counts[i], 1))
            for j in range(c):
                row[j] = np.log(max(probs[i, j], np.float32(1e-30))) * inv
            top = row[0]
            for j in range(1, c):
                top = max(top, row[j])
            lz = np.log(_exp_shifted(row, top, tmp, bits, fb)) + top
            for j in range(c):
                row[j] = (row[j] - lz) * weight
    return out


@njit(parallel=True, cache=True, fastmath=_FM)
def softmax_rows(logits, rest, has_rest, send, out, chunks):
    """``send`` (N,) times the softmax of each row of logits (N, A) float32, with
    ``exp(rest)`` (N,) more mass when has_rest, into out (N, A); returns the largest
    value of each column (A,)."""
    n, a = logits.shape
    part = np.zeros((chunks, a), np.float32)
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        top = part[ch]
        bits = np.empty(a, np.int32)
        fb = bits.view(np.float32)
        for i in range(ch * step, min(n, (ch + 1) * step)):
            row = out[i]
            if send[i] == 0.0:
                for c in range(a):
                    row[c] = 0.0
                continue
            m = logits[i, 0]
            for c in range(1, a):
                m = max(m, logits[i, c])
            if has_rest:
                m = max(m, rest[i])
            z = _exp_shifted(logits[i], m, row, bits, fb)
            if has_rest:
                z += np.exp(rest[i] - m)
            inv = send[i] / z
            for c in range(a):
                row[c] *= inv
                top[c] = max(top[c], row[c])
    cols = np.zeros(a, np.float32)
    for ch in range(chunks):
        for c in range(a):
            cols[c] = max(cols[c], part[ch, c])
    return cols


@njit(parallel=True, cache=True, fastmath=_FM)
def finish(logq, counts, probs, seen, order, out, chunks):
    """The output of the CRF: for each row i of logq (N, C) float32 (in spatial order),
    ``softmax(logq_i * max(n_i, 1))`` into ``out[order[i]]`` (N, C), or probs[order[i]]
    (N, C) for a point not seen; returns the number of seen points whose argmax
    changed from probs'."""
    n, c = logq.shape
    changed = 0
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        bits = np.empty(c, np.int32)
        fb = bits.view(np.float32)
        for i in range(ch * step, min(n, (ch + 1) * step)):
            dst = out[order[i]]
            src = probs[order[i]]
            if not seen[i]:
                for j in range(c):
                    dst[j] = src[j]
                continue
            w = np.float32(max(counts[i], 1))
            for j in range(c):
                dst[j] = logq[i, j] * w
            top = dst[0]
            for j in range(1, c):
                top = max(top, dst[j])
            inv = np.float32(1.0) / _exp_shifted(dst, top, dst, bits, fb)
            best = 0
            for j in range(c):
                dst[j] *= inv
            for j in range(1, c):
                if dst[j] > dst[best]:
                    best = j
            old = 0
            for j in range(1, c):
                if src[j] > src[old]:
                    old = j
            if best != old:
                changed += 1
    return changed


@njit(inline="always")
def _scan(lo, hi, spts, sidx, x0, x1, x2, i, bd, bi, cnt, k):
    """Offer the sorted points lo..hi-1 to the top-k (bd, bi) of point i, kept in
    increasing (squared distance, index) order; returns how many it holds."""
    for p in range(lo, hi):
        j = sidx[p]
        if j == i:
            continue
        d0 = np.float64(spts[p, 0]) - x0
        d1 = np.float64(spts[p, 1]) - x1
        d2 = np.float64(spts[p, 2]) - x2
        dd = d0 * d0 + d1 * d1 + d2 * d2
        if cnt == k and (dd > bd[k - 1] or (dd == bd[k - 1] and j > bi[k - 1])):
            continue
        t = cnt if cnt < k else k - 1
        while t > 0 and (bd[t - 1] > dd or (bd[t - 1] == dd and bi[t - 1] > j)):
            bd[t] = bd[t - 1]
            bi[t] = bi[t - 1]
            t -= 1
        bd[t] = dd
        bi[t] = j
        if cnt < k:
            cnt += 1
    return cnt


@njit(parallel=True, cache=True)
def grid_knn(pts, k, origin, h, dims, first, spts, sidx, chunks):
    """The k nearest other points of each of pts (N, 3) float32: (dist (N, k)
    float32, index (N, k) int64) by increasing (distance, index); rows of a cloud
    with fewer than k + 1 points are padded with the point itself at distance 0.

    The grid: cubes of side h from origin (3,), dims (3,) cubes per axis, a cube
    (a, b, c) keyed ``(a dims[1] + b) dims[2] + c``; first (P + 1,): the number of
    points of smaller keys; spts (N, 3), sidx (N,): the points sorted by key and
    their indices. The cubes of one (a, b) column are one run of spts. The search
    scans the cube of the point, then shells of cubes about it, until the k-th
    distance is below the distance to the unscanned cubes."""
    n = pts.shape[0]
    d1_, d2_ = dims[1], dims[2]
    dist = np.zeros((n, k), np.float32)
    idx = np.empty((n, k), np.int64)
    reach = max(dims[0], max(dims[1], dims[2]))
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        bd = np.empty(k, np.float64)
        bi = np.empty(k, np.int64)
        for i in range(ch * step, min(n, (ch + 1) * step)):
            x0 = np.float64(pts[i, 0])
            x1 = np.float64(pts[i, 1])
            x2 = np.float64(pts[i, 2])
            ca = min(max(np.int64(np.floor((x0 - origin[0]) / h)), 0), dims[0] - 1)
            cb = min(max(np.int64(np.floor((x1 - origin[1]) / h)), 0), dims[1] - 1)
            cc = min(max(np.int64(np.floor((x2 - origin[2]) / h)), 0), dims[2] - 1)
            # distance from x to the faces of its own cube
            f0 = min(x0 - (origin[0] + ca * h), origin[0] + (ca + 1) * h - x0)
            f1 = min(x1 - (origin[1] + cb * h), origin[1] + (cb + 1) * h - x1)
            f2 = min(x2 - (origin[2] + cc * h), origin[2] + (cc + 1) * h - x2)
            face = max(min(f0, min(f1, f2)), 0.0)
            base = (ca * d1_ + cb) * d2_
            cnt = _scan(first[base + cc], first[base + cc + 1], spts, sidx, x0, x1, x2,
                        i, bd, bi, 0, k)  # fmt: skip
            r = 0
            while True:
                # every point outside the (2r+1)^3 cubes scanned is further than this
                edge = face + r * h
                if cnt == k and bd[k - 1] <= edge * edge:
                    break
                if r >= reach - 1:  # every cube was scanned
                    break
                r += 1
                c0 = max(cc - r, 0)
                c1 = min(cc + r, d2_ - 1)
                for a in range(max(ca - r, 0), min(ca + r, dims[0] - 1) + 1):
                    for b in range(max(cb - r, 0), min(cb + r, d1_ - 1) + 1):
                        col = (a * d1_ + b) * d2_
                        if a == ca - r or a == ca + r or b == cb - r or b == cb + r:
                            cnt = _scan(first[col + c0], first[col + c1 + 1], spts, sidx,
                                        x0, x1, x2, i, bd, bi, cnt, k)  # fmt: skip
                        else:  # inside the shell's square: its top and bottom cubes
                            if cc - r >= 0:
                                cnt = _scan(first[col + cc - r], first[col + cc - r + 1],
                                            spts, sidx, x0, x1, x2, i, bd, bi, cnt,
                                            k)  # fmt: skip
                            if cc + r < d2_:
                                cnt = _scan(first[col + cc + r], first[col + cc + r + 1],
                                            spts, sidx, x0, x1, x2, i, bd, bi, cnt,
                                            k)  # fmt: skip
            for t in range(cnt):
                dist[i, t] = np.float32(np.sqrt(bd[t]))
                idx[i, t] = bi[t]
            for t in range(cnt, k):
                idx[i, t] = i
    return dist, idx


@njit(parallel=True, cache=True)
def pair_terms(dist, nb, normals, colors, has_colors, members, den_p, den_c, den_n,
               w_app, w_smooth, seg_dist, seg_normal, seg_color2, chunks):  # fmt: skip
    """The pairwise weights and the segment edges of each point's neighbours in one
    pass: (w (N, k) float32 as :func:`semloc.regularise.crf.pairwise_weights`, edges
    (N, k) bool as the edges :func:`semloc.regularise.crf.geometric_segments` keeps).

    dist, nb: (N, k); normals: (N, 3) float32 unit; colors: (N, 3) float32 (read when
    has_colors); members: (N,) bool; the rest are float32 scalars: the kernels'
    denominators ``2 θ^2`` (position, colour, normal), their weights and the segment
    thresholds (metres, squared RGB distance, ``|n_i . n_j|``)."""
    n, k = nb.shape
    w = np.empty((n, k), np.float32)
    edges = np.zeros((n, k), np.bool_)
    fk = np.float32(k)
    step = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        for i in range(ch * step, min(n, (ch + 1) * step)):
            for t in range(k):
                j = nb[i, t]
                cos = normals[j, 0] * normals[i, 0]
                cos += normals[j, 1] * normals[i, 1]
                cos += normals[j, 2] * normals[i, 2]
                cos = min(abs(cos), np.float32(1.0))
                d = dist[i, t]
                gp = -(d * d) / den_p
                gn = np.float32(-2.0) * (np.float32(1.0) - cos) / den_n
                smooth = np.exp(gp + gn) * w_smooth
                dc2 = np.float32(0.0)
                if has_colors:
                    for ch3 in range(3):
                        diff = colors[j, ch3] - colors[i, ch3]
                        dc2 += diff * diff
                    app = np.exp(gp + -dc2 / den_c)
                else:
                    app = np.exp(gp)
                wt = app * w_app + smooth
                if j == i:
                    wt = np.float32(0.0)
                w[i, t] = wt / fk
                edges[i, t] = (
                    j != i
                    and members[i]
                    and members[j]
                    and d <= seg_dist
                    and cos >= seg_normal
                    and (not has_colors or dc2 <= seg_color2)
                )
    return w, edges


@njit(cache=True)
def union_segments(nb, edges, members, min_points):
    """Segment ids (N,) int64 of the components the edges (N, k) bool between each point
    and its neighbours nb (N, k) join (a union-find), numbered in the order of their
    first point; -1 for non-members and components of fewer than min_points."""
    n, k = nb.shape
    parent = np.arange(n)
    for i in range(n):
        for t in range(k):
            if edges[i, t]:
                a = i
                while parent[a] != a:
                    parent[a] = parent[parent[a]]
                    a = parent[a]
                b = nb[i, t]
                while parent[b] != b:
                    parent[b] = parent[parent[b]]
                    b = parent[b]
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
    size = np.zeros(n, np.int64)
    for i in range(n):
        a = i
        while parent[a] != a:
            a = parent[a]
        parent[i] = a
        size[a] += 1
    ids = np.full(n, -1, np.int64)
    seg = np.full(n, -1, np.int64)
    g = 0
    for i in range(n):
        r = parent[i]
        if not members[i] or size[r] < min_points:
            continue
        if ids[r] < 0:
            ids[r] = g
            g += 1
        seg[i] = ids[r]
    return seg
