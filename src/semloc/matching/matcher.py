"""The match decision as one explicit pipeline: rank -> shortlist -> verify -> align -> accept.

:class:`Matcher` runs the stages of a :class:`semloc.matching.config.MatchConfig` over
any :class:`CandidateStore` (the place database, the leave-one-out evaluation, the loop
closer's submaps: the same code path for all of them):

1. **rank** every stored scan by its descriptors (:meth:`PlaceIndex.scores`, the fused
   score of ``config.rank``) and pick the best place and its runner-up (``decide``);
2. **shortlist** the places the costly stages look at, re-ranked by graph similarity
   when ``shortlist.graph_top`` > 0; the store is asked for all of them in one read;
3. **verify** the best ``verify.top`` places by RANSAC over object centres;
4. **align** the candidates on the labelled clouds when both are at hand
   (``align.method``: ``icp`` from the RANSAC pose, or ``dense``: global registration,
   a coarse screen, one full ICP);
5. **accept** the winner or call the query a new place (every threshold lives in
   ``config.accept``).

Candidate rows are the store's (and the index's) rows ``0..M-1``; inside the stages a
candidate is its position in ``scores.rows`` (the rows left after an excluded one).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import InputError
from ..geometry import rigid, rotation_between
from ..geometry.footprint import covisible_shared
from ..geometry.voxels import shared_fraction, voxel_set
from ..types import ScanDescription
from .calibrate import sigmoid
from .config import DEFAULT, AcceptConfig, AlignConfig, MatchConfig, get_preset
from .graph import match_graphs
from .icp import IcpConfig, IcpResult, LabelledCloud, icp
from .index import Decision, PlaceIndex, Scores, decide, missing_runner_up, top_k_order
from .likelihood import best_two_by_group
from .register import Source, prepare_registration
from .verify import Verification, verify
from .walls import wall_contradiction

# top_places sorts only the best (factor * k + slack) scores before it falls back to a
# full sort: enough rows for k distinct places whenever places have a few scans each.
_PARTIAL_SORT_FACTOR, _PARTIAL_SORT_SLACK = 4, 8


@runtime_checkable
class CandidateStore(Protocol):
    """What the matcher reads of the stored scans, by row (the index's rows).

    row(i): (scan, place, condition) names; place(i): the stored :class:`ScanDescription`
    (objects, up; graph edges need not be set); cloud(i): its labelled cloud prepared
    for ICP, or None when the store holds none; prefetch(rows): a hint that these rows
    are about to be read (a store may read them in one go; may do nothing).
    """

    def row(self, i: int) -> tuple[str, str, str | None]: ...

    def place(self, i: int) -> ScanDescription: ...

    def cloud(self, i: int) -> LabelledCloud | None: ...

    def prefetch(self, rows: Sequence[int]) -> None: ...


class ListStore:
    """A :class:`CandidateStore` over places in memory (``places[i]`` is row i) and an
    optional cloud getter (``clouds(i)``: row i's labelled cloud or None)."""

    def __init__(
        self,
        places: Sequence[ScanDescription],
        clouds: Callable[[int], LabelledCloud | None] | None = None,
    ) -> None:
        self.places = places
        self.clouds = clouds

    def row(self, i: int) -> tuple[str, str, str | None]:
        p = self.places[i]
        return p.scan, p.place_id, p.condition

    def place(self, i: int) -> ScanDescription:
        return self.places[i]

    def cloud(self, i: int) -> LabelledCloud | None:
        return None if self.clouds is None else self.clouds(i)

    def prefetch(self, rows: Sequence[int]) -> None:
        return None


@dataclass
class Match:
    """One query's answer: its scores against the candidate rows, the decision (in
    candidate positions, see the module doc) and the config that decided."""

    query: str
    scores: Scores
    decision: Decision
    config: MatchConfig
    names: dict[int, tuple[str, str, str | None]]  # candidate -> (scan, place, condition)

    @property
    def accepted(self) -> bool:
        return bool(self.decision.accepted and self.decision.best is not None)

    @property
    def place(self) -> str | None:
        """The matched place, None for a new place."""
        return self.names[int(self.decision.best)][1] if self.accepted else None

    @property
    def scan(self) -> str | None:
        """The matched scan, None for a new place."""
        return self.names[int(self.decision.best)][0] if self.accepted else None

    @property
    def pose(self) -> np.ndarray | None:
        """(4, 4) query -> matched scan when accepted with a pose, else None."""
        v = self.decision.verification
        if not self.accepted or v is None or v.pose is None:
            return None
        return np.asarray(v.pose, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        """The ``db query --json`` document (docs/formats.md)."""
        from .document import query_document

        return query_document(self)


class Matcher:
    """The decision of ``config`` (a :class:`MatchConfig`, or a preset's name).

    >>> Matcher("default").config.align.method
    'dense'
    """

    def __init__(self, config: MatchConfig | str = DEFAULT, *, threads: int | None = None) -> None:
        """threads: candidates the align stage registers and screens at once (None:
        the machine's cores, at most 4; 1: one after the other). The decision does not
        depend on it: each candidate's alignment is computed alone, and the results are
        gathered in the shortlist's order."""
        self.config = get_preset(config) if isinstance(config, str) else config
        if threads is not None and threads < 1:
            raise InputError(f"threads={threads!r} must be >= 1")
        self.threads = default_threads() if threads is None else int(threads)

    def match(
        self,
        query: ScanDescription,
        index: PlaceIndex,
        store: CandidateStore,
        *,
        query_cloud: LabelledCloud | None = None,
        exclude: int | None = None,
        top_k: int = 5,
        scores: Scores | None = None,
    ) -> Match:
        """Match ``query`` against every row of ``index`` (but ``exclude``), reading
        candidates from ``store``; ``query_cloud`` lets the align stage run.
        scores: the rank stage's result when the caller has it already (methods that
        share a ranking)."""
        if scores is None:
            scores = self.rank(query, index, exclude)
        rows = scores.rows
        groups = index.groups if rows.size == len(index) else index.groups[rows]
        return self.decide(query, scores, groups, store, query_cloud=query_cloud, top_k=top_k)

    def decide(
        self,
        query: ScanDescription,
        scores: Scores,
        groups: np.ndarray,
        store: CandidateStore,
        *,
        query_cloud: LabelledCloud | None = None,
        top_k: int = 5,
    ) -> Match:
        """Stages 2-5 on a ranking: ``scores`` of the candidate rows ``scores.rows`` and
        their place codes ``groups`` (M,)."""
        rows = scores.rows
        view = _Candidates(store, rows)
        clouds = query_cloud is not None
        base, d = self.shortlist(query, scores, groups, view, top_k, clouds=clouds)
        d = self.verify(query, scores, groups, view, d, top_k, clouds=clouds)
        if d.best is not None and self.config.verify.top > 0 and clouds:
            d = self.align(query, scores, groups, view, d, base, query_cloud, top_k)
        names = {i: store.row(int(rows[i])) for i in _positions(d)}
        return Match(query.scan, scores, d, self.config, names)

    # -- the stages

    def rank(self, query: ScanDescription, index: PlaceIndex, exclude: int | None = None) -> Scores:
        """Stage 1: similarities and likelihoods of ``query`` against every row."""
        return index.scores(query, self.config.rank, exclude)

    def shortlist(
        self,
        query: ScanDescription,
        scores: Scores,
        groups: np.ndarray,
        cands: _Candidates,
        top_k: int,
        *,
        clouds: bool = False,
    ) -> tuple[Decision, Decision]:
        """Stage 2: the ranking's decision (``base``) and the one the next stages start
        from (re-ranked by graph similarity when ``shortlist.graph_top`` > 0). The
        candidates any later stage may read are prefetched in one go."""
        cfg = self.config
        base = decide(scores, groups, cfg, top_k)
        if base.best is None:
            return base, base
        need = max(cfg.verify.top, cfg.shortlist.graph_top)
        if clouds and cfg.align.method == "dense" and cfg.verify.top > 0:
            need = max(need, cfg.align.graph_top)
        if need > 0:
            cands.prefetch(self._top_places(base.score, groups, need, cands))
        if cfg.shortlist.graph_top <= 0:
            return base, base
        score, matches = self._graph_scores(
            query, base.score, groups, cands, cfg.shortlist.graph_top
        )
        order_all = sorted(matches, key=lambda i: (-score[i], -base.score[i], i))
        best = order_all[0]
        others = [i for i in order_all if groups[i] != groups[best]]
        second = others[0] if others else None
        s1 = float(score[best])
        s2 = float(score[second]) if second is not None else 0.0
        ratio = s2 / s1 if s1 > 0 else 1.0
        accepted = s1 >= cfg.accept.min_graph and s1 > 0
        if cfg.accept.rule == "ratio":
            accepted = accepted and ratio <= cfg.accept.max_ratio
        order = np.asarray(order_all[: max(top_k, 1)], dtype=np.int64)
        d = Decision(best, second, bool(accepted), ratio, s1 - s2, score, order, graph=matches)
        return base, d

    def verify(
        self,
        query: ScanDescription,
        scores: Scores,
        groups: np.ndarray,
        cands: _Candidates,
        d: Decision,
        top_k: int,
        *,
        clouds: bool = False,
    ) -> Decision:
        """Stage 3: RANSAC over object centres on the best ``verify.top`` places; the
        one with the highest inlier fraction (ties: higher score) becomes the best.
        Accepted iff plausible by its score and its objects agree enough
        (``accept.min_fraction``; with clouds and ``align.method`` icp,
        ``align.admit_fraction`` admits it to ICP; dense: the clouds decide)."""
        cfg = self.config
        if cfg.verify.top <= 0 or d.best is None:
            return d
        checks: list[tuple[int, Verification]] = []
        for i in self._top_places(d.score, groups, cfg.verify.top, cands):
            c = cands.place(i)
            v = verify(
                query.objects, c.objects, cfg.verify.ransac, up_query=query.up, up_candidate=c.up
            )
            checks.append((i, v))
        best_i, best_v = max(checks, key=lambda iv: (iv[1].fraction, d.score[iv[0]]))
        acc = cfg.accept
        if cfg.shortlist.graph_top > 0:
            plausible = float(d.score[best_i]) >= acc.min_graph
        elif cfg.rank.fusion == "logistic":
            plausible = float(sigmoid(d.score[best_i])) >= acc.min_prob
        else:
            plausible = float(d.score[best_i]) >= acc.min_score
        least = acc.min_fraction
        if clouds and cfg.align.method == "icp":
            least = min(cfg.align.admit_fraction, acc.min_fraction)
        elif clouds and cfg.align.method == "dense":
            least = 0.0  # the clouds decide
        accepted = plausible and best_v.fraction >= least and best_v.inliers >= acc.min_inliers
        return replace(
            self._promote(d, best_i, scores, groups, top_k),
            accepted=bool(accepted),
            verification=best_v,
            verified={int(i): v for i, v in checks},
        )

    def align(
        self,
        query: ScanDescription,
        scores: Scores,
        groups: np.ndarray,
        cands: _Candidates,
        d: Decision,
        base: Decision,
        query_cloud: LabelledCloud,
        top_k: int,
    ) -> Decision:
        """Stage 4 (and its acceptance): ``align.method`` on the labelled clouds."""
        method = self.config.align.method
        if method == "icp":
            return self._icp(scores, groups, cands, d, query_cloud, top_k)
        if method == "dense":
            return self._dense(query, scores, groups, cands, d, base, query_cloud, top_k)
        return d

    # -- align: ICP from the RANSAC pose

    def _icp(self, scores, groups, cands, d: Decision, query_cloud, top_k) -> Decision:
        """Every verified candidate that passed the loose object check is refined from
        its RANSAC pose (the ``align.top`` with the highest inlier fraction); the one
        whose query object points overlap it most wins, and is kept iff that overlap
        >= ``accept.min_overlap`` and the space the two share (:func:`shared_space`) >=
        ``accept.min_shared``. No candidate cloud: the strict object check decides."""
        cfg, acc = self.config, self.config.accept
        v = d.verification
        if not d.accepted or v is None or v.pose is None or d.best is None:
            return d
        least = min(cfg.align.admit_fraction, acc.min_fraction)
        passed = [
            (i, w)
            for i, w in d.verified.items()
            if w.pose is not None and w.fraction >= least and w.inliers >= acc.min_inliers
        ]
        passed.sort(key=lambda iw: (-iw[1].fraction, -d.score[iw[0]], iw[0]))
        tried: list[tuple[float, int, Verification, IcpResult]] = []
        for i, w in passed[: cfg.align.top]:
            target = cands.cloud(i)
            if target is None:
                continue
            r = icp(query_cloud, target, w.pose, cfg.align.icp)
            tried.append((_overlap(r), i, w, r))
        if not tried:
            return replace(d, accepted=bool(v.fraction >= acc.min_fraction))
        overlap, best_i, w, r = max(tried, key=lambda t: (t[0], -t[1]))
        shared = shared_space(query_cloud, cands.cloud(best_i), r.pose, acc.shared_voxel)
        return replace(
            self._promote(d, best_i, scores, groups, top_k),
            accepted=bool(overlap >= acc.min_overlap and shared >= acc.min_shared),
            verification=replace(w, pose=r.pose),
            refinement=r,
            shared=shared,
        )

    # -- align: dense (global registration, screen, one full ICP)

    def _dense(self, query, scores, groups, cands, d: Decision, base, query_cloud, top_k):
        """Candidates: the first ``align.top`` places met walking down the graph
        ranking (over the base ranking's ``align.graph_top`` best places; the decision's
        own score when it is a graph decision) and the base ranking in turn. Each is
        aligned (:meth:`align_clouds`, seeded also by its RANSAC pose; when no
        uncontradicted one reaches a co-visible overlap of ``align.seen_below``, every
        one is aligned again from its footprint-judged starts, :meth:`align_seen`); the
        best-overlapping one is refined by a full ICP and judged by
        :func:`accept_alignment` (its object and co-visible overlaps, the runner-up
        place's best screened one, the space the two share, and, only where it can
        change the decision, the space shared where both saw: :func:`seen_space`). An
        alignment the wall-through-floor test contradicts
        (:mod:`semloc.matching.walls`, ``accept.walls``) is neither the best nor a
        runner-up, at its screened pose, and the best is tested again at the full ICP's;
        every alignment contradicted: a new place. When ``align.wide_top`` >
        ``align.top`` and the first places' uncontradicted alignments are weak
        (:func:`weak_shortlist`), the next places up to ``wide_top`` are aligned too. No
        candidate cloud: the object check."""
        cfg, acc = self.config, self.config.accept
        if cfg.shortlist.graph_top > 0:
            graph = d.score
        else:
            graph, _ = self._graph_scores(query, base.score, groups, cands, cfg.align.graph_top)
        wide = max(cfg.align.top, cfg.align.wide_top)
        chosen = interleaved_places(
            (graph, base.score), groups, wide, cfg.align.per_place, base.score
        )
        first, rest = split_shortlist(chosen, groups, cfg.align.top)
        screened: dict[int, IcpResult] = {}
        prepared: dict = {}  # the query's registration maps, shared by the candidates

        def screen(batch: list[int]) -> None:
            jobs = []  # read from the store here: a store need not be thread-safe
            for i in batch:
                target = cands.cloud(i)
                if target is None:
                    continue
                v = d.verified.get(i)
                if v is None and cfg.align.ransac_all:  # the verify stage did not see it
                    c = cands.place(i)
                    v = verify(query.objects, c.objects, cfg.verify.ransac, up_query=query.up,
                               up_candidate=c.up)  # fmt: skip
                seeds = [v.pose] if v is not None and v.pose is not None else []
                jobs.append((i, target, cands.place(i).up, seeds))
            for _, _, up, _ in jobs:  # the query's maps, before the threads share them
                self.source_maps(query_cloud, query.up, up, prepared)

            def one(job):
                _, target, up, seeds = job
                return self.align_clouds(
                    query_cloud, target, query.up, up, seeds, prepared=prepared, seen=False
                )

            for (i, *_), r in zip(jobs, _run_all(one, jobs, self.threads), strict=True):
                if r is not None:
                    screened[i] = r

        def screen_seen() -> None:
            jobs = [(i, cands.cloud(i), cands.place(i).up) for i in screened]

            def one(job):
                i, target, up = job
                return self.align_seen(
                    query_cloud, target, query.up, up, screened[i], prepared=prepared
                )

            for (i, *_), r in zip(jobs, _run_all(one, jobs, self.threads), strict=True):
                if r is not screened[i]:
                    screened[i] = r
                    walls.pop(i, None)  # tested again at the new pose

        def contradiction(i: int, pose: np.ndarray) -> float:
            if not acc.walls.on:
                return 0.0
            return wall_contradiction(
                query_cloud, cands.cloud(i), pose, query.up, cands.place(i).up, acc.walls
            )

        # candidates whose walls stand on the other side's open floor are out: neither
        # the best place nor a runner-up (a look-alike of another size or shape)
        walls: dict[int, float] = {}

        def usable_now() -> dict[int, IcpResult]:
            for i, r in screened.items():
                if i not in walls:
                    walls[i] = contradiction(i, r.pose)
            return {i: r for i, r in screened.items() if walls[i] <= acc.walls.max_share}

        screen(first)
        if rest and weak_shortlist(usable_now(), groups, cfg.align.widen_below):
            screen(rest)
        # no candidate aligned well: two partial views may meet only in a strip, which
        # the footprint-judged starts find (docs/graph.md step 2)
        below = cfg.align.seen_below
        if screened and below > 0:
            if max((_covisible(r) for r in usable_now().values()), default=0.0) < below:
                screen_seen()
        if not screened:
            v = d.verification
            ok = v is not None and v.fraction >= acc.min_fraction
            return replace(d, accepted=bool(d.accepted and ok))

        def refine(i: int, start: IcpResult) -> tuple[IcpResult, float]:
            """The full ICP of candidate i from its screened ``start``, and its wall
            share there."""
            up = cands.place(i).up
            final = icp(query_cloud, cands.cloud(i), start.pose, final_icp(cfg.align), up=up)
            if not _overlap(final) >= _overlap(start) - cfg.align.max_drop:
                final = start  # the full ICP drifted off: keep the screen
            return final, contradiction(i, final.pose)

        usable = usable_now()
        pool = usable or screened
        best_i = max(pool, key=lambda i: (_overlap(pool[i]), -i))
        if usable:
            final, wall_share = refine(best_i, usable[best_i])
        else:  # every alignment is contradicted: a new place
            final, wall_share = screened[best_i], walls[best_i]
        target = cands.cloud(best_i)
        shared = shared_space(query_cloud, target, final.pose, acc.shared_voxel)
        seen = float("nan")
        accepted = bool(usable) and wall_share <= acc.walls.max_share
        if accepted:

            def judged(seen: float) -> bool:
                return accept_alignment(final, usable, groups, best_i, acc, shared=shared,
                                        seen=seen)  # fmt: skip

            # the space shared where both saw, only when it can change the decision
            if not judged(seen) and acc.seen_shared > 0 and judged(1.0):
                seen = seen_space(query_cloud, target, final.pose, acc, cands.place(best_i).up)
            accepted = judged(seen)
        if not accepted and usable and acc.seen_shared > 0 and acc.seen_rivals:
            # refused: a place that agrees on what both saw, against the rivals that do
            results = dict(usable)
            agree: dict[int, float] = {}
            if wall_share <= acc.walls.max_share:
                results[best_i] = final
                if np.isfinite(seen):
                    agree[best_i] = seen
            else:
                results.pop(best_i)

            def agreement(i: int) -> float:
                if i not in agree:
                    agree[i] = seen_space(query_cloud, cands.cloud(i), results[i].pose, acc,
                                          cands.place(i).up)  # fmt: skip
                return agree[i]

            chosen = agreed_place(results, groups, agreement, acc)
            if chosen is not None and chosen != best_i:  # refined as the best would be
                refined, chosen_walls = refine(chosen, results[chosen])
                results[chosen] = refined
                agree.pop(chosen)
                if chosen_walls > acc.walls.max_share or (
                    agreed_place(results, groups, agreement, acc) != chosen
                ):
                    chosen = None
                else:
                    best_i, final, wall_share = chosen, refined, chosen_walls
                    shared = shared_space(query_cloud, cands.cloud(chosen), final.pose,
                                          acc.shared_voxel)  # fmt: skip
            if chosen is not None:
                seen, accepted = agree[best_i], True
        v = d.verified.get(best_i)
        if v is None:
            v = Verification(0, 0.0, final.pose, np.zeros((0, 2), np.int64), float("nan"))
        return replace(
            self._promote(d, best_i, scores, groups, top_k),
            accepted=bool(accepted),
            verification=replace(v, pose=final.pose),
            refinement=final,
            screened=screened,
            shared=shared,
            seen_shared=seen,
            walls=wall_share if acc.walls.on else float("nan"),
            contradicted={i: w for i, w in walls.items() if w > acc.walls.max_share},
        )

    def align_clouds(
        self,
        source: LabelledCloud,
        target: LabelledCloud,
        up_source: np.ndarray | None,
        up_target: np.ndarray | None,
        seeds: Sequence[np.ndarray] = (),
        *,
        prepared: dict | None = None,
        seen: bool = True,
    ) -> IcpResult | None:
        """The best coarse alignment of ``source`` onto ``target``: global registration
        hypotheses (the source first turned so that its up meets the target's) plus
        ``seeds`` ((4, 4) poses source -> target), each refined by ``align.screen`` about
        the target's up, then, when ``seen`` and the best of those has a co-visible
        overlap below ``align.seen_below``, the footprint-judged hypotheses too
        (:meth:`align_seen`); the one whose object points overlap most (None: nothing to
        align). prepared: a dict kept across calls with one source (its registration
        maps, one per target up)."""
        cfg = self.config.align
        ut, R0, maps = self.source_maps(source, up_source, up_target, prepared)
        reg = prepare_registration(maps, target.points, target.labels, memo=target.memo)
        turn = rigid(R0, np.zeros(3))
        inits = [] if reg is None else [h.pose @ turn for h in reg.hypotheses()]
        inits.extend(np.asarray(T, float) for T in seeds)
        best = _best_screen(source, target, inits, cfg.screen, ut, None)
        if reg is None:
            return best
        if not seen:
            if prepared is not None:  # kept for align_seen: S is not computed again
                prepared[("registration", id(target))] = (target, reg)
            return best
        if best is None or _covisible(best) < cfg.seen_below:
            best = self._screen_seen(source, target, reg, turn, ut, best)
        return best

    def align_seen(
        self,
        source: LabelledCloud,
        target: LabelledCloud,
        up_source: np.ndarray | None,
        up_target: np.ndarray | None,
        best: IcpResult | None,
        *,
        prepared: dict | None = None,
    ) -> IcpResult | None:
        """``best`` (an alignment of ``source`` onto ``target``, or None) against the
        footprint-judged registration hypotheses (``register.seen_hypotheses``: two
        partial views of one room at their true pose,
        :meth:`semloc.matching.register.Registration.seen_hypotheses`), each refined
        by ``align.screen``: whichever overlaps the most object points (``best`` on
        ties). The registration kept in ``prepared`` by :meth:`align_clouds` with
        ``seen`` False is reused."""
        ut, R0, maps = self.source_maps(source, up_source, up_target, prepared)
        kept = (prepared or {}).get(("registration", id(target)))
        if kept is not None and kept[0] is target:
            reg = kept[1]
        else:
            reg = prepare_registration(maps, target.points, target.labels, memo=target.memo)
        if reg is None:
            return best
        return self._screen_seen(source, target, reg, rigid(R0, np.zeros(3)), ut, best)

    def _screen_seen(self, source, target, reg, turn, up, best):
        """:func:`_best_screen` of ``best`` and the footprint-judged starts of ``reg``
        (a :class:`~semloc.matching.register.Registration`), turned by ``turn`` (4, 4)."""
        starts = (h.pose @ turn for h in reg.seen_hypotheses())
        return _best_screen(source, target, starts, self.config.align.screen, up, best)

    def source_maps(
        self,
        source: LabelledCloud,
        up_source: np.ndarray | None,
        up_target: np.ndarray | None,
        prepared: dict | None = None,
    ) -> tuple[np.ndarray, np.ndarray, Source]:
        """(the target's unit up (3,), the rotation (3, 3) turning the source's up onto
        it, the source's registration maps in that frame), the maps made once per target
        up and kept in ``prepared``."""
        ut = np.array([0.0, 0.0, 1.0]) if up_target is None else np.asarray(up_target, float)
        us = ut if up_source is None else np.asarray(up_source, float)
        R0 = rotation_between(us, ut)
        key = tuple(np.round(ut / np.linalg.norm(ut), 9))
        cache = prepared if prepared is not None else {}
        if key not in cache:
            reg = self.config.align.register
            cache[key] = Source(source.points @ R0.T, source.labels, ut, reg)
        return ut, R0, cache[key]

    # -- helpers

    def _top_places(
        self, score: np.ndarray, groups: np.ndarray, k: int, cands: _Candidates | None = None
    ) -> list[int]:
        per_place = self.config.shortlist.per_place
        if cands is None:
            return top_places(score, groups, k, per_place)
        return cands.ranking(score, groups, per_place).top(k)

    def _graph_scores(self, query, base_score, groups, cands, k: int):
        """Graph similarity of the ``k`` best places by ``base_score`` (``shortlist``
        scans each; -inf elsewhere) and the graph matches by candidate."""
        matches = {}
        prepared: dict = {}  # the query's side of every match, computed once
        for i in self._top_places(base_score, groups, k, cands):
            c = cands.place(i)
            matches[i] = match_graphs(
                query.objects,
                c.objects,
                self.config.shortlist.graph,
                up_query=query.up,
                up_candidate=c.up,
                prepared=prepared,
            )
        score = np.full(base_score.shape, -np.inf)
        for i, m in matches.items():
            score[i] = m.similarity
        return score, matches

    def _promote(self, d: Decision, best_i: int, scores: Scores, groups, top_k: int) -> Decision:
        """``d`` with candidate ``best_i`` as its best: the runner-up (the best candidate
        of another place), margin, joint-likelihood ratio and order follow."""
        if best_i != d.best:
            masked = np.where(groups == groups[best_i], -np.inf, d.score)
            second = best_two_by_group(masked, groups)[0] if np.isfinite(masked).any() else None
        else:
            second = d.second
        s2 = float(d.score[second]) if second is not None else missing_runner_up(self.config.rank)
        l2 = scores.joint_at(second) if second is not None else 1.0
        lb = scores.joint_at(best_i)
        order = [best_i] + [int(i) for i in d.order if i != best_i]
        return replace(
            d,
            best=best_i,
            second=second,
            margin=float(d.score[best_i] - s2),
            ratio=l2 / lb if lb > 0 else 1.0,
            order=np.asarray(order[: max(top_k, 1)], dtype=np.int64),
        )


class _Candidates:
    """The store seen by candidate position (an index into ``scores.rows``); each
    place is read once per query."""

    def __init__(self, store: CandidateStore, rows: np.ndarray) -> None:
        self.store = store
        self.rows = rows
        self._places: dict[int, ScanDescription] = {}
        self._rankings: list[PlaceRanking] = []

    def ranking(self, score: np.ndarray, groups: np.ndarray, per_place: int) -> PlaceRanking:
        """The places ranked by ``score`` (the very array), kept for this query."""
        for r in self._rankings:
            if r.score is score and r.groups is groups and r.per_place == per_place:
                return r
        self._rankings.append(PlaceRanking(score, groups, per_place))
        return self._rankings[-1]

    def prefetch(self, positions: Sequence[int]) -> None:
        self.store.prefetch([int(self.rows[i]) for i in positions])

    def place(self, i: int) -> ScanDescription:
        if i not in self._places:
            self._places[i] = self.store.place(int(self.rows[i]))
        return self._places[i]

    def cloud(self, i: int) -> LabelledCloud | None:
        return self.store.cloud(int(self.rows[i]))


def final_icp(align: AlignConfig) -> IcpConfig:
    """The full ICP of the dense decision's best screened candidate: ``align.icp``, from
    its first stage whose radius is no larger than the screen's last when
    ``align.resume`` (all of them when none is)."""
    radii = align.icp.radii
    if align.resume:
        last = align.screen.radii[-1]
        kept = tuple(r for r in radii if r <= last)
        if kept:
            radii = kept
    return replace(align.icp, radii=radii) if radii != align.icp.radii else align.icp


def default_threads() -> int:
    """The align stage's threads by default: the machine's cores, at most 4."""
    return max(1, min(4, os.cpu_count() or 1))


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _run_all(fn: Callable, jobs: list, threads: int) -> list:
    """``[fn(j) for j in jobs]``, on up to ``threads`` threads (the compiled searches
    and numpy release the GIL); ``jobs[k][1]`` is job k's target cloud. Jobs that share
    a target cloud run one after the other, on this thread (its lazily built parts are
    not guarded)."""
    if threads <= 1 or len(jobs) <= 1 or len({id(j[1]) for j in jobs}) < len(jobs):
        return [fn(j) for j in jobs]
    with _POOLS_LOCK:
        pool = _POOLS.get(threads)
        if pool is None:
            pool = _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="semloc-align")
    return list(pool.map(fn, jobs))


def _positions(d: Decision) -> list[int]:
    """The candidate positions a :class:`Match` reports: the order, best, runner-up,
    and every verified, graph-matched or aligned candidate."""
    out = [int(i) for i in d.order]
    for extra in ([d.best, d.second], d.verified, d.graph, d.screened):
        out.extend(int(i) for i in extra if i is not None)
    return list(dict.fromkeys(out))


def _best_screen(source, target, starts, config, up, best: IcpResult | None):
    """The best of ``best`` and ``source`` screened onto ``target`` by ICP (``config``,
    about ``up``) from each of ``starts`` ((4, 4) poses): most object overlap, the
    earlier on ties."""
    for T0 in starts:
        r = icp(source, target, T0, config, up=up)
        if best is None or _overlap(r) > _overlap(best):
            best = r
    return best


def _overlap(r: IcpResult) -> float:
    return r.object_overlap if np.isfinite(r.object_overlap) else r.overlap


def _covisible(r: IcpResult) -> float:
    return r.covisible_overlap if np.isfinite(r.covisible_overlap) else _overlap(r)


def top_places(score: np.ndarray, groups: np.ndarray, k: int, per_place: int = 3) -> list[int]:
    """Candidate indices of the ``k`` best places with up to ``per_place`` best scans of
    each (a place scanned several times is verified against each), best score first
    (ties by index). score, groups: (M,)."""
    return PlaceRanking(score, groups, per_place).top(k)


class PlaceRanking:
    """:func:`top_places` of one score array for any k: the places are found once, for
    the largest k asked so far, and a smaller k takes the first of them (the stages of
    one query ask for the best 10 places, then the best 3)."""

    def __init__(self, score: np.ndarray, groups: np.ndarray, per_place: int) -> None:
        self.score, self.groups, self.per_place = score, groups, per_place
        self._places: list[int] = []  # place codes, best first
        self._k = 0
        self._scans: dict[int, list[int]] = {}  # place code -> its best scans

    def top(self, k: int) -> list[int]:
        if self.score.size == 0 or k <= 0:
            return []
        if k > self._k:
            self._places, self._k = _first_places(self.score, self.groups, k), k
        out: list[int] = []
        for g in self._places[:k]:
            if g not in self._scans:
                self._scans[g] = _best_scans([g], self.groups, self.score, self.per_place)
            out.extend(self._scans[g])
        return sorted(out, key=lambda i: (-self.score[i], i))


def _first_places(score: np.ndarray, groups: np.ndarray, k: int) -> list[int]:
    """The place codes of the first ``k`` places met down the ranking by ``score``."""
    order = top_k_order(score, min(len(score), _PARTIAL_SORT_FACTOR * k + _PARTIAL_SORT_SLACK))
    if len(order) < len(score) and len({int(g) for g in groups[order]}) < k:
        order = np.argsort(-score, kind="stable")
    chosen: list[int] = []
    for i in order:
        g = int(groups[i])
        if g not in chosen:
            chosen.append(g)
            if len(chosen) == k:
                break
    return chosen


def accept_alignment(
    final: IcpResult,
    screened: dict[int, IcpResult],
    groups: np.ndarray,
    best: int,
    accept: AcceptConfig,
    *,
    shared: float,
    seen: float = float("nan"),
) -> bool:
    """The accept stage of a dense alignment: candidate ``best``, refined to ``final``,
    against the best screened alignment of every other place (``screened``: candidate
    -> result; groups: place code by candidate).

    Accepted iff its object overlap >= ``min_overlap``, its co-visible overlap >=
    ``min_covisible``, the space the two clouds share once aligned (``shared``, from
    :func:`shared_space`) >= ``min_shared``, and the runner-up place's best measure <=
    ``overlap_ratio`` times its own, the measure being ``accept.rival_on``: ``object``
    (the object overlap) or ``covisible`` (the co-visible overlap, the share of the
    object points lying where
    the other side saw the room that agree: it does not fall with how little two
    partial views share, so two partial views of one room are judged against an
    impostor as two full views are; on full views both measures are the same).
    seen: the space shared where both saw (:func:`seen_space`; NaN: not measured); when
    ``accept.seen_shared`` > 0 and it reaches that, the shared-space test passes and the
    runner-up may come up to ``max(overlap_ratio, seen_ratio)`` times its own."""
    measure = _covisible if accept.rival_on == "covisible" else _overlap
    own = measure(final)
    rival = max(
        (measure(r) for i, r in screened.items() if groups[i] != groups[best]),
        default=0.0,
    )
    agreed = accept.seen_shared > 0 and seen >= accept.seen_shared
    ratio = max(accept.overlap_ratio, accept.seen_ratio) if agreed else accept.overlap_ratio
    return bool(
        _overlap(final) >= accept.min_overlap
        and _covisible(final) >= accept.min_covisible
        and (shared >= accept.min_shared or agreed)
        and rival <= ratio * own
    )


def agreed_place(
    results: dict[int, IcpResult],
    groups: np.ndarray,
    agreement: Callable[[int], float],
    accept: AcceptConfig,
) -> int | None:
    """The candidate a dense decision accepts on the space shared where both saw, when
    the plain tests (:func:`accept_alignment`) refused its best: walking every
    candidate's alignment (``results``: candidate -> result, uncontradicted; groups:
    place code by candidate) by object overlap, the first whose object and co-visible
    overlaps pass (``min_overlap``, ``min_covisible``), that agrees on at least
    ``accept.seen_shared`` of what both saw (``agreement(i)``, :func:`seen_space` at its
    pose), and that no candidate of another place both overlaps more than
    ``max(overlap_ratio, seen_ratio)`` times its object overlap and agrees as well (a
    rival whose alignment disagrees where both saw is no evidence of another place);
    None when there is none. A place's every scan is walked, not only its best: a
    partial view may overlap one scan more at a pose shifted off the room and agree
    only with another. ``agreement`` is asked only where it decides."""
    order = sorted(results, key=lambda i: (-_overlap(results[i]), i))
    ratio = max(accept.overlap_ratio, accept.seen_ratio)
    for i in order:
        r = results[i]
        if _overlap(r) < accept.min_overlap or _covisible(r) < accept.min_covisible:
            continue
        if not agreement(i) >= accept.seen_shared:
            continue
        bar = ratio * _overlap(r)
        rivals = (j for j in order if groups[j] != groups[i] and _overlap(results[j]) > bar)
        if not any(agreement(j) >= accept.seen_shared for j in rivals):
            return i
    return None


def shared_space(
    source: LabelledCloud, target: LabelledCloud, pose: np.ndarray, voxel: float
) -> float:
    """The share of the smaller cloud's voxels of side ``voxel`` (metres) that both
    occupy once ``source`` is moved by ``pose`` ((4, 4) source -> target): 1 for two
    views of one room that saw the same space, near 0 for a look-alike whose few
    aligned objects leave the rest of it outside the other room."""
    return shared_fraction(
        voxel_set(source.points, pose, voxel), voxel_set(target.points, np.eye(4), voxel)
    )


def seen_space(
    source: LabelledCloud,
    target: LabelledCloud,
    pose: np.ndarray,
    accept: AcceptConfig,
    up: np.ndarray | None = None,
) -> float:
    """The same share counted only over the voxels that stand on the other cloud's
    floor plan (:func:`semloc.geometry.footprint.covisible_shared`, on voxels of side
    ``accept.shared_voxel``, holes up to twice ``accept.seen_close`` closed, the floor
    ``accept.seen_floor``; up: the target's, z when None): two partial views of one
    room agree on nearly all the space both saw, however little that is; a look-alike
    does not."""
    return covisible_shared(
        source.points,
        target.points,
        pose,
        accept.shared_voxel,
        up,
        close=round(accept.seen_close / accept.shared_voxel),
        min_seen=accept.seen_floor,
    )


def split_shortlist(
    chosen: Sequence[int], groups: np.ndarray, k: int
) -> tuple[list[int], list[int]]:
    """``chosen`` (candidates grouped place by place, as :func:`interleaved_places`
    returns them) cut after its first ``k`` places: (those candidates, the rest)."""
    seen: list[int] = []
    first: list[int] = []
    rest: list[int] = []
    for i in chosen:
        g = int(groups[i])
        if g not in seen:
            seen.append(g)
        (first if len(seen) <= k else rest).append(int(i))
    return first, rest


def weak_shortlist(screened: dict[int, IcpResult], groups: np.ndarray, below: float) -> bool:
    """Whether the screened alignments of a shortlist are too weak to stop at: no
    candidate, or the best one's co-visible overlap is below ``below``, or another
    place's best co-visible overlap comes within a factor 2 of it (the evidence does not
    single one place out). below <= 0: never weak."""
    if below <= 0:
        return False
    if not screened:
        return True
    best = max(screened, key=lambda i: (_covisible(screened[i]), -i))
    top = _covisible(screened[best])
    rival = max(
        (_covisible(r) for i, r in screened.items() if groups[i] != groups[best]),
        default=0.0,
    )
    return top < below or rival > 0.5 * top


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
