"""Leave-one-out protocol: exact outcomes on hand-made places, summary keys, PR curves."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.describe import describe_cloud
from semloc.descriptors import boswp, pair_edges
from semloc.evaluate.protocol import (
    METHODS,
    QueryOutcome,
    evaluate_places,
    pr_curve,
    summarise,
)
from semloc.labels import N_WORDS, WORDS
from semloc.matching.config import (
    ALL_DESCRIPTORS,
    DEFAULT,
    PAPER,
    AcceptConfig,
    MatchConfig,
    RankConfig,
)
from semloc.matching.index import PlaceIndex
from semloc.matching.matcher import ListStore, Matcher
from semloc.sim.dataset import SimConfig, simulate
from semloc.types import Objects, ScanDescription

W = {w: k for k, w in enumerate(WORDS)}

ROOM_A = [
    ("chair", (0.5, 0.5, 0.45), 0.35), ("chair", (1.6, 0.4, 0.45), 0.35),
    ("table", (1.0, 1.2, 0.4), 0.9), ("lamp", (4.2, 2.5, 0.8), 0.2),
    ("bed", (2.0, 3.2, 0.3), 1.0),
]  # fmt: skip
ROOM_B = [
    ("desk", (0.5, 0.5, 0.4), 0.6), ("chair", (1.3, 0.6, 0.45), 0.35),
    ("bookshelf", (3.0, 0.3, 1.0), 0.9), ("lamp", (0.4, 2.5, 0.8), 0.2),
    ("sofa", (3.2, 2.8, 0.4), 0.9),
]  # fmt: skip
# room A's furniture in another layout: no two of its distances agree with A's
ROOM_C = [
    ("chair", (0.4, 3.9, 0.45), 0.35), ("chair", (3.9, 3.6, 0.45), 0.35),
    ("table", (2.6, 0.5, 0.4), 0.9), ("lamp", (0.3, 0.3, 0.8), 0.2),
    ("bed", (5.5, 1.5, 0.3), 1.0),
]  # fmt: skip


def _motion(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


def _place(spec, scan, place, condition, motion=None) -> ScanDescription:
    centers = np.array([c for _, c, _ in spec], float)
    if motion is not None:
        centers = centers @ motion[:3, :3].T + motion[:3, 3]
    objs = Objects(
        np.array([W[w] for w, _, _ in spec], np.int16),
        centers,
        np.array([r for *_, r in spec], float),
        np.array([int(1000 * r) for *_, r in spec], np.int64),
    )
    bosw = np.bincount(objs.words, weights=objs.counts, minlength=N_WORDS)
    return ScanDescription(
        scan, place, bosw, boswp(objs), objs, pair_edges(objs), condition=condition
    )


def _hand_places() -> list[ScanDescription]:
    """A scanned twice (a2 = a1 moved), B twice (b2 = b1 moved), C once (a new place)."""
    m1, m2 = _motion(2.1, [3.0, -2.0, 0.1]), _motion(-0.6, [-1.0, 4.0, 0.0])
    return [
        _place(ROOM_A, "a1", "A", "full"),
        _place(ROOM_A, "a2", "A", "partial", m1),
        _place(ROOM_B, "b1", "B", "full"),
        _place(ROOM_B, "b2", "B", "partial", m2),
        _place(ROOM_C, "c1", "C", None),
    ]


# accept whatever ranks first: a new place is then always wrong
ACCEPT_ALL = MatchConfig(
    rank=RankConfig(weighting="idf", tf="sqrt", fusion="zsum", descriptors=ALL_DESCRIPTORS),
    accept=AcceptConfig(rule="margin", min_score=-1e9, min_margin=-1e9),
)


def test_query_outcome_correct():
    def out(case, predicted, accepted):
        return QueryOutcome("s", "P", None, case, predicted, "P", 1, accepted, 1.0, 0.0, 0.0)

    assert out("revisit", "P", True).correct
    assert not out("revisit", "Q", True).correct  # wrong place
    assert not out("revisit", None, False).correct  # called new, but it is not
    assert out("new", None, False).correct
    assert not out("new", "Q", True).correct


def test_hand_places_exact_outcomes():
    places = _hand_places()
    seen = []
    ev = evaluate_places(places, {"default": DEFAULT, "always": ACCEPT_ALL}, on_query=seen.append)
    assert seen == [0, 1, 2, 3, 4] and ev.n_queries == 5
    d = {o.scan: o for o in ev.outcomes["default"]}
    assert [o.case for o in ev.outcomes["default"]] == ["revisit"] * 4 + ["new"]
    for scan, place in [("a1", "A"), ("a2", "A"), ("b1", "B"), ("b2", "B")]:
        assert d[scan].accepted and d[scan].predicted == place and d[scan].correct
        assert d[scan].rank == 1
    assert not d["c1"].accepted and d["c1"].predicted is None and d["c1"].correct
    assert d["c1"].best_place == "A"  # A's furniture ranks first, its layout fails
    a = {o.scan: o for o in ev.outcomes["always"]}
    assert all(a[s].correct for s in ("a1", "a2", "b1", "b2"))
    assert a["c1"].accepted and a["c1"].predicted == "A" and not a["c1"].correct
    assert a["c1"].rank is None  # its place is not among the candidates

    s = summarise(ev)
    assert s["queries"] == 5
    default, always = s["descriptors"]["default"], s["descriptors"]["always"]
    assert (default["correct"], default["incorrect"], default["accuracy"]) == (5, 0, 1.0)
    assert (always["correct"], always["incorrect"], always["accuracy"]) == (4, 1, 0.8)
    assert default["by_condition"] == {
        "full": {"correct": 2, "incorrect": 0, "accuracy": 1.0},
        "none": {"correct": 1, "incorrect": 0, "accuracy": 1.0},
        "partial": {"correct": 2, "incorrect": 0, "accuracy": 1.0},
    }
    assert always["by_condition"]["none"] == {"correct": 0, "incorrect": 1, "accuracy": 0.0}
    assert always["by_case"] == {
        "new": {"correct": 0, "incorrect": 1, "accuracy": 0.0},
        "revisit": {"correct": 4, "incorrect": 0, "accuracy": 1.0},
    }
    assert default["false_accept_new"] == 0.0 and always["false_accept_new"] == 1.0
    assert default["recall@1"] == 1.0 and default["true_accept"] == 1.0
    assert default["wrong_accept"] == 0.0
    assert default["config"] == DEFAULT.to_json()


def test_summarise_keys_per_design():
    ev = evaluate_places(_hand_places())
    s = summarise(ev)
    assert set(s) == {"queries", "descriptors"} and s["queries"] == 5
    assert list(s["descriptors"]) == ["bosw", "boswp", "joint", "graph", "default"]
    assert list(METHODS) == ["bosw", "boswp", "joint", "graph", "default"]
    assert METHODS["joint"] == PAPER and METHODS["default"] == DEFAULT
    for entry in s["descriptors"].values():
        assert {"correct", "incorrect", "accuracy", "by_condition"} <= set(entry)
        assert entry["correct"] + entry["incorrect"] == 5
        assert entry["accuracy"] == round(entry["correct"] / 5, 4)
        assert set(entry["by_condition"]) == {"full", "partial", "none"}
        for c in entry["by_condition"].values():
            assert set(c) == {"correct", "incorrect", "accuracy"}
        assert sum(c["correct"] for c in entry["by_condition"].values()) == entry["correct"]
    assert s["descriptors"]["default"]["correct"] == 5


def test_methods_sharing_a_weighting_need_not_share_descriptors():
    places = _hand_places()
    idf = MatchConfig(rank=RankConfig(weighting="idf", tf="sqrt"))  # DEFAULT's weighting, tf
    both = evaluate_places(places, {"idf": idf, "default": DEFAULT})
    for name, cfg in (("idf", idf), ("default", DEFAULT)):
        alone = evaluate_places(places, {name: cfg}).outcomes[name]
        assert both.outcomes[name] == alone


def test_summarise_of_nothing():
    s = summarise(evaluate_places([], {"default": DEFAULT}))
    assert s["queries"] == 0
    assert s["descriptors"]["default"]["accuracy"] is None


def test_single_place_database_calls_every_query_new():
    # one scan: its database is empty, the query must be rejected
    ev = evaluate_places(_hand_places()[:1], {"default": DEFAULT})
    (o,) = ev.outcomes["default"]
    assert o.case == "new" and not o.accepted and o.correct and o.best_place is None


@pytest.fixture(scope="module")
def sim_places():
    return [
        describe_cloud(s.points, s.labels, scan=s.name, place=s.place, condition=s.condition)[0]
        for s in simulate(SimConfig(rooms=4, scans=2, seed=0, density=300))
    ]


def test_leave_one_out_equals_a_database_without_the_query(sim_places):
    # rescans differ (moved objects, partial cover), so a wrong candidate -> place mapping
    # in the verification would change the outcome
    ev = evaluate_places(sim_places, {"default": DEFAULT})
    for i, q in enumerate(sim_places):
        db = sim_places[:i] + sim_places[i + 1 :]
        index = PlaceIndex.from_places(db)
        d = Matcher(DEFAULT).match(q, index, ListStore(db)).decision
        o = ev.outcomes["default"][i]
        assert o.accepted == d.accepted
        assert o.best_place == db[d.best].place_id
        assert o.margin == pytest.approx(d.margin)
    assert summarise(ev)["descriptors"]["default"]["wrong_accept"] == 0.0


def _outcome(case, good, accepted, ratio=1.0, margin=0.0, best=2.0):
    return QueryOutcome(
        "s", "P", None, case, "P" if accepted and good else None, "P" if good else "Q", 1,
        accepted, ratio, margin, best,
    )  # fmt: skip


def test_pr_curve_hand_case_margin():
    outs = [
        _outcome("revisit", True, True, margin=3.0),
        _outcome("new", False, True, margin=2.0),
        _outcome("revisit", True, False, margin=1.0),
    ]
    c = pr_curve(outs, "margin")
    assert c["threshold"] == [3.0, 2.0, 1.0]
    np.testing.assert_allclose(c["precision"], [1.0, 0.5, 2 / 3])
    np.testing.assert_allclose(c["recall"], [0.5, 0.5, 1.0])


def test_pr_curve_hand_case_ratio_skips_unremarkable_best():
    outs = [
        _outcome("revisit", True, True, ratio=0.5),
        _outcome("revisit", False, False, ratio=0.2),
        _outcome("revisit", True, True, ratio=0.1, best=1.0),  # likelihood 1: never accepted
    ]
    c = pr_curve(outs, "ratio")
    assert c["threshold"] == [0.2, 0.5]  # accept when ratio <= t: smallest first
    np.testing.assert_allclose(c["precision"], [0.0, 0.5])
    np.testing.assert_allclose(c["recall"], [0.0, 1 / 3])


@settings(max_examples=80, deadline=None)
@given(
    rows=st.lists(
        st.tuples(st.booleans(), st.booleans(), st.floats(0, 2), st.floats(-5, 5), st.floats(0, 5)),
        min_size=1,
        max_size=30,
    ),
    statistic=st.sampled_from(["ratio", "margin"]),
)
def test_pr_curve_monotone_recall_and_bounded_precision(rows, statistic):
    # a new place cannot rank its own place first: it has no scan in the database
    rows = [(rev, good and rev, r, m, b) for rev, good, r, m, b in rows]
    outs = [
        _outcome("revisit" if rev else "new", good, True, ratio=r, margin=m, best=b)
        for rev, good, r, m, b in rows
    ]
    c = pr_curve(outs, statistic)
    assert len(c["threshold"]) == len(c["precision"]) == len(c["recall"])
    assert all(0.0 <= p <= 1.0 for p in c["precision"])
    assert all(0.0 <= r <= 1.0 for r in c["recall"])
    assert all(a <= b for a, b in itertools.pairwise(c["recall"]))
    t = c["threshold"]
    if statistic == "ratio":
        assert all(a <= b for a, b in itertools.pairwise(t))
    else:
        assert all(a >= b for a, b in itertools.pairwise(t))
    if c["recall"]:
        positives = sum(rev for rev, *_ in rows)
        live = [row for row in rows if statistic == "margin" or row[4] > 1.0]
        assert c["recall"][-1] == pytest.approx(sum(g for _, g, *_ in live) / max(positives, 1))


def test_pr_curve_of_no_outcomes_is_empty_margin():
    assert pr_curve([], "margin") == {"threshold": [], "precision": [], "recall": []}


def test_pr_curve_of_no_outcomes_is_empty_ratio():
    assert pr_curve([], "ratio") == {"threshold": [], "precision": [], "recall": []}


def test_pr_curve_of_the_hand_evaluation():
    ev = evaluate_places(_hand_places(), {"default": DEFAULT})
    c = pr_curve(ev.outcomes["default"], "margin")
    assert len(c["recall"]) == 5
    assert c["recall"][-1] == 1.0  # all four revisits rank their place first
    assert min(c["precision"]) >= 0.8


def test_facets_are_tabulated_per_value():
    places = _hand_places()
    facets = [{"lighting": "dim" if k % 2 else "day", "twins": "unique"} for k in range(5)]
    s = summarise(evaluate_places(places, {"default": DEFAULT}, facets=facets))
    entry = s["descriptors"]["default"]
    assert set(entry["by_lighting"]) == {"day", "dim"}
    n = {k: v["correct"] + v["incorrect"] for k, v in entry["by_lighting"].items()}
    assert n == {"day": 3, "dim": 2}
    assert entry["by_twins"]["unique"]["correct"] == entry["correct"]
    plain = summarise(evaluate_places(places, {"default": DEFAULT}))["descriptors"]["default"]
    assert not [k for k in plain if k.startswith("by_") and k not in ("by_case", "by_condition")]


def test_pr_curve_graph_counts_every_positive_similarity():
    outs = [
        _outcome("revisit", True, True, ratio=0.5, best=0.4),
        _outcome("revisit", True, True, ratio=0.3, best=0.0),  # no similarity: never accepted
    ]
    assert pr_curve(outs, "graph")["threshold"] == [0.5]
    assert pr_curve(outs, "ratio")["threshold"] == []  # a likelihood must exceed 1


def test_worker_processes_give_the_same_outcomes(sim_places):
    methods = {"default": DEFAULT, "joint": METHODS["joint"]}
    seen: list[int] = []
    one = evaluate_places(sim_places, methods)
    two = evaluate_places(sim_places, methods, workers=2, on_query=seen.append)
    assert sorted(seen) == list(range(len(sim_places)))
    for name in methods:
        assert [o.scan for o in two.outcomes[name]] == [p.scan for p in sim_places]
        assert two.outcomes[name] == one.outcomes[name]
