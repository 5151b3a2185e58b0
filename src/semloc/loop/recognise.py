"""The one place the loop closer calls matching through: a store of submaps and
:func:`recognise`.

The store is an in-memory :class:`semloc.matching.index.PlaceIndex` for retrieval and a
:class:`semloc.matching.matcher.CandidateStore` (the submaps' places and
:class:`semloc.matching.icp.LabelledCloud`); :class:`semloc.matching.matcher.Matcher`
decides, as for a database query, under the default decision with fewer candidates
(:data:`LOOP_MATCH`; the labelled clouds decide).
Nothing else in :mod:`semloc.loop` imports :mod:`semloc.matching` for matching, so this
module is what changes when matching gets another interface.

Submaps differ from rescans of rooms in one way the default decision cannot know: two
earlier submaps of one stretch of the map (consecutive, overlapping, or already linked
by a loop) are one place, not rivals. The store therefore carries a *place group* per
submap (the loop closer merges groups when it accepts a loop), and the decision's
runner-up test is applied here instead of inside the matcher: a candidate counts as a
rival only when it belongs to another group *and* its alignment puts the query somewhere
else than the best candidate's does (further than ``same_place_m`` / ``same_place_deg``
once both are taken into the odometry frame through their anchors).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..matching.config import DEFAULT, MatchConfig
from ..matching.icp import IcpConfig, IcpResult, LabelledCloud
from ..types import ScanDescription

#: the default decision with 2 candidate places aligned per query, one submap each (the
#: default aligns 4 places x 2 scans: a loop closer queries every few seconds, and two
#: earlier submaps of one place are two "places" here), without the footprint-judged
#: registration starts (``align.seen_below`` 0): most of a loop closer's queries are new
#: places, every candidate of which aligns weakly, so they would be screened for nearly
#: every query (81 of 141 alignments on the default trajectory), and on that trajectory
#: they find no other loop (docs/benchmarks.md); and with the shared-space test on the
#: whole space only (``accept.seen_shared`` 0: the loop closer's own runner-up test is
#: applied between place groups, at ``accept.overlap_ratio``)
LOOP_MATCH = DEFAULT.updated(
    {"align": {"top": 2, "per_place": 1, "seen_below": 0.0}, "accept": {"seen_shared": 0.0}}
)


@dataclass(frozen=True)
class RecogniseConfig:
    """match: the matching decision (:data:`LOOP_MATCH`; its ``accept.overlap_ratio`` is applied
    here, between place groups); same_place_m, same_place_deg: two candidates whose
    alignments put the query's anchor within this distance and angle of each other in
    the odometry frame are the same place (1.0 m, 15 degrees: far more than a true
    alignment's error, far less than a look-alike elsewhere in the building);
    the share of the smaller submap's voxels the two must have in common once aligned
    is the decision's own test (``match.accept.min_shared``, 0.3, and ``shared_voxel``)."""

    match: MatchConfig = LOOP_MATCH
    same_place_m: float = 1.0
    same_place_deg: float = 15.0
    top_k: int = 5


@dataclass
class LoopMatch:
    """An accepted, verified match of a query submap to a stored one.

    query, target: submap names; pose: (4, 4) query anchor -> target anchor
    (``p_target = pose @ p_query``); score: object overlap of the final alignment;
    covisible: its co-visible overlap; rival: the best object overlap of a rival place
    (0 if none); shared: the share of the smaller submap's voxels the two have in
    common once aligned; pairs: inlier pairs of the alignment; rmse: metres over them;
    document: the ``db query --json`` document of the decision.
    """

    query: str
    target: str
    pose: np.ndarray
    score: float
    covisible: float
    rival: float
    pairs: int
    rmse: float
    document: dict = field(default_factory=dict)
    shared: float = float("nan")


class SubmapStore:
    """Submaps that queries are matched against, in memory: descriptions, labelled
    clouds, place groups and anchor poses (odometry), appended in time order."""

    def __init__(self, voxel: float | None = None) -> None:
        from ..matching.index import PlaceIndex

        self.index = PlaceIndex()
        self.voxel = IcpConfig().voxel if voxel is None else voxel
        self.names: list[str] = []
        self.places: list[ScanDescription] = []
        self.clouds: list[LabelledCloud] = []
        self.anchors: list[np.ndarray] = []
        self._row: dict[str, int] = {}

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self._row

    def add(
        self,
        name: str,
        place: ScanDescription,
        cloud: LabelledCloud,
        anchor: np.ndarray | None = None,
        group: str | None = None,
    ) -> None:
        """Store a submap: ``place`` (its description), ``cloud`` (labels in sunrgbd37),
        ``anchor`` (4, 4) odometry pose of its anchor frame (identity when None),
        ``group``: the place group (its own name when None)."""
        self.add_many([(name, place, cloud, anchor, group)])

    def add_many(self, items) -> None:
        """Store several submaps at once: ``(name, place, cloud, anchor, group)`` each."""
        from dataclasses import replace

        items = list(items)
        if not items:
            return
        self.index.add_many([replace(p, scan=n, place=g or n) for n, p, _, _, g in items])
        for name, place, cloud, anchor, _ in items:
            self._row[name] = len(self.names)
            self.names.append(name)
            self.places.append(place)
            self.clouds.append(cloud)
            self.anchors.append(np.eye(4) if anchor is None else np.asarray(anchor, float))

    def group(self, name: str) -> str:
        return self.index.places[self._row[name]]

    # the CandidateStore protocol (rows of ``index``)

    def row(self, i: int) -> tuple[str, str, str | None]:
        return self.names[i], self.index.places[i], None

    def place(self, i: int) -> ScanDescription:
        return self.places[i]

    def cloud(self, i: int) -> LabelledCloud:
        return self.clouds[i]

    def prefetch(self, rows) -> None:
        return None

    def labelled_cloud(self, points: np.ndarray, labels: np.ndarray) -> LabelledCloud:
        """The store's ICP-ready cloud of (N, 3) points with (N,) sunrgbd37 labels."""
        return LabelledCloud(points, labels, self.voxel)


def _same_place(Ta: np.ndarray, Tb: np.ndarray, metres: float, degrees: float) -> bool:
    from ..geometry import pose_error

    rot, dist = pose_error(Ta, Tb)
    return dist <= metres and rot <= degrees


def recognise(
    query: ScanDescription,
    query_cloud: LabelledCloud,
    store: SubmapStore,
    config: RecogniseConfig | None = None,
) -> LoopMatch | None:
    """Match a submap (its description and labelled cloud, in its anchor frame) against
    the store; the accepted match or None (a new place, or an empty store). The
    runner-up test is between place groups, as the module docstring says.
    """
    from dataclasses import replace

    from ..matching.matcher import Matcher

    cfg = config or RecogniseConfig()
    if len(store) == 0:
        return None
    # the rival test is applied below, between place groups
    mcfg = replace(cfg.match, accept=replace(cfg.match.accept, overlap_ratio=float("inf")))
    match = Matcher(mcfg).match(query, store.index, store, query_cloud=query_cloud,
                                top_k=cfg.top_k)  # fmt: skip
    decision, rows = match.decision, match.scores.rows
    groups = store.index.groups[rows]
    doc = match.to_json()
    if not decision.accepted or decision.best is None or decision.refinement is None:
        return None
    best = int(decision.best)
    final: IcpResult = decision.refinement
    overlap = _overlap(final)
    best_row = int(rows[best])
    where = store.anchors[best_row] @ final.pose  # the query's anchor, by the best
    rival = 0.0
    for i, r in decision.screened.items():
        row = int(rows[i])
        if groups[i] == groups[best] or i in decision.contradicted:
            continue  # a look-alike the wall-through-floor test ruled out is no rival
        if _same_place(store.anchors[row] @ r.pose, where, cfg.same_place_m, cfg.same_place_deg):
            continue
        rival = max(rival, _overlap(r))
    doc["rival_overlap"] = round(rival, 4)
    if rival > cfg.match.accept.overlap_ratio * overlap:
        doc["accepted"], doc["match"] = False, None
        return None
    shared = float(decision.shared)
    doc["shared"] = round(shared, 4)
    return LoopMatch(
        query=query.scan,
        target=store.names[best_row],
        pose=np.asarray(final.pose, dtype=np.float64),
        score=float(overlap),
        covisible=float(final.covisible_overlap),
        rival=float(rival),
        pairs=int(final.pairs),
        rmse=float(final.rmse),
        document=doc,
        shared=float(shared),
    )


def _overlap(r: IcpResult) -> float:
    return float(r.object_overlap if np.isfinite(r.object_overlap) else r.overlap)
