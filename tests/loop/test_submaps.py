"""Submap cutting (distance, rotation, frames, overlap) and recent-neighbour exclusion."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.errors import InputError
from semloc.geometry import rigid, so3_exp
from semloc.loop.submaps import SubmapConfig, SubmapCutter, cut_submaps, queryable


def _line(n: int, step: float) -> np.ndarray:
    """n poses along x, ``step`` metres apart, no rotation."""
    return np.stack([rigid(np.eye(3), np.array([step * i, 0.0, 0.0])) for i in range(n)])


def _spin(n: int, degrees: float) -> np.ndarray:
    """n poses at one spot turning ``degrees`` per frame about z."""
    return np.stack(
        [rigid(so3_exp(np.array([0.0, 0.0, np.radians(degrees * i)])), np.zeros(3))
         for i in range(n)]
    )  # fmt: skip


def test_distance_closes_a_submap():
    # 0.25 m per frame: 3.0 m after 12 steps, so the first submap is frames 0..12
    cfg = SubmapConfig(distance=3.0, rotation=1000, max_frames=100, min_frames=5, overlap=0.0)
    subs = cut_submaps(_line(40, 0.25), cfg)
    assert (subs[0].first, subs[0].last) == (0, 12)
    assert (subs[1].first, subs[1].last) == (13, 25)


def test_rotation_closes_a_submap():
    # 30 degrees per frame: 270 after 9 steps -> frames 0..9 (min_frames 5)
    cfg = SubmapConfig(distance=100, rotation=270, max_frames=100, min_frames=5, overlap=0.0)
    subs = cut_submaps(_spin(30, 30.0), cfg)
    assert (subs[0].first, subs[0].last) == (0, 9)


def test_min_frames_holds_against_a_fast_turn():
    cfg = SubmapConfig(distance=100, rotation=10, max_frames=100, min_frames=8, overlap=0.0)
    subs = cut_submaps(_spin(30, 45.0), cfg)
    assert all(len(s) >= 8 for s in subs)
    assert len(subs[0]) == 8


def test_max_frames_and_overlap():
    cfg = SubmapConfig(distance=100, rotation=1000, max_frames=30, min_frames=10, overlap=1 / 3)
    subs = cut_submaps(_line(100, 0.01), cfg)
    assert [(s.first, s.last) for s in subs[:3]] == [(0, 29), (20, 49), (40, 69)]
    # every frame in a submap, the last one ends at the last frame
    covered = set().union(*(set(s.frames) for s in subs))
    assert covered == set(range(100))
    assert subs[-1].last == 99 and len(subs[-1]) >= cfg.min_frames


def test_short_trajectory_is_one_submap():
    subs = cut_submaps(_line(4, 0.1))
    assert [(s.first, s.last) for s in subs] == [(0, 3)]
    assert cut_submaps(np.zeros((0, 4, 4))) == []


@given(
    n=st.integers(1, 120),
    step=st.floats(0.0, 0.5),
    turn=st.floats(0.0, 40.0),
    overlap=st.floats(0.0, 0.8),
)
def test_incremental_cut_equals_offline_and_covers_everything(n, step, turn, overlap):
    poses = np.stack([
        rigid(so3_exp(np.array([0.0, 0.0, np.radians(turn * i)])), np.array([step * i, 0, 0]))
        for i in range(n)
    ])  # fmt: skip
    cfg = SubmapConfig(max_frames=25, min_frames=6, overlap=overlap)
    offline = cut_submaps(poses, cfg)
    cutter = SubmapCutter(cfg)
    online = []
    for i, T in enumerate(poses):
        online += cutter.push(i, T)
    online += cutter.finish()
    assert online == offline
    assert set().union(*(set(s.frames) for s in offline)) == set(range(n))
    for a, b in itertools.pairwise(offline):
        assert a.first < b.first <= a.last + 1  # in order, overlapping or adjacent
    assert all(len(s) <= cfg.max_frames for s in offline)


def test_cutter_wants_frames_in_order():
    cutter = SubmapCutter()
    cutter.push(0, np.eye(4))
    with pytest.raises(InputError, match="in order"):
        cutter.push(2, np.eye(4))


def test_bad_config_is_an_input_error():
    with pytest.raises(InputError):
        SubmapConfig(min_frames=40, max_frames=30)
    with pytest.raises(InputError):
        SubmapConfig(overlap=1.0)


def test_recent_neighbours_are_left_out():
    cfg = SubmapConfig(distance=100, rotation=1000, max_frames=10, min_frames=10, overlap=0.3)
    subs = cut_submaps(_line(100, 0.01), cfg)  # 10 frames each, 3 shared
    stamps = np.arange(100) * 1.0  # one second per frame
    k = 6
    q = subs[k]
    allowed = queryable(subs, k, stamps, exclude_seconds=15.0)
    for j in range(k):
        s = subs[j]
        expected = s.last < q.first and stamps[s.last] <= stamps[q.first] - 15.0
        assert (j in allowed) == expected
    # the neighbours sharing frames and those within 15 s are out, older ones in
    assert k - 1 not in allowed and 0 in allowed
    assert queryable(subs, k, stamps, exclude_seconds=0.0) == list(range(k - 1))


def test_a_pause_closes_the_submap_without_overlap():
    cfg = SubmapConfig(distance=100, rotation=1000, max_frames=30, min_frames=5, max_gap=2.0)
    stamps = np.arange(40) * 0.2
    stamps[25:] += 10.0  # tracking lost for 10 s before frame 25
    subs = cut_submaps(_line(40, 0.01), cfg, stamps)
    assert [(s.first, s.last) for s in subs] == [(0, 24), (25, 39)]
    # the incremental cut sees the same pause
    cutter = SubmapCutter(cfg)
    got = []
    for i in range(40):
        got += cutter.push(i, _line(40, 0.01)[i], float(stamps[i]))
    got += cutter.finish()
    assert got == subs
