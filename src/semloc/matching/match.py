"""The full decision: rank by score, verify the top places geometrically, accept or not."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..geometry import rigid, rotation_between
from ..types import Place
from .config import MatchConfig
from .graph import GraphConfig, match_graphs
from .icp import IcpConfig, IcpResult, LabelledCloud, icp
from .index import Decision, Scores, decide, missing_runner_up, top_k_order
from .likelihood import best_two_by_group
from .register import RegisterConfig
from .verify import Verification, VerifyConfig, verify


def top_places(score: np.ndarray, groups: np.ndarray, k: int, per_place: int = 3) -> list[int]:
    """Candidate indices of the ``k`` best places with up to ``per_place`` best scans of
    each (a place scanned several times is verified against each), best score first
    (ties by index). score, groups: (M,)."""
    if score.size == 0 or k <= 0:
        return []
    order = top_k_order(score, min(len(score), 4 * k + 8))
    if len(order) < len(score) and len({int(g) for g in groups[order]}) < k:
        order = np.argsort(-score, kind="stable")
    chosen: list[int] = []
    for i in order:
        g = int(groups[i])
        if g not in chosen:
            chosen.append(g)
            if len(chosen) == k:
                break
    out = _best_scans(chosen, groups, score, per_place)
    return sorted(out, key=lambda i: (-score[i], i))


def interleaved_places(
    rankings: Sequence[np.ndarray],
    groups: np.ndarray,
    k: int,
    per_place: int,
    score: np.ndarray,
) -> list[int]:
    """Candidates of the ``k`` places met first when walking down several rankings in
    turn (the best place of each, then the second of each, ...), with up to
    ``per_place`` scans of each place, best ``score`` first. rankings: (M,) scores each
    (-inf: unranked); groups, score: (M,)."""
    orders = [
        [int(groups[i]) for i in top_places(r, groups, k, per_place=1) if np.isfinite(r[i])]
        for r in rankings
    ]
    chosen: list[int] = []
    for depth in range(max((len(o) for o in orders), default=0)):
        for o in orders:
            if depth < len(o) and o[depth] not in chosen and len(chosen) < k:
                chosen.append(o[depth])
    return _best_scans(chosen, groups, score, per_place)


def _best_scans(chosen: list[int], groups: np.ndarray, score: np.ndarray, per_place: int):
    """The ``per_place`` best-scoring rows of each place in ``chosen``, place by place."""
    out: list[int] = []
    for g in chosen:
        rows = np.flatnonzero(groups == g)
        out.extend(rows[np.argsort(-score[rows], kind="stable")][:per_place].tolist())
    return out


def verified_decision(
    query: Place,
    scores: Scores,
    groups: np.ndarray,
    config: MatchConfig,
    get_place: Callable[[int], Place],
    top_k: int = 5,
    *,
    query_cloud: LabelledCloud | None = None,
    get_cloud: Callable[[int], LabelledCloud | None] | None = None,
) -> Decision:
    """``decide``, then (when ``config.verify_top > 0``) geometric verification, then
    (``config.refine == "icp"`` and labelled clouds at hand) the ICP check.

    The ``verify_top`` best places are verified against the query
    (:func:`semloc.matching.verify.verify`); the one with the highest inlier fraction
    (ties: higher score) becomes the best candidate, and the query is accepted iff its
    fraction >= ``min_fraction``, its inliers >= ``min_inliers`` and sigmoid(logit) >=
    ``min_prob`` (probability acceptance) or score >= ``min_score`` (otherwise).
    get_place(i): the Place of candidate i (an index into ``scores.rows``).

    With ``query_cloud`` and ``get_cloud`` (the labelled cloud of candidate i, None when
    missing) and ``refine == "icp"``, a candidate needs only ``icp_min_fraction`` of its
    objects to agree before :func:`refine_decision` checks it on the clouds; without
    clouds the object check alone decides, with ``min_fraction``.
    """
    if config.graph_top > 0:
        d = graph_decision(query, scores, groups, config, get_place, top_k)
    else:
        d = decide(scores, groups, config, top_k)
    if config.verify_top <= 0 or d.best is None:
        return d
    vcfg = VerifyConfig(tol=config.verify_tol, dof=config.verify_dof)
    checks: list[tuple[int, Verification]] = []
    for i in top_places(d.score, groups, config.verify_top):
        c = get_place(i)
        v = verify(query.objects, c.objects, vcfg, up_query=query.up, up_candidate=c.up)
        checks.append((i, v))
    best_i, best_v = max(checks, key=lambda iv: (iv[1].fraction, d.score[iv[0]]))
    if config.graph_top > 0:
        plausible = float(d.score[best_i]) >= config.min_graph
    elif config.fusion == "logistic":
        from .calibrate import sigmoid

        plausible = float(sigmoid(d.score[best_i])) >= config.min_prob
    else:
        plausible = float(d.score[best_i]) >= config.min_score
    clouds = query_cloud is not None and get_cloud is not None
    icp = config.refine == "icp" and clouds
    dense = config.refine == "dense" and clouds
    least = min(config.icp_min_fraction, config.min_fraction) if icp else config.min_fraction
    if dense:
        least = 0.0  # the clouds decide
    accepted = plausible and best_v.fraction >= least and best_v.inliers >= config.min_inliers
    d = replace(
        _promote(d, best_i, scores, groups, config, top_k),
        accepted=bool(accepted),
        verification=best_v,
        verified={int(i): v for i, v in checks},
    )
    if icp:
        d = refine_decision(d, scores, groups, config, query_cloud, get_cloud, top_k)
    elif dense:
        d = dense_decision(
            d, query, scores, groups, config, get_place, query_cloud, get_cloud, top_k
        )
    return d


def _promote(
    d: Decision, best_i: int, scores: Scores, groups: np.ndarray, config: MatchConfig, top_k: int
) -> Decision:
    """``d`` with candidate ``best_i`` as its best: the runner-up (the best candidate of
    another place, as in decide()), margin, joint-likelihood ratio and order follow."""
    if best_i != d.best:
        masked = np.where(groups == groups[best_i], -np.inf, d.score)
        second = best_two_by_group(masked, groups)[0] if np.isfinite(masked).any() else None
    else:
        second = d.second
    s2 = float(d.score[second]) if second is not None else missing_runner_up(config)
    l2 = float(scores.L_joint[second]) if second is not None else 1.0
    lb = float(scores.L_joint[best_i])
    order = [best_i] + [int(i) for i in d.order if i != best_i]
    return replace(
        d,
        best=best_i,
        second=second,
        margin=float(d.score[best_i] - s2),
        ratio=l2 / lb if lb > 0 else 1.0,
        order=np.asarray(order[: max(top_k, 1)], dtype=np.int64),
    )


def graph_decision(
    query: Place,
    scores: Scores,
    groups: np.ndarray,
    config: MatchConfig,
    get_place: Callable[[int], Place],
    top_k: int = 5,
) -> Decision:
    """Retrieval, then graph matching (``config.graph_top`` > 0).

    ``decide`` ranks every candidate by ``config``'s score; the ``graph_top`` best places
    (up to 3 scans each) are matched as object graphs
    (:func:`semloc.matching.graph.match_graphs`) and ranked by graph similarity (a place
    outside the shortlist scores -inf). Accepted iff the best similarity >=
    ``min_graph`` and, under the ``ratio`` rule, the best similarity of another place /
    the best <= ``max_ratio``. The decision's ``score`` is the graph similarity,
    ``ratio`` that ratio and ``graph`` the matches.
    """
    base = decide(scores, groups, config, top_k)
    if base.best is None:
        return base
    cands = top_places(base.score, groups, config.graph_top)
    gcfg = GraphConfig()
    matches = {}
    for i in cands:
        c = get_place(i)
        matches[i] = match_graphs(
            query.objects, c.objects, gcfg, up_query=query.up, up_candidate=c.up
        )
    score = np.full(base.score.shape, -np.inf)
    for i, m in matches.items():
        score[i] = m.similarity
    # ties (and the unlisted -inf rows) fall back to the retrieval order
    order_all = sorted(cands, key=lambda i: (-score[i], -base.score[i], i))
    best = order_all[0]
    others = [i for i in order_all if groups[i] != groups[best]]
    second = others[0] if others else None
    s1 = float(score[best])
    s2 = float(score[second]) if second is not None else 0.0
    ratio = s2 / s1 if s1 > 0 else 1.0
    accepted = s1 >= config.min_graph and s1 > 0
    if config.acceptance == "ratio":
        accepted = accepted and ratio <= config.max_ratio
    order = np.asarray(order_all[: max(top_k, 1)], dtype=np.int64)
    return Decision(best, second, bool(accepted), ratio, s1 - s2, score, order, graph=matches)


def refine_decision(
    decision: Decision,
    scores: Scores,
    groups: np.ndarray,
    config: MatchConfig,
    query_cloud: LabelledCloud | None,
    get_cloud: Callable[[int], LabelledCloud | None] | None,
    top_k: int = 5,
) -> Decision:
    """Check an accepted, verified match by ICP on the labelled clouds (``config.refine``).

    Runs only when the decision is accepted and the query's labelled cloud is at hand.
    Every verified candidate that passed the loose object check (``icp_min_fraction`` of
    the objects, ``min_inliers``) is refined from its RANSAC pose, the ``icp_top`` with
    the highest inlier fraction
    (``get_cloud(i)``: the cloud of candidate i, None when missing). The one whose query
    object points overlap it most becomes the best, with its refined pose; the match is
    kept iff that overlap (the whole cloud's when the query has no object points) is at
    least ``config.min_overlap``. When no candidate's cloud is at hand, the match is kept
    iff the best candidate passed the strict object check (``min_fraction``).
    """
    v = decision.verification
    if (
        config.refine != "icp"
        or not decision.accepted
        or v is None
        or v.pose is None
        or query_cloud is None
        or get_cloud is None
        or decision.best is None
    ):
        return decision
    least = min(config.icp_min_fraction, config.min_fraction)
    passed = [
        (i, w)
        for i, w in decision.verified.items()
        if w.pose is not None and w.fraction >= least and w.inliers >= config.min_inliers
    ]
    passed.sort(key=lambda iw: (-iw[1].fraction, -decision.score[iw[0]], iw[0]))
    tried: list[tuple[float, int, Verification, IcpResult]] = []
    for i, w in passed[: max(config.icp_top, 1)]:
        target = get_cloud(i)
        if target is None:
            continue
        r = icp(query_cloud, target, w.pose, IcpConfig(dof=config.icp_dof))
        overlap = r.object_overlap if np.isfinite(r.object_overlap) else r.overlap
        tried.append((overlap, i, w, r))
    if not tried:  # no candidate cloud: the object check alone decides
        return replace(decision, accepted=bool(v.fraction >= config.min_fraction))
    overlap, best_i, w, r = max(tried, key=lambda t: (t[0], -t[1]))
    return replace(
        _promote(decision, best_i, scores, groups, config, top_k),
        accepted=bool(overlap >= config.min_overlap),
        verification=replace(w, pose=r.pose),
        refinement=r,
    )


# Places the dense decision re-ranks by graph similarity to pick its candidates.
DENSE_GRAPH_TOP = 10

# The coarse ICP that screens every registration hypothesis: fewer points, no 5 cm stage.
SCREEN_ICP = IcpConfig(
    dof=4, samples=1500, radii=(0.4, 0.2, 0.1), iterations=8, tol=1e-3, overlap_samples=4000
)


def _overlap(r: IcpResult) -> float:
    return r.object_overlap if np.isfinite(r.object_overlap) else r.overlap


def _covisible(r: IcpResult) -> float:
    return r.covisible_overlap if np.isfinite(r.covisible_overlap) else _overlap(r)


def align_clouds(
    source: LabelledCloud,
    target: LabelledCloud,
    up_source: np.ndarray | None,
    up_target: np.ndarray | None,
    seeds: Sequence[np.ndarray] = (),
    register_config: RegisterConfig | None = None,
    *,
    prepared: dict | None = None,
) -> IcpResult | None:
    """The best coarse alignment of ``source`` onto ``target`` (both labelled clouds):
    global registration hypotheses (:func:`semloc.matching.register.register`, the
    source first turned so that its up meets the target's) plus ``seeds`` ((4, 4) poses
    source -> target), each refined by :data:`SCREEN_ICP` about the target's up; the
    result whose object points overlap most (None when there is nothing to align).
    prepared: a dict kept across calls with one source, where its registration maps
    are kept (one per target up)."""
    from .register import Source, register_source

    ut = np.array([0.0, 0.0, 1.0]) if up_target is None else np.asarray(up_target, float)
    us = ut if up_source is None else np.asarray(up_source, float)
    R0 = rotation_between(us, ut)
    key = tuple(np.round(ut / np.linalg.norm(ut), 9))
    cache = prepared if prepared is not None else {}
    if key not in cache:
        cache[key] = Source(source.points @ R0.T, source.labels, ut, register_config)
    hyps = register_source(cache[key], target.points, target.labels)
    inits = [h.pose @ rigid(R0, np.zeros(3)) for h in hyps]
    inits.extend(np.asarray(T, float) for T in seeds)
    best: IcpResult | None = None
    for T0 in inits:
        r = icp(source, target, T0, SCREEN_ICP, up=ut)
        if best is None or _overlap(r) > _overlap(best):
            best = r
    return best


def dense_decision(
    decision: Decision,
    query: Place,
    scores: Scores,
    groups: np.ndarray,
    config: MatchConfig,
    get_place: Callable[[int], Place],
    query_cloud: LabelledCloud,
    get_cloud: Callable[[int], LabelledCloud | None],
    top_k: int = 5,
) -> Decision:
    """The ``refine == "dense"`` decision on labelled clouds (see MatchConfig).

    Candidates: the first ``icp_top`` places met walking down two rankings in turn
    (:func:`interleaved_places`), graph similarity over the base ranking's 10 best
    (the decision's own score when it is a graph decision) and the base ranking itself,
    up to ``icp_per_place`` scans each. Each is aligned by :func:`align_clouds` (seeded also
    by its RANSAC pose when verified); the best-overlapping one is refined by a full ICP
    (``icp_dof``) and accepted iff its object overlap >= ``min_overlap``, its
    co-visible overlap >= ``min_covisible`` and the best screened object overlap of
    every other place <= ``overlap_ratio`` times its own. When no
    candidate's cloud is at hand the object check decides (``min_fraction``).
    """
    if decision.best is None:
        return decision
    if config.graph_top > 0:  # the decision ranked by graph similarity already
        graph, base = decision.score, decide(scores, groups, config, top_k).score
    else:
        base = decision.score
        graph = graph_decision(
            query, scores, groups, config.with_(graph_top=DENSE_GRAPH_TOP), get_place, top_k
        ).score
    cands = interleaved_places(
        (graph, base), groups, config.icp_top, per_place=config.icp_per_place, score=base
    )
    screened: dict[int, IcpResult] = {}
    prepared: dict = {}  # the query's registration maps, shared by the candidates
    for i in cands:
        target = get_cloud(i)
        if target is None:
            continue
        v = decision.verified.get(i)
        seeds = [v.pose] if v is not None and v.pose is not None else []
        r = align_clouds(
            query_cloud, target, query.up, get_place(i).up, seeds, prepared=prepared
        )
        if r is not None:
            screened[i] = r
    if not screened:
        v = decision.verification
        ok = v is not None and v.fraction >= config.min_fraction
        return replace(decision, accepted=bool(decision.accepted and ok))
    best_i = max(screened, key=lambda i: (_overlap(screened[i]), -i))
    up = get_place(best_i).up
    final = icp(
        query_cloud, get_cloud(best_i), screened[best_i].pose, IcpConfig(dof=config.icp_dof),
        up=up,
    )  # fmt: skip
    if not _overlap(final) >= _overlap(screened[best_i]) - 0.05:
        final = screened[best_i]  # the full ICP drifted off: keep the screen
    overlap = _overlap(final)
    covisible = _covisible(final)
    rival = max(
        (_overlap(r) for i, r in screened.items() if groups[i] != groups[best_i]),
        default=0.0,
    )
    accepted = (
        overlap >= config.min_overlap
        and covisible >= config.min_covisible
        and rival <= config.overlap_ratio * overlap
    )
    v = decision.verified.get(best_i)
    if v is None:
        v = Verification(0, 0.0, final.pose, np.zeros((0, 2), np.int64), float("nan"))
    return replace(
        _promote(decision, best_i, scores, groups, config, top_k),
        accepted=bool(accepted),
        verification=replace(v, pose=final.pose),
        refinement=final,
        screened=screened,
    )
