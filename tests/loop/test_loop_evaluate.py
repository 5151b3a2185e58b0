"""Loop precision / recall against sim.json's rooms, and trajectory errors (evo)."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.geometry import rigid, so3_exp
from semloc.loop.evaluate import loop_truth, submap_rooms, trajectory_errors
from semloc.loop.submaps import Submap


def _sim():
    # frames 0-9 room a, 10-19 corridor, 20-29 room b, 30-39 room a again, 40-49 twin of a
    frame_room = ["a"] * 10 + [None] * 10 + ["b"] * 10 + ["a"] * 10 + ["a2"] * 10
    visits = [
        {"room": "a", "first": 0, "last": 9},
        {"room": "b", "first": 20, "last": 29},
        {"room": "a", "first": 30, "last": 39},
        {"room": "a2", "first": 40, "last": 49},
    ]
    return {"frame_room": frame_room, "visits": visits,
            "revisits": [{"room": "a", "visit": 2, "earlier": 0}]}  # fmt: skip


SUBMAPS = [Submap(k, 10 * k, 10 * k + 9) for k in range(5)]
STAMPS = np.arange(50) * 1.0


def test_submap_rooms_by_majority():
    assert submap_rooms(SUBMAPS, _sim()["frame_room"]) == ["a", None, "b", "a", "a2"]
    mixed = [Submap(0, 5, 14)]  # 5 frames of a, 5 of the corridor: a tie, first met wins
    assert submap_rooms(mixed, _sim()["frame_room"]) == ["a"]


def test_precision_and_recall_by_hand():
    sim = _sim()
    # submap 3 (room a, 2nd visit) -> submap 0 (room a): true; 4 (twin) -> 0: false
    ev = loop_truth([(3, 0), (4, 0)], SUBMAPS, STAMPS, sim, exclude_seconds=5.0)
    assert ev["accepted"] == 2 and ev["true"] == 1 and ev["precision"] == 0.5
    assert ev["loop_true"] == [True, False]
    assert ev["loops_in_rooms"] == 2 and ev["precision_rooms"] == 0.5
    corridor = loop_truth([(3, 0), (4, 1)], SUBMAPS, STAMPS, sim, exclude_seconds=5.0)
    assert corridor["precision"] == 0.5  # the corridor submap 1 has no room: false
    assert corridor["loops_in_rooms"] == 1 and corridor["precision_rooms"] == 1.0
    assert ev["revisits"] == 1 and ev["revisits_found"] == 1 and ev["recall"] == 1.0
    assert ev["submaps_with_true_partner"] == 1 and ev["submap_recall"] == 1.0
    none = loop_truth([], SUBMAPS, STAMPS, sim, exclude_seconds=5.0)
    assert none["precision"] is None and none["recall"] == 0.0


def test_recent_neighbours_are_no_possible_partner():
    sim = _sim()
    # with 25 s excluded, submap 3 may not be matched with submap 0 (ended 21 s before)
    ev = loop_truth([], SUBMAPS, STAMPS, sim, exclude_seconds=25.0)
    assert ev["submaps_with_true_partner"] == 0 and ev["submap_recall"] is None


def test_trajectory_errors():
    pytest.importorskip("evo")
    rng = np.random.default_rng(0)
    truth = np.stack([
        rigid(so3_exp(np.array([0, 0, 0.1 * i])), np.array([np.cos(i / 5), np.sin(i / 5), 0]) * 3)
        for i in range(60)
    ])  # fmt: skip
    moved = rigid(so3_exp(np.array([0.0, 0.0, 0.7])), np.array([5.0, -2.0, 1.0])) @ truth
    e = trajectory_errors(moved, truth, np.arange(60.0))
    assert e["ate"] < 1e-6 and e["rpe"] < 1e-6  # a rigid motion is aligned away
    noisy = truth.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.05, (60, 3))
    e = trajectory_errors(noisy, truth, np.arange(60.0))
    assert 0.03 < e["ate"] < 0.1


def test_trajectory_errors_of_a_straight_line():
    # positions on a line fix no rotation (evo's Umeyama raises): the centroids are met
    pytest.importorskip("evo")
    truth = np.stack([rigid(np.eye(3), np.array([0.1 * i, 0.0, 0.0])) for i in range(8)])
    est = truth.copy()
    est[:, :3, 3] += [2.0, 1.0, 0.0]  # shifted: aligned away
    est[3, 1, 3] += 0.8  # one pose off by 0.8 m: 0.7 m from the centroid-aligned truth
    e = trajectory_errors(est, truth, np.arange(8.0))
    want = np.sqrt((0.7**2 + 7 * 0.1**2) / 8)  # hand-computed RMSE after the shift
    assert e["ate"] == pytest.approx(want, abs=1e-9)
    assert np.isfinite(trajectory_errors(truth[:1], truth[:1], np.zeros(1))["ate"])


def test_world_voxels_and_covisibility_by_hand():
    from semloc.loop.evaluate import covisibility, world_voxels

    # four points in two 0.2 m voxels; moved 1 m along x by the pose
    pts = np.array([[0.01, 0.01, 0.01], [0.05, 0.1, 0.1], [0.25, 0.01, 0.01], [0.3, 0.1, 0.1]])
    pose = rigid(np.eye(3), np.array([1.0, 0.0, 0.0]))
    from semloc.geometry.voxels import pack_keys

    v = world_voxels(pts, pose)
    assert v.tolist() == pack_keys(np.array([[5, 0, 0], [6, 0, 0]])).tolist()
    # 3 voxels against 2, one in common: 1 / min(3, 2)
    w = np.unique(pack_keys(np.array([[6, 0, 0], [7, 0, 0], [-3, 2, 9]])))
    assert covisibility(v, w) == 0.5 and covisibility(w, v) == 0.5
    assert covisibility(v, v) == 1.0
    assert covisibility(v, np.empty(0, np.int64)) == 0.0
    assert covisibility(v, pack_keys(np.array([[-40, 0, 0]]))) == 0.0


def test_geometric_truth_counts_corridors_and_needs_a_right_pose():
    sim = _sim()
    cov = np.eye(5)
    cov[3, 0] = cov[0, 3] = 0.6  # room a twice: the same space
    cov[4, 0] = cov[0, 4] = 0.0  # the twin of a stands elsewhere
    cov[2, 1] = cov[1, 2] = 0.3  # corridor submap 1 sees into room b's doorway
    loops = [(3, 0), (4, 0), (2, 1)]
    ev = loop_truth(loops, SUBMAPS, STAMPS, sim, 5.0, covisible=cov, pose_ok=[True, True, True])
    assert ev["rule"] == "covisibility"
    assert ev["loop_true"] == [True, False, True]
    assert ev["precision"] == round(2 / 3, 4)
    assert ev["precision_room_rule"] == round(1 / 3, 4)  # the corridor loop is false by rooms
    assert ev["loop_covisibility"] == [0.6, 0.0, 0.3]
    # a possible partner only for 3 (with 0): 1 ends too shortly before 2 to be matched
    assert ev["submaps_with_true_partner"] == 1 and ev["submap_recall"] == 1.0
    wrong_pose = loop_truth(loops, SUBMAPS, STAMPS, sim, 5.0, covisible=cov,
                            pose_ok=[False, True, True])  # fmt: skip
    assert wrong_pose["loop_true"] == [False, False, True]
    assert wrong_pose["revisits_found"] == 0  # the revisit's only loop has a wrong pose
    below = cov.copy()
    below[2, 1] = below[1, 2] = 0.19
    ev = loop_truth(loops, SUBMAPS, STAMPS, sim, 5.0, covisible=below, pose_ok=[True] * 3)
    assert ev["loop_true"] == [True, False, False]
    with pytest.raises(ValueError, match="pose_ok"):
        loop_truth(loops, SUBMAPS, STAMPS, sim, 5.0, covisible=cov, pose_ok=[True])
