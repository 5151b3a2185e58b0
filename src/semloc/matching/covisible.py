"""How much two aligned partial views share, and how well they agree where they do (pure).

Two partial scans of one room each see part of it; at the right pose they overlap only
where both saw the room. The ICP overlap of the object points (share of the query's
object points with a same-label point of the candidate within ``inlier_dist``) then
falls with how little they share, for a true revisit as for an impostor, so one fixed
threshold on it cannot serve both full and partial views. This module measures, at a
found pose and in both directions:

``seen``
    the share of one side's object points that lie where the other side saw the room
    (a point of any label within ``covisible_dist``): what the two views *could* share;
``agree``
    among those co-visible object points, the share with a same-label partner within
    ``inlier_dist``: the overlap normalised by what could overlap.

The symmetric agreement pools both directions,

    agreement = (a_q * n_q + a_c * n_c) / (n_q + n_c),

with ``n_q``, ``n_c`` the co-visible object points of the query and the candidate and
``a_q``, ``a_c`` their agreeing shares, so a view that sees a small corner of the other
does not get the same say as one that sees most of it; ``shared = min(seen_q, seen_c)``
is the smaller co-visible share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import transform
from .icp import LabelledCloud


@dataclass(frozen=True)
class Covisibility:
    """seen_query, seen_candidate: co-visible share of each side's object points;
    agree_query, agree_candidate: the agreeing share among those; points_query,
    points_candidate: how many co-visible object points each side had (of the sampled
    ones). NaN shares when a side has no object point (or none co-visible)."""

    seen_query: float
    seen_candidate: float
    agree_query: float
    agree_candidate: float
    points_query: int
    points_candidate: int

    @property
    def agreement(self) -> float:
        """Both directions pooled by their co-visible point counts (NaN: none)."""
        n = self.points_query + self.points_candidate
        if n == 0:
            return float("nan")
        aq = self.agree_query if self.points_query else 0.0
        ac = self.agree_candidate if self.points_candidate else 0.0
        return (aq * self.points_query + ac * self.points_candidate) / n

    @property
    def shared(self) -> float:
        """The smaller co-visible share (0 when either side has none)."""
        s = min(self.seen_query, self.seen_candidate)
        return float(s) if np.isfinite(s) else 0.0


def _one_way(
    src: LabelledCloud,
    dst: LabelledCloud,
    pose: np.ndarray,
    structure: np.ndarray,
    inlier_dist: float,
    covisible_dist: float,
    samples: int,
    rng: np.random.Generator,
) -> tuple[float, float, int]:
    """(seen, agree, co-visible count) of ``src``'s object points mapped by ``pose``."""
    objects = np.flatnonzero(~np.isin(src.labels, structure))
    if objects.size > samples:
        objects = np.sort(rng.choice(objects, samples, replace=False))
    if objects.size == 0 or len(dst) == 0:
        return float("nan"), float("nan"), 0
    x = transform(pose, src.points[objects])
    near, _ = dst.tree3.query(x, distance_upper_bound=covisible_dist)
    seen = np.isfinite(near)
    n = int(seen.sum())
    if n == 0:
        return 0.0, float("nan"), 0
    d, _ = dst.nearest(x[seen], src.labels[objects][seen], inlier_dist)
    return float(seen.mean()), float(np.isfinite(d).mean()), n


def covisibility(
    query: LabelledCloud,
    candidate: LabelledCloud,
    pose: np.ndarray,
    *,
    structure: tuple[int, ...],
    inlier_dist: float = 0.05,
    covisible_dist: float = 0.25,
    samples: int = 4000,
    seed: int = 0,
) -> Covisibility:
    """The :class:`Covisibility` of ``query`` mapped onto ``candidate`` by ``pose``
    (4, 4), ``p_candidate = pose @ p_query``. structure: labels that are not objects
    (walls, floor, ceiling); samples: object points measured per side (a fixed random
    subset, ``seed``)."""
    pose = np.asarray(pose, dtype=np.float64)
    struct = np.asarray(structure)
    rng = np.random.default_rng(seed)
    sq, aq, nq = _one_way(query, candidate, pose, struct, inlier_dist, covisible_dist, samples, rng)
    sc, ac, nc = _one_way(
        candidate, query, np.linalg.inv(pose), struct, inlier_dist, covisible_dist, samples, rng
    )
    return Covisibility(sq, sc, aq, ac, nq, nc)
