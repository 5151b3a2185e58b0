"""Fit the calibrated decision (:mod:`semloc.matching.calibrate`) on a dataset."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from ..matching.calibrate import (
    FEATURES,
    candidate_features,
    choose_thresholds,
    fit,
    sigmoid,
    training_pairs,
)
from ..matching.config import ALL_DESCRIPTORS, DEFAULT, MatchConfig
from ..matching.index import PlaceIndex, decide
from ..matching.matcher import ListStore, Matcher
from ..types import ScanDescription

FRACTION_GRID = np.round(np.arange(0.1, 0.801, 0.025), 3)
INLIER_GRID = np.arange(2, 9)
# The logit's probability is not swept: its standard-score features depend on the size
# and make-up of the database, so a probability gate tuned on one database rejects true
# matches in another (measured: 98% -> 77% on the demo's 44 scans); verification is not.
PROB_GRID = np.array([0.0])


def calibrate_places(
    places: Sequence[ScanDescription],
    base: MatchConfig = DEFAULT,
    *,
    l2: float = 1e-2,
    max_false_accept: float = 0.01,
    on_query: Callable[[int], None] | None = None,
) -> tuple[MatchConfig, dict[str, Any]]:
    """Learn logistic weights and acceptance thresholds by leave-one-out on ``places``.

    ``base`` fixes the weighting, tf transform and verification. The thresholds maximise
    accuracy on ``places`` among those accepting at most ``max_false_accept`` of the new
    places (queries whose place has no other scan). Returns the calibrated config and a
    report (weights per feature, thresholds, accuracy on this dataset).
    """
    if not 0.0 <= max_false_accept <= 1.0:
        raise InputError(f"max_false_accept must lie in [0, 1], found {max_false_accept}")
    ids = np.array([p.place_id for p in places])
    per_place = Counter(ids.tolist())
    if len(places) < 3 or max(per_place.values()) < 2 or len(per_place) < 2:
        raise InputError(
            "calibration needs at least 3 scans of 2 places or more, one of them scanned "
            f"more than once (found {len(places)} scans of {len(per_place)} places)"
        )
    index = PlaceIndex.from_places(places)
    feats, same, all_scores = [], [], []
    # the features need every descriptor
    scoring = base.updated({"rank": {"descriptors": list(ALL_DESCRIPTORS)}})
    for i, q in enumerate(places):
        s = index.scores(q, scoring, exclude=i)
        feats.append(candidate_features(s.z, s.zs))
        same.append(ids[s.rows] == q.place_id)
        all_scores.append(s)
        if on_query:
            on_query(i)
    x, y = training_pairs(feats, same)
    weights, bias = fit(x, y, l2=l2)
    cfg = base.updated({
        "rank": {"fusion": "logistic", "weights": [float(w) for w in weights],
                 "bias": float(bias)},
        "accept": {"rule": "probability", "min_prob": 0.5, "min_margin": 0.0},
    })  # fmt: skip
    groups = index.groups
    best_logit, margin, top_right, revisit = [], [], [], []
    for q, s in zip(places, all_scores):
        d = decide(s, groups[s.rows], cfg)
        best_logit.append(float(d.score[d.best]))
        margin.append(d.margin)
        top_right.append(bool(ids[s.rows[d.best]] == q.place_id))
        revisit.append(per_place[q.place_id] > 1)
    if base.verify.top > 0:
        cfg, th = _calibrate_verification(
            places, all_scores, cfg, ids, per_place, groups, max_false_accept
        )
    else:
        th = choose_thresholds(
            np.array(best_logit), np.array(margin), np.array(top_right), np.array(revisit),
            max_false_accept=max_false_accept,
        )  # fmt: skip
        if "min_prob" not in th:
            raise InputError(
                f"no thresholds accept at most {max_false_accept:.1%} of the new places"
            )
        cfg = cfg.updated({"accept": {"min_prob": th["min_prob"], "min_margin": th["min_margin"]}})
    report = {
        "queries": len(places),
        "pairs": len(y),
        "positives": int(y.sum()),
        "features": dict(zip(FEATURES, [round(float(w), 4) for w in weights])),
        "bias": round(float(bias), 4),
        "recall@1": round(float(np.mean([t for t, r in zip(top_right, revisit) if r])), 4),
        **{k: round(v, 4) if isinstance(v, float) else v for k, v in th.items()},
    }
    return cfg, report


def _calibrate_verification(places, all_scores, cfg, ids, per_place, groups, max_fa):
    """Sweep min_fraction x min_inliers x min_prob for the verified decision: the most
    accurate thresholds whose false acceptance of new places is at most ``max_fa``."""
    loose = {"min_prob": 0.0, "min_margin": 0.0, "min_fraction": 0.0, "min_inliers": 0}
    matcher = Matcher(cfg.updated({"accept": loose}))
    index, store = PlaceIndex.from_places(places), ListStore(places)
    rows = []
    for i, (q, s) in enumerate(zip(places, all_scores)):
        d = matcher.match(q, index, store, exclude=i, scores=s).decision
        v = d.verification
        rows.append(
            (
                v.fraction if v else 0.0,
                v.inliers if v else 0,
                float(sigmoid(d.score[d.best])),
                bool(ids[s.rows[d.best]] == q.place_id),
                per_place[q.place_id] > 1,
            )
        )
    frac, inl, prob, right, revisit = (np.array(c) for c in zip(*rows))
    best = {"accuracy": -1.0}
    for f in FRACTION_GRID:
        for k in INLIER_GRID:
            for p in PROB_GRID:
                accept = (frac >= f) & (inl >= k) & (prob >= p)
                acc = float(np.where(revisit, accept & right, ~accept).mean())
                fa = float(accept[~revisit].mean()) if (~revisit).any() else 0.0
                if acc > best["accuracy"] and fa <= max_fa:
                    best = {"accuracy": acc, "min_fraction": float(f), "min_inliers": int(k),
                            "min_prob": float(p), "false_accept_new": fa}  # fmt: skip
    if "min_fraction" not in best:
        raise InputError(f"no thresholds accept at most {max_fa:.1%} of the new places")
    out = cfg.updated({"accept": {
        "min_fraction": best["min_fraction"], "min_inliers": best["min_inliers"],
        "min_prob": best["min_prob"], "min_margin": 0.0,
    }})  # fmt: skip
    return out, best
