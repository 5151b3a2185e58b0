"""Matching configuration and named presets (``paper``: the paper's rule; ``default``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from ..errors import InputError

DESCRIPTORS = ("bosw", "boswp")


@dataclass(frozen=True)
class MatchConfig:
    """How a query is scored against the database and accepted or called a new place.

    weighting: ``paper`` (Eq. 3: log(N / n_w)), ``idf`` (log(M / df_w)) or ``none``.
    tf: ``linear`` (n_wi / n_i, the paper) or ``sqrt`` (Hellinger-style).
    fusion: ``product`` of the per-descriptor likelihoods (Eq. 6) or ``zsum``, the sum
      of the similarities' standard scores over the database.
    descriptors: which descriptors enter the fused score.
    acceptance: ``ratio`` (paper: accept iff the runner-up place's score / best score
      <= ``max_ratio``, and best > 1) or ``margin`` (accept iff best score >=
      ``min_score`` and best - runner-up >= ``min_margin``).
    """

    weighting: str = "paper"
    tf: str = "linear"
    fusion: str = "product"
    descriptors: tuple[str, ...] = DESCRIPTORS
    acceptance: str = "ratio"
    max_ratio: float = 0.8
    min_score: float = 0.0
    min_margin: float = 0.0

    def __post_init__(self) -> None:
        choices = {
            "weighting": ("paper", "idf", "none"),
            "tf": ("linear", "sqrt"),
            "fusion": ("product", "zsum"),
            "acceptance": ("ratio", "margin"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise InputError(
                    f"match option {key}={getattr(self, key)!r} not one of {', '.join(allowed)}"
                )
        if not self.descriptors or any(d not in DESCRIPTORS for d in self.descriptors):
            raise InputError(f"descriptors must be a non-empty subset of {DESCRIPTORS}")

    def with_(self, **changes: Any) -> MatchConfig:
        return replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["descriptors"] = list(self.descriptors)
        return d


# The paper's rule, exactly: Eq. 3 weights, cosine, Eq. 4/5 likelihoods, Eq. 6 product,
# nearest-neighbour ratio test on the joint likelihood.
PAPER = MatchConfig()

# The default decision, chosen by evidence (docs/matching.md has the measurements):
# standard idf, cosine on sqrt term frequencies, z-score sum fusion and a margin rule.
DEFAULT = MatchConfig(
    weighting="idf",
    tf="sqrt",
    fusion="zsum",
    acceptance="margin",
    min_score=4.0,
    min_margin=1.5,
)

PRESETS: dict[str, MatchConfig] = {"paper": PAPER, "default": DEFAULT}


def get_preset(name: str) -> MatchConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown match preset {name!r} (known: {', '.join(PRESETS)})") from None
