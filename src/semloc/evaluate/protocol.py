"""Leave-one-out evaluation (the paper's Table I protocol) and its metrics.

Every scan is a query against a database of all the other scans. A query whose place has
another scan in the database is correct when it is accepted with that place; a query
whose place has no other scan (a new place) is correct only when it is rejected.
Retrieval (does the true place rank first / in the top 3?) is reported apart from the
decision (accept or call it new), since they fail for different reasons.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry import pose_error
from ..matching.config import DEFAULT, GRAPH, PAPER, MatchConfig
from ..matching.icp import LabelledCloud
from ..matching.index import Decision, PlaceIndex, Scores, limit_walk_threads
from ..matching.matcher import ListStore, Matcher
from ..types import ScanDescription

# The methods of Table I: each descriptor alone and jointly under the paper's rule, and
# the default decision of `db query`.
METHODS: dict[str, MatchConfig] = {
    "bosw": PAPER.updated({"rank": {"descriptors": ["bosw"]}}),
    "boswp": PAPER.updated({"rank": {"descriptors": ["boswp"]}}),
    "joint": PAPER,
    "graph": GRAPH,
    "default": DEFAULT,
}


@dataclass
class QueryOutcome:
    """One query under one method."""

    scan: str
    place: str
    condition: str | None
    case: str  # "revisit" (its place has other scans) or "new"
    predicted: str | None  # accepted place, None = new place
    best_place: str | None  # top-ranked place whether accepted or not
    rank: int | None  # rank (1-based) of the true place among distinct places, None if absent
    accepted: bool
    ratio: float
    margin: float
    best_score: float
    fraction: float = 0.0  # verified inlier fraction of the best candidate (0: not verified)
    refined: bool = False  # the pose was refined by ICP
    overlap: float | None = None  # ICP overlap of the object points when refined
    covisible: float | None = None  # the same among the points the match saw around
    rot_err: float | None = None  # degrees, accepted true matches with known true poses
    trans_err: float | None = None  # metres, idem
    facets: dict[str, str] = field(default_factory=dict)  # e.g. lighting, viewpoint, twins

    @property
    def correct(self) -> bool:
        if self.case == "new":
            return not self.accepted
        return self.accepted and self.predicted == self.place


@dataclass
class Evaluation:
    """Outcomes per method plus the data needed for tables and curves."""

    outcomes: dict[str, list[QueryOutcome]] = field(default_factory=dict)
    configs: dict[str, MatchConfig] = field(default_factory=dict)

    @property
    def n_queries(self) -> int:
        return len(next(iter(self.outcomes.values()), []))


def _place_rank(score: np.ndarray, places: Sequence[str], true_place: str) -> int | None:
    """1-based rank of ``true_place`` among distinct places ordered by best score."""
    seen: list[str] = []
    for i in np.argsort(-score, kind="stable"):
        p = places[i]
        if p not in seen:
            seen.append(p)
            if p == true_place:
                return len(seen)
    return None


def evaluate_places(
    places: Sequence[ScanDescription],
    methods: dict[str, MatchConfig] | None = None,
    *,
    on_query: Callable[[int], None] | None = None,
    clouds: Callable[[int], LabelledCloud | None] | None = None,
    truth_poses: Sequence[np.ndarray | None] | None = None,
    facets: Sequence[dict[str, str]] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    client=None,
) -> Evaluation:
    """Leave-one-out over ``places`` for each method. ``on_query(i)`` reports progress.

    clouds(i): the labelled cloud of place i for ICP refinement (None: not at hand);
    truth_poses[i]: (4, 4) true pose of scan i in a frame shared by the scans of its
    place (``p_scan = T @ p_common``), to measure the error of every accepted true
    match's pose (``T_match @ inv(T_query)`` is the truth); facets[i]: scan i's
    conditions by facet (``{"lighting": "dim", ...}``), tabulated as ``by_<facet>``.
    workers > 1 runs the queries in that many processes (``clouds`` must then be
    picklable, as :func:`semloc.evaluate.run.cloud_source` is); the result is the same.
    scheduler: run the queries as Dask tasks instead (``semloc[dask]``): ``"local"`` (a
    LocalCluster of ``workers`` processes) or a ``dask scheduler``'s address, whose
    workers must see the scan folders ``clouds`` reads at the same paths; client: a
    ``distributed.Client`` to use instead. The result is the same.
    """
    methods = dict(methods or METHODS)
    job = _LeaveOneOut(places, methods, clouds, truth_poses, facets)
    if scheduler is not None or client is not None or (workers > 1 and len(places) >= 4):
        job.threads = 1  # the queries run in parallel already: one thread each
    result = Evaluation(outcomes={m: [] for m in methods}, configs=methods)
    n = len(places)
    if scheduler is not None or client is not None:
        per_query = _on_dask(job, n, scheduler or "local", workers, client, on_query)
    elif workers <= 1 or n < 4:
        per_query = []
        for i in range(n):
            per_query.append(job(i))
            if on_query is not None:
                on_query(i)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        per_query = [None] * n
        with ProcessPoolExecutor(
            max_workers=workers, initializer=_set_job, initargs=(job,)
        ) as pool:
            futures = {pool.submit(_run_job, i): i for i in range(n)}
            for f in as_completed(futures):
                i = futures[f]
                per_query[i] = f.result()
                if on_query is not None:
                    on_query(i)
    for outs in per_query:
        for name, out in outs.items():
            result.outcomes[name].append(out)
    return result


def _on_dask(job, n: int, scheduler: str, workers: int, client, on_query) -> list:
    """The n queries of ``job`` as Dask tasks (the job sent once to every worker)."""
    from contextlib import nullcontext

    from ..batch.client import DEFAULT_RETRIES, dask_client, require_dask

    distributed = require_dask()
    per_query: list = [None] * n
    with nullcontext(client) if client is not None else dask_client(scheduler, workers) as c:
        remote = c.scatter(job, broadcast=True, hash=False)
        futures = {
            c.submit(_call_job, remote, i, retries=DEFAULT_RETRIES, pure=False): i for i in range(n)
        }
        for f in distributed.as_completed(list(futures)):
            i = futures[f]
            per_query[i] = f.result()
            if on_query is not None:
                on_query(i)
    return per_query


def _call_job(job: _LeaveOneOut, i: int) -> dict[str, QueryOutcome]:
    return job(i)


class _LeaveOneOut:
    """One leave-one-out query (``job(i)``: outcome per method), picklable."""

    def __init__(self, places, methods, clouds, truth_poses, facets) -> None:
        self.places = list(places)
        self.methods = methods
        self.clouds = clouds
        self.truth_poses = truth_poses
        self.facets = facets
        self.place_ids = [p.place_id for p in self.places]
        self.scans_per_place = Counter(self.place_ids)
        # methods sharing weighting and tf share one similarity computation
        self.by_scoring: dict[tuple, list[str]] = defaultdict(list)
        for name, cfg in methods.items():
            self.by_scoring[(cfg.rank.weighting, cfg.rank.tf, cfg.needed)].append(name)
        self._index: PlaceIndex | None = None
        self.threads: int | None = None  # the align stage's (None: the matcher's default)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_index": None}

    def __call__(self, i: int) -> dict[str, QueryOutcome]:
        if self._index is None:
            if self.threads == 1:  # one of several workers: one core each
                limit_walk_threads(1)
            self._index = PlaceIndex.from_places(self.places)
        index, places = self._index, self.places
        store = ListStore(places, self.clouds)
        query_cloud = store.cloud(i)
        place_ids = self.place_ids
        q = places[i]
        case = "revisit" if self.scans_per_place[q.place_id] > 1 else "new"
        out: dict[str, QueryOutcome] = {}
        for names in self.by_scoring.values():
            matcher = Matcher(self.methods[names[0]], threads=self.threads)
            scores = matcher.rank(q, index, exclude=i)
            rows = scores.rows
            cand_places = [place_ids[r] for r in rows]
            for name in names:
                cfg = self.methods[name]
                d = (
                    Matcher(cfg, threads=self.threads)
                    .match(q, index, store, query_cloud=query_cloud, exclude=i, scores=scores)
                    .decision
                )
                o = _outcome(q, case, scores, d, cand_places, cfg)
                if self.truth_poses is not None and d.best is not None:
                    _pose_errors(o, d, self.truth_poses[i], self.truth_poses[rows[d.best]])
                if self.facets is not None:
                    o.facets = dict(self.facets[i])
                out[name] = o
        return {name: out[name] for name in self.methods}


_JOB: _LeaveOneOut | None = None


def _set_job(job: _LeaveOneOut) -> None:
    global _JOB
    _JOB = job


def _run_job(i: int) -> dict[str, QueryOutcome]:
    assert _JOB is not None
    return _JOB(i)


def _outcome(
    q: ScanDescription,
    case: str,
    scores: Scores,
    d: Decision,
    cand_places: list[str],
    cfg: MatchConfig,
) -> QueryOutcome:
    if d.best is None:
        return QueryOutcome(
            q.scan, q.place_id, q.condition, case, None, None, None, False, 1.0, 0.0, 0.0
        )
    best_place = cand_places[d.best]
    score = d.score  # the decision's ranking (the fused score, or graph similarity)
    return QueryOutcome(
        scan=q.scan,
        place=q.place_id,
        condition=q.condition,
        case=case,
        predicted=best_place if d.accepted else None,
        best_place=best_place,
        rank=_place_rank(score, cand_places, q.place_id),
        accepted=d.accepted,
        ratio=d.ratio,
        margin=d.margin,
        best_score=float(score[d.best]),
        fraction=float(d.verification.fraction) if d.verification is not None else 0.0,
        refined=d.refinement is not None,
        overlap=float(d.refinement.object_overlap) if d.refinement is not None else None,
        covisible=(float(d.refinement.covisible_overlap) if d.refinement is not None else None),
    )


def _pose_errors(
    out: QueryOutcome, d: Decision, t_query: np.ndarray | None, t_match: np.ndarray | None
) -> None:
    """Fill ``out.rot_err`` / ``trans_err`` for an accepted true match with a pose."""
    v = d.verification
    if not out.correct or out.case != "revisit" or v is None or v.pose is None:
        return
    if t_query is None or t_match is None:
        return
    truth = np.asarray(t_match) @ np.linalg.inv(np.asarray(t_query))
    out.rot_err, out.trans_err = pose_error(np.asarray(v.pose), truth)


def pose_summary(outs: Sequence[QueryOutcome]) -> dict[str, Any] | None:
    """Pose accuracy over the accepted true matches with known truth: median and 95th
    percentile of the rotation (degrees) and translation (metres) errors, and the share
    within 2 degrees and 5 cm. None when no outcome has an error."""
    errs = np.array([(o.rot_err, o.trans_err) for o in outs if o.rot_err is not None])
    if len(errs) == 0:
        return None
    rot, tr = errs[:, 0], errs[:, 1]
    return {
        "matches": len(errs),
        "refined": sum(o.refined for o in outs if o.rot_err is not None),
        "rotation_deg": {"p50": round(float(np.median(rot)), 4),
                         "p95": round(float(np.percentile(rot, 95)), 4)},
        "translation_m": {"p50": round(float(np.median(tr)), 4),
                          "p95": round(float(np.percentile(tr, 95)), 4)},
        "within_2deg_5cm": round(float(np.mean((rot < 2.0) & (tr < 0.05))), 4),
    }  # fmt: skip


def _counts(outs: Sequence[QueryOutcome]) -> dict[str, Any]:
    c = sum(o.correct for o in outs)
    n = len(outs)
    return {"correct": c, "incorrect": n - c, "accuracy": round(c / n, 4) if n else None}


def summarise(ev: Evaluation) -> dict[str, Any]:
    """The evaluation as ``evaluate --json`` prints it (docs/cli.md): per method correct /
    incorrect / accuracy, by condition and by case, retrieval recall@1/@3 and the false
    acceptance on new places."""
    out: dict[str, Any] = {"queries": ev.n_queries, "descriptors": {}}
    for name, outs in ev.outcomes.items():
        entry = _counts(outs)
        by_cond: dict[str, list[QueryOutcome]] = defaultdict(list)
        by_case: dict[str, list[QueryOutcome]] = defaultdict(list)
        for o in outs:
            by_cond[o.condition or "none"].append(o)
            by_case[o.case].append(o)
        entry["by_condition"] = {k: _counts(v) for k, v in sorted(by_cond.items())}
        for facet in sorted({f for o in outs for f in o.facets}):
            groups: dict[str, list[QueryOutcome]] = defaultdict(list)
            for o in outs:
                groups[o.facets.get(facet, "none")].append(o)
            entry[f"by_{facet}"] = {k: _counts(v) for k, v in sorted(groups.items())}
        entry["by_case"] = {k: _counts(v) for k, v in sorted(by_case.items())}
        revisits = by_case.get("revisit", [])
        news = by_case.get("new", [])
        if revisits:
            entry["recall@1"] = round(np.mean([o.rank == 1 for o in revisits]), 4)
            entry["recall@3"] = round(
                np.mean([o.rank is not None and o.rank <= 3 for o in revisits]), 4
            )
            entry["true_accept"] = round(
                np.mean([o.accepted and o.predicted == o.place for o in revisits]), 4
            )
            entry["wrong_accept"] = round(
                np.mean([o.accepted and o.predicted != o.place for o in revisits]), 4
            )
        if news:
            entry["false_accept_new"] = round(np.mean([o.accepted for o in news]), 4)
        pose = pose_summary(outs)
        if pose is not None:
            entry["pose"] = pose
        entry["config"] = ev.configs[name].to_json()
        out["descriptors"][name] = entry
    return out


def pr_curve(outs: Sequence[QueryOutcome], statistic: str) -> dict[str, list[float]]:
    """Precision and recall of acceptance as the acceptance threshold sweeps.

    statistic: ``ratio`` (accept when ratio <= t; the paper's rule), ``graph`` (the
    same on the graph similarity's ratio, for a best similarity > 0), ``margin``
    (accept when margin >= t) or ``fraction`` (accept when the verified inlier fraction
    >= t; the default decision). A query counts as a true acceptance when its top-ranked
    place is its own; recall is over the queries whose place is in the database.
    """
    if statistic in ("ratio", "graph"):
        key = np.array([-o.ratio for o in outs], dtype=np.float64)
        least = 1.0 if statistic == "ratio" else 0.0  # a likelihood > 1, a similarity > 0
        live = np.array([o.best_score > least for o in outs], dtype=bool)
    elif statistic == "fraction":
        key = np.array([o.fraction for o in outs], dtype=np.float64)
        live = np.ones(len(outs), dtype=bool)
    else:
        key = np.array([o.margin for o in outs], dtype=np.float64)
        live = np.ones(len(outs), dtype=bool)
    good = np.array([o.best_place == o.place for o in outs], dtype=bool)
    positives = sum(o.case == "revisit" for o in outs)
    order = np.argsort(-key, kind="stable")
    order = order[live[order]]
    tp = np.cumsum(good[order])
    n = np.arange(1, len(order) + 1)
    precision = (tp / n).tolist()
    recall = (tp / max(positives, 1)).tolist()
    thresholds = key[order].tolist()
    if statistic in ("ratio", "graph"):
        thresholds = [-t for t in thresholds]
    return {"threshold": thresholds, "precision": precision, "recall": recall}
