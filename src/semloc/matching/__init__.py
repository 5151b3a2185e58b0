"""Matching a place against stored scans: the ranking index, the stage configs and the
:class:`Matcher` that runs the decision (rank -> shortlist -> verify -> align -> accept)
over any :class:`CandidateStore`."""

from .config import DEFAULT, GRAPH, PAPER, PRESETS, MatchConfig, get_preset
from .matcher import CandidateStore, ListStore, Match, Matcher

__all__ = [
    "DEFAULT",
    "GRAPH",
    "PAPER",
    "PRESETS",
    "CandidateStore",
    "ListStore",
    "Match",
    "MatchConfig",
    "Matcher",
    "get_preset",
]
