"""The full decision: top places to verify, and the Matcher on simulated places."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.describe import describe_cloud
from semloc.matching.config import (
    DEFAULT,
    AcceptConfig,
    MatchConfig,
    RankConfig,
    VerifyStageConfig,
)
from semloc.matching.index import PlaceIndex, decide
from semloc.matching.matcher import CandidateStore, ListStore, Matcher, top_places
from semloc.matching.verify import VerifyConfig, verify
from semloc.sim.dataset import SimConfig, simulate


def test_top_places_hand_case():
    score = np.array([0.9, 0.1, 0.8, 0.7, 0.6, 0.5, 0.95])
    groups = np.array([0, 1, 0, 2, 0, 3, 1])
    # places by their best scan: 1 (0.95), 0 (0.9), 2 (0.7), 3 (0.5)
    assert top_places(score, groups, 2, per_place=2) == [6, 0, 2, 1]
    assert top_places(score, groups, 2, per_place=1) == [6, 0]
    assert top_places(score, groups, 3, per_place=1) == [6, 0, 3]
    assert top_places(score, groups, 2, per_place=3) == [6, 0, 2, 4, 1]
    assert top_places(score, groups, 10, per_place=1) == [6, 0, 3, 5]
    assert top_places(score, groups, 0) == []
    assert top_places(np.empty(0), np.empty(0, np.int64), 3) == []


def _reference(score, groups, k, per_place):
    """Full sort (ties by index): the up to per_place best scans of each of the k best
    places (by their best scan), best score first."""
    order = np.argsort(-score, kind="stable")
    places = list(dict.fromkeys(int(groups[i]) for i in order))[:k]
    taken = dict.fromkeys(places, 0)
    out = []
    for i in order:
        g = int(groups[i])
        if g in taken and taken[g] < per_place:
            taken[g] += 1
            out.append(int(i))
    return out


@settings(max_examples=100, deadline=None)
@given(
    data=st.data(),
    m=st.integers(1, 80),
    n_groups=st.integers(1, 30),
    ks=st.lists(st.integers(0, 12), min_size=1, max_size=5),
    per_place=st.integers(1, 4),
)
def test_a_place_ranking_kept_for_a_query_answers_every_k_as_the_full_sort(
    data, m, n_groups, ks, per_place
):
    """One ranking asked for several k in turn (a larger k first, then a smaller one,
    or the reverse: the best 10 places to prefetch, then the best 3 to verify) gives
    each time the full sort's answer."""
    from semloc.matching.matcher import PlaceRanking

    score = np.asarray(data.draw(st.lists(st.integers(0, 8), min_size=m, max_size=m)), float)
    groups = np.asarray(
        data.draw(st.lists(st.integers(0, n_groups - 1), min_size=m, max_size=m)), np.int64
    )
    ranking = PlaceRanking(score, groups, per_place)
    for k in ks:
        assert ranking.top(k) == _reference(score, groups, k, per_place)


@settings(max_examples=150, deadline=None)
@given(
    data=st.data(),
    m=st.integers(1, 120),
    n_groups=st.integers(1, 40),
    k=st.integers(1, 5),
    per_place=st.integers(1, 4),
)
def test_top_places_at_most_k_places_and_per_place_scans_best_first(
    data, m, n_groups, k, per_place
):
    # few distinct values: ties occur and must break by index
    score = np.asarray(data.draw(st.lists(st.integers(0, 8), min_size=m, max_size=m)), float)
    groups = np.asarray(
        data.draw(st.lists(st.integers(0, n_groups - 1), min_size=m, max_size=m)), np.int64
    )
    out = top_places(score, groups, k, per_place)
    chosen = [int(groups[i]) for i in out]
    places = set(chosen)
    assert len(set(out)) == len(out)
    assert len(places) == min(k, len(set(groups.tolist())))  # at most k places
    # every scan of a chosen place, up to per_place
    assert all(chosen.count(g) == min(per_place, int((groups == g).sum())) for g in places)
    assert out == sorted(out, key=lambda i: (-score[i], i))  # best first, ties by index
    assert out == _reference(score, groups, k, per_place)


def test_top_places_takes_every_scan_of_a_chosen_place_up_to_per_place():
    # place 0: the best scan (row 0) and a poor one (row 31); 30 other places between them
    score = np.concatenate([[10.0], np.linspace(5.0, 4.0, 30), [0.0]])
    groups = np.concatenate([[0], np.arange(1, 31), [0]])
    assert top_places(score, groups, 1, per_place=3) == [0, 31]
    assert top_places(score, groups, 2, per_place=3) == [0, 1, 31]


# --- the Matcher on a small simulated dataset ---------------------------------------
# SimConfig(rooms=4, scans=2, seed=0, density=300): living_room-01, bedroom-02,
# classroom-03, bathroom-04, two scans each.


@pytest.fixture(scope="module")
def sim():
    scans = list(simulate(SimConfig(rooms=4, scans=2, seed=0, density=300)))
    places = [
        describe_cloud(s.points, s.labels, scan=s.name, place=s.place, condition=s.condition)[0]
        for s in scans
    ]
    poses = [s.pose for s in scans]  # room -> scan
    return places, poses


def _loo(places, i, config):
    index = PlaceIndex.from_places(places)
    m = Matcher(config).match(places[i], index, ListStore(places), exclude=i)
    s = m.scores
    return index, s, index.groups[s.rows], m.decision


def _yaw(pose):
    return np.arctan2(pose[1, 0], pose[0, 0])


def test_sim_fixture_is_what_the_tests_assume(sim):
    places, _ = sim
    assert [p.place_id for p in places] == [
        "living_room-01", "living_room-01", "bedroom-02", "bedroom-02",
        "classroom-03", "classroom-03", "bathroom-04", "bathroom-04",
    ]  # fmt: skip
    assert all(len(p.objects) >= 5 for p in places)


def test_list_store_is_a_candidate_store(sim):
    places, _ = sim
    store = ListStore(places)
    assert isinstance(store, CandidateStore)
    assert store.row(2) == ("bedroom-02-a", "bedroom-02", places[2].condition)
    assert store.place(3) is places[3] and store.cloud(3) is None


def test_a_candidate_store_reads_only_the_shortlist(sim):
    # the matcher asks the store for the places its stages need, never for the rest
    places, _ = sim

    class Counting(ListStore):
        def __init__(self, places):
            super().__init__(places)
            self.read, self.prefetched = set(), []

        def place(self, i):
            self.read.add(i)
            return super().place(i)

        def prefetch(self, rows):
            self.prefetched.append(list(rows))

    store = Counting(places)
    index = PlaceIndex.from_places(places[:7])
    m = Matcher(DEFAULT).match(places[7], index, store)
    cands = {int(m.scores.rows[i]) for i in m.decision.verified}
    assert store.read == cands and len(cands) <= 3 * DEFAULT.verify.top
    assert len(store.prefetched) == 1 and cands <= set(store.prefetched[0])
    # no verification: the ranking decides and no place is read
    store = Counting(places)
    Matcher(DEFAULT.updated({"verify": {"top": 0}})).match(places[7], index, store)
    assert store.read == set() and store.prefetched == []


@pytest.mark.parametrize("i", [4, 5])  # classroom-03-a, classroom-03-b
def test_revisit_is_accepted_with_its_place_and_pose(sim, i):
    places, poses = sim
    _, s, groups, d = _loo(places, i, DEFAULT)
    j = int(s.rows[d.best])
    assert d.accepted and places[j].place_id == places[i].place_id
    v = d.verification
    assert v.fraction >= DEFAULT.accept.min_fraction and v.inliers >= DEFAULT.accept.min_inliers
    assert v is d.verified[d.best]
    # p_match = pose @ p_query; the truth: scan j's frame from scan i's, via the room
    truth = poses[j] @ np.linalg.inv(poses[i])
    dyaw = np.angle(np.exp(1j * (_yaw(v.pose) - _yaw(truth))))
    assert abs(np.degrees(dyaw)) < 2.0
    np.testing.assert_allclose(v.pose[:3, 3], truth[:3, 3], atol=0.1)
    # the verified candidates are the top places of the ranking; best has the top fraction
    assert sorted(d.verified) == sorted(top_places(d.score, groups, DEFAULT.verify.top))
    assert v.fraction == max(w.fraction for w in d.verified.values())
    assert d.order[0] == d.best
    assert d.second is not None and groups[d.second] != groups[d.best]


def test_verification_overrides_the_ranking(sim):
    # bathroom-04-a: the logistic score ranks a bedroom scan first, verification finds
    # the other bathroom scan
    places, _ = sim
    _, s, groups, d = _loo(places, 6, DEFAULT)
    ranked = decide(s, groups, DEFAULT)
    assert places[s.rows[ranked.best]].place_id == "bedroom-02"
    assert d.accepted and places[s.rows[d.best]].place_id == "bathroom-04"
    assert d.verification.fraction > d.verified[ranked.best].fraction


def test_no_wrong_accept_among_the_leave_one_out_queries(sim):
    places, _ = sim
    accepted = []
    for i in range(len(places)):
        _, s, _, d = _loo(places, i, DEFAULT)
        if d.accepted:
            assert places[s.rows[d.best]].place_id == places[i].place_id, places[i].scan
            accepted.append(places[i].scan)
    assert {"classroom-03-a", "classroom-03-b"} <= set(accepted)


@pytest.mark.parametrize("held_out", ["living_room-01", "bedroom-02", "classroom-03",
                                      "bathroom-04"])  # fmt: skip
def test_query_of_a_place_not_in_the_index_is_rejected(sim, held_out):
    places, _ = sim
    db = [p for p in places if p.place_id != held_out]
    index = PlaceIndex.from_places(db)
    for q in (p for p in places if p.place_id == held_out):
        m = Matcher().match(q, index, ListStore(db))
        d = m.decision
        assert d.best is not None and d.verified  # a best candidate was verified...
        assert not d.accepted and not m.accepted and m.place is None  # ...and failed
        assert d.verification.fraction < DEFAULT.accept.min_fraction


def test_the_plausibility_gates_apply(sim):
    places, _ = sim

    # the logistic probability of the classroom match is about 0.2: a 0.5 gate rejects it
    def accept(**kw):
        return DEFAULT.updated({"accept": kw})

    _, _, _, d = _loo(places, 4, accept(min_prob=0.5))
    assert not d.accepted and d.verification.fraction >= DEFAULT.accept.min_fraction
    # inlier and fraction gates
    _, _, _, d = _loo(places, 4, DEFAULT)
    v = d.verification
    assert not _loo(places, 4, accept(min_inliers=v.inliers + 1))[3].accepted
    assert not _loo(places, 4, accept(min_fraction=v.fraction + 1e-9))[3].accepted
    assert _loo(places, 4, accept(min_fraction=v.fraction))[3].accepted
    # non-logistic fusion: the score gate is min_score
    zsum = MatchConfig(
        rank=RankConfig(weighting="idf", tf="sqrt", fusion="zsum",
                        descriptors=("bosw", "boswp", "boswd")),
        verify=VerifyStageConfig(top=3, ransac=VerifyConfig(tol=0.1)),
        accept=AcceptConfig(rule="margin", min_fraction=0.45, min_inliers=2),
    )  # fmt: skip
    d = _loo(places, 4, zsum)[3]
    assert d.accepted
    higher = zsum.updated({"accept": {"min_score": float(d.score[d.best]) + 1e-9}})
    assert not _loo(places, 4, higher)[3].accepted


def test_verified_decision_uses_the_configured_tolerance(sim):
    places, _ = sim
    _, s, _, d = _loo(places, 4, DEFAULT)
    cand = places[s.rows[d.best]]
    expected = verify(
        places[4].objects,
        cand.objects,
        VerifyConfig(tol=DEFAULT.verify.ransac.tol),
        up_query=places[4].up,
        up_candidate=cand.up,
    )
    assert d.verification.inliers == expected.inliers
    np.testing.assert_allclose(d.verification.pose, expected.pose)
    loose = _loo(places, 4, DEFAULT.updated({"verify": {"ransac": {"tol": 0.5}}}))[3]
    assert loose.verification.inliers > expected.inliers
