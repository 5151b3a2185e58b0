"""Classifying the default decision's wrong queries: retrieval, acceptance, alignment."""

from __future__ import annotations

import pytest

from semloc.evaluate.misses import KINDS, classify_miss, classify_misses
from semloc.evaluate.protocol import QueryOutcome


def _o(scan, place, case, predicted, best, rank, covisible=None) -> QueryOutcome:
    return QueryOutcome(
        scan=scan,
        place=place,
        condition=None,
        case=case,
        predicted=predicted,
        best_place=best,
        rank=rank,
        accepted=predicted is not None,
        ratio=0.5,
        margin=0.1,
        best_score=1.0,
        covisible=covisible,
    )


OUTCOMES = [
    _o("a-1", "a", "revisit", "a", "a", 1),  # correct
    _o("b-1", "b", "revisit", None, "b", 1, 0.21),  # best, aligned, rejected: acceptance
    _o("c-1", "c", "revisit", None, "x", 9),  # not in the shortlist: retrieval
    _o("d-1", "d", "revisit", None, "x", None),  # not ranked at all: retrieval
    _o("e-1", "e", "revisit", "x", "x", 2),  # shortlisted, an impostor won: alignment
    _o("f-1", "f", "revisit", None, "y", 4),  # shortlisted (rank 4 of 4), lost: alignment
    _o("g-1", "g", "revisit", "y", "y", 5),  # wrong place accepted, true one not listed
    _o("n-1", "n", "new", None, "x", None),  # new place rejected: correct
    _o("m-1", "m", "new", "x", "x", None),  # new place accepted: false accept
]


def test_each_miss_gets_the_step_that_failed():
    kinds = [None if (m := classify_miss(o, 4)) is None else m.kind for o in OUTCOMES]
    assert kinds == [None, "acceptance", "retrieval", "retrieval", "alignment", "alignment",
                     "retrieval", None, "false_accept"]  # fmt: skip


def test_shortlist_size_moves_the_line_between_retrieval_and_alignment():
    o = OUTCOMES[5]  # the true place ranked 4th
    assert classify_miss(o, 4).kind == "alignment"
    assert classify_miss(o, 3).kind == "retrieval"


def test_summary_counts_recall_and_false_acceptance():
    doc = classify_misses(OUTCOMES, 4)
    assert doc["queries"] == 9 and doc["correct"] == 2
    assert doc["accuracy"] == pytest.approx(2 / 9, abs=1e-4)
    assert doc["recall"] == pytest.approx(1 / 7, abs=1e-4)  # 1 of 7 revisits right
    assert doc["false_accept"] == pytest.approx(3 / 9, abs=1e-4)  # e, g and m
    assert doc["counts"] == {"retrieval": 3, "acceptance": 1, "alignment": 2, "false_accept": 1}
    assert set(doc["counts"]) == set(KINDS)
    assert sum(doc["counts"].values()) == len(doc["misses"]) == 7
    b = next(m for m in doc["misses"] if m["scan"] == "b-1")
    assert b == {"scan": "b-1", "place": "b", "kind": "acceptance", "rank": 1,
                 "best_place": "b", "predicted": None, "covisible": 0.21}  # fmt: skip


def test_shortlist_of_flat_and_nested_configs():
    from types import SimpleNamespace

    from semloc.evaluate.misses import shortlist_of
    from semloc.matching.config import DEFAULT

    assert shortlist_of(DEFAULT) == 4
    assert shortlist_of(SimpleNamespace(align=SimpleNamespace(top=6))) == 6


def test_no_outcomes():
    doc = classify_misses([], 4)
    assert doc["queries"] == 0 and doc["accuracy"] is None and doc["misses"] == []


@pytest.mark.slow
def test_evaluate_json_reports_the_default_decisions_misses(tmp_path, capsys):
    import json

    from semloc.cli.app import main

    data = tmp_path / "part"
    assert main(["sim", str(data), "--rooms", "4", "--scans", "2", "--seed", "5",
                 "--density", "250", "--partial", "0.4,0.6"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["evaluate", str(data), "--workers", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    misses = summary["misses"]
    default = summary["descriptors"]["default"]
    assert misses["queries"] == summary["queries"]
    assert misses["correct"] == default["correct"]
    assert sum(misses["counts"].values()) == default["incorrect"] == len(misses["misses"])
    cfg = default["config"]
    assert misses["shortlist"] == (cfg["icp_top"] if "icp_top" in cfg else cfg["align"]["top"])
