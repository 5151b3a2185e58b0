"""Compare matching variants and calibrate acceptance thresholds on a dataset.

For each variant (weighting x tf x fusion) every leave-one-out query is scored once; the
acceptance threshold(s) are then swept without rescoring. ``calibrate`` picks the
thresholds that maximise accuracy on one dataset; report them on another.
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..matching.calibrate import MARGIN_GRID
from ..matching.config import AcceptConfig, MatchConfig, RankConfig
from ..matching.index import PlaceIndex, decide
from ..types import ScanDescription

RATIO_GRID = np.round(np.arange(0.30, 1.001, 0.05), 3)
SCORE_GRID = np.round(np.arange(0.0, 10.01, 0.5), 2)


@dataclass
class Sweepable:
    """Per query: is the top place right, is it a revisit, and the acceptance statistics."""

    top_right: np.ndarray  # (Q,) bool
    revisit: np.ndarray  # (Q,) bool
    best: np.ndarray  # (Q,) best fused score
    ratio: np.ndarray  # (Q,) runner-up / best (product fusion)
    margin: np.ndarray  # (Q,) best - runner-up


def collect(places: Sequence[ScanDescription], config: MatchConfig) -> Sweepable:
    """Leave-one-out statistics of ``config``'s scoring (thresholds ignored)."""
    index = PlaceIndex.from_places(places)
    ids = [p.place_id for p in places]
    per_place = Counter(ids)
    groups = index.groups
    cols: dict[str, list] = {k: [] for k in ("top_right", "revisit", "best", "ratio", "margin")}
    for i, q in enumerate(places):
        s = index.scores(q, config, exclude=i)
        d = decide(s, groups[s.rows], config)
        cols["top_right"].append(d.best is not None and ids[s.rows[d.best]] == q.place_id)
        cols["revisit"].append(per_place[q.place_id] > 1)
        cols["best"].append(float(d.score[d.best]) if d.best is not None else 0.0)
        if config.rank.fusion == "product":
            sb = float(d.score[d.best]) if d.best is not None else 1.0
            s2 = float(d.score[d.second]) if d.second is not None else 1.0
            cols["ratio"].append(s2 / sb if sb > 1 else np.inf)
        else:
            cols["ratio"].append(d.ratio)
        cols["margin"].append(d.margin)
    return Sweepable(**{k: np.asarray(v) for k, v in cols.items()})


def accuracy(sw: Sweepable, accept: np.ndarray) -> float:
    """Share of queries decided right when ``accept`` (Q,) says which are accepted."""
    right = np.where(sw.revisit, accept & sw.top_right, ~accept)
    return float(right.mean()) if right.size else 0.0


def sweep(sw: Sweepable, config: MatchConfig) -> dict[str, Any]:
    """Best thresholds for ``config``'s acceptance rule on these statistics."""
    best: dict[str, Any] = {"accuracy": -1.0}
    if config.accept.rule == "ratio":
        for r in RATIO_GRID:
            acc = accuracy(sw, (sw.best > 1) & (sw.ratio <= r))
            if acc > best["accuracy"]:
                best = {"accuracy": acc, "max_ratio": float(r)}
    else:
        for s, m in itertools.product(SCORE_GRID, MARGIN_GRID):
            acc = accuracy(sw, (sw.best >= s) & (sw.margin >= m))
            if acc > best["accuracy"]:
                best = {"accuracy": acc, "min_score": float(s), "min_margin": float(m)}
    return best


def at_config(sw: Sweepable, config: MatchConfig) -> float:
    """Accuracy with ``config``'s own thresholds."""
    acc = config.accept
    if acc.rule == "ratio":
        return accuracy(sw, (sw.best > 1) & (sw.ratio <= acc.max_ratio))
    return accuracy(sw, (sw.best >= acc.min_score) & (sw.margin >= acc.min_margin))


def variants() -> dict[str, MatchConfig]:
    """The grid of alternatives measured against the paper's rule."""
    out = {}
    for weighting, tf, fusion in itertools.product(
        ("paper", "idf"), ("linear", "sqrt"), ("product", "zsum")
    ):
        acceptance = "ratio" if fusion == "product" else "margin"
        out[f"{weighting}/{tf}/{fusion}"] = MatchConfig(
            rank=RankConfig(weighting=weighting, tf=tf, fusion=fusion),
            accept=AcceptConfig(rule=acceptance),
        )
    return out


def compare(
    places: Sequence[ScanDescription], configs: dict[str, MatchConfig] | None = None
) -> list[dict]:
    """For each variant: retrieval recall@1, accuracy at its thresholds, best thresholds;
    last, the paper's rule and the default decision as `evaluate` runs them."""
    from .protocol import METHODS, evaluate_places, summarise

    rows = []
    for name, cfg in (configs or variants()).items():
        sw = collect(places, cfg)
        rev = sw.revisit
        rows.append(
            {
                "variant": name,
                "config": cfg.to_json(),
                "recall@1": round(float(sw.top_right[rev].mean()), 4) if rev.any() else None,
                "accuracy_at_config": round(at_config(sw, cfg), 4),
                "calibrated": {k: round(v, 4) for k, v in sweep(sw, cfg).items()},
            }
        )
    fixed = {"paper (joint)": METHODS["joint"], "default": METHODS["default"]}
    summary = summarise(evaluate_places(places, fixed))["descriptors"]
    for name, e in summary.items():
        rows.append(
            {
                "variant": name,
                "config": e["config"],
                "recall@1": e.get("recall@1"),
                "accuracy_at_config": e["accuracy"],
                "false_accept_new": e.get("false_accept_new"),
                "calibrated": {},
            }
        )
    return rows
