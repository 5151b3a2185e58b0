"""Why a leave-one-out query went wrong: retrieval or acceptance (pure).

A revisit (a query whose place has other scans in the database) that the decision gets
wrong failed at one of these steps:

``retrieval``
    the true place is not among the ``shortlist`` best-ranked places (or not ranked at
    all), so the later steps never saw it;
``acceptance``
    the true place was the decision's best candidate, but it was rejected (called a new
    place);
``alignment``
    the true place was shortlisted but another place came out best (accepted or
    rejected): verification and alignment preferred an impostor.

A new place (no other scan of its place) that is accepted is a ``false_accept``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .protocol import QueryOutcome

KINDS = ("retrieval", "acceptance", "alignment", "false_accept")


@dataclass(frozen=True)
class Miss:
    """One wrong query: its scan and place, the failed step (one of :data:`KINDS`), the
    true place's rank (None: not ranked), the best candidate, what was accepted (None:
    rejected), and the best candidate's co-visible overlap (None: not aligned)."""

    scan: str
    place: str
    kind: str
    rank: int | None
    best_place: str | None
    predicted: str | None
    covisible: float | None

    def to_json(self) -> dict[str, Any]:
        return {
            "scan": self.scan,
            "place": self.place,
            "kind": self.kind,
            "rank": self.rank,
            "best_place": self.best_place,
            "predicted": self.predicted,
            "covisible": None if self.covisible is None else round(self.covisible, 4),
        }


def classify_miss(o: QueryOutcome, shortlist: int) -> Miss | None:
    """The :class:`Miss` of outcome ``o``, or None when ``o`` is correct. ``shortlist``:
    how many best-ranked places the decision examines further (``icp_top`` of the
    default decision)."""
    if o.correct:
        return None
    if o.case == "new":
        kind = "false_accept"
    elif o.best_place == o.place:
        kind = "acceptance"  # ranked and aligned best, but rejected
    elif o.rank is None or o.rank > shortlist:
        kind = "retrieval"
    else:
        kind = "alignment"
    return Miss(o.scan, o.place, kind, o.rank, o.best_place, o.predicted, o.covisible)


def classify_misses(outcomes: Sequence[QueryOutcome], shortlist: int) -> dict[str, Any]:
    """Every wrong query of ``outcomes`` classified (:func:`classify_miss`), as JSON:
    ``{"shortlist", "counts": {kind: n}, "misses": [...]}`` plus the revisit recall
    (share of revisits accepted with the true place) and the false acceptance (share of
    queries accepted with a wrong place, revisits and new places together)."""
    misses = [m for m in (classify_miss(o, shortlist) for o in outcomes) if m is not None]
    counts = Counter(m.kind for m in misses)
    revisits = [o for o in outcomes if o.case == "revisit"]
    n = len(outcomes)
    wrong = sum(1 for o in outcomes if o.accepted and o.predicted != o.place)
    return {
        "shortlist": shortlist,
        "queries": n,
        "correct": n - len(misses),
        "accuracy": round((n - len(misses)) / n, 4) if n else None,
        "recall": (
            round(sum(o.correct for o in revisits) / len(revisits), 4) if revisits else None
        ),
        "false_accept": round(wrong / n, 4) if n else None,
        "counts": {k: counts.get(k, 0) for k in KINDS},
        "misses": [m.to_json() for m in misses],
    }
