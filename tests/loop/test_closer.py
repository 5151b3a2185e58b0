"""LoopCloser plumbing: frames in order, submaps cut as they come, bad frames refused."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.geometry import rigid
from semloc.labels import N_CLASSES
from semloc.loop import Frame, LoopCloser, LoopConfig, SubmapConfig, cut_submaps

INTR = {"width": 32, "height": 24, "fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5}


def _frame(k: int, x: float) -> Frame:
    """A camera looking at a wall 2 m ahead (label wall everywhere), moved x along it."""
    probs = np.full((6, 8, N_CLASSES), 0.1 / (N_CLASSES - 1), np.float32)
    probs[..., 0] = 0.9  # sunrgbd37 id 1: wall
    depth = np.full((24, 32), 2.0, np.float32)
    pose = rigid(np.eye(3), np.array([x, 0.0, 0.0]))
    return Frame(index=k, stamp=0.2 * k, pose=pose, depth=depth, probs=probs)


def test_frames_are_cut_as_the_offline_cut_says():
    cfg = LoopConfig(submap=SubmapConfig(max_frames=8, min_frames=4, overlap=0.25))
    closer = LoopCloser(INTR, cfg)
    for k in range(20):
        assert closer.add_frame(_frame(k, 0.05 * k)) == []  # a bare wall: no loop
    closer.finish()
    got = [r.submap for r in closer.records]
    assert got == cut_submaps(closer.poses, cfg.submap, closer.stamps)
    assert closer.records[0].name == "submap-0000" and closer.constraints == []
    # every processed submap waits out its recent neighbours, then enters the store
    assert len(closer.store) + len(closer._pending) == len(got)
    graph = closer.pose_graph()
    assert len(graph.nodes) == 20 and len(graph.edges) == 19


def test_add_submap():
    closer = LoopCloser(INTR)
    assert closer.add_submap([_frame(k, 0.05 * k) for k in range(6)]) == []
    assert [(r.submap.first, r.submap.last) for r in closer.records] == [(0, 5)]
    with pytest.raises(InputError, match="no frames"):
        closer.add_submap([])


def test_bad_frames_are_refused():
    closer = LoopCloser(INTR)
    closer.add_frame(_frame(0, 0.0))
    late = _frame(1, 0.1)
    late.stamp = 0.0
    with pytest.raises(InputError, match="strictly increasing"):
        closer.add_frame(late)
    lost = _frame(1, 0.1)
    lost.pose = np.full((4, 4), np.nan)
    with pytest.raises(InputError, match="no finite odometry pose"):
        closer.add_frame(lost)


def test_the_odometry_gate():
    from types import SimpleNamespace

    from semloc.geometry import so3_exp
    from semloc.loop import GateConfig
    from semloc.loop.submaps import Submap

    cfg = LoopConfig(submap=SubmapConfig(max_frames=5, min_frames=5, overlap=0.0))
    closer = LoopCloser(INTR, cfg)
    for k in range(20):  # 1 m per frame: 10 m between frame 0 and frame 10
        closer.add_frame(_frame(k, 1.0 * k))
    target = closer.records[0]
    built = SimpleNamespace(name="q", first=10, anchor_pose=closer.poses[10])
    odo = np.linalg.inv(target.anchor_pose) @ built.anchor_pose

    def match(extra_deg: float, extra_m: float):
        turn = rigid(so3_exp(np.array([0.0, 0.0, np.radians(extra_deg)])), np.zeros(3))
        shift = rigid(np.eye(3), np.array([extra_m, 0.0, 0.0]))
        return SimpleNamespace(target=target.name, pose=shift @ odo @ turn, score=0.5)

    # 10 m of path: up to 5 + 6 = 11 degrees and 0.5 + 0.6 = 1.1 m are plausible drift
    assert closer._gate(built, match(10.0, 0.0)) is None
    assert closer._gate(built, match(0.0, 1.0)) is None
    why = closer._gate(built, match(12.0, 0.0))
    assert why is not None and why["path_m"] == 10.0 and why["odometry_deg"] > 11
    assert closer._gate(built, match(0.0, 1.3)) is not None
    closer.config = LoopConfig(gate=GateConfig(enabled=False))
    assert closer._gate(built, match(170.0, 9.0)) is None
    assert isinstance(target.submap, Submap)
