"""The match decision's configuration: one tree of stage configs, and its named presets.

A decision runs five stages (:class:`semloc.matching.matcher.Matcher`), and each stage
owns one config:

``rank``
    How every stored scan is scored against the query (:class:`RankConfig`).
``shortlist``
    Which places go on to the costly stages, and graph matching (:class:`ShortlistConfig`).
``verify``
    Object-centre RANSAC on the best places (:class:`VerifyStageConfig`).
``align``
    Global registration and ICP on the labelled clouds (:class:`AlignConfig`).
``accept``
    Every threshold that turns the evidence into "this place" or "new place"
    (:class:`AcceptConfig`).

``semloc db query --config FILE`` and ``semloc evaluate --config FILE`` read a JSON
document that sets any field at any depth over the default tree (an unknown key is an
error naming it); ``db query --json`` echoes the whole tree under ``"config"``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..configs import check, check_choice, load_json, to_json, updated
from ..errors import InputError
from .graph import GraphConfig
from .icp import IcpConfig
from .register import RegisterConfig
from .verify import VerifyConfig
from .walls import WallsConfig

DESCRIPTORS = ("bosw", "boswp")  # the paper's; BoSWD (word pairs by distance) is ours
ALL_DESCRIPTORS = ("bosw", "boswp", "boswd")


@dataclass(frozen=True)
class RankConfig:
    """Scoring every stored scan.

    weighting: ``paper`` (Eq. 3: log(N / n_w)), ``idf`` (log(M / df_w)) or ``none``.
    tf: ``linear`` (n_wi / n_i, the paper) or ``sqrt`` (Hellinger-style).
    fusion: ``product`` of the per-descriptor likelihoods (Eq. 6), ``zsum``, the sum of
      the similarities' standard scores over the database, or ``logistic``, the
      calibrated logit ``weights . features + bias`` (:mod:`semloc.matching.calibrate`;
      6 weights: cosine then standard score of BoSW, BoSWP and BoSWD).
    descriptors: which descriptors enter a product or zsum fusion.
    """

    weighting: str = "paper"
    tf: str = "linear"
    fusion: str = "product"
    descriptors: tuple[str, ...] = DESCRIPTORS
    weights: tuple[float, ...] = ()
    bias: float = 0.0

    def __post_init__(self) -> None:
        check_choice("rank.weighting", self.weighting, ("paper", "idf", "none"))
        check_choice("rank.tf", self.tf, ("linear", "sqrt"))
        check_choice("rank.fusion", self.fusion, ("product", "zsum", "logistic"))
        check(
            bool(self.descriptors) and all(d in ALL_DESCRIPTORS for d in self.descriptors),
            f"rank.descriptors must be a non-empty subset of {', '.join(ALL_DESCRIPTORS)}",
        )
        if self.fusion == "logistic":
            check(
                len(self.weights) == 2 * len(ALL_DESCRIPTORS),
                f"rank.weights: logistic fusion needs {2 * len(ALL_DESCRIPTORS)} weights, "
                f"found {len(self.weights)}",
            )

    @property
    def needed(self) -> tuple[str, ...]:
        """The descriptors this ranking scores: BoSW and BoSWP always (the paper's joint
        likelihood is reported), BoSWD when the fusion uses it."""
        extra = self.fusion == "logistic" or "boswd" in self.descriptors
        return ALL_DESCRIPTORS if extra else DESCRIPTORS


@dataclass(frozen=True)
class ShortlistConfig:
    """The places the costly stages look at.

    graph_top: when > 0, the ``graph_top`` best places by score (``per_place`` scans
      each) are matched as object graphs (:mod:`semloc.matching.graph`, ``graph``) and
      re-ranked by graph similarity; the decision's score is then that similarity.
    per_place: scans of one place a stage checks (a place scanned several times).
    """

    graph_top: int = 0
    per_place: int = 3
    graph: GraphConfig = field(default_factory=GraphConfig)

    def __post_init__(self) -> None:
        check(self.graph_top >= 0, "shortlist.graph_top must be >= 0")
        check(self.per_place >= 1, "shortlist.per_place must be >= 1")


@dataclass(frozen=True)
class VerifyStageConfig:
    """Geometric verification by RANSAC over object centres (:mod:`semloc.matching.verify`).

    top: the best ``top`` places are verified (0: no verification); ransac: its
    parameters (inlier distance, hypotheses, 4 or 6 degrees of freedom, ...).
    """

    top: int = 0
    ransac: VerifyConfig = field(default_factory=VerifyConfig)

    def __post_init__(self) -> None:
        check(self.top >= 0, "verify.top must be >= 0")


# The coarse ICP that screens every registration hypothesis: fewer points, no 5 cm stage.
# Every start runs to the end: abandoning starts after the 40 cm stage (``abandon`` 0.4,
# the default for a while) left rival places' overlaps lower than they reach, and the
# runner-up test then let two new places of `sim --seed 200` through as look-alikes
# (docs/benchmarks.md, "The dense decision").
_SCREEN_ICP = IcpConfig(
    dof=4,
    samples=1500,
    radii=(0.4, 0.2, 0.1),
    iterations=8,
    tol=1e-3,
    overlap_samples=4000,
)


@dataclass(frozen=True)
class AlignConfig:
    """Alignment on the labelled clouds, when both are at hand.

    method: ``none`` keeps the RANSAC pose; ``icp`` refines the verified candidates
      (at most ``top`` of them, with at least ``admit_fraction`` of their objects
      agreeing) from their RANSAC pose by ICP (``icp``); ``dense`` aligns without
      trusting the objects: the first ``top`` places met walking down two rankings in
      turn (graph similarity over the ``graph_top`` best places, and the score), up to
      ``per_place`` scans each, are registered globally (``register``), every hypothesis
      and the RANSAC pose are screened by a coarse ICP (``screen``), and the
      best-overlapping candidate gets a full ICP (``icp``); the full ICP is kept unless
      its object overlap falls more than ``max_drop`` below the screen's.
    resume: with ``dense``, the full ICP starts at the first of its stages whose radius
      is no larger than the screen's last (the screen has converged there already; its
      larger stages would only repeat it); False: every stage of ``icp``.
    wide_top, widen_below: the adaptive shortlist of ``dense``: when the screened
      alignments of the first ``top`` places are weak (the best co-visible overlap is
      below ``widen_below``, or another place comes within half of it; see
      :func:`semloc.matching.matcher.weak_shortlist`), the next places up to
      ``wide_top`` in all are screened too (a partial revisit is often ranked low by
      its descriptors). wide_top <= top or widen_below = 0: a fixed shortlist.
    seen_below: with ``dense``, the candidates' footprint-judged registration hypotheses
      (``register.seen_hypotheses``) are screened only when no candidate's other starts
      (uncontradicted) reach a co-visible overlap of this (1: always; 0: never; 0.28,
      the acceptance's ``min_covisible``: a query with a place it could accept needs no
      more; 0.28, 0.35, 0.5 and 1 gave the same decisions on three partial development
      sets). Aligning one pair (``Matcher.align_clouds``), the same test on that pair.
    ransac_all: with ``dense``, every candidate aligned is also started from its
      object-centre RANSAC pose (``verify.ransac``), those the verify stage did not
      check (it checks the ``verify.top`` best places) verified first; False (the
      default): only the verify stage's poses seed the alignment. On: 234 / 4 against
      231 / 4 correct / wrong on three partial development sets, but one more wrong
      place on the full-view calibration set (docs/benchmarks.md).
    """

    method: str = "none"
    top: int = 3
    per_place: int = 2
    graph_top: int = 10
    wide_top: int = 0
    widen_below: float = 0.0
    seen_below: float = 0.28
    ransac_all: bool = False
    admit_fraction: float = 0.15
    max_drop: float = 0.05
    resume: bool = True
    icp: IcpConfig = field(default_factory=IcpConfig)
    screen: IcpConfig = _SCREEN_ICP
    register: RegisterConfig = field(default_factory=RegisterConfig)

    def __post_init__(self) -> None:
        check_choice("align.method", self.method, ("none", "icp", "dense"))
        check(self.top >= 1, "align.top must be >= 1")
        check(self.per_place >= 1, "align.per_place must be >= 1")
        check(self.graph_top >= 1, "align.graph_top must be >= 1")
        check(0 <= self.admit_fraction <= 1, "align.admit_fraction must lie in [0, 1]")
        check(self.max_drop >= 0, "align.max_drop must be >= 0")
        check(self.wide_top >= 0, "align.wide_top must be >= 0")
        check(0 <= self.widen_below <= 1, "align.widen_below must lie in [0, 1]")
        check(0 <= self.seen_below <= 1, "align.seen_below must lie in [0, 1]")


@dataclass(frozen=True)
class AcceptConfig:
    """Every threshold of the decision.

    rule: on the score, ``ratio`` (the paper: accept iff the runner-up place's score /
      the best <= ``max_ratio``, and best > 1; with graph matching, on the graph
      similarity), ``margin`` (best >= ``min_score`` and best - runner-up >=
      ``min_margin``) or ``probability`` (sigmoid(best logit) >= ``min_prob`` and best -
      runner-up >= ``min_margin``).
    min_graph: with graph matching, the least graph similarity.
    min_fraction, min_inliers: a verified match needs this inlier fraction and count
      (with clouds and ``align.method`` icp, ``align.admit_fraction`` admits a candidate
      to ICP instead).
    min_overlap, min_covisible, overlap_ratio: aligned on the clouds, a match needs this
      object overlap, this co-visible overlap, and the best overlap of any other place
      <= ``overlap_ratio`` times its own.
    rival_on: what that runner-up test compares: ``object`` (the object overlaps) or
      ``covisible`` (the co-visible overlaps: fair to partial views, see
      :func:`semloc.matching.matcher.accept_alignment`).
    min_shared, shared_voxel: aligned on the clouds, a match needs this share of the
      smaller cloud's voxels of side ``shared_voxel`` (metres) occupied by both once
      aligned (:func:`semloc.geometry.voxels.shared_fraction`): a look-alike aligned on a
      few objects of another room leaves most of its space outside that room.
    seen_shared, seen_ratio: the space shared where both saw
      (:func:`semloc.geometry.footprint.covisible_shared`: the same share over only the
      voxels standing on the other side's floor plan). Two partial views of one room
      share little space, but agree on nearly all of what both saw, where a look-alike
      disagrees. A dense alignment whose co-visible shared space reaches
      ``seen_shared`` needs no ``min_shared``, and its runner-up place may come up to
      ``seen_ratio`` (when larger than ``overlap_ratio``) times its overlap (0: off).
      seen_rivals: when the best place is refused, the first place (by object overlap)
      that agrees on ``seen_shared`` of what both saw is accepted instead if no place
      that agrees as well comes within that ratio of it: a rival whose alignment
      disagrees where both saw is no evidence of another place
      (:func:`semloc.matching.matcher.agreed_place`).
      seen_close: holes in a floor plan up to twice this wide are closed (metres);
      seen_floor: the co-visible voxels count as at least this share of the smaller
      cloud's (a sliver of common floor plan is not full agreement).
    walls: the wall-through-floor test of a dense alignment
      (:mod:`semloc.matching.walls`): a candidate whose walls, once aligned, stand on
      the open floor the other side saw (or the other way round) is out of the
      decision, as its best place and as a runner-up (off: ``max_share`` 1).
    """

    rule: str = "ratio"
    max_ratio: float = 0.8
    min_score: float = 0.0
    min_margin: float = 0.0
    min_prob: float = 0.5
    min_graph: float = 0.0
    min_fraction: float = 0.0
    min_inliers: int = 0
    min_overlap: float = 0.0
    min_covisible: float = 0.0
    overlap_ratio: float = 1.0
    rival_on: str = "object"
    min_shared: float = 0.0
    shared_voxel: float = 0.2
    seen_shared: float = 0.0
    seen_ratio: float = 0.0
    seen_rivals: bool = False
    seen_close: float = 0.6
    seen_floor: float = 0.1
    walls: WallsConfig = field(default_factory=WallsConfig)

    def __post_init__(self) -> None:
        check_choice("accept.rule", self.rule, ("ratio", "margin", "probability"))
        check_choice("accept.rival_on", self.rival_on, ("object", "covisible"))
        names = ("min_prob", "min_fraction", "min_overlap", "min_covisible", "min_shared")
        for name in (*names, "seen_shared", "seen_floor"):
            v = getattr(self, name)
            check(0 <= v <= 1, f"accept.{name}={v!r} must lie in [0, 1]")
        check(self.max_ratio >= 0, "accept.max_ratio must be >= 0")
        check(self.overlap_ratio >= 0, "accept.overlap_ratio must be >= 0")
        check(self.seen_ratio >= 0, "accept.seen_ratio must be >= 0")
        check(self.min_inliers >= 0, "accept.min_inliers must be >= 0")
        check(
            self.shared_voxel >= 0.02,
            f"accept.shared_voxel={self.shared_voxel!r} must be >= 0.02 (metres; a stored "
            "cloud's voxels are 4 cm)",
        )
        check(self.seen_close >= 0, "accept.seen_close must be >= 0")


@dataclass(frozen=True)
class MatchConfig:
    """The whole decision: one config per stage (see the module doc)."""

    rank: RankConfig = field(default_factory=RankConfig)
    shortlist: ShortlistConfig = field(default_factory=ShortlistConfig)
    verify: VerifyStageConfig = field(default_factory=VerifyStageConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    accept: AcceptConfig = field(default_factory=AcceptConfig)

    @property
    def needed(self) -> tuple[str, ...]:
        return self.rank.needed

    def updated(self, doc: dict[str, Any], source: str | None = None) -> MatchConfig:
        """This tree with the fields of ``doc`` (a partial JSON object) set, e.g.
        ``cfg.updated({"verify": {"top": 0}})``; see :func:`semloc.configs.updated`."""
        return updated(self, doc, source)

    @classmethod
    def from_json(cls, doc: Any, source: str | None = None) -> MatchConfig:
        """The tree ``doc`` sets over the default one (:data:`DEFAULT`): what
        ``--config FILE`` reads. A ``"preset"`` key names the tree to start from."""
        base = DEFAULT
        if isinstance(doc, dict) and "preset" in doc:
            doc = dict(doc)
            name = doc.pop("preset")
            try:
                base = get_preset(name) if isinstance(name, str) else None
            except InputError:
                base = None
            if base is None:
                from ..errors import FormatError

                raise FormatError(
                    f"preset: {name!r} is not one of {', '.join(PRESETS)}", source
                ) from None
        return updated(base, doc, source)

    def to_json(self) -> dict[str, Any]:
        return to_json(self)


# The paper's rule, exactly: Eq. 3 weights, cosine, Eq. 4/5 likelihoods, Eq. 6 product,
# nearest-neighbour ratio test on the joint likelihood.
PAPER = MatchConfig()

# The default decision, chosen by evidence (docs/matching.md has the measurements):
# standard idf on sqrt term frequencies; candidates ranked by a logistic model over the
# cosine and standard score of BoSW, BoSWP and BoSWD; the 3 best places verified by
# 4-DoF RANSAC over object centres (10 cm + 20% of the radius); a match needs >= 45% of
# the objects (and >= 2) to agree. When the labelled clouds are at hand the clouds
# decide instead (align.method="dense"): the 4 places met first by graph similarity and
# by score in turn, 2 scans each, are registered and ICP-refined; the best-overlapping
# one needs 28% of its co-visible object points to agree, and no other place an object
# overlap above 0.6 times its own (chosen on the calibration seed and a rendered
# calibration set, seed 100: docs/graph.md), and the two clouds must share 30% of the
# smaller one's 0.2 m voxels once aligned (the loop closer's test, chosen on the loop
# walk of seed 1; no true match under 0.38 on the calibration sets: docs/benchmarks.md);
# the pose is the ICP one. Two views that agree on at least 90% of the space both saw
# (accept.seen_shared, chosen on three partial development sets, seeds 501-503: the
# true matches refused before agreed on 0.93-0.99 but one, the wrong places accepted on
# 0.75-0.82) need no
# shared 30%, and their runner-up may reach 0.8 of their overlap, counting only rival
# places that agree as well (docs/benchmarks.md, "Partial views: the space shared where
# both saw"). Weights and
# thresholds come from
# `semloc sim cal --rooms 80 --scans 3 --seed 100 --once 0.4` then
# `semloc calibrate cal --verify-tol 0.1 --max-false-accept 0.01`, and are tested on
# other seeds.
DEFAULT = MatchConfig(
    rank=RankConfig(
        weighting="idf",
        tf="sqrt",
        fusion="logistic",
        weights=(-0.2702, 0.1811, 0.6010, -1.2298, 0.1470, 1.6620),
        bias=-3.4454,
    ),
    verify=VerifyStageConfig(top=3, ransac=VerifyConfig(tol=0.1)),
    align=AlignConfig(method="dense", top=4),
    accept=AcceptConfig(
        rule="probability",
        min_prob=0.0,
        min_fraction=0.45,
        min_inliers=2,
        min_covisible=0.28,
        overlap_ratio=0.6,
        min_shared=0.3,
        seen_shared=0.9,
        seen_ratio=0.8,
        seen_rivals=True,
        walls=WallsConfig(max_share=0.02),
    ),
)

# The default for partial views (both sides seeing part of a room): the runner-up test
# on co-visible overlaps (accept.rival_on). Measured (docs/benchmarks.md, "partial views:
# the runner-up judged on co-visible overlap"): 87 of 108 on the held-out partial set
# (seed 500) against the default's 83, but 173 of 176 on full views (seed 200) against
# 175, so it is a preset of its own.
PARTIAL = DEFAULT.updated({"accept": {"rival_on": "covisible"}})

# The object graph as a descriptor of its own: the default ranking shortlists 10 places,
# graph matching re-ranks them, and a ratio test on the graph similarity decides (no
# geometric verification, no pose refinement).
GRAPH = DEFAULT.updated(
    {
        "shortlist": {"graph_top": 10},
        "verify": {"top": 0},
        "align": {"method": "none"},
        "accept": {
            "rule": "ratio",
            "max_ratio": 0.8,
            "min_graph": 0.2,
            "min_fraction": 0.0,
            "min_inliers": 0,
            "min_covisible": 0.0,
            "overlap_ratio": 1.0,
        },
    }
)

PRESETS: dict[str, MatchConfig] = {
    "paper": PAPER,
    "graph": GRAPH,
    "default": DEFAULT,
    "partial": PARTIAL,
}


def load_config(path: str) -> MatchConfig:
    """Read a match config JSON file: any part of the tree, over the default (or over
    the tree its ``"preset"`` names); ``semloc calibrate --out`` writes whole trees."""
    return MatchConfig.from_json(load_json(path), str(path))


def get_preset(name: str) -> MatchConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown match preset {name!r} (known: {', '.join(PRESETS)})") from None


def preset_name(config: MatchConfig) -> str | None:
    """The name of the preset ``config`` equals, else None."""
    return next((name for name, c in PRESETS.items() if c == config), None)
