"""Partial views: co-visibility, the co-visible runner-up test, the adaptive shortlist."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.matching import matcher as matcher_module
from semloc.matching.config import DEFAULT, AcceptConfig, MatchConfig
from semloc.matching.icp import IcpResult
from semloc.matching.index import PlaceIndex
from semloc.matching.matcher import (
    ListStore,
    Matcher,
    accept_alignment,
    seen_space,
    shared_space,
    split_shortlist,
    weak_shortlist,
)

# --- co-visibility, by hand ------------------------------------------------------------
# candidate: object points (label 5) at x = 0, 1, 1.1, 2, 3 (y = z = 0);
# query: objects at x = 0, 1 (label 5), 2 (label 7), 10 (label 5) and a wall point at 3.
# inlier 5 cm, co-visible 25 cm, identity pose:
#   query side: objects 0, 1, 2 lie near a candidate point (10 does not): seen 3/4;
#     0 and 1 have a same-label partner within 5 cm, 2 (label 7) has none: agree 2/3;
#   candidate side: all 5 lie near a query point (3 by the wall point): seen 5/5;
#     0 and 1 agree, 1.1 (10 cm from the query's 1), 2 (label 7 there) and 3 (a wall)
#     do not: agree 2/5;
#   agreement = (2/3 * 3 + 2/5 * 5) / (3 + 5) = 4 / 8; shared = min(3/4, 1) = 3/4.


def _line(xs, labels):
    pts = np.column_stack([np.asarray(xs, float), np.zeros(len(xs)), np.zeros(len(xs))])
    return pts, np.asarray(labels)


# --- the accept stage, by hand ---------------------------------------------------------


def _r(obj, cov):
    return IcpResult(np.eye(4), 0.01, obj, 100, 10, True, obj, cov)


# a partial revisit: object overlap 0.2 (it shares little), co-visible overlap 0.5; the
# runner-up place: object overlap 0.15, co-visible 0.2. With overlap_ratio 0.6:
#   on the object overlap: 0.15 > 0.6 * 0.2 = 0.12, rejected;
#   on the co-visible one: 0.2 <= 0.6 * 0.5 = 0.3, accepted.
GROUPS = np.array([0, 0, 1])


@pytest.mark.parametrize(
    ("rival_on", "min_covisible", "expected"),
    [("object", 0.28, False), ("covisible", 0.28, True), ("covisible", 0.55, False)],
)
def test_accept_alignment_hand_cases(rival_on, min_covisible, expected):
    acc = AcceptConfig(min_covisible=min_covisible, overlap_ratio=0.6, rival_on=rival_on)
    screened = {0: _r(0.2, 0.5), 1: _r(0.9, 0.9), 2: _r(0.15, 0.2)}  # 1: the same place
    assert accept_alignment(_r(0.2, 0.5), screened, GROUPS, 0, acc, shared=1.0) is expected


def test_accept_alignment_boundaries():
    acc = AcceptConfig(min_covisible=0.28, overlap_ratio=0.6, rival_on="covisible")
    # rival exactly at 0.6 * 0.5 = 0.3: accepted; just above: rejected
    assert accept_alignment(_r(0.2, 0.5), {2: _r(0.1, 0.3)}, GROUPS, 0, acc, shared=1.0)
    assert not accept_alignment(_r(0.2, 0.5), {2: _r(0.1, 0.31)}, GROUPS, 0, acc, shared=1.0)
    # no rival: the thresholds alone
    assert accept_alignment(_r(0.2, 0.28), {}, GROUPS, 0, acc, shared=1.0)
    assert not accept_alignment(_r(0.2, 0.27), {}, GROUPS, 0, acc, shared=1.0)
    # a NaN co-visible overlap falls back to the object overlap (0.3 >= 0.28)
    assert accept_alignment(_r(0.3, float("nan")), {2: _r(0.1, 0.15)}, GROUPS, 0, acc, shared=1.0)


def test_full_views_decide_alike_on_either_measure():
    # full views: the co-visible overlap equals the object overlap, and so do the tests
    for own, rival in [(0.8, 0.3), (0.5, 0.31), (0.5, 0.29), (0.3, 0.1)]:
        got = {
            on: accept_alignment(
                _r(own, own),
                {2: _r(rival, rival)},
                GROUPS,
                0,
                AcceptConfig(min_covisible=0.28, overlap_ratio=0.6, rival_on=on),
                shared=1.0,
            )
            for on in ("object", "covisible")
        }
        assert got["object"] == got["covisible"]


def test_accept_alignment_needs_the_shared_space():
    acc = AcceptConfig(min_covisible=0.28, overlap_ratio=0.6, min_shared=0.3)
    assert accept_alignment(_r(0.5, 0.5), {}, GROUPS, 0, acc, shared=0.3)
    assert not accept_alignment(_r(0.5, 0.5), {}, GROUPS, 0, acc, shared=0.29)
    # 0 (no test) accepts whatever the clouds share
    assert accept_alignment(_r(0.5, 0.5), {}, GROUPS, 0, AcceptConfig(), shared=0.0)


def _cloud(points):
    from semloc.matching.icp import LabelledCloud

    points = np.asarray(points, float)
    return LabelledCloud(points, np.full(len(points), 5), 0.05)


def test_shared_space_by_hand():
    # 1 m voxels. target: voxels x = 0, 1, 2, 3 (y = z = 0.5). source: x = 0.5, 1.5 and
    # 7.5, 8.5, 9.5 before the pose. Moved by +1.5 m in x: voxels 2, 3, 9, 10, 11; two in
    # common; the smaller set has 4 voxels: 2/4.
    target = _cloud([[x + 0.5, 0.5, 0.5] for x in range(4)])
    source = _cloud([[x, 0.5, 0.5] for x in (0.5, 1.5, 7.5, 8.5, 9.5)])
    pose = np.eye(4)
    pose[0, 3] = 1.5
    assert shared_space(source, target, pose, 1.0) == pytest.approx(2 / 4)
    # at the identity, the source's 0.5 and 1.5 fall in voxels 0 and 1: also 2/4
    assert shared_space(source, target, np.eye(4), 1.0) == pytest.approx(2 / 4)
    # moved far away: nothing shared; onto itself: everything
    pose[0, 3] = 100.0
    assert shared_space(source, target, pose, 1.0) == 0.0
    assert shared_space(target, target, np.eye(4), 1.0) == 1.0
    # judged where both saw (no closing, no floor): at +1.5 m the source's voxels 2 and
    # 3 stand on the target's floor plan (x = 0..3) and 9, 10, 11 do not; the target's 2
    # and 3 stand on the source's: 2 common / min(2, 2) = 1
    acc = AcceptConfig(shared_voxel=1.0, seen_close=0.0, seen_floor=0.0)
    pose[0, 3] = 1.5
    assert seen_space(source, target, pose, acc) == pytest.approx(1.0)
    # the floor counts the co-visible voxels as at least this share of the smaller
    # cloud's: 2 / max(2, 1.0 * 4) = the plain share
    assert seen_space(source, target, pose, replace(acc, seen_floor=1.0)) == pytest.approx(2 / 4)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("min_shared", 1.5),
        ("shared_voxel", 0.0),
        ("seen_shared", 1.5),
        ("seen_rivals", "yes"),
        ("seen_ratio", -0.1),
        ("seen_close", -0.1),
        ("seen_floor", 1.5),
    ],
)
def test_shared_options_are_checked(key, value):
    with pytest.raises(InputError, match=rf"accept\.{key}"):
        MatchConfig.from_json({"accept": {key: value}})


def test_rival_on_is_checked():
    with pytest.raises(InputError, match=r"accept\.rival_on"):
        MatchConfig.from_json({"accept": {"rival_on": "walls"}})


# --- the adaptive shortlist ------------------------------------------------------------


def test_split_shortlist_cuts_after_k_places():
    groups = np.array([3, 3, 1, 0, 0, 2])
    chosen = [0, 1, 2, 3, 4, 5]  # place by place: 3, 3, 1, 0, 0, 2
    assert split_shortlist(chosen, groups, 2) == ([0, 1, 2], [3, 4, 5])
    assert split_shortlist(chosen, groups, 4) == (chosen, [])
    assert split_shortlist([], groups, 2) == ([], [])


def test_weak_shortlist_cases():
    g = np.array([0, 0, 1])
    assert not weak_shortlist({0: _r(0.1, 0.1)}, g, 0.0)  # off
    assert weak_shortlist({}, g, 0.3)  # nothing aligned
    assert weak_shortlist({0: _r(0.2, 0.25), 2: _r(0.0, 0.0)}, g, 0.3)  # best below 0.3
    assert not weak_shortlist({0: _r(0.6, 0.6), 2: _r(0.2, 0.3)}, g, 0.3)  # clear best
    assert weak_shortlist({0: _r(0.6, 0.6), 2: _r(0.3, 0.31)}, g, 0.3)  # rival > half
    # a scan of the best's own place is no rival
    assert not weak_shortlist({0: _r(0.6, 0.6), 1: _r(0.6, 0.59)}, g, 0.3)


PLACES = "ABCDEF"


@pytest.fixture
def ranked(make_place):
    """Six places, one scan each, ranked A > B > ... > F by their words."""
    places = []
    for k, name in enumerate(PLACES):
        bosw = np.zeros(34, np.int64)
        bosw[:6] = 1
        bosw[k] = 12 - 2 * k
        places.append(make_place(bosw, scan=name.lower(), place=name))
    q = np.zeros(34, np.int64)
    q[:6] = 1
    q[0] = 12
    return places, make_place(q, scan="q", place="?")


_FINAL = np.eye(4)
_FINAL[0, 3] = 1.0  # the pose the canned full ICP returns (the screens return the identity)


def _run(places, query, monkeypatch, covisible, walls=None, final_walls=None, seen=None,
         seen_calls=None, shared=1.0, seen_space=None, space_calls=None, accept=None,
         seeded=None, **align):  # fmt: skip
    """Match ``query`` with canned alignments (co-visible overlap by place name, or
    (object, co-visible) overlaps), canned alignments from the footprint-judged starts
    (``seen``, by place name: kept when they overlap more; ``seen_calls`` collects the
    places asked) and canned wall-through-floor shares (by place name, 0 when not
    given), a canned shared space (``shared``) and space shared where both saw
    (``seen_space``, by place name; ``space_calls`` collects the places measured);
    ``seeded`` (a dict) collects the seeds each place was aligned from; the places that
    were screened, and the decision."""
    calls: list[str] = []

    def canned(target):  # a number: both overlaps; a pair: (object, co-visible)
        v = covisible[target]
        return _r(*v) if isinstance(v, tuple) else _r(v, v)

    def fake_align(self, source, target, up_s, up_t, seeds=(), **k):
        calls.append(target)
        if seeded is not None:
            seeded[target] = list(seeds)
        return canned(target)

    def fake_seen(self, source, target, up_s, up_t, best, **k):
        if seen_calls is not None:
            seen_calls.append(target)
        if seen is None or target not in seen:
            return best
        r = _r(*seen[target]) if isinstance(seen[target], tuple) else _r(seen[target], seen[target])
        return r if r.object_overlap > best.object_overlap else best

    def fake_icp(source, target, init, config=None, *, up=None):
        return replace(canned(target), pose=_FINAL)

    def fake_walls(q, t, pose, *a):
        if final_walls is not None and np.array_equal(pose, _FINAL):
            return final_walls.get(t, 0.0)
        return (walls or {}).get(t, 0.0)

    monkeypatch.setattr(Matcher, "align_clouds", fake_align)
    monkeypatch.setattr(Matcher, "align_seen", fake_seen)
    monkeypatch.setattr(matcher_module, "icp", fake_icp)
    monkeypatch.setattr(matcher_module, "shared_space", lambda *a: shared)

    def fake_space(q, t, *a):
        if space_calls is not None:
            space_calls.append(t)
        return (seen_space or {}).get(t, 0.0)

    monkeypatch.setattr(matcher_module, "seen_space", fake_space)
    monkeypatch.setattr(matcher_module, "wall_contradiction", fake_walls)
    monkeypatch.setattr(Matcher, "source_maps", lambda self, *a: None)
    cfg = DEFAULT.updated({"align": {"per_place": 1, **align}, "accept": accept or {}})
    index = PlaceIndex.from_places(places)
    store = ListStore(places, lambda i: PLACES[i])  # a "cloud" is the place's name
    d = Matcher(cfg, threads=1).match(query, index, store, query_cloud=object()).decision
    return calls, d


def test_adaptive_shortlist_widens_only_when_weak(ranked, monkeypatch):
    places, query = ranked
    strong = dict(zip(PLACES, [0.8, 0.1, 0.05, 0.0, 0.0, 0.0]))
    weak = dict(zip(PLACES, [0.1, 0.12, 0.05, 0.0, 0.7, 0.0]))
    wide = {"top": 2, "wide_top": 5, "widen_below": 0.3}
    # strong evidence in the first 2 places: no more is aligned
    calls, d = _run(places, query, monkeypatch, strong, **wide)
    assert len(calls) == 2 and d.accepted and PLACES[int(d.best)] == "A"
    # weak: 3 more places are aligned, and the revisit ranked 5th is found and accepted
    calls, d = _run(places, query, monkeypatch, weak, **wide)
    assert len(calls) == 5 and len(set(calls)) == 5
    assert d.accepted and PLACES[int(d.best)] == "E"
    # a fixed shortlist never sees it (widen_below 0, or wide_top <= top)
    for fixed in ({"top": 2, "wide_top": 5, "widen_below": 0.0}, {"top": 2}):
        calls, d = _run(places, query, monkeypatch, weak, **fixed)
        assert len(calls) == 2 and "E" not in calls and not d.accepted


def test_footprint_starts_only_when_no_candidate_aligns_well(ranked, monkeypatch):
    """A place aligned at 0.8 co-visible: no candidate is aligned again. Every one weak
    (under ``align.seen_below``, 0.28): each screened candidate is aligned again from its
    footprint-judged starts, and the revisit those find (B, 0.6) is accepted; with
    ``seen_below`` 0 they are never tried, and the query is a new place."""
    places, query = ranked
    strong = dict(zip(PLACES, [0.8, 0.1, 0.05, 0.0, 0.0, 0.0]))
    asked: list[str] = []
    _, d = _run(places, query, monkeypatch, strong, seen={"B": 0.9}, seen_calls=asked)
    assert asked == [] and d.accepted and PLACES[int(d.best)] == "A"
    weak = dict(zip(PLACES, [0.2, 0.1, 0.05, 0.15, 0.0, 0.0]))
    calls, d = _run(places, query, monkeypatch, weak, seen={"B": 0.6}, seen_calls=asked)
    assert sorted(asked) == sorted(calls) and len(asked) == 4
    assert d.accepted and PLACES[int(d.best)] == "B"
    asked.clear()
    _, d = _run(places, query, monkeypatch, weak, seen={"B": 0.6}, seen_calls=asked,
                seen_below=0.0)  # fmt: skip
    assert asked == [] and not d.accepted


def test_accept_alignment_with_the_space_shared_where_both_saw():
    """seen_shared 0.9, seen_ratio 0.8 over min_shared 0.3, overlap_ratio 0.6: a match
    sharing 10% of its space passes once 90% of what both saw agrees (not at 89%, nor
    unmeasured); a runner-up at 0.7 of its overlap passes only then, one at 0.85 never."""
    acc = AcceptConfig(min_covisible=0.28, overlap_ratio=0.6, min_shared=0.3,
                       seen_shared=0.9, seen_ratio=0.8)  # fmt: skip
    best = _r(0.5, 0.5)
    assert not accept_alignment(best, {}, GROUPS, 0, acc, shared=0.1)
    assert not accept_alignment(best, {}, GROUPS, 0, acc, shared=0.1, seen=0.89)
    assert accept_alignment(best, {}, GROUPS, 0, acc, shared=0.1, seen=0.9)
    rival = {2: _r(0.35, 0.35)}  # 0.7 of 0.5
    assert not accept_alignment(best, rival, GROUPS, 0, acc, shared=1.0)
    assert not accept_alignment(best, rival, GROUPS, 0, acc, shared=1.0, seen=0.89)
    assert accept_alignment(best, rival, GROUPS, 0, acc, shared=1.0, seen=0.95)
    far = {2: _r(0.425, 0.425)}  # 0.85 of 0.5
    assert not accept_alignment(best, far, GROUPS, 0, acc, shared=1.0, seen=1.0)
    # off (seen_shared 0): the measure is ignored
    off = replace(acc, seen_shared=0.0)
    assert not accept_alignment(best, rival, GROUPS, 0, off, shared=1.0, seen=1.0)
    assert not accept_alignment(best, {}, GROUPS, 0, off, shared=0.1, seen=1.0)
    # seen_ratio below overlap_ratio never tightens the runner-up test
    low = replace(acc, seen_ratio=0.1)
    assert accept_alignment(best, {2: _r(0.25, 0.25)}, GROUPS, 0, low, shared=1.0, seen=1.0)


def test_space_shared_where_both_saw_is_measured_only_when_it_decides(ranked, monkeypatch):
    """A (0.8) against B (0.1): sharing 50% of its space, A is accepted and the space
    where both saw is not measured; sharing 10%, it is measured once, for A, and decides
    (0.95: accepted, 0.85: a new place). Against B at 0.56 (a runner-up at 0.7), the
    measure decides too; against B at 0.7 (0.875) no measure of A's could, and none is
    made (``seen_rivals`` off: B's own is not asked either); nor with the rule off."""
    places, query = ranked
    strong = dict(zip(PLACES, [0.8, 0.1, 0.05, 0.0, 0.0, 0.0]))
    asked: list[str] = []

    def run(overlaps, shared, seen, **accept):
        asked.clear()
        _, d = _run(places, query, monkeypatch, overlaps, shared=shared,
                    seen_space={"A": seen}, space_calls=asked, accept=accept)  # fmt: skip
        assert PLACES[int(d.best)] == "A"
        return d

    d = run(strong, 0.5, 0.95)
    assert d.accepted and asked == [] and np.isnan(d.seen_shared)
    d = run(strong, 0.1, 0.95)
    assert d.accepted and asked == ["A"] and d.seen_shared == 0.95
    d = run(strong, 0.1, 0.85)
    assert not d.accepted and asked == ["A"] and d.seen_shared == 0.85
    close = {**strong, "B": 0.56}
    assert run(close, 1.0, 0.95).accepted and asked == ["A"]
    assert not run(close, 1.0, 0.85).accepted
    d = run({**strong, "B": 0.7}, 1.0, 1.0, seen_rivals=False)
    assert not d.accepted and asked == []
    d = run(strong, 0.1, 1.0, seen_shared=0.0)
    assert not d.accepted and asked == []


def test_agreed_place_by_hand():
    """Three places: 0 (object overlap 0.5, and a second scan at 0.3), 1 (0.45: above 0.8
    of 0.5) and 2 (0.1, at a co-visible 0.1, under 0.28). A rival counts only when it
    agrees on what both saw as well as the match must (0.9); every scan of a place is
    walked, and a scan of the same place is no rival."""
    from semloc.matching.matcher import agreed_place

    acc = AcceptConfig(min_covisible=0.28, overlap_ratio=0.6, seen_shared=0.9, seen_ratio=0.8)
    groups = np.array([0, 1, 2, 0, 1])
    results = {0: _r(0.5, 0.5), 1: _r(0.45, 0.45), 2: _r(0.1, 0.1), 3: _r(0.3, 0.3)}
    asked: list[int] = []

    def agreeing(values):
        def agreement(i):
            asked.append(i)
            return values[i]

        return agreement

    # 1 disagrees where both saw: no rival; 0 is taken, 2 and 3 (below 0.4) never asked
    assert agreed_place(results, groups, agreeing({0: 0.95, 1: 0.5, 2: 0.99}), acc) == 0
    assert sorted(asked) == [0, 1]
    # 1 agrees too: it vetoes 0, and 0 vetoes it; 3's rival 1 (0.45 > 0.24) agrees; 2
    # fails its co-visible overlap
    got = agreed_place(results, groups, agreeing({0: 0.95, 1: 0.93, 2: 0.99, 3: 1.0}), acc)
    assert got is None
    # 0 disagrees: it is neither the match nor 1's rival
    assert agreed_place(results, groups, agreeing({0: 0.8, 1: 0.95, 2: 0.0}), acc) == 1
    # place 0's best scan disagrees, its second agrees: the second is taken
    assert agreed_place(results, groups, agreeing({0: 0.0, 1: 0.0, 2: 0.0, 3: 1.0}), acc) == 3
    # a second scan of place 1 (0.42 > 0.4) that agrees vetoes 0, though 1's best does not
    results[4] = _r(0.42, 0.42)
    values = {0: 0.95, 1: 0.0, 2: 0.0, 3: 0.95, 4: 0.95}
    assert agreed_place(results, groups, agreeing(values), acc) is None
    # ... while a scan of place 0 is never 0's rival
    groups[4] = 0
    assert agreed_place(results, groups, agreeing(values), acc) == 0
    assert agreed_place({}, groups, agreeing({}), acc) is None


def test_a_refused_query_takes_the_place_that_agrees_where_both_saw(ranked, monkeypatch):
    """A (0.8) against B (0.7, above 0.8 of A): refused by the runner-up test. With
    ``accept.seen_rivals``: B disagrees where both saw (0.5), so it is no rival, and A,
    agreeing (0.95), is accepted; A disagreeing and B agreeing, B is refined by the
    full ICP and accepted in its stead, A being no rival of it."""
    places, query = ranked
    overlaps = {**dict(zip(PLACES, [0.8, 0.7, 0.05, 0.0, 0.0, 0.0]))}

    def run(seen, on):
        _, d = _run(places, query, monkeypatch, overlaps, seen_space=seen,
                    accept={"seen_rivals": on})  # fmt: skip
        return d

    assert not run({"A": 0.95, "B": 0.5}, False).accepted
    d = run({"A": 0.95, "B": 0.5}, True)
    assert d.accepted and PLACES[int(d.best)] == "A" and d.seen_shared == 0.95
    d = run({"A": 0.5, "B": 0.95}, True)
    assert d.accepted and PLACES[int(d.best)] == "B"
    np.testing.assert_array_equal(d.verification.pose, _FINAL)  # the full ICP's pose
    assert not run({"A": 0.5, "B": 0.95}, False).accepted
    assert not run({"A": 0.95, "B": 0.95}, True).accepted  # both agree: still a tie


def test_every_aligned_candidate_can_be_seeded_by_its_ransac_pose(ranked, monkeypatch):
    """The verify stage checks the 3 best places; the dense stage aligns 4. With
    ``align.ransac_all`` the fourth is verified too, and its RANSAC pose seeds its
    alignment (a canned RANSAC, one pose per candidate place); without, it has no seed."""
    from semloc.matching.verify import Verification

    places, query = ranked
    poses = {}

    def fake_verify(q, c, config=None, *, up_query=None, up_candidate=None):
        pose = np.eye(4)
        pose[1, 3] = len(poses)
        poses[id(c)] = pose
        return Verification(3, 0.5, pose, np.zeros((0, 2), np.int64), 0.01)

    monkeypatch.setattr(matcher_module, "verify", fake_verify)
    overlaps = dict(zip(PLACES, [0.8, 0.1, 0.05, 0.04, 0.0, 0.0]))
    for on in (False, True):
        poses.clear()
        seeded: dict[str, list] = {}
        _run(places, query, monkeypatch, overlaps, seeded=seeded, ransac_all=on)
        assert sorted(seeded) == ["A", "B", "C", "D"]
        assert all(len(seeded[p]) == 1 for p in "ABC")  # verified by the verify stage
        assert len(seeded["D"]) == (1 if on else 0)
        assert len(poses) == (4 if on else 3)


def test_adaptive_shortlist_options_are_checked():
    with pytest.raises(InputError, match=r"align\.widen_below"):
        MatchConfig.from_json({"align": {"widen_below": 2}})
    with pytest.raises(InputError, match=r"align\.wide_top"):
        MatchConfig.from_json({"align": {"wide_top": -1}})
    with pytest.raises(InputError, match=r"align\.seen_below"):
        MatchConfig.from_json({"align": {"seen_below": 1.5}})


def test_partial_preset_is_the_default_with_the_covisible_rival_test():
    from semloc.matching.config import PARTIAL, get_preset

    assert get_preset("partial") is PARTIAL
    assert DEFAULT.accept.rival_on == "object"
    assert PARTIAL == DEFAULT.updated({"accept": {"rival_on": "covisible"}})
    assert MatchConfig.from_json({"preset": "partial"}) == PARTIAL


# --- the decision with the wall-through-floor test (canned alignments) --------------------------


def test_a_contradicted_best_gives_way_and_a_contradicted_rival_does_not_block(ranked, monkeypatch):
    places, query = ranked
    overlap = dict(zip(PLACES, [0.5, 0.4, 0.05, 0.0, 0.0, 0.0]))
    # without contradictions, B (0.4 > 0.6 * 0.5) makes A ambiguous: a new place
    _, d = _run(places, query, monkeypatch, overlap)
    assert not d.accepted and PLACES[int(d.best)] == "A" and d.walls == 0.0
    # A's walls cross B's floor: A is out, B is accepted (C, 0.05, is no rival)
    _, d = _run(places, query, monkeypatch, overlap, walls={"A": 0.3})
    assert d.accepted and PLACES[int(d.best)] == "B"
    # B contradicted instead: A is accepted, B no longer a runner-up
    _, d = _run(places, query, monkeypatch, overlap, walls={"B": 0.03})
    assert d.accepted and PLACES[int(d.best)] == "A"
    # at the threshold itself a share still passes (<= max_share)
    _, d = _run(places, query, monkeypatch, overlap, walls={"B": 0.02})
    assert not d.accepted
    # clean at the screen, contradicted at the full ICP's pose: a new place
    _, d = _run(places, query, monkeypatch, overlap, walls={"B": 0.3}, final_walls={"A": 0.4})
    assert not d.accepted and PLACES[int(d.best)] == "A" and d.walls == 0.4
    assert set(d.contradicted) == {1}  # B's candidate, the one ruled out at the screen
    # every aligned place contradicted: a new place
    every = dict.fromkeys(PLACES, 0.5)
    _, d = _run(places, query, monkeypatch, overlap, walls=every)
    assert not d.accepted and d.walls == 0.5
