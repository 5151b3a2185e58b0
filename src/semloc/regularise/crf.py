"""A conditional random field over the fused cloud, solved by mean field on a k-NN graph.

The fully connected CRF of SemanticFusion (Krähenbühl and Koltun's model on map elements)
with each point's message restricted to its ``k`` nearest neighbours. For point ``i``
with fused probabilities ``P_i`` (C,) from ``n_i`` observations:

* **Unary.** ``u_i = unary_weight * log P_i / max(n_i, 1)``, the log-probability *per
  observation* (the log of the geometric mean of the frames' distributions, up to a
  constant). A Bayesian fusion of 30 frames makes ``log P`` about 30 times too confident
  for a regulariser to weigh against; per observation, it is on the scale of one frame.
* **Pairwise.** A Potts penalty ``w_ij [x_i != x_j]`` with two Gaussian kernels on the
  position ``p``, the colour ``c`` (RGB 0..255) and the unit surface normal ``n`` (sign
  ignored: ``|n_i - n_j|^2 := 2 (1 - |n_i . n_j|)``)::

      w_ij = (w_app  exp(-|p_i-p_j|^2 / 2 θp^2 - |c_i-c_j|^2 / 2 θc^2)
            + w_smooth exp(-|p_i-p_j|^2 / 2 θp^2 - |n_i-n_j|^2 / 2 θn^2)) / k

  (appearance: nearby points of one colour tend to share a label; smoothness: nearby
  points on one surface do). ``θp = position_scale * s`` where ``s`` is the cloud's median
  nearest-neighbour spacing, so the kernels cover the same number of points whatever the
  density; dividing by ``k`` makes the total pull on a point at most ``w_app + w_smooth``
  whatever ``k``.
* **Segments (a second, coarser scale).** The observed points are cut into geometric
  segments whatever their labels (:func:`geometric_segments`: k-NN components kept to
  near neighbours of one colour and one surface), and every two points of a segment
  ``S`` of at least ``segment_min_points`` are joined by a Potts weight
  ``w_segment / (|S| - 1)``: each point hears the mean belief of the rest of its segment.
* **Mean field.** ``Q_i ∝ exp(u_i + Σ_{j ∈ kNN(i)} w_ij Q_j + w_s/(|S_i|-1) Σ_{j ∈ S_i,
  j != i} Q_j)``, at most ``iterations`` times from ``Q = softmax(u)``, stopping once an
  update changes at most ``tolerance`` of the labels: the dense update's message
  ``Σ_j k(f_i, f_j) Q_j`` with the sum cut to the neighbours (the kernels vanish further
  away). Only points that were observed send messages; unobserved points keep their
  input row.
* **Active classes.** Messages are computed for the ``A`` classes that some observed
  point holds with per-observation probability >= ``active_min`` (a room holds 10-20 of the
  37); the others get no message, an error below ``(w_app + w_smooth) * active_min`` nats.
* **Output.** ``P'_i ∝ Q_i ** max(n_i, 1)``: the labels are the CRF's, the confidences are
  back on the scale of the fused probabilities, so ``describe``'s ``min_confidence`` keeps
  its meaning.

Normals, when not given, are the smallest principal axis of the points in each cube of
``normal_cell`` spacings (:func:`estimate_normals`).

**Two implementations of the same CRF.** With numba (the ``semloc[fast]`` extra) and at
least ``COMPILED_MIN_POINTS`` points, the work runs on the compiled kernels of
:mod:`.kernels`: the k-NN by a grid of cubes (exact, ties to the lower index), the pair
weights and segment edges in one pass, the segments by a union-find, and each
mean-field iteration as one parallel pass over the rows (the gather ``Σ_t w[i, t]
Q[nb[i, t]]`` of exactly k neighbours, the segment sums, the softmax and the count of
changed labels; float32). Otherwise, the numpy/scipy path: ``scipy.spatial.cKDTree``
neighbours, ``scipy.sparse.csgraph`` segments, and one sparse (N, N) x (N, A) product
per iteration (CSR, k entries a row) plus two thin products with the (N, G) segment
indicator. The two agree up to float32 rounding (``semloc bench crf`` compares them
on the whole cloud).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, ShapeError, check_shape
from . import kernels

COMPILED_MIN_POINTS = 10_000  # smaller clouds take the numpy/scipy path


@dataclass(frozen=True)
class CrfConfig:
    """Settings of :func:`crf_regularise`. The defaults were chosen by a few trials on the
    rendered scans of ``semloc bench labels`` (76k-673k points a scan) and checked on 1M
    points by ``semloc bench crf``; they do not depend on the cloud's size because the
    kernels scale with its spacing and the messages with ``k``.

    k: neighbours per point (8).
    iterations: mean-field iterations (8).
    unary_weight: scale of the per-observation log-probability (1.0).
    w_app: weight of the appearance kernel (position and colour) (8.0).
    w_smooth: weight of the smoothness kernel (position and normal) (8.0).
    position_scale: θp in units of the median point spacing (2.0).
    theta_color: θc, RGB units 0..255 (20.0).
    theta_normal: θn on ``|n_i - n_j|`` (0.3; a 30° fold already weighs 0.4, 90° nothing).
    active_min: per-observation probability below which a class gets no message (1e-3).
    normal_cell: side of the cubes normals are estimated in, in point spacings (4.0).
    tolerance: stop before ``iterations`` once an update changes the labels of at most
        this share of the points (1e-4; 0: only when none changes; None: never).
    w_segment: weight of the segment term (0: off): every two points of one geometric
        segment (:func:`geometric_segments`) are joined by ``w_segment / (|S| - 1)``.
    segment_color: largest RGB distance of two neighbours in one segment (20).
    segment_normal: smallest ``|n_i . n_j|`` of two neighbours in one segment (0.9).
    segment_distance: largest distance of two neighbours in one segment, in spacings (3).
    segment_min_points: smallest segment that gets the term (20).
    """

    k: int = 8
    iterations: int = 8
    unary_weight: float = 1.0
    w_app: float = 8.0
    w_smooth: float = 8.0
    position_scale: float = 2.0
    theta_color: float = 20.0
    theta_normal: float = 0.3
    active_min: float = 1e-3
    normal_cell: float = 4.0
    tolerance: float | None = 1e-4
    w_segment: float = 6.0
    segment_color: float = 20.0
    segment_normal: float = 0.9
    segment_distance: float = 3.0
    segment_min_points: int = 20

    def __post_init__(self) -> None:
        check_config(self)

    def to_json(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


#: the most neighbours the CRF links a point to
MAX_K = 256


def check_config(cfg: CrfConfig) -> None:
    """:class:`InputError` naming the first bad field (one line)."""
    if not isinstance(cfg.k, int) or isinstance(cfg.k, bool) or not 1 <= cfg.k <= MAX_K:
        # a neighbour table of N x k: beyond a few hundred it outgrows memory
        raise InputError(f"crf k must be an integer in 1..{MAX_K}, found {cfg.k!r}")
    it = cfg.iterations
    if not isinstance(it, int) or isinstance(it, bool) or it < 0:
        raise InputError(f"crf iterations must be an integer >= 0, found {it!r}")
    for name in ("unary_weight", "position_scale", "theta_color", "theta_normal", "normal_cell"):
        v = getattr(cfg, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v < float("inf"):
            raise InputError(f"crf {name} must be a positive number, found {v!r}")
    for name in ("segment_color", "segment_distance"):
        v = getattr(cfg, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v < float("inf"):
            raise InputError(f"crf {name} must be a positive number, found {v!r}")
    if not 0 <= cfg.segment_normal <= 1:
        raise InputError(f"crf segment_normal must lie in [0, 1], found {cfg.segment_normal!r}")
    smp = cfg.segment_min_points
    if not isinstance(smp, int) or isinstance(smp, bool) or smp < 2:
        raise InputError(f"crf segment_min_points must be an integer >= 2, found {smp!r}")
    for name in ("w_app", "w_smooth", "w_segment"):
        v = getattr(cfg, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not 0 <= v < float("inf"):
            raise InputError(f"crf {name} must be a number >= 0, found {v!r}")
    tol = cfg.tolerance
    if tol is not None and (
        not isinstance(tol, int | float) or isinstance(tol, bool) or not 0 <= tol < 1
    ):
        raise InputError(f"crf tolerance must lie in [0, 1) or be None, found {tol!r}")
    if not 0 <= cfg.active_min < 1:
        raise InputError(f"crf active_min must lie in [0, 1), found {cfg.active_min!r}")


def knn(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest other points of each point: (dist (N, k) float32, index (N, k) int64),
    by increasing distance.

    points: (N, 3), float32 or float64 (distances in float64 either way). With fewer than
    k + 1 points the missing neighbours are the point itself at distance 0 (they carry
    no message: see :func:`pairwise_weights`). With numba, by the grid of cubes of
    :mod:`.kernels` (ties to the lower index); without, by ``scipy.spatial.cKDTree``;
    both exact.
    """
    points = np.asarray(points)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    points = np.ascontiguousarray(points)
    n = len(points)
    kern = kernels.active()
    if kern is not None and n > k:
        grid = _knn_grid(points, k)
        if grid is not None:
            return kern.grid_knn(points, k, *grid, 4 * max(1, _threads()))
    return _knn_tree(points, k)


def _knn_tree(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`knn` by a cKDTree: the k + 1 nearest, less the point itself (or, when
    duplicates hide it, the furthest)."""
    from scipy.spatial import cKDTree

    n = len(points)
    kk = min(k + 1, n)
    tree = cKDTree(points)
    d, idx = tree.query(points, kk, workers=-1)
    d = np.asarray(d, np.float32).reshape(n, kk)
    idx = np.asarray(idx, np.int64).reshape(n, kk)
    drop = idx == np.arange(n)[:, None]
    drop[~drop.any(axis=1), -1] = True
    keep = ~drop
    d = d[keep].reshape(n, kk - 1)
    idx = idx[keep].reshape(n, kk - 1)
    if kk < k + 1:
        pad = k + 1 - kk
        d = np.hstack([d, np.zeros((n, pad), np.float32)])
        idx = np.hstack([idx, np.repeat(np.arange(n)[:, None], pad, axis=1)])
    return d, idx


def _knn_grid(points: np.ndarray, k: int):
    """The grid of cubes that :func:`knn`'s compiled search runs on (the arguments
    of ``grid_knn`` after ``points, k``), or None when the table of cubes would outweigh
    the points (then the KD-tree answers).

    The side of the cubes only sets the speed (the search widens until it is exact). It
    starts at ``4 e / sqrt(N)`` for the extent ``e`` between the 1st and 99th
    percentiles (a surface's spacing is about ``e / sqrt(N)``) and is rescaled, a few
    times at most, until the median point shares its cube with 4 to 32 points."""
    p = points.astype(np.float64)
    n = len(p)
    if not np.isfinite(p).all():
        return None
    budget = max(16.0 * n, 2.0**22)
    stride = max(1, n // 100_000)  # the side is chosen on a sample of the points
    sample = p[::stride]
    m = len(sample)
    lo, hi = np.percentile(sample, [1, 99], axis=0)
    extent = float((hi - lo).max())
    h = 4 * extent / np.sqrt(n) if extent > 0 else 1.0
    origin = p.min(axis=0)
    span = p.max(axis=0) - origin
    for attempt in range(8):
        dims = np.floor(span / h).astype(np.int64) + 1
        total = float(np.prod(dims.astype(np.float64)))
        if total > budget:
            return None
        if attempt == 7:
            break
        cells = np.minimum(np.floor((sample - origin) / h).astype(np.int64), dims - 1)
        key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        median = float(np.partition(cnt[inv.ravel()], m // 2)[m // 2]) * stride
        if 4 <= median <= 32:
            break
        h *= np.sqrt(16 / median)
    cells = np.minimum(np.floor((p - origin) / h).astype(np.int64), dims - 1)
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    count = np.bincount(key, minlength=int(total))
    order = np.argsort(key, kind="stable")
    first = np.zeros(int(total) + 1, np.int64)
    np.cumsum(count, out=first[1:])
    spts = np.ascontiguousarray(points[order])
    return origin, float(h), dims.astype(np.int64), first, spts, order.astype(np.int64)


def estimate_normals(points: np.ndarray, cell: float) -> np.ndarray:
    """Unit normals (N, 3) float32: the smallest principal axis of the points in each
    point's cube of side ``cell`` metres (one covariance per cube, from sums over its
    points; a cube of fewer than 3 points gets the normal its covariance gives, which
    only the normal kernel reads). points: (N, 3)."""
    p = np.asarray(points, np.float64)
    keys = np.floor(p / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inv = np.unique(flat, return_inverse=True)
    inv = inv.ravel()
    v = int(inv.max()) + 1
    cnt = np.bincount(inv, minlength=v).astype(np.float64)
    mean = (
        np.column_stack([np.bincount(inv, p[:, a], minlength=v) for a in range(3)]) / cnt[:, None]
    )
    d = p - mean[inv]
    cov = np.empty((v, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(inv, d[:, a] * d[:, b], minlength=v)
    _, vec = np.linalg.eigh(cov)
    return vec[:, :, 0].astype(np.float32)[inv]


def pair_features(
    neighbours: np.ndarray, normals: np.ndarray, colors: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """For each point's neighbours, ``|n_i . n_j|`` clipped to 1 and ``|c_i - c_j|^2``
    (None without colours): (N, k) float32 each. neighbours: (N, k); normals: (N, 3)
    unit; colors: (N, 3) or None."""
    n, k = neighbours.shape
    normals = np.asarray(normals)
    colors = None if colors is None else np.asarray(colors)
    nb = neighbours.astype(np.int32) if n < 2**31 else neighbours
    # one channel at a time: 1-D gathers are much cheaper than gathering (N, k, 3) rows
    cos = np.zeros((n, k), np.float32)
    for ch in range(3):
        v = np.ascontiguousarray(normals[:, ch], np.float32)
        cos += v.take(nb) * v[:, None]
    np.abs(cos, out=cos)
    np.minimum(cos, 1.0, out=cos)
    dc2 = None
    if colors is not None:
        dc2 = np.zeros((n, k), np.float32)
        for ch in range(3):
            v = np.ascontiguousarray(colors[:, ch], np.float32)
            diff = v.take(nb) - v[:, None]
            diff *= diff
            dc2 += diff
    return cos, dc2


def pairwise_weights(
    points: np.ndarray,
    dist: np.ndarray,
    neighbours: np.ndarray,
    normals: np.ndarray,
    colors: np.ndarray | None,
    config: CrfConfig,
    spacing: float,
    features: tuple[np.ndarray, np.ndarray | None] | None = None,
) -> np.ndarray:
    """w_ij of the module docstring for each point's neighbours: (N, k) float32.

    points: (N, 3); dist, neighbours: (N, k) from :func:`knn`; normals: (N, 3) unit;
    colors: (N, 3) uint8 or None (then the appearance kernel is position only);
    spacing: metres; features: :func:`pair_features` when already computed. A neighbour
    that is the point itself weighs 0.
    """
    n, k = neighbours.shape
    theta_p = config.position_scale * max(spacing, 1e-9)
    out = np.empty((n, k), np.float32)
    step = 262_144
    cos_all, dc2_all = features or pair_features(neighbours, normals, colors)
    for s in range(0, n, step):
        sl = slice(s, min(n, s + step))
        nb = neighbours[sl]
        gp = -(dist[sl].astype(np.float32) ** 2) / np.float32(2 * theta_p**2)
        gn = -2.0 * (1.0 - cos_all[sl]) / np.float32(2 * config.theta_normal**2)
        smooth = np.exp(gp + gn) * np.float32(config.w_smooth)
        if dc2_all is not None:
            gc = -dc2_all[sl] / np.float32(2 * config.theta_color**2)
            app = np.exp(gp + gc)
        else:
            app = np.exp(gp)
        w = app * np.float32(config.w_app) + smooth
        w[nb == np.arange(s, sl.stop)[:, None]] = 0.0
        out[sl] = w / np.float32(k)
    return out


def per_observation_log(probs: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``log P_i / max(n_i, 1)``, renormalised per row (log-softmax): (N, C) float32."""
    kern = kernels.active()
    if kern is not None:
        probs = np.ascontiguousarray(probs, np.float32)
        out = np.empty(probs.shape, np.float32)
        return kern.per_observation_log(
            probs, np.asarray(counts), np.float32(1.0), out, 4 * max(1, _threads())
        )
    lp = np.maximum(np.asarray(probs, np.float32), np.float32(1e-30))
    np.log(lp, out=lp)
    lp *= (1 / np.maximum(np.asarray(counts), 1)).astype(np.float32)[:, None]
    lp -= lp.max(axis=1, keepdims=True)
    lp -= np.log(np.exp(lp).sum(axis=1, keepdims=True))
    return lp


def from_per_observation(
    logq: np.ndarray, counts: np.ndarray, overwrite: bool = False
) -> np.ndarray:
    """Back to the fused scale: ``P ∝ exp(logq * max(n, 1))``, (N, C) float32
    (in ``logq``'s own memory with ``overwrite``, when it is float32)."""
    n_obs = np.maximum(np.asarray(counts), 1).astype(np.float32)[:, None]
    logq = np.asarray(logq, np.float32)
    x = np.multiply(logq, n_obs, out=logq if overwrite else None)
    x -= x.max(axis=1, keepdims=True)
    np.exp(x, out=x)
    x /= x.sum(axis=1, keepdims=True)
    return x


def _softmax_restricted(logits, rest, send, out=None):
    """Q of the columns of ``logits`` (N, A) when the rest of each row's mass is
    ``exp(rest)`` (N,) (None: no rest), times ``send`` (N, 1): (N, A) float32 (in
    ``out`` when given)."""
    if rest is None:  # every class is a column
        q = np.subtract(logits, logits.max(axis=1, keepdims=True), out=out)
        np.exp(q, out=q)
        q *= send / q.sum(axis=1, keepdims=True)
        return q
    m = np.maximum(logits.max(axis=1), rest)
    q = np.subtract(logits, m[:, None], out=out)
    np.exp(q, out=q)
    z = q.sum(axis=1) + np.exp(rest - m)
    q *= send / z[:, None]
    return q


def _logsumexp_rows(x: np.ndarray) -> np.ndarray:
    """log Σ_j exp(x_ij) per row of (N, B) (-inf for an empty or all -inf row): (N,)."""
    if x.shape[1] == 0:
        return np.full(len(x), -np.inf, np.float32)
    top = x.max(axis=1)
    safe = np.where(np.isfinite(top), top, 0).astype(np.float32)
    with np.errstate(divide="ignore"):
        return safe + np.log(np.exp(x - safe[:, None]).sum(axis=1))


def geometric_segments(
    dist: np.ndarray,
    neighbours: np.ndarray,
    normals: np.ndarray,
    colors: np.ndarray | None,
    members: np.ndarray,
    spacing: float,
    config: CrfConfig,
    features: tuple[np.ndarray, np.ndarray | None] | None = None,
) -> np.ndarray:
    """Segments of the cloud, whatever its labels: the connected components of the k-NN
    graph cut to the edges between members closer than ``segment_distance`` spacings,
    whose colours differ by at most ``segment_color`` (RGB distance; no test without
    colours) and whose normals meet at ``|n_i . n_j| >= segment_normal``.

    dist, neighbours: (N, k) from :func:`knn`; normals: (N, 3) unit; colors: (N, 3) or
    None; members: (N,) bool, the points that may join a segment; features:
    :func:`pair_features` when already computed. Returns (N,) int64
    segment ids, -1 for points outside any segment of ``segment_min_points`` or more.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    n, k = neighbours.shape
    keep = dist <= np.float32(config.segment_distance * spacing)
    keep &= members[:, None] & members[neighbours]
    keep &= neighbours != np.arange(n)[:, None]
    cos, dc2 = features or pair_features(neighbours, normals, colors)
    keep &= cos >= np.float32(config.segment_normal)
    if dc2 is not None:
        keep &= dc2 <= np.float32(config.segment_color**2)
    graph = csr_matrix(
        (keep.ravel().astype(np.int8), neighbours.ravel(), np.arange(0, n * k + 1, k)),
        shape=(n, n),
    )
    graph.eliminate_zeros()  # a stored 0 would still count as an edge
    _, seg = connected_components(graph, directed=False)
    size = np.bincount(seg)
    seg = seg.astype(np.int64)
    small = (size[seg] < config.segment_min_points) | ~members
    seg[small] = -1
    _, seg[~small] = np.unique(seg[~small], return_inverse=True)
    return seg


def _segment_operator(segments: np.ndarray, weight: float):
    """(N, G) CSR indicator of the segments and (N, 1) ``weight / (|S_i| - 1)`` (0 for
    points outside segments), for the segment message of :func:`mean_field`."""
    from scipy.sparse import csr_matrix

    n = len(segments)
    inside = segments >= 0
    g = int(segments.max()) + 1 if inside.any() else 0
    rows = np.flatnonzero(inside)
    ind = csr_matrix(
        (np.ones(len(rows), np.float32), (rows, segments[inside])), shape=(n, max(g, 1))
    )
    size = np.bincount(segments[inside], minlength=g)
    scale = np.zeros(n, np.float32)
    scale[inside] = np.float32(weight) / np.maximum(size[segments[inside]] - 1, 1)
    return ind, scale[:, None]


def mean_field(
    unary: np.ndarray,
    weights: np.ndarray,
    neighbours: np.ndarray,
    senders: np.ndarray,
    iterations: int,
    active_min: float,
    tolerance: float | None = None,
    segments: np.ndarray | None = None,
    segment_weight: float = 0.0,
) -> tuple[np.ndarray, dict[str, int]]:
    """Mean-field inference of the Potts CRF.

    unary: (N, C) log potentials ``u_i``; weights, neighbours: (N, k); senders: (N,) bool,
    the points whose Q enters the messages. ``log Q_i = u_i + m_i`` up to a normaliser,
    with ``m_i = Σ_j w_ij Q_j`` on the active classes (0 on the others), iterated from
    ``Q = softmax(u)``. The inactive classes receive no message, so their share of each
    row is carried as one log-sum-exp column. tolerance: stop before ``iterations`` once
    an update changes the labels (argmax) of at most this share of the N points (None:
    run every iteration; the first two updates always run). segments: (N,) int ids
    (-1: none, :func:`geometric_segments`); with ``segment_weight`` ``w_s`` > 0, every
    two points of a segment S are also joined by a Potts weight ``w_s / (|S| - 1)``, so
    the message gains ``w_s`` times the mean Q of the rest of the segment.

    Returns (``u + m`` (N, C) float32, the unnormalised log Q, and facts: ``active``
    classes, ``iterations`` run).
    """
    unary = np.asarray(unary, np.float32)
    n, c = unary.shape
    if iterations == 0 or n == 0 or not senders.any():
        return unary.copy(), {"active": 0, "iterations": 0}
    send = senders.astype(np.float32)[:, None]
    kern = kernels.active()
    if kern is not None:
        unary = np.ascontiguousarray(unary)
        send1 = np.ascontiguousarray(send[:, 0])
        chunks = 4 * max(1, _threads())
        q = np.empty_like(unary)
        top = kern.softmax_rows(unary, send1[:1], False, send1, q, chunks)  # softmax(u)
    else:
        q = _softmax_restricted(unary, None, send)  # softmax(u)
        top = q.max(axis=0)
    active = np.flatnonzero(top >= active_min)
    a = len(active)
    if a < c:
        inactive = np.setdiff1d(np.arange(c), active)
        ua = np.ascontiguousarray(unary[:, active])
        rest = _logsumexp_rows(unary[:, inactive])
        if kern is not None:
            rest = np.ascontiguousarray(rest, np.float32)
            q = np.empty_like(ua)
            kern.softmax_rows(ua, rest, True, send1, q, chunks)
        else:
            q = _softmax_restricted(ua, rest, send)
    else:
        ua, rest = unary, None
    weights = np.asarray(weights, np.float32)
    if kern is not None:
        logits, done = _mean_field_compiled(
            kern, ua, rest, q, send, weights, neighbours, iterations, tolerance, segments,
            segment_weight,
        )  # fmt: skip
    else:
        logits, done = _mean_field_sparse(
            ua, rest, q, send, weights, neighbours, iterations, tolerance, segments,
            segment_weight,
        )  # fmt: skip
    if a == c:
        return logits, {"active": a, "iterations": done}
    out = unary.copy()
    out[:, active] = logits
    return out, {"active": a, "iterations": done}


def _mean_field_sparse(
    ua, rest, q, send, weights, neighbours, iterations, tolerance, segments, segment_weight
):
    """The iterations of :func:`mean_field` by scipy.sparse products, from ``q`` (N, A),
    ``send`` (N, 1) times the softmax of ``ua`` (N, A) with ``rest`` (N,) or None (q is
    overwritten): (logits (N, A) float32, iterations run)."""
    from scipy.sparse import csr_matrix

    n, k = neighbours.shape
    w = csr_matrix((weights.ravel(), neighbours.ravel(), np.arange(0, n * k + 1, k)), shape=(n, n))
    seg_op = None
    if segments is not None and segment_weight > 0 and (segments >= 0).any():
        seg_op = _segment_operator(np.asarray(segments), segment_weight)
    labels = ua.argmax(axis=1)
    done = 0
    while True:
        msg = w @ q
        if seg_op is not None:
            ind, scale = seg_op
            msg += (ind @ (ind.T @ q) - q) * scale
        logits = np.add(ua, msg, out=q)  # the old Q is not needed any more
        del msg
        done += 1
        if done == iterations:
            break
        if tolerance is not None:
            new = logits.argmax(axis=1)
            changed = np.count_nonzero(new != labels)
            labels = new
            if done > 1 and changed <= tolerance * n:
                break
        q = _softmax_restricted(logits, rest, send, out=q)
    return logits, done


def _mean_field_compiled(
    kern, ua, rest, q, send, weights, neighbours, iterations, tolerance, segments, segment_weight
):
    """:func:`_mean_field_sparse` by the compiled gather of :mod:`.kernels`: one
    parallel pass an iteration computes the message, the logits, their softmax and the
    labels that changed."""
    n = len(ua)
    ua = np.ascontiguousarray(ua, np.float32)
    weights = np.ascontiguousarray(weights, np.float32)
    neighbours = np.ascontiguousarray(neighbours)
    has_rest = rest is not None
    rest = np.ascontiguousarray(rest, np.float32) if has_rest else np.zeros(1, np.float32)
    send1 = np.ascontiguousarray(send[:, 0], np.float32)
    use_seg = segments is not None and segment_weight > 0 and (segments >= 0).any()
    if use_seg:
        seg = np.ascontiguousarray(segments, np.int64)
        inside = seg >= 0
        g = int(seg.max()) + 1
        size = np.bincount(seg[inside], minlength=g)
        scale = np.zeros(n, np.float32)
        scale[inside] = np.float32(segment_weight) / np.maximum(size[seg[inside]] - 1, 1)
    else:
        seg = np.full(n, -1, np.int64)
        g = 0
        scale = np.zeros(n, np.float32)
    no_sums = np.zeros((1, ua.shape[1]), np.float32)
    chunks = 4 * max(1, _threads())
    logits = np.empty_like(q)
    q_new = np.empty_like(q)
    labels = ua.argmax(axis=1)
    done = 0
    while True:
        sums = kern.segment_sums(q, seg, g) if use_seg else no_sums
        last = done + 1 == iterations
        changed = kern.mean_field_step(
            ua, rest, has_rest, send1, weights, neighbours, q, seg, sums, scale, logits,
            q_new, labels, not last, chunks,
        )  # fmt: skip
        done += 1
        if last:
            break
        if tolerance is not None and done > 1 and changed <= tolerance * n:
            break
        q, q_new = q_new, q
    return logits, done


def _threads() -> int:
    try:
        import numba

        return int(numba.get_num_threads())
    except ImportError:  # pragma: no cover
        return 1


def crf_regularise(
    points: np.ndarray,
    probs: np.ndarray,
    counts: np.ndarray,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    config: CrfConfig | None = None,
    timings: dict[str, list[float]] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Regularise fused probabilities with the k-NN CRF (module docstring).

    points: (N, 3) float; probs: (N, C) fused probabilities (rows sum to 1); counts: (N,)
    observations per point (0 = never seen); colors: (N, 3) uint8 RGB or None; normals:
    (N, 3) or None (estimated from the k-NN); timings: a dict that receives, per stage
    (order, knn, normals, kernels, unary, segments, mean_field, output), [wall, CPU]
    seconds (``time.perf_counter``, ``time.process_time``).
    Returns (probs' (N, C) float32, rows summing to 1; rows of unobserved points as given)
    and facts for the summary: spacing, active classes, points whose label changed.
    """
    cfg = config or CrfConfig()
    points = np.asarray(points, np.float32)
    check_shape("points", points, (None, 3))
    n = len(points)
    probs = np.asarray(probs, np.float32)
    if probs.ndim != 2 or probs.shape[0] != n:
        raise ShapeError(f"probs: expected shape (N={n}, C), found {probs.shape}")
    check_shape("counts", np.asarray(counts), (n,))
    if colors is not None:
        check_shape("colors", np.asarray(colors), (n, 3))
    if normals is not None:
        check_shape("normals", np.asarray(normals), (n, 3))
    counts = np.asarray(counts)
    if n < 2:
        return probs.copy(), {"points": n, "changed": 0}
    if n < COMPILED_MIN_POINTS and kernels.compiled():
        # starting the kernels' threads costs more than a small cloud's whole CRF
        with kernels.numpy_only():
            return crf_regularise(points, probs, counts, colors, normals, cfg, timings)
    clock = _Stages(timings)
    # work in a spatial order (by 0.25 m cubes): neighbours then sit in nearby rows, which
    # makes the k-NN queries, the gathers and the sparse products cache-friendly
    cube = np.floor(points / np.float32(0.25)).astype(np.int64)
    cube -= cube.min(axis=0)
    span = cube.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) < 2.0**62:  # one key: a cheaper sort
        key = (cube[:, 0] * span[1] + cube[:, 1]) * span[2] + cube[:, 2]
        order = np.argsort(key, kind="stable")
    else:
        order = np.lexsort((cube[:, 2], cube[:, 1], cube[:, 0]))
    del cube
    args = (
        points[order],
        probs[order],
        counts[order],
        None if colors is None else np.asarray(colors)[order],
        None if normals is None else np.asarray(normals)[order],
    )
    clock.lap("order")
    logq, seen, facts = _crf_ordered(*args, cfg, clock)
    kern = kernels.active()
    if kern is not None:  # one pass: the output rows, in the caller's order
        del args
        result = np.empty(logq.shape, np.float32)
        probs = np.ascontiguousarray(probs)
        changed = kern.finish(
            logq, np.ascontiguousarray(counts[order]), probs, seen, order, result,
            4 * max(1, _threads()),
        )  # fmt: skip
    else:
        out = from_per_observation(logq, args[2], overwrite=True)
        if not seen.all():
            out[~seen] = args[1][~seen]
        changed = int(np.count_nonzero((out.argmax(axis=1) != args[1].argmax(axis=1)) & seen))
        del args
        result = np.empty_like(out)
        result[order] = out
    clock.lap("output")
    facts["changed"] = int(changed)
    return result, facts


def _pair_terms_compiled(kern, dist, nb, normals, colors, seen, spacing, cfg: CrfConfig):
    """:func:`pairwise_weights` and the edges :func:`geometric_segments` keeps, in one
    compiled pass: (weights (N, k) float32, edges (N, k) bool)."""
    has_colors = colors is not None
    col = np.ascontiguousarray(colors, np.float32) if has_colors else np.zeros((1, 3), np.float32)
    theta_p = cfg.position_scale * max(spacing, 1e-9)
    f = np.float32
    return kern.pair_terms(
        np.ascontiguousarray(dist, np.float32), np.ascontiguousarray(nb),
        np.ascontiguousarray(normals, np.float32), col, has_colors,
        np.ascontiguousarray(seen), f(2 * theta_p**2), f(2 * cfg.theta_color**2),
        f(2 * cfg.theta_normal**2), f(cfg.w_app), f(cfg.w_smooth),
        f(cfg.segment_distance * spacing), f(cfg.segment_normal), f(cfg.segment_color**2),
        4 * max(1, _threads()),
    )  # fmt: skip


class _Stages:
    """Adds the wall and CPU seconds since the last lap to ``timings[stage]``."""

    def __init__(self, timings: dict[str, list[float]] | None) -> None:
        self.timings = timings
        self.last = (time.perf_counter(), time.process_time())

    def lap(self, stage: str) -> None:
        if self.timings is None:
            return
        now = (time.perf_counter(), time.process_time())
        acc = self.timings.setdefault(stage, [0.0, 0.0])
        acc[0] += now[0] - self.last[0]
        acc[1] += now[1] - self.last[1]
        self.last = now


def _crf_ordered(points, probs, counts, colors, normals, cfg: CrfConfig, clock: _Stages):
    """:func:`crf_regularise` on arrays already in spatial order, up to the output:
    (the mean field's log Q (N, C), the observed points (N,) bool, facts)."""
    n = len(points)
    dist, nb = knn(points, cfg.k)
    first = dist[:, 0]
    spacing = float(np.median(first[first > 0])) if (first > 0).any() else 0.0
    clock.lap("knn")
    if normals is None:
        normals = estimate_normals(points, cfg.normal_cell * max(spacing, 1e-6))
    else:
        normals = np.asarray(normals, np.float32)
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    clock.lap("normals")
    seen = counts > 0
    kern = kernels.active()
    if kern is not None:
        weights, edges = _pair_terms_compiled(kern, dist, nb, normals, colors, seen, spacing, cfg)
    else:
        features = pair_features(nb, normals, colors)
        weights = pairwise_weights(points, dist, nb, normals, colors, cfg, spacing, features)
    clock.lap("kernels")
    unary = per_observation_log(probs, counts)
    if cfg.unary_weight != 1:
        unary *= np.float32(cfg.unary_weight)
    clock.lap("unary")
    segments = None
    if kern is not None:
        if cfg.w_segment > 0:
            segments = kern.union_segments(nb, edges, seen, cfg.segment_min_points)
        del edges
    else:
        if cfg.w_segment > 0:
            segments = geometric_segments(dist, nb, normals, colors, seen, spacing, cfg, features)
        del features
    clock.lap("segments")
    logq, mf = mean_field(
        unary,
        weights,
        nb,
        seen,
        cfg.iterations,
        cfg.active_min,
        cfg.tolerance,
        segments,
        cfg.w_segment,
    )
    del unary
    clock.lap("mean_field")
    return (
        logq,
        seen,
        {
            "points": n,
            "spacing": round(spacing, 5),
            "active_classes": mf["active"],
            "iterations": mf["iterations"],
            "segments": 0 if segments is None else int(segments.max() + 1),
        },
    )
