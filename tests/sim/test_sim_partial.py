"""Partial scans (``semloc sim --partial LO,HI``): a share of each room's floor area."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from semloc.cli.app import main
from semloc.errors import InputError
from semloc.io.ply import read_ply
from semloc.sim import SimConfig, simulate
from semloc.sim.partial import FloorCut, floor_cut, kept_share, shared_floor
from semloc.sim.scan import FLOOR


def test_kept_share_hand_computed():
    size = np.array([4.0, 2.0])
    assert kept_share(size, 0.0, 2.0) == pytest.approx(0.5)  # x <= 2 of a 4 m wide room
    assert kept_share(size, 0.0, 1.0) == pytest.approx(0.25)
    assert kept_share(size, math.pi / 2, 0.5) == pytest.approx(0.25)  # y <= 0.5 of 2 m
    assert kept_share(size, math.pi, -3.0) == pytest.approx(0.25)  # -x <= -3: x >= 3
    assert kept_share(size, 0.0, -1.0) == 0.0
    assert kept_share(size, 0.0, 9.0) == pytest.approx(1.0)
    # x + y <= 0.5 in the unit square: a right triangle of area 0.125
    unit = np.array([1.0, 1.0])
    assert kept_share(unit, math.pi / 4, 0.5 / math.sqrt(2)) == pytest.approx(0.125)


def test_shared_floor_hand_computed():
    size = np.array([4.0, 2.0])
    left = FloorCut(0.0, 2.0, 0.5)  # x <= 2: 4 m^2
    low = FloorCut(math.pi / 2, 1.0, 0.5)  # y <= 1: 4 m^2
    right = FloorCut(math.pi, -2.0, 0.5)  # -x <= -2: x >= 2
    quarter = FloorCut(0.0, 1.0, 0.25)  # x <= 1: 2 m^2
    assert shared_floor(size, left, left) == pytest.approx(1.0)
    assert shared_floor(size, left, low) == pytest.approx(0.5)  # 2 x 1 of 2 x 2
    assert shared_floor(size, left, right) == pytest.approx(0.0)  # two halves of one line
    assert shared_floor(size, left, quarter) == pytest.approx(0.5)  # not symmetric:
    assert shared_floor(size, quarter, left) == pytest.approx(1.0)  # all of a quarter
    # x + y <= 1 in the 4 x 2 room (0.5 m^2) seen by x <= 2: all of it
    diag = FloorCut(math.pi / 4, 1.0 / math.sqrt(2), 0.0625)
    assert shared_floor(size, diag, left) == pytest.approx(1.0)
    assert shared_floor(size, left, diag) == pytest.approx(0.5 / 4.0)
    assert shared_floor(size, FloorCut(0.0, -1.0, 0.0), left) == 0.0  # keeps nothing


@given(
    st.floats(1.0, 8.0),
    st.floats(1.0, 8.0),
    st.floats(0.0, 2 * math.pi),
    st.floats(0.05, 0.95),
    st.floats(0.0, 2 * math.pi),
    st.floats(0.05, 0.95),
)
@settings(max_examples=60, deadline=None)
def test_shared_floor_is_the_area_both_cuts_keep(w, ln, a1, s1, a2, s2):
    size = np.array([w, ln])
    c1, c2 = floor_cut(size, a1, s1), floor_cut(size, a2, s2)
    got = shared_floor(size, c1, c2)
    assert 0.0 <= got <= 1.0 + 1e-9
    # the area both keep, counted from either side, is the same
    assert got * c1.share == pytest.approx(shared_floor(size, c2, c1) * c2.share, abs=1e-9)
    # and agrees with a grid count of the cells both keep
    x, y = np.meshgrid((np.arange(400) + 0.5) * w / 400, (np.arange(400) + 0.5) * ln / 400)
    xy = np.stack([x, y], axis=-1)
    k1, k2 = c1.keep(xy), c2.keep(xy)
    assert got == pytest.approx((k1 & k2).sum() / k1.sum(), abs=0.02)


@given(
    w=st.floats(1.0, 10.0),
    ln=st.floats(1.0, 10.0),
    angle=st.floats(0.0, 2 * math.pi),
    share=st.floats(0.05, 0.95),
)
@settings(max_examples=40, deadline=None)
def test_floor_cut_keeps_the_share_it_was_asked_for(w, ln, angle, share):
    cut = floor_cut(np.array([w, ln, 2.5]), angle, share)
    assert cut.share == pytest.approx(share, abs=1e-6)
    # an independent check: the share of a fine grid of floor cells the cut keeps
    n = 200
    g = np.stack(np.meshgrid((np.arange(n) + 0.5) / n * w, (np.arange(n) + 0.5) / n * ln), -1)
    assert cut.keep(g.reshape(-1, 2)).mean() == pytest.approx(share, abs=0.02)


def test_config_rejects_a_bad_range():
    for bad in ((0.7, 0.2), (0.0, 0.5), (0.5, 1.5), (0.5,)):
        with pytest.raises(InputError, match="partial"):
            SimConfig(partial=bad).validate()
    assert "partial" not in SimConfig().to_json()
    assert SimConfig(partial=(0.4, 0.6)).to_json()["partial"] == [0.4, 0.6]


def _floor_share_of(points_scan: np.ndarray, gt: np.ndarray, instance, pose, room_size):
    """Room-frame floor points of a scan and the share of the floor their hull covers."""
    floor = (gt == FLOOR) & (instance == 0)
    p = points_scan[floor].astype(np.float64)
    inv = np.linalg.inv(np.asarray(pose))
    room = p @ inv[:3, :3].T + inv[:3, 3]
    hull = ConvexHull(room[:, :2])
    return room, hull.volume / (room_size[0] * room_size[1])


def test_point_sampled_scans_keep_a_floor_share_within_the_range():
    lo, hi = 0.4, 0.6
    cfg = SimConfig(rooms=3, scans=2, seed=11, density=300.0, partial=(lo, hi))
    scans = list(simulate(cfg))
    base = {s.name: s for s in simulate(SimConfig(rooms=3, scans=2, seed=11, density=300.0))}
    shares = []
    for s in scans:
        meta = s.metadata()
        share = meta["partial"]["share"]
        assert lo <= share <= hi
        assert s.condition == "partial"
        room, hull_share = _floor_share_of(s.points, s.gt_labels, s.instance, s.pose, s.room.size)
        # every kept floor point is on the kept side (within the point noise)
        a, off = meta["partial"]["angle"], meta["partial"]["offset"]
        key = room[:, 0] * math.cos(a) + room[:, 1] * math.sin(a)
        assert key.max() <= off + 0.05
        # and they cover about that share of the floor (furniture hides some of it)
        assert share - 0.12 <= hull_share <= share + 0.03
        shares.append(share)
        # everything else about the scan is the scan without --partial
        b = base[s.name]
        np.testing.assert_array_equal(s.pose, b.pose)
        assert s.params.mislabels == b.params.mislabels and s.params.noise == b.params.noise
    assert len(set(shares)) == len(shares)  # drawn per scan


def test_cli_partial_writes_the_share_into_scan_json(tmp_path, capsys):
    out = tmp_path / "part"
    assert main(["sim", str(out), "--rooms", "2", "--scans", "2", "--seed", "3",
                 "--density", "200", "--partial", "0.4,0.6"]) == 0  # fmt: skip
    capsys.readouterr()
    docs = [json.loads(p.read_text()) for p in sorted(out.glob("*/scan.json"))]
    assert len(docs) == 4
    for d in docs:
        assert 0.4 <= d["sim"]["partial"]["share"] <= 0.6
    assert json.loads((out / "sim.json").read_text())["config"]["partial"] == [0.4, 0.6]
    # evaluate's shared_floor facet: each revisit's share of the floor another scan of
    # its place saw too, from the cuts the scans record
    from semloc.evaluate.run import dataset_scans, scan_facets

    scans = dataset_scans(out)
    cuts = {s.name: FloorCut(**{k: d["sim"]["partial"][k] for k in ("angle", "offset", "share")})
            for s, d in zip(scans, docs, strict=True)}  # fmt: skip
    sizes = {s.name: d["sim"]["room_size"] for s, d in zip(scans, docs, strict=True)}
    for s, f in zip(scans, scan_facets(scans), strict=True):
        place = s.name.rsplit("-", 1)[0]
        (other,) = [n for n in cuts if n != s.name and n.startswith(place)]
        share = shared_floor(sizes[s.name], cuts[s.name], cuts[other])
        want = "0.5-1.0" if share >= 0.5 else "0.3-0.5" if share >= 0.3 else "0.0-0.3"
        assert f["shared_floor"] == want
    # full scans record no cut: no such facet
    full = tmp_path / "full"
    assert main(["sim", str(full), "--rooms", "2", "--scans", "2", "--seed", "3",
                 "--density", "200"]) == 0  # fmt: skip
    capsys.readouterr()
    assert all("shared_floor" not in f for f in scan_facets(dataset_scans(full)))
    for bad in ("0.6,0.4", "0.4", "a,b", "0,0.5"):
        assert main(["sim", str(tmp_path / "x"), "--partial", bad]) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--partial" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_rendered_partial_scans_read_depth_only_on_the_kept_side(tmp_path):
    from semloc.sim.rgbd import generate_rgbd_dataset

    lo, hi = 0.4, 0.6
    cfg = SimConfig(rooms=1, scans=2, seed=2, render=True, frames=4, kinds=("bedroom",),
                    partial=(lo, hi))  # fmt: skip
    for folder in generate_rgbd_dataset(tmp_path, cfg):
        meta = json.loads((folder / "scan.json").read_text())["sim"]
        part = meta["partial"]
        assert lo <= part["share"] <= hi
        cloud = read_ply(folder / "cloud.ply")
        pts = cloud.points
        inv = np.linalg.inv(np.asarray(meta["pose"]))
        room = pts @ inv[:3, :3].T + inv[:3, 3]
        key = room[:, 0] * math.cos(part["angle"]) + room[:, 1] * math.sin(part["angle"])
        assert len(pts) > 1000
        assert key.max() <= part["offset"] + 0.05  # depth noise and 2 cm voxels
        size = np.asarray(meta["room_size"])
        props = cloud.properties
        floor = (props["gt_label"] == FLOOR) & (props["instance"] == 0)
        if floor.sum() > 3:
            hull = ConvexHull(room[floor, :2])
            assert hull.volume / (size[0] * size[1]) <= hi + 0.03
