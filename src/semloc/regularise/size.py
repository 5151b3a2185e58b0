"""A prior on object dimensions: each segment's class beliefs are re-weighted by how well
its three dimensions (and its height above the floor) fit each plausible class, and the
clustering is redone.

After the labelled points are clustered into segments (:func:`semloc.objects.cluster_objects`,
one per connected group of points of one word, with ``describe``'s parameters), each
segment gets four measurements ``d = (L, W, H, B)``:

* with the direction opposite to gravity ``up`` (given, or the normal of the floor-labelled
  points, :func:`semloc.descriptors.graph.estimate_up`): ``H`` its vertical extent,
  ``L >= W`` its extents along the principal axes of its points projected on the
  horizontal plane, and ``B`` the height of its lowest point above the floor (the median
  height of the floor-labelled points);
* without a usable floor: its three principal extents, largest first, compared with the
  class's three dimensions sorted the same way, and no ``B``.

Each class ``c`` has a prior (:data:`DIMENSION_PRIORS`, real-world dimensions of the
objects, see there) of typical dimensions ``mu_c = (L, W, H)`` with log-spreads
``s_c``, and a typical bottom height ``b_c`` with spread ``t_c`` in metres. The
log-likelihood of the segment under ``c`` is a Gaussian on the log-dimensions and on
the bottom height, each squared z-score capped at ``z_max^2`` (a segment is often a
partial view, or two objects touching, so a very wrong dimension costs a bounded
amount)::

    z_j = (log(d_j + m) - log(mu_cj + m)) / s_cj          (j = L, W, H; m = measure_floor)
    z_B = (B - b_c) / t_c
    log N(d | c) = sum_j -min(z_j^2, z_max^2) / 2  -  min(z_B^2, z_max^2) / 2
                   [ - sum_j log s_cj - log t_c   with ``normalise`` ]

(``m``, 5 cm by default, stands for the noise and spacing that make a thin object
look some centimetres thick, so a 1 cm and a 3 cm thickness are alike.) The segment's
candidate classes ``K`` are its ``candidates`` most likely ones by the mean over its
points of the per-observation log-probability (``log P / max(n, 1)``, see :mod:`.crf`).
Bayes-style, each of its points' per-observation log-probabilities gains

    Δ_c = max(-max_penalty, weight * (log N(d | c) - max_{c' in K} log N(d | c')))   c in K
    Δ_c = min_{c' in K} Δ_c'                                                       c not in K

so the candidate whose dimensions fit best loses nothing, and the frames' evidence and
the dimensions are weighed on the scale of one frame. The segments are then clustered
again from the new labels, ``rounds`` times in all; each round's Δ is computed afresh
from the fusion's own log-probabilities (nothing is counted twice), and a point that no
longer lies in a segment keeps the Δ of the last round it did. Structure (wall, floor,
ceiling) forms no segments but has a (broad) prior, so it can be a candidate: a
chair-labelled stretch of wall becomes wall. The output is back on the fused scale
(``P ∝ exp(n * per-observation log P)``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..configs import to_json
from ..errors import InputError, ShapeError, check_shape
from ..geometry import plane_frame
from ..labels import FLOOR, SUNRGBD37

INF = float("inf")


def _positive(owner: str, name: str, v: Any) -> None:
    if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v < INF:
        raise InputError(f"{owner} {name} must be a positive number, found {v!r}")


@dataclass(frozen=True)
class ClassDimensions:
    """The dimension prior of one class: typical length, width (the two horizontal
    extents, length >= width) and height in metres, with the spread of each as the
    standard deviation of its natural log (``spread``: one number for all three, or
    (length, width, height)); the typical height of its lowest point above the floor
    (``bottom``, metres) and that height's spread (``bottom_spread``, metres)."""

    length: float
    width: float
    height: float
    spread: float | tuple[float, float, float] = 0.35
    bottom: float = 0.0
    bottom_spread: float = 0.15

    def __post_init__(self) -> None:
        for name in ("length", "width", "height", "bottom_spread"):
            _positive("dimension prior", name, getattr(self, name))
        b = self.bottom
        if not isinstance(b, int | float) or isinstance(b, bool) or not 0 <= b < INF:
            raise InputError(f"dimension prior bottom must be a number >= 0, found {b!r}")
        if self.width > self.length:
            raise InputError(
                f"dimension prior width must not exceed length, found {self.width} > {self.length}"
            )
        for v in self.spreads:
            _positive("dimension prior", "spread", v)

    @property
    def spreads(self) -> tuple[float, float, float]:
        s = self.spread
        if isinstance(s, tuple | list):
            if len(s) != 3:
                raise InputError(f"dimension prior spread must be 1 or 3 numbers, found {s!r}")
            return (s[0], s[1], s[2])
        return (s, s, s)


D = ClassDimensions

#: Real-world dimension priors by class (metres): typical length x width (horizontal,
#: length >= width) x height of one object, the log-spread of each, and the height of its
#: lowest point above the floor. They come from common furniture and building sizes
#: (a door 0.9 x 2.05 m, a bed 2.0 x 1.4 m, a seat 0.45 m high under a 0.85 m chair, a
#: table or desk top at 0.75 m, a counter or kitchen base cabinet 0.9 m high and 0.6 m
#: deep, a refrigerator 0.6-0.7 m square and 1.7-1.9 m tall, a picture a few centimetres
#: thick hanging at eye level, a whiteboard 1.2 x 1.8 m from 0.9 m up), not from any data
#: set. Wall-hung flat objects (picture, whiteboard, mirror, television, window, blinds,
#: curtain, door) have a width of a few centimetres: their thickness. The spreads are wide
#: (0.3-0.6: a factor 1.35-1.8 at one sigma) where a class varies (lamps, shelves, boxes)
#: or is often seen in part or merged with its neighbours. Structure has broad priors: it
#: only competes when an object-labelled segment looks like a stretch of wall or floor.
DIMENSION_PRIORS: dict[str, ClassDimensions] = {
    "wall": D(3.5, 0.05, 2.5, (0.7, 0.8, 0.5), 0.0, 0.6),
    "floor": D(3.5, 2.5, 0.02, (0.7, 0.7, 0.8), 0.0, 0.1),
    "cabinet": D(0.9, 0.5, 0.9, (0.5, 0.35, 0.45), 0.1, 0.5),
    "bed": D(2.0, 1.4, 0.6, (0.15, 0.3, 0.35), 0.0, 0.15),
    "chair": D(0.55, 0.5, 0.85, (0.25, 0.25, 0.25), 0.0, 0.15),
    "sofa": D(2.0, 0.9, 0.85, (0.3, 0.2, 0.2), 0.0, 0.15),
    "table": D(1.4, 0.85, 0.75, (0.4, 0.35, 0.25), 0.0, 0.2),
    "door": D(0.9, 0.05, 2.05, (0.25, 0.6, 0.12), 0.0, 0.15),
    "window": D(1.2, 0.1, 1.3, (0.4, 0.7, 0.35), 0.9, 0.4),
    "bookshelf": D(0.9, 0.33, 1.8, (0.35, 0.3, 0.3), 0.0, 0.2),
    "picture": D(0.6, 0.03, 0.5, (0.45, 0.6, 0.45), 1.2, 0.35),
    "counter": D(2.4, 0.6, 0.9, (0.5, 0.2, 0.15), 0.0, 0.2),
    "blinds": D(1.2, 0.05, 1.4, (0.4, 0.6, 0.35), 0.8, 0.4),
    "desk": D(1.4, 0.7, 0.75, (0.25, 0.2, 0.15), 0.0, 0.2),
    "shelves": D(1.0, 0.35, 1.2, (0.4, 0.4, 0.5), 0.3, 0.5),
    "curtain": D(1.6, 0.1, 2.2, (0.45, 0.6, 0.2), 0.2, 0.3),
    "dresser": D(1.2, 0.5, 0.9, (0.3, 0.2, 0.2), 0.0, 0.15),
    "pillow": D(0.6, 0.4, 0.15, (0.3, 0.3, 0.4), 0.5, 0.2),
    "mirror": D(0.6, 0.03, 0.9, (0.45, 0.6, 0.45), 0.9, 0.4),
    "floor_mat": D(1.5, 0.9, 0.01, (0.45, 0.45, 0.6), 0.0, 0.05),
    "clothes": D(0.6, 0.4, 0.5, (0.5, 0.5, 0.6), 0.6, 0.5),
    "books": D(0.4, 0.2, 0.25, (0.6, 0.35, 0.3), 0.9, 0.5),
    "refridgerator": D(0.7, 0.65, 1.8, (0.15, 0.15, 0.15), 0.0, 0.1),
    "television": D(1.1, 0.08, 0.65, (0.3, 0.6, 0.3), 0.8, 0.4),
    "paper": D(0.3, 0.21, 0.01, (0.4, 0.4, 0.6), 0.75, 0.3),
    "towel": D(0.5, 0.1, 0.7, (0.35, 0.6, 0.35), 0.7, 0.4),
    "ceiling": D(3.5, 2.5, 0.02, (0.7, 0.7, 0.8), 2.6, 0.4),
    "shower_curtain": D(1.5, 0.1, 1.9, (0.3, 0.6, 0.15), 0.2, 0.2),
    "box": D(0.45, 0.35, 0.3, (0.5, 0.5, 0.5), 0.3, 0.5),
    "whiteboard": D(1.8, 0.03, 1.2, (0.3, 0.6, 0.25), 0.9, 0.2),
    "person": D(0.5, 0.3, 1.7, (0.25, 0.3, 0.2), 0.0, 0.15),
    "night_stand": D(0.5, 0.4, 0.6, (0.2, 0.2, 0.2), 0.0, 0.1),
    "toilet": D(0.7, 0.4, 0.75, (0.15, 0.15, 0.15), 0.0, 0.1),
    "sink": D(0.6, 0.45, 0.2, (0.3, 0.3, 0.5), 0.7, 0.2),
    "lamp": D(0.35, 0.35, 0.6, (0.4, 0.4, 0.6), 0.4, 0.5),
    "bathtub": D(1.7, 0.75, 0.55, (0.1, 0.15, 0.15), 0.0, 0.1),
    "bag": D(0.45, 0.25, 0.4, (0.35, 0.4, 0.35), 0.3, 0.4),
}
del D

#: The table :func:`size_prior_weighting` uses by default (the name of earlier versions).
SIZE_PRIORS = DIMENSION_PRIORS


@dataclass(frozen=True)
class SizePriorConfig:
    """Settings of :func:`size_prior_weighting` (module docstring).

    weight: w, nats of per-observation log-probability per nat of dimension
        log-likelihood (0.3).
    candidates: the classes re-weighted per segment, its most likely ones (2: the
        label and its runner-up).
    rounds: cluster-weight rounds (2).
    z_max: cap on each z-score (2.5: a dimension costs at most 3.1 nats).
    max_penalty: largest Δ, nats per observation (4.0).
    measure_floor: m, metres added to every dimension before its log (0.05).
    bottom: use the height above the floor when the floor is known (True).
    normalise: include the Gaussians' normalising terms ``-log s`` and ``-log t``
        (False: the spreads are hand-set widths, and with their terms a class with tight
        spreads would win every segment that fits two classes about equally well).
    priors: class name -> :class:`ClassDimensions` (None: :data:`DIMENSION_PRIORS`); a
        candidate class missing from the table scores as the best candidate does.
    """

    weight: float = 0.3
    candidates: int = 2
    rounds: int = 2
    z_max: float = 2.5
    max_penalty: float = 4.0
    measure_floor: float = 0.05
    bottom: bool = True
    normalise: bool = False
    priors: Mapping[str, ClassDimensions] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("weight", "z_max", "max_penalty", "measure_floor"):
            _positive("size prior", name, getattr(self, name))
        for name, least in (("rounds", 1), ("candidates", 2)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < least:
                raise InputError(f"size prior {name} must be an integer >= {least}, found {v!r}")
        for name in ("bottom", "normalise"):
            v = getattr(self, name)
            if not isinstance(v, bool):
                raise InputError(f"size prior {name} must be true or false, found {v!r}")
        if self.priors is not None:
            if not isinstance(self.priors, Mapping):
                raise InputError(
                    f"size prior priors must map class names to ClassDimensions, found "
                    f"{type(self.priors).__name__}"
                )
            for k, v in self.priors.items():
                if k not in SUNRGBD37:
                    raise InputError(f"size prior priors: unknown class {k!r}")
                if not isinstance(v, ClassDimensions):
                    raise InputError(
                        f"size prior priors[{k!r}] must be a ClassDimensions, found "
                        f"{type(v).__name__}"
                    )

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON values; ``priors`` as ``"default"`` or ``"custom"``."""
        doc = to_json(self)
        doc["priors"] = "default" if self.priors is None else "custom"
        return doc


def prior_table(
    priors: Mapping[str, ClassDimensions] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The priors as arrays by sunrgbd37 id (row 0 and classes without a prior: NaN):
    (mu (38, 3) metres as (L, W, H), log-spreads (38, 3), bottom (38,), bottom spread
    (38,), has (38,) bool)."""
    priors = DIMENSION_PRIORS if priors is None else priors
    n = len(SUNRGBD37) + 1
    mu = np.full((n, 3), np.nan)
    s = np.full((n, 3), np.nan)
    b = np.full(n, np.nan)
    t = np.full(n, np.nan)
    for name, p in priors.items():
        i = SUNRGBD37.index(name) + 1
        mu[i] = (p.length, p.width, p.height)
        s[i] = p.spreads
        b[i], t[i] = p.bottom, p.bottom_spread
    return mu, s, b, t, ~np.isnan(b)


def dimension_log_likelihood(
    dims: np.ndarray,
    bottom: np.ndarray | None,
    config: SizePriorConfig,
    *,
    gravity: bool = True,
) -> np.ndarray:
    """``log N(d | c)`` of the module docstring for every segment and class.

    dims: (M, 3) metres, (L, W, H) with ``gravity``, else the three principal extents in
    any order (sorted here, as are the priors'); bottom: (M,) metres above the floor, or
    None (no bottom term; NaN rows likewise). Returns (M, 38) float64 by sunrgbd37 id,
    NaN in column 0 and for classes without a prior."""
    mu, s, b, t, has = prior_table(config.priors)
    dims = np.asarray(dims, np.float64)
    m = config.measure_floor
    if not gravity:
        dims = -np.sort(-dims, axis=1)
        order = np.argsort(-np.where(np.isnan(mu), -1, mu), axis=1, kind="stable")
        mu = np.take_along_axis(mu, order, axis=1)
        s = np.take_along_axis(s, order, axis=1)
    z = (np.log(dims[:, None, :] + m) - np.log(mu[None] + m)) / s[None]
    z2 = np.minimum(z**2, config.z_max**2)
    norm = config.normalise
    ll = (-z2 / 2 - (np.log(s[None]) if norm else 0)).sum(axis=2)
    if bottom is not None and gravity:
        bottom = np.asarray(bottom, np.float64)
        zb2 = np.minimum(((bottom[:, None] - b[None]) / t[None]) ** 2, config.z_max**2)
        lb = -zb2 / 2 - (np.log(t[None]) if norm else 0)
        ll = ll + np.where(np.isnan(bottom)[:, None], 0.0, lb)
    ll[:, ~has] = np.nan
    return ll


def segment_dimensions(
    points: np.ndarray,
    point_object: np.ndarray,
    m: int,
    up: np.ndarray | None,
    floor_level: float | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(dims (M, 3), bottom (M,) or None) of the ``m`` segments of ``point_object`` (N,)
    (ids, -1 outside): with ``up`` (3,), (L, W, H) as in the module docstring and the
    lowest point's height above ``floor_level`` (None: no bottom); without, the three
    principal extents, largest first."""
    from ..objects import object_geometry

    if up is None:
        objs = object_geometry(points, point_object, np.zeros(m, np.int16))
        return objs.extents, None
    e1, e2, up = plane_frame(up)
    sel = point_object >= 0
    p = np.asarray(points, np.float64)[sel]
    o = point_object[sel]
    hz = p @ up
    xy = np.column_stack([p @ e1, p @ e2])
    cnt = np.maximum(np.bincount(o, minlength=m), 1)
    mean = np.column_stack([np.bincount(o, xy[:, k], minlength=m) for k in range(2)]) / cnt[:, None]
    d = xy - mean[o]
    cxx = np.bincount(o, d[:, 0] ** 2, minlength=m) / cnt
    cyy = np.bincount(o, d[:, 1] ** 2, minlength=m) / cnt
    cxy = np.bincount(o, d[:, 0] * d[:, 1], minlength=m) / cnt
    ang = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # the major axis of each 2 x 2 covariance
    c, s = np.cos(ang)[o], np.sin(ang)[o]
    u = d[:, 0] * c + d[:, 1] * s
    v = -d[:, 0] * s + d[:, 1] * c
    order = np.argsort(o, kind="stable")
    starts = np.searchsorted(o[order], np.arange(m))
    cols = np.column_stack([u, v, hz])[order]
    lo = np.minimum.reduceat(cols, starts, axis=0)
    hi = np.maximum.reduceat(cols, starts, axis=0)
    ext = hi - lo
    horiz = -np.sort(-ext[:, :2], axis=1)
    dims = np.column_stack([horiz, ext[:, 2]])
    bottom = None if floor_level is None else np.maximum(lo[:, 2] - floor_level, 0.0)
    return dims, bottom


def floor_frame(
    points: np.ndarray, labels: np.ndarray, up: np.ndarray | None = None
) -> tuple[np.ndarray | None, float | None]:
    """(up (3,) or None, floor level or None): ``up`` as given or estimated from the points
    labelled floor (``labels``: (N,) sunrgbd37 ids); the floor level is the median height
    of the floor points along it (None with fewer than 50 of them)."""
    from ..descriptors.graph import estimate_up

    floor = np.asarray(labels) == FLOOR
    if up is None:
        up = estimate_up(points, floor)
        if up is None:
            return None, None
    up = np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    if floor.sum() < 50:
        return up, None
    return up, float(np.median(np.asarray(points, np.float64)[floor] @ up))


def segment_shift(mean_logp: np.ndarray, ll: np.ndarray, config: SizePriorConfig) -> np.ndarray:
    """Δ (M, 37) of the module docstring. mean_logp: (M, 37) mean per-observation
    log-probability of each segment's points; ll: (M, 38) from
    :func:`dimension_log_likelihood` (NaN: no prior, treated as the best candidate's)."""
    c = mean_logp.shape[1]
    k = min(config.candidates, c)
    cand = np.argpartition(-mean_logp, k - 1, axis=1)[:, :k]  # (M, k) class indices 0..36
    llk = np.take_along_axis(ll[:, 1:], cand, axis=1)
    best = np.nanmax(np.where(np.isnan(llk), -np.inf, llk), axis=1, keepdims=True)
    best = np.where(np.isfinite(best), best, 0.0)
    llk = np.where(np.isnan(llk), best, llk)
    dk = np.maximum(-config.max_penalty, config.weight * (llk - best))
    out = np.repeat(dk.min(axis=1, keepdims=True), c, axis=1)
    np.put_along_axis(out, cand, dk, axis=1)
    return out


def size_prior_weighting(
    points: np.ndarray,
    probs: np.ndarray,
    counts: np.ndarray,
    config: SizePriorConfig | None = None,
    *,
    distance: float | None = None,
    min_points: int | None = None,
    up: np.ndarray | None = None,
    segments: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Re-weight each segment's class beliefs by :data:`DIMENSION_PRIORS` (module
    docstring).

    points: (N, 3); probs: (N, 37) fused sunrgbd37 probabilities; counts: (N,)
    observations (0: never seen, unlabelled); distance, min_points: clustering
    parameters (default: ``describe``'s, from the cloud's spacing); up: (3,) the
    direction opposite to gravity (default: estimated from the floor-labelled points;
    without a floor the segments' principal extents are used); segments: (N,) fixed
    segment ids (-1: none) to weigh instead of clustering the labels, in one round (e.g.
    the CRF's :func:`.crf.geometric_segments`; they did worse, docs/benchmarks.md).
    Returns (probs' (N, 37) float32) and facts: segments and re-weighted segments (whose
    best candidate changed) per round, points relabelled, whether gravity was used.
    """
    from scipy.sparse import csr_matrix

    from ..labels import labels_to_words
    from ..objects import ObjectConfig, cluster_objects, resolve_params
    from .crf import from_per_observation, per_observation_log

    cfg = config or SizePriorConfig()
    points = np.asarray(points, np.float64)
    check_shape("points", points, (None, 3))
    probs = np.asarray(probs, np.float32)
    if probs.shape != (len(points), len(SUNRGBD37)):
        raise ShapeError(
            f"probs: expected shape ({len(points)}, {len(SUNRGBD37)}), found {probs.shape}"
        )
    counts = np.asarray(counts)
    check_shape("counts", counts, (len(points),))
    if not np.isfinite(points).all():
        raise InputError("size prior: points must be finite")
    if up is not None:
        check_shape("up", np.asarray(up), (3,))
        norm = float(np.linalg.norm(np.asarray(up, np.float64)))
        if not np.isfinite(norm) or norm < 1e-9:
            raise InputError(f"size prior: up must be a finite non-zero vector, found {up!r}")
    d0, m0, _ = resolve_params(points, ObjectConfig())
    distance = d0 if distance is None else distance
    min_points = m0 if min_points is None else min_points
    if not (isinstance(distance, int | float | np.floating) and 0 < float(distance) < INF):
        raise InputError(f"size prior: distance must be a positive number, found {distance!r}")
    seen = counts > 0
    logp0 = per_observation_log(probs, counts)
    before = np.where(seen, logp0.argmax(axis=1) + 1, 0)
    up, floor_level = floor_frame(points, before, up)
    if not cfg.bottom:
        floor_level = None
    shift = np.zeros(probs.shape, np.float32)
    labels = before
    rounds = []
    for _ in range(cfg.rounds if segments is None else 1):
        if segments is None:
            words = labels_to_words(labels)
            objects, point_object = cluster_objects(points, words, distance, min_points)
            m = len(objects)
        else:
            seg = np.asarray(segments)
            check_shape("segments", seg, (len(points),))
            if not np.issubdtype(seg.dtype, np.integer):
                raise InputError(f"size prior: segments must be integer ids, found {seg.dtype}")
            point_object = np.where(seen, seg.astype(np.int64), -1)
            inside = point_object >= 0
            ids, point_object[inside] = np.unique(point_object[inside], return_inverse=True)
            m = len(ids)
        if m == 0:
            rounds.append({"segments": 0, "reweighted": 0})
            break
        has = point_object >= 0
        o = point_object[has]
        dims, bottom = segment_dimensions(points, point_object, m, up, floor_level)
        ll = dimension_log_likelihood(dims, bottom, cfg, gravity=up is not None)
        cnt = np.bincount(o, minlength=m).astype(np.float64)
        ind = csr_matrix((np.ones(len(o)), (o, np.arange(len(o)))), shape=(m, len(o)))
        mean_logp = (ind @ logp0[has].astype(np.float64)) / cnt[:, None]
        delta = segment_shift(mean_logp, ll, cfg)
        moved = (mean_logp + delta).argmax(axis=1) != mean_logp.argmax(axis=1)
        rounds.append({"segments": m, "reweighted": int(moved.sum())})
        shift[has] = delta[o]
        labels = np.where(seen, (logp0 + shift).argmax(axis=1) + 1, 0)
    out = from_per_observation(logp0 + shift, counts)
    out[~seen] = probs[~seen]
    after = np.where(seen, out.argmax(axis=1) + 1, 0)
    return out, {
        "rounds": rounds,
        "relabelled": int((after != before).sum()),
        "gravity": up is not None,
        "floor_level": None if floor_level is None else round(floor_level, 4),
        "distance": round(float(distance), 5),
        "min_points": int(min_points),
    }
