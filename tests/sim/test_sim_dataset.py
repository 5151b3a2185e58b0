"""Datasets: the plan, determinism from the seed, rescans, twins, new places, the folders."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.io.ply import read_ply
from semloc.io.scan import check_scan, find_scans, read_scan_info
from semloc.sim import SimConfig, generate_dataset, plan_dataset, simulate
from semloc.sim.dataset import room_of

ARRAYS = ("points", "colors", "labels", "instance", "gt_labels", "pose")


def _same(a, b) -> bool:
    return a.name == b.name and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ARRAYS)


def test_default_plan():
    plans = plan_dataset(SimConfig())
    assert len(plans) == 12
    assert sum(len(p.scans) for p in plans) == 10 * 3 + 2
    assert [p.index + 1 for p in plans if p.once] == [5, 12]
    twins = [(p.twin_of, p.place) for p in plans if p.twin_of]
    assert len(twins) == 1 and twins[0][0] == plans[8].place and twins[0][1] == plans[9].place
    assert plans[8].kind == plans[9].kind
    assert set(p.kind for p in plans) == set(SimConfig().kinds)
    assert plans[0].scans == (f"{plans[0].place}-a", f"{plans[0].place}-b", f"{plans[0].place}-c")
    assert plans[0].place == f"{plans[0].kind}-01"


def test_plan_is_stable_when_rooms_are_added():
    short = plan_dataset(SimConfig(rooms=5))
    long = plan_dataset(SimConfig(rooms=20))
    assert long[:5] == short


@pytest.mark.parametrize("share", [0.0, 0.3, 0.5, 1.0])
def test_shares_of_twins_and_once(share):
    plans = plan_dataset(SimConfig(rooms=40, twins=share, once=share))
    n_once = sum(p.once for p in plans)
    in_pair = sum(2 for p in plans if p.twin_of)
    assert n_once == pytest.approx(40 * share, abs=1)
    assert in_pair == pytest.approx(40 * share, abs=2)
    for p in plans:
        assert len(p.scans) == (1 if p.once else 3)
        if p.twin_of:
            prev = plans[p.index - 1]
            assert prev.place == p.twin_of and prev.twin_of is None


def test_same_seed_same_scans_other_seed_other_scans(small_config, small_scans):
    again = list(simulate(small_config))
    assert len(again) == len(small_scans)
    assert all(_same(a, b) for a, b in zip(small_scans, again, strict=True))
    other = list(simulate(replace(small_config, seed=8)))
    assert not any(
        np.array_equal(a.points, b.points) for a, b in zip(small_scans, other, strict=False)
    )


def test_adding_rooms_or_scans_leaves_the_others(small_config, small_scans):
    fewer = list(simulate(replace(small_config, rooms=2)))
    assert all(_same(a, b) for a, b in zip(fewer, small_scans, strict=False))
    more = {s.name: s for s in simulate(replace(small_config, rooms=2, scans=3))}
    for s in small_scans[:4]:
        assert _same(s, more[s.name])
    assert "office-01-c" in more


def test_new_places_have_exactly_one_scan(small_scans):
    per_place = Counter(s.place for s in small_scans)
    for s in small_scans:
        assert per_place[s.place] == (1 if s.new_place else 2)
    assert any(s.new_place for s in small_scans)


def test_rescans_differ_but_share_most_objects(small_scans):
    by_place: dict[str, list] = {}
    for s in small_scans:
        by_place.setdefault(s.place, []).append(s)
    pairs = [v for v in by_place.values() if len(v) == 2]
    assert pairs
    for a, b in pairs:
        assert not np.allclose(a.pose, b.pose)
        assert a.coverage != b.coverage
        ua, ub = set(a.room.uids), set(b.room.uids)
        assert len(ua & ub) >= 0.85 * max(len(ua), len(ub))
        # the objects seen by both scans (with a fair number of points) mostly coincide
        seen_a = {u for u, n in Counter(a.instance.tolist()).items() if u and n >= 20}
        seen_b = {u for u, n in Counter(b.instance.tolist()).items() if u and n >= 20}
        assert len(seen_a & seen_b) >= 0.4 * len(seen_a | seen_b)


def test_twins_hold_the_same_furniture(small_config, small_scans):
    first = {s.place: s for s in small_scans if s.scan_index == 0}
    twins = [s for s in first.values() if s.twin_of]
    assert twins
    for t in twins:
        orig = first[t.twin_of]
        assert t.kind == orig.kind
        key = lambda r: Counter((o.label, tuple(o.size)) for o in r.objects)  # noqa: E731
        assert key(t.room) == key(orig.room)
        assert not np.allclose(t.room.centers, orig.room.centers)


def test_room_of_twin_without_previous(small_config):
    plans = plan_dataset(small_config)
    twin = next(p for p in plans if p.twin_of)
    prev = room_of(small_config, plans[twin.index - 1])
    a = room_of(small_config, twin, prev)
    b = room_of(small_config, twin)
    assert [o.center.tolist() for o in a.objects] == [o.center.tolist() for o in b.objects]


def test_pose_maps_the_room_frame(small_scans):
    s = small_scans[0]
    rot = s.pose[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rot[2], [0, 0, 1], atol=1e-12)
    floor = s.gt_labels == 2
    z = s.points[floor, 2]
    assert z.mean() == pytest.approx(s.pose[2, 3], abs=0.01)
    room_pts = (s.points.astype(np.float64) - s.pose[:3, 3]) @ rot  # back to the room frame
    assert (room_pts >= -0.06).all() and (room_pts <= s.room.size + 0.06).all()


def test_conditions_and_metadata(small_config, small_scans):
    for s in small_scans:
        assert s.condition == ("full" if s.coverage >= small_config.full_coverage else "partial")
        meta = s.metadata()
        json.dumps(meta)
        assert meta["kind"] == s.kind and meta["twin_of"] == s.twin_of
        assert np.allclose(meta["pose"], s.pose, atol=1e-8)
        for m in meta["mislabelled"]:
            sel = s.instance == m["instance"]
            assert m["class"] != m["label"]
            truth = s.gt_labels[sel]
            assert (truth == s.room.object(m["instance"]).label).all()
        assert s.labels.max() <= 37 and s.labels.dtype == np.uint8


def test_mislabelled_objects_share_one_wrong_label(small_config):
    cfg = replace(small_config, rooms=1, label_noise=0.0, unknown_rate=0.0, mislabel_range=(2, 3))
    for s in simulate(cfg):
        assert 2 <= len(s.params.mislabels) <= 3
        for uid, wrong in s.params.mislabels.items():
            sel = s.instance == uid
            assert (s.labels[sel] == wrong).all()
        ok = ~np.isin(s.instance, list(s.params.mislabels))
        assert np.array_equal(s.labels[ok], s.gt_labels[ok])


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_generate_writes_checkable_byte_identical_folders(tmp_path, small_config):
    cfg = replace(small_config, rooms=2)
    calls = []
    paths = generate_dataset(tmp_path / "a", cfg, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(k + 1, 4) for k in range(4)]
    assert [p.name for p in paths] == ["office-01-a", "office-01-b", "office-02-a", "office-02-b"]
    assert find_scans(tmp_path / "a") == paths
    for p in paths:
        assert check_scan(p) == []
        info = read_scan_info(p)
        assert info.name == p.name and info.place == p.name[:-2]
        assert info.condition in ("full", "partial") and info.label_set == "sunrgbd37"
        assert info.extra["sim"]["kind"] == "office"
        cloud = read_ply(p / "cloud.ply", require=("label", "instance"))
        assert cloud.properties["label"].dtype == np.uint8
        assert cloud.colors is not None and cloud.colors.dtype == np.uint8
        truth = json.loads((p / "sim_truth.json").read_text())
        counts = Counter(cloud.properties["instance"].tolist())
        for o in truth["objects"]:
            assert o["points"] == counts.get(o["instance"], 0)
    manifest = json.loads((tmp_path / "a" / "sim.json").read_text())
    assert manifest["twins"] == [["office-01", "office-02"]]
    generate_dataset(tmp_path / "b", cfg)
    assert _tree(tmp_path / "a") == _tree(tmp_path / "b")
    # rerunning into the same folder overwrites with the same bytes
    generate_dataset(tmp_path / "a", cfg)
    assert _tree(tmp_path / "a") == _tree(tmp_path / "b")


def test_generate_refuses_folders_holding_other_scans(tmp_path, small_config):
    cfg = replace(small_config, rooms=1, scans=1)
    generate_dataset(tmp_path, replace(cfg, seed=3, kinds=("bathroom",)))
    with pytest.raises(InputError, match="already holds scan folders"):
        generate_dataset(tmp_path, cfg)
    with pytest.raises(InputError, match="not a folder"):
        (tmp_path / "file").write_text("x")
        generate_dataset(tmp_path / "file", cfg)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rooms": 0}, "rooms must be an integer >= 1"),
        ({"scans": 0}, "scans must be an integer >= 1"),
        ({"twins": 1.5}, "twins must be a fraction"),
        ({"once": -0.1}, "once must be a fraction"),
        ({"density": 0.0}, "density must be a number >= 10"),
        ({"density": 1e-9}, "density must be a number >= 10"),
        ({"coverage_range": (0.9, 0.5)}, "coverage_range must be a range"),
        ({"kinds": ("garage",)}, "unknown room kind"),
    ],
)
def test_invalid_config(change, message):
    with pytest.raises(InputError, match=message):
        list(simulate(replace(SimConfig(), **change)))
