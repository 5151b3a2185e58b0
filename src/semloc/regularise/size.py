"""A prior on object size: labels whose segments are far too big or too small for the
class are down-weighted, and the clustering is redone.

After the labelled points are clustered into segments (:func:`semloc.objects.cluster_objects`,
one per connected group of points of one word, with ``describe``'s parameters), each
segment's *length* ``e`` (its largest extent along its principal axes) is compared with
the range ``[lo, hi]`` of its class in :data:`SIZE_PRIORS`. Outside the range, its
points' per-observation log-probability of that class (``log P / max(n, 1)``, see
:mod:`.crf`) is lowered by the Gaussian penalty

    ``δ = log(e / hi)`` if ``e > hi``, ``log(lo / e)`` if ``e < lo`` (else no penalty),
    ``penalty = min(max_penalty, δ^2 / (2 σ^2))``  (nats per observation),

so the next most likely class takes over where the network was unsure, and a segment
the frames agree on firmly keeps its label. The segments are then clustered again from
the new labels, ``rounds`` times in all (a point is penalised at most once for each
class, so a label the frames hold by more than ``max_penalty`` survives). Structure
(wall, floor, ceiling) forms no segments and has no prior. The output is back on the fused scale
(``P ∝ exp(n * per-observation log P)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, ShapeError, check_shape
from ..labels import SUNRGBD37

INF = float("inf")

#: (shortest, longest) plausible length in metres of a segment of each class: its largest
#: extent. Generous, because several objects of a class standing close together form one
#: segment (books along a shelf, counters in a row) and partial views make segments short;
#: lower bounds only where even a partial view is long (beds, bathtubs, sofas).
SIZE_PRIORS: dict[str, tuple[float, float]] = {
    "cabinet": (0.25, 3.0),
    "bed": (0.8, 2.7),
    "chair": (0.25, 1.3),
    "sofa": (0.5, 3.2),
    "table": (0.3, 3.0),
    "door": (0.3, 2.5),
    "window": (0.2, 3.5),
    "bookshelf": (0.3, 3.0),
    "picture": (0.1, 1.6),
    "counter": (0.3, 4.5),
    "blinds": (0.2, 3.5),
    "desk": (0.4, 2.5),
    "shelves": (0.3, 3.0),
    "curtain": (0.3, 4.0),
    "dresser": (0.4, 2.2),
    "pillow": (0.15, 1.0),
    "mirror": (0.15, 2.0),
    "floor_mat": (0.3, 3.0),
    "clothes": (0.1, 1.6),
    "books": (0.05, 1.6),
    "refridgerator": (0.4, 2.1),
    "television": (0.25, 2.0),
    "paper": (0.05, 0.8),
    "towel": (0.1, 1.3),
    "shower_curtain": (0.4, 2.4),
    "box": (0.1, 1.2),
    "whiteboard": (0.3, 3.5),
    "person": (0.3, 2.1),
    "night_stand": (0.25, 1.0),
    "toilet": (0.3, 1.0),
    "sink": (0.25, 1.3),
    "lamp": (0.15, 2.0),
    "bathtub": (0.8, 2.2),
    "bag": (0.1, 1.0),
}


@dataclass(frozen=True)
class SizePriorConfig:
    """Settings of :func:`size_prior_weighting`.

    sigma: width σ of the Gaussian on the log-length outside the range (0.25: a
        segment 28% too long costs 0.5 nats per observation, twice too long 3.8).
    max_penalty: largest penalty in nats per observation (4.0).
    rounds: cluster-weight rounds (2).
    lower: apply the lower bounds too (True).
    """

    sigma: float = 0.25
    max_penalty: float = 4.0
    rounds: int = 2
    lower: bool = True

    def __post_init__(self) -> None:
        for name in ("sigma", "max_penalty"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v < INF:
                raise InputError(f"size prior {name} must be a positive number, found {v!r}")
        r = self.rounds
        if not isinstance(r, int) or isinstance(r, bool) or r < 1:
            raise InputError(f"size prior rounds must be an integer >= 1, found {r!r}")


def prior_table() -> tuple[np.ndarray, np.ndarray]:
    """(lo (38,), hi (38,)) by sunrgbd37 id (0 and structure: 0 and inf)."""
    lo = np.zeros(len(SUNRGBD37) + 1)
    hi = np.full(len(SUNRGBD37) + 1, INF)
    for name, (a, b) in SIZE_PRIORS.items():
        i = SUNRGBD37.index(name) + 1
        lo[i], hi[i] = a, b
    return lo, hi


def size_penalty(
    length: np.ndarray, lo: np.ndarray, hi: np.ndarray, config: SizePriorConfig
) -> np.ndarray:
    """Penalty in nats per observation (module docstring) of segments of ``length``
    against ranges ``[lo, hi]``; all (M,) arrays. Returns (M,) float64 >= 0."""
    length = np.maximum(np.asarray(length, np.float64), 1e-6)
    with np.errstate(divide="ignore"):
        over = np.where(length > hi, np.log(length / hi), 0.0)
        under = np.where(length < lo, np.log(lo / length), 0.0) if config.lower else 0.0
    delta = np.maximum(over, under)
    return np.minimum(config.max_penalty, delta**2 / (2 * config.sigma**2))


def size_prior_weighting(
    points: np.ndarray,
    probs: np.ndarray,
    counts: np.ndarray,
    config: SizePriorConfig | None = None,
    *,
    distance: float | None = None,
    min_points: int | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Down-weight labels whose segments contradict :data:`SIZE_PRIORS` (module docstring).

    points: (N, 3); probs: (N, 37) fused sunrgbd37 probabilities; counts: (N,)
    observations (0: never seen, unlabelled); distance, min_points: clustering
    parameters (default: ``describe``'s, from the cloud's spacing).
    Returns (probs' (N, 37) float32) and facts: segments and contradicting segments per
    round, points relabelled.
    """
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
    d0, m0, _ = resolve_params(points, ObjectConfig())
    distance = d0 if distance is None else distance
    min_points = m0 if min_points is None else min_points
    lo, hi = prior_table()
    seen = counts > 0
    logp = per_observation_log(probs, counts)
    before = np.where(seen, logp.argmax(axis=1) + 1, 0)
    rounds = []
    done = np.zeros(probs.shape, bool)
    for _ in range(cfg.rounds):
        labels = np.where(seen, logp.argmax(axis=1) + 1, 0)
        words = labels_to_words(labels)
        objects, point_object = cluster_objects(points, words, distance, min_points)
        if len(objects) == 0:
            rounds.append({"segments": 0, "contradicting": 0})
            break
        obj_label = np.zeros(len(objects), np.int64)
        has = point_object >= 0
        obj_label[point_object[has]] = labels[has]
        length = objects.extents[:, 0]
        pen = size_penalty(length, lo[obj_label], hi[obj_label], cfg)
        bad = np.flatnonzero(pen > 0)
        rounds.append({"segments": len(objects), "contradicting": len(bad)})
        if len(bad) == 0:
            break
        pen_of = np.zeros(len(objects), np.float32)
        pen_of[bad] = pen[bad]
        rows = np.flatnonzero(has & (pen_of[np.maximum(point_object, 0)] > 0))
        cls = labels[rows] - 1
        fresh = ~done[rows, cls]  # a point loses a class once, however many rounds
        rows, cls = rows[fresh], cls[fresh]
        if len(rows) == 0:
            break
        logp[rows, cls] -= pen_of[point_object[rows]]
        done[rows, cls] = True
    out = from_per_observation(logp, counts)
    out[~seen] = probs[~seen]
    after = np.where(seen, out.argmax(axis=1) + 1, 0)
    return out, {
        "rounds": rounds,
        "relabelled": int((after != before).sum()),
        "distance": round(float(distance), 5),
        "min_points": int(min_points),
    }
