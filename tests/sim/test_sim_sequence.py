"""The trajectory simulator (``semloc sim OUT --trajectory``): building, walk, odometry,
and the sequence folder contract (rendering tests are small and marked slow)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.errors import InputError
from semloc.sim.sequence import (
    DriftConfig,
    SequenceConfig,
    ate,
    generate_sequence,
    odometry,
    plan_building,
    plan_walk,
    sim_document,
)

# three tiny rooms (two of them twins), one revisit, few frames
TINY = SequenceConfig(rooms=3, twins=1, revisits=1, seed=3, kinds=("bathroom",), fps=0.5)
SMALL = SequenceConfig(rooms=4, twins=1, revisits=2, seed=5, kinds=("bedroom", "office"))


def _inside(room, world_xy: np.ndarray) -> np.ndarray:
    """Which world positions (N, 2) fall inside ``room``'s footprint."""
    inv = np.linalg.inv(room.pose)
    local = world_xy @ inv[:2, :2].T + inv[:2, 3]
    size = room.room.size
    return (local >= -1e-9).all(axis=1) & (local <= size[:2] + 1e-9).all(axis=1)


@pytest.fixture(scope="module")
def small():
    building = plan_building(SMALL)
    walk = plan_walk(SMALL, building)
    odo = odometry(walk.poses, SMALL.drift, np.random.default_rng(0))
    return building, walk, sim_document(SMALL, building, walk, odo)


def test_twins_share_furniture_but_not_ids(small):
    building, _, doc = small
    rooms = building.rooms
    a, b = rooms[1], rooms[2]
    assert b.twin_of == a.id and a.id != b.id and a.kind == b.kind
    assert sorted(a.room.labels.tolist()) == sorted(b.room.labels.tolist())
    np.testing.assert_allclose(a.room.size, b.room.size)
    assert not np.allclose(a.room.centers, b.room.centers)  # arranged differently
    assert [r["twin_of"] for r in doc["rooms"]] == [None, None, a.id, None]


def test_rooms_open_onto_the_corridor_and_do_not_overlap(small):
    building, _, _ = small
    w_c = building.corridor.size[1]
    boxes = []
    for r in building.rooms:
        # the door's centre lies on the corridor's wall, the room beyond it
        assert r.door[1] == pytest.approx(w_c if r.inward[1] > 0 else 0.0)
        assert _inside(r, (r.door + 0.3 * r.inward)[None])[0]
        assert not _inside(r, (r.door - 0.3 * r.inward)[None])[0]
        c = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * r.room.size[:2]
        w = c @ r.pose[:2, :2].T + r.pose[:2, 3]
        boxes.append((w.min(axis=0), w.max(axis=0)))
        assert 0 <= w[:, 0].min() and w[:, 0].max() <= building.corridor.size[0]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (lo1, hi1), (lo2, hi2) = boxes[i], boxes[j]
            overlap = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
            assert (overlap <= 1e-6).any(), (i, j)


def test_walk_frames_stamps_and_rooms_agree(small):
    building, walk, doc = small
    n = len(walk.poses)
    assert len(walk.stamps) == n == len(doc["frame_room"])
    assert np.all(np.diff(walk.stamps) > 0)
    ids = [r.id for r in building.rooms]
    xy = walk.poses[:, :2, 3]
    for f, room in enumerate(doc["frame_room"]):
        if room is not None:  # a frame in a room stands inside that room
            assert _inside(building.rooms[ids.index(room)], xy[f : f + 1])[0]
    for v in doc["visits"]:
        inside = set(doc["frame_room"][v["first"] : v["last"] + 1]) - {None}
        assert inside == {v["room"]}
    for f, room in enumerate(doc["frame_room"]):  # every room frame is in a visit of it
        if room is not None:
            assert any(v["first"] <= f <= v["last"] and v["room"] == room for v in doc["visits"])
    # camera heights of a person; poses are rotations
    assert np.all((walk.poses[:, 2, 3] > 1.0) & (walk.poses[:, 2, 3] < 1.8))
    R = walk.poses[:, :3, :3]
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )


def test_revisits_are_later_visits_of_the_same_room_other_light_other_way(small):
    building, _, doc = small
    visits = doc["visits"]
    assert len(visits) == SMALL.rooms + SMALL.revisits
    assert len(doc["revisits"]) == SMALL.revisits
    revisited = set()
    for r in doc["revisits"]:
        later, earlier = visits[r["visit"]], visits[r["earlier"]]
        assert r["earlier"] < r["visit"] and later["room"] == earlier["room"] == r["room"]
        assert later["first"] > earlier["last"]
        assert later["lighting"] != earlier["lighting"]
        assert {later["direction"], earlier["direction"]} == {"cw", "ccw"}
        revisited.add(r["room"])
    ids = [r.id for r in building.rooms]
    assert revisited & {ids[1], ids[2]}  # a twin is revisited
    assert set(ids) - revisited  # some rooms are visited once
    # the twin of a revisited room is a different id, so never a ground-truth loop
    for r in doc["revisits"]:
        twin = [x["id"] for x in doc["rooms"] if x["twin_of"] == r["room"]]
        twin += [x["twin_of"] for x in doc["rooms"] if x["id"] == r["room"] and x["twin_of"]]
        assert all(t != r["room"] for t in twin)


def test_same_seed_same_walk_other_seed_other_walk():
    a = plan_walk(TINY, plan_building(TINY))
    b = plan_walk(TINY, plan_building(TINY))
    np.testing.assert_array_equal(a.poses, b.poses)
    other = SequenceConfig(**{**TINY.__dict__, "seed": 4})
    c = plan_walk(other, plan_building(other))
    assert len(c.poses) != len(a.poses) or not np.allclose(c.poses, a.poses)


def _straight(n: int, step: float) -> np.ndarray:
    """(n, 4, 4) poses walking along x, ``step`` metres apart, camera looking along x."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # optical frame
    poses[:, 0, 3] = np.arange(n) * step
    poses[:, 2, 3] = 1.4
    return poses


def test_odometry_without_drift_is_the_truth():
    truth = _straight(50, 0.2)
    odo = odometry(truth, DriftConfig(0.0, 0.0), np.random.default_rng(1))
    np.testing.assert_allclose(odo, truth, atol=1e-12)


def test_odometry_drift_grows_with_distance_and_keeps_gravity():
    truth = _straight(501, 0.2)  # 100 m
    growth = []
    for seed in range(12):
        odo = odometry(truth, DriftConfig(0.02, 0.4), np.random.default_rng(seed))
        err = np.linalg.norm(odo[:, :3, 3] - truth[:, :3, 3], axis=1)
        assert err[0] == 0.0
        growth.append(err[125] < err[250] < err[500])
        # yaw error only: the camera's up (world z in the camera frame) is unchanged
        up_true = truth[:, :3, :3].transpose(0, 2, 1) @ np.array([0, 0, 1.0])
        up_odo = odo[:, :3, :3].transpose(0, 2, 1) @ np.array([0, 0, 1.0])
        np.testing.assert_allclose(up_odo, up_true, atol=1e-9)
    assert sum(growth) >= 10
    # a heading bias of 0.4 deg/m over 100 m bends the end off by metres, not centimetres
    odo = odometry(truth, DriftConfig(0.0, 0.4), np.random.default_rng(0))
    end = np.linalg.norm(odo[-1, :3, 3] - truth[-1, :3, 3])
    # pure bias: the path bends on an arc of radius 1/b; the chord's end is off by about
    # b L^2 / 2 = 0.00698 * 100^2 / 2 = 34.9 m (noise moves it by a few metres)
    assert 20.0 < end < 50.0


def test_ate_hand_computed():
    truth = _straight(10, 1.0)
    shifted = truth.copy()
    shifted[:, :3, 3] += [3.0, 4.0, 0.0]
    assert ate(shifted, truth, align=False) == pytest.approx(5.0)
    assert ate(shifted, truth) == pytest.approx(0.0, abs=1e-9)
    bent = truth.copy()
    bent[::2, 1, 3] += 0.1  # alternate frames off by 10 cm sideways
    bent[1::2, 1, 3] -= 0.1
    assert ate(bent, truth, align=False) == pytest.approx(0.1)


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="twins"):
        SequenceConfig(rooms=2, twins=1).validate()
    with pytest.raises(InputError, match="revisits"):
        SequenceConfig(rooms=3, revisits=4).validate()
    with pytest.raises(InputError, match="fps"):
        SequenceConfig(fps=0).validate()
    with pytest.raises(InputError, match="drift yaw"):
        SequenceConfig(drift=DriftConfig(yaw=-1.0)).validate()
    with pytest.raises(InputError, match="conditions"):
        SequenceConfig(conditions=("noon",)).validate()


def test_cli_rejects_options_of_the_other_mode(tmp_path, capsys):
    assert main(["sim", str(tmp_path / "a"), "--trajectory", "--scans", "2"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--scans" in err and "--trajectory" in err
    assert main(["sim", str(tmp_path / "b"), "--revisits", "2"]) == 1
    err = capsys.readouterr().err.strip()
    assert "--revisits" in err and "only apply with --trajectory" in err
    assert main(["sim", str(tmp_path / "c"), "--trajectory", "--rooms", "1",
                 "--twin-pairs", "1"]) == 1  # fmt: skip
    assert "twins" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_refuses_a_folder_holding_something_else(tmp_path):
    (tmp_path / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        generate_sequence(tmp_path, TINY)
    assert (tmp_path / "x.txt").read_text() == "mine"


def _tum(path: Path) -> np.ndarray:
    rows = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.array(rows, dtype=float)


@pytest.mark.slow
def test_tiny_sequence_folder_follows_the_contract(tmp_path):
    out = tmp_path / "seq"
    result = generate_sequence(out, TINY)
    n = result.frames
    scan = json.loads((out / "scan.json").read_text())
    assert scan["format"] == "semloc-scan/1" and scan["label_set"] == "sunrgbd37"
    assert scan["sequence"] == {"format": "semloc-sequence/1", "frames": n}
    assert scan["up"] == [0.0, 0.0, 1.0] and scan["intrinsics"]["width"] == 640
    for sub in ("rgb", "depth", "labels", "instances"):
        assert sorted(p.name for p in (out / sub).iterdir()) == [f"{k:06d}.png" for k in range(n)]
    odo, gt = _tum(out / "poses.txt"), _tum(out / "groundtruth.txt")
    stamps = np.loadtxt(out / "timestamps.txt")
    assert len(odo) == len(gt) == len(stamps) == n
    assert np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(odo[:, 0], stamps, atol=1e-6)
    np.testing.assert_allclose(gt[:, 0], stamps, atol=1e-6)
    sim = json.loads((out / "sim.json").read_text())
    assert sim["format"] == "semloc-sim-sequence/1"
    assert len(sim["frame_room"]) == n
    assert sim["odometry"]["ate"] > 0
    ids = [r["id"] for r in sim["rooms"]]
    # a room frame sees that room's objects (instance ids 1000 (index + 1) + uid)
    depth_seen = 0
    for f, room in enumerate(sim["frame_room"]):
        inst = np.asarray(Image.open(out / "instances" / f"{f:06d}.png"))
        depth = np.asarray(Image.open(out / "depth" / f"{f:06d}.png"))
        assert inst.dtype == np.uint16 and depth.dtype == np.uint16
        depth_seen += int((depth > 0).any())
        objs = np.unique(inst[inst > 0]) // 1000
        if room is not None:
            assert set(objs.tolist()) <= {ids.index(room) + 1}
        elif len(objs):  # corridor frames see doors (ids < 1000) only, or a room's
            assert set(objs.tolist()) <= {0} | set(range(1, len(ids) + 1))
    assert depth_seen >= n // 2


@pytest.mark.slow
def test_same_seed_same_bytes_with_workers(tmp_path):
    code = main(["sim", str(tmp_path / "b"), "--trajectory", "--rooms", "2", "--twin-pairs", "0",
                 "--revisits", "1", "--seed", "8", "--fps", "0.4", "--workers", "2"])  # fmt: skip
    assert code == 0  # the CLI in 2 processes, the library in this one
    full = SequenceConfig(rooms=2, twins=0, revisits=1, seed=8, fps=0.4)
    generate_sequence(tmp_path / "c", full)
    files = sorted(
        p.relative_to(tmp_path / "c") for p in (tmp_path / "c").rglob("*") if p.is_file()
    )
    assert files == sorted(
        p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file()
    )
    for rel in files:
        if rel.name == "scan.json":  # names its own folder
            continue
        assert (tmp_path / "b" / rel).read_bytes() == (tmp_path / "c" / rel).read_bytes(), rel
    assert math.isfinite(json.loads((tmp_path / "b" / "sim.json").read_text())["odometry"]["ate"])
