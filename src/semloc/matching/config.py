"""Matching configuration and named presets (``paper``: the paper's rule; ``default``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from ..errors import InputError

DESCRIPTORS = ("bosw", "boswp")  # the paper's; BoSWD (word pairs by distance) is ours
ALL_DESCRIPTORS = ("bosw", "boswp", "boswd")


@dataclass(frozen=True)
class MatchConfig:
    """How a query is scored against the database and accepted or called a new place.

    weighting: ``paper`` (Eq. 3: log(N / n_w)), ``idf`` (log(M / df_w)) or ``none``.
    tf: ``linear`` (n_wi / n_i, the paper) or ``sqrt`` (Hellinger-style).
    fusion: ``product`` of the per-descriptor likelihoods (Eq. 6), ``zsum``, the sum
      of the similarities' standard scores over the database, or ``logistic``, the
      calibrated logit ``weights . features + bias`` (:mod:`semloc.matching.calibrate`).
    descriptors: which descriptors enter a product or zsum fusion.
    acceptance: ``ratio`` (paper: accept iff the runner-up place's score / best score
      <= ``max_ratio``, and best > 1), ``margin`` (accept iff best score >=
      ``min_score`` and best - runner-up >= ``min_margin``) or ``probability`` (accept
      iff sigmoid(best logit) >= ``min_prob`` and best - runner-up >= ``min_margin``).
    verify_top: when > 0, the best ``verify_top`` places are verified geometrically
      (:mod:`semloc.matching.verify`, inlier distance ``verify_tol`` metres) and a match
      needs an inlier fraction >= ``min_fraction`` and >= ``min_inliers`` inliers;
      ``verify_dof`` 4 searches rotations about each place's up direction, 6 any.
    graph_top: when > 0, retrieval then graph matching: the ``graph_top`` best places
      by score (up to 3 scans each) are re-ranked by their graph similarity
      (:mod:`semloc.matching.graph`); a match then needs a graph similarity >=
      ``min_graph`` and, under the ``ratio`` rule, runner-up / best similarity <=
      ``max_ratio``; verification (if any) checks the best places by graph similarity.
    refine: ``icp`` refines the verified pose of an accepted match by label-aware
      point-to-plane ICP on the two labelled clouds when both are at hand
      (:mod:`semloc.matching.icp`, ``icp_dof`` 6 or 4 degrees of freedom): the
      ``icp_top`` verified candidates with at least ``icp_min_fraction`` of their objects
      agreeing are refined, the one the query's object points overlap most wins, and it
      needs an overlap >= ``min_overlap``. Without clouds the object check decides alone
      (``min_fraction``). ``none`` keeps the RANSAC pose.
      ``dense`` aligns the clouds without trusting the objects: the ``icp_top`` best
      places by graph similarity and by score, in turn (up to ``icp_per_place`` scans
      each), are registered
      globally (:mod:`semloc.matching.register`), every hypothesis (and the RANSAC pose,
      if any) is refined by a coarse 4-DoF ICP, and the candidate whose object points
      the query overlaps most wins; after a full ICP it needs an object overlap >=
      ``min_overlap``, a co-visible overlap (the share among the object points the
      match saw the surroundings of) >= ``min_covisible`` and the best object overlap
      of any other place <= ``overlap_ratio`` times its own. Without clouds, as
      ``icp``.
    """

    weighting: str = "paper"
    tf: str = "linear"
    fusion: str = "product"
    descriptors: tuple[str, ...] = DESCRIPTORS
    acceptance: str = "ratio"
    max_ratio: float = 0.8
    min_score: float = 0.0
    min_margin: float = 0.0
    min_prob: float = 0.5
    weights: tuple[float, ...] = ()
    bias: float = 0.0
    verify_top: int = 0
    verify_tol: float = 0.25
    verify_dof: int = 4
    min_fraction: float = 0.0
    min_inliers: int = 0
    graph_top: int = 0
    min_graph: float = 0.0
    refine: str = "none"
    icp_min_fraction: float = 0.15
    icp_top: int = 3
    icp_dof: int = 6
    min_overlap: float = 0.0
    icp_per_place: int = 2
    overlap_ratio: float = 1.0
    min_covisible: float = 0.0

    def __post_init__(self) -> None:
        choices = {
            "weighting": ("paper", "idf", "none"),
            "tf": ("linear", "sqrt"),
            "fusion": ("product", "zsum", "logistic"),
            "acceptance": ("ratio", "margin", "probability"),
            "refine": ("none", "icp", "dense"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise InputError(
                    f"match option {key}={getattr(self, key)!r} not one of {', '.join(allowed)}"
                )
        if self.graph_top < 0 or self.verify_top < 0:
            raise InputError("match options graph_top and verify_top must be >= 0")
        for key in ("icp_dof", "verify_dof"):
            if getattr(self, key) not in (4, 6):
                raise InputError(f"match option {key}={getattr(self, key)!r} not one of 4, 6")
        if not self.descriptors or any(d not in ALL_DESCRIPTORS for d in self.descriptors):
            raise InputError(f"descriptors must be a non-empty subset of {ALL_DESCRIPTORS}")
        if self.fusion == "logistic" and len(self.weights) != 2 * len(ALL_DESCRIPTORS):
            raise InputError(
                f"logistic fusion needs {2 * len(ALL_DESCRIPTORS)} weights, "
                f"found {len(self.weights)}"
            )

    @property
    def needed(self) -> tuple[str, ...]:
        """The descriptors this config scores: BoSW and BoSWP always (the paper's joint
        likelihood is reported), BoSWD when the fusion uses it."""
        extra = self.fusion == "logistic" or "boswd" in self.descriptors
        return ALL_DESCRIPTORS if extra else DESCRIPTORS

    def with_(self, **changes: Any) -> MatchConfig:
        return replace(self, **changes)

    @classmethod
    def from_json(cls, doc: Any, source: str | None = None) -> MatchConfig:
        """The config written by :meth:`to_json` (e.g. by ``semloc calibrate --out``)."""
        import dataclasses

        from ..errors import FormatError

        known = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(doc, dict) or set(doc) - known:
            extra = sorted(set(doc) - known) if isinstance(doc, dict) else []
            raise FormatError(
                f"not a match config (unknown keys: {', '.join(extra) or 'not an object'})",
                source,
            )
        doc = dict(doc)
        for key in ("descriptors", "weights"):
            if key in doc:
                doc[key] = tuple(doc[key])
        try:
            return cls(**doc)
        except InputError as exc:
            raise FormatError(exc.message, source) from None
        except TypeError as exc:
            raise FormatError(f"malformed match config ({exc})", source) from None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["descriptors"] = list(self.descriptors)
        d["weights"] = list(self.weights)
        return d


# The paper's rule, exactly: Eq. 3 weights, cosine, Eq. 4/5 likelihoods, Eq. 6 product,
# nearest-neighbour ratio test on the joint likelihood.
PAPER = MatchConfig()

# The default decision, chosen by evidence (docs/matching.md has the measurements):
# standard idf on sqrt term frequencies; candidates ranked by a logistic model over the
# cosine and standard score of BoSW, BoSWP and BoSWD; the 3 best places verified by
# 4-DoF RANSAC over object centres (10 cm + 20% of the radius); a match needs >= 45% of
# the objects (and >= 2) to agree. When the labelled clouds are at hand the clouds
# decide instead (refine="dense"): the 4 places met first by graph similarity and by
# score in turn, 2 scans each, are registered and ICP-refined; the best-overlapping one
# needs 28% of its co-visible object points to agree, and no other place an object
# overlap above 0.6 times its own (chosen on the calibration seed and a rendered
# calibration set, seed 100: docs/graph.md); the pose is the ICP one. Weights and
# thresholds come from
# `semloc sim cal --rooms 80 --scans 3 --seed 100 --once 0.4` then
# `semloc calibrate cal --verify-tol 0.1 --max-false-accept 0.01`, and are tested on
# other seeds.
DEFAULT = MatchConfig(
    weighting="idf",
    tf="sqrt",
    fusion="logistic",
    acceptance="probability",
    weights=(-0.2702, 0.1811, 0.6010, -1.2298, 0.1470, 1.6620),
    bias=-3.4454,
    min_prob=0.0,
    min_margin=0.0,
    verify_top=3,
    verify_tol=0.1,
    min_fraction=0.45,
    min_inliers=2,
    refine="dense",
    icp_top=4,
    min_covisible=0.28,
    overlap_ratio=0.6,
)

# The object graph as a descriptor of its own: the default ranking shortlists 10 places,
# graph matching re-ranks them, and a ratio test on the graph similarity decides (no
# geometric verification, no pose refinement).
GRAPH = DEFAULT.with_(
    graph_top=10,
    acceptance="ratio",
    max_ratio=0.8,
    min_graph=0.2,
    verify_top=0,
    min_fraction=0.0,
    min_inliers=0,
    refine="none",
)

PRESETS: dict[str, MatchConfig] = {"paper": PAPER, "graph": GRAPH, "default": DEFAULT}


def load_config(path: str) -> MatchConfig:
    """Read a match config JSON file (as written by ``semloc calibrate --out``)."""
    import json
    from pathlib import Path

    from ..errors import FormatError

    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FormatError("file not found", path) from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"not a readable JSON file ({exc})", path) from None
    return MatchConfig.from_json(doc, str(path))


def get_preset(name: str) -> MatchConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown match preset {name!r} (known: {', '.join(PRESETS)})") from None
