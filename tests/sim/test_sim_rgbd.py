"""Rendered scan folders: layout, metadata, conditions cycling, determinism, the cloud."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from PIL import Image

from semloc.io.ply import read_ply
from semloc.io.poses import read_tum
from semloc.io.scan import check_scan, read_scan_info
from semloc.sim import SimConfig
from semloc.sim.rgbd import generate_rgbd_dataset, plan_rgbd, write_rgbd_scan

CONFIG = SimConfig(rooms=3, scans=2, seed=4, twins=1.0, once=0.0, render=True, frames=3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Six scans rendered (three frames each): the tests that read it are marked slow."""
    out = tmp_path_factory.mktemp("rgbd")
    return out, generate_rgbd_dataset(out, CONFIG)


@pytest.mark.slow
def test_folders_hold_frames_poses_cloud_and_metadata(dataset):
    out, folders = dataset
    assert [f.name for f in folders] == [s.name for s in plan_rgbd(CONFIG)]
    for folder in folders:
        assert check_scan(folder) == []
        for sub in ("rgb", "depth", "labels", "instances"):
            assert len(list((folder / sub).glob("*.png"))) == 3
        rgb = np.asarray(Image.open(folder / "rgb" / "000000.png"))
        depth = np.asarray(Image.open(folder / "depth" / "000000.png"))
        labels = np.asarray(Image.open(folder / "labels" / "000000.png"))
        inst = np.asarray(Image.open(folder / "instances" / "000000.png"))
        assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
        assert depth.shape == (480, 640) and depth.dtype == np.uint16
        assert labels.dtype == np.uint8 and labels.max() <= 37
        assert inst.dtype == np.uint16
        valid = depth > 0
        assert 0.3 < valid.mean() < 1.0  # holes, but mostly readings
        assert depth[valid].max() <= 5000
        info = read_scan_info(folder)
        assert info.intrinsics == {"width": 640, "height": 480, "fx": 570.3, "fy": 570.3,
                                   "cx": 319.5, "cy": 239.5}  # fmt: skip
        assert info.depth_scale == 1000.0 and info.label_set == "sunrgbd37"
        sim = info.extra["sim"]
        assert info.condition == sim["lighting"] in CONFIG.conditions
        assert sim["viewpoint"] in CONFIG.viewpoints
        assert isinstance(sim["twin"], bool)
        assert np.asarray(sim["pose"]).shape == (4, 4)
        assert len(read_tum(folder / "poses.txt")) == 3
        truth = json.loads((folder / "sim_truth.json").read_text())
        assert truth["scan"] == info.name
    manifest = json.loads((out / "sim.json").read_text())
    assert manifest["render"] is True and manifest["config"]["frames"] == 3


@pytest.mark.slow
def test_twins_are_flagged_on_both_sides(dataset):
    _, folders = dataset
    flags = {}
    for folder in folders:
        info = read_scan_info(folder)
        flags[info.place] = info.extra["sim"]["twin"]
    # rooms 1 and 2 form the twin pair with twins=1.0 over 3 rooms; room 3 has none
    assert sorted(flags.values()) == [False, True, True]


def test_rescans_cycle_through_conditions_and_viewpoints():
    config = SimConfig(rooms=2, scans=4, seed=1, render=True, frames=2, once=0.0,
                       conditions=("dim", "warm"), viewpoints=("side", "door", "loop"))  # fmt: skip
    by_room: dict[int, list] = {}
    for scan in plan_rgbd(config):
        by_room.setdefault(scan.room_index, []).append((scan.lighting, scan.viewpoint))
    for seq in by_room.values():
        lights = [x[0] for x in seq]
        assert set(lights) == {"dim", "warm"}
        assert all(a != b for a, b in itertools.pairwise(lights))  # alternate
        views = [x[1] for x in seq]
        assert len(set(views[:3])) == 3


@pytest.mark.slow
def test_cloud_is_labelled_from_the_ground_truth(dataset):
    _, folders = dataset
    for folder in folders[:2]:
        cloud = read_ply(folder / "cloud.ply", require=("label", "instance"))
        assert len(cloud) > 10_000
        lab, inst = cloud.properties["label"], cloud.properties["instance"]
        assert lab.min() >= 1 and lab.max() <= 37
        truth = json.loads((folder / "sim_truth.json").read_text())
        cls = {o["instance"]: o["class"] for o in truth["objects"]}
        from semloc.labels import SUNRGBD37

        for uid in np.unique(inst[inst > 0])[:10]:
            assert set(np.unique(lab[inst == uid])) == {SUNRGBD37.index(cls[int(uid)]) + 1}
        # points of an object lie near its box (scan frame = pose @ room frame)
        obj = max(truth["objects"], key=lambda o: o["points"])
        pts = cloud.points[inst == obj["instance"]]
        assert np.linalg.norm(pts.mean(axis=0) - obj["center"]) < max(obj["size"])
        # voxel-downsampled: points are at least about a voxel apart on average
        assert len(np.unique(np.floor(cloud.points / 0.02), axis=0)) == len(cloud)


def test_same_seed_same_bytes(tmp_path):
    config = SimConfig(rooms=1, scans=1, seed=8, render=True, frames=2)
    scan = next(plan_rgbd(config))
    a = write_rgbd_scan(scan, config, tmp_path / "a")
    b = write_rgbd_scan(next(plan_rgbd(config)), config, tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 12  # 4 x 2 frames, poses, cloud, truth, scan.json
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_rerendering_a_folder_replaces_its_frames(tmp_path):
    config = SimConfig(rooms=1, scans=1, seed=8, render=True, frames=3)
    write_rgbd_scan(next(plan_rgbd(config)), config, tmp_path / "s")
    (tmp_path / "s" / "semantics").mkdir()
    (tmp_path / "s" / "place.json").write_text("{}")
    fewer = SimConfig(rooms=1, scans=1, seed=8, render=True, frames=2)
    write_rgbd_scan(next(plan_rgbd(fewer)), fewer, tmp_path / "s")
    assert len(list((tmp_path / "s" / "rgb").iterdir())) == 2
    assert not (tmp_path / "s" / "semantics").exists()
    assert not (tmp_path / "s" / "place.json").exists()
    assert check_scan(tmp_path / "s") == []


@pytest.mark.slow
def test_workers_write_the_same_bytes(tmp_path):
    config = SimConfig(rooms=2, scans=1, seed=3, render=True, frames=2, once=0.0)
    one = generate_rgbd_dataset(tmp_path / "one", config)
    two = generate_rgbd_dataset(tmp_path / "two", config, workers=2)
    for a, b in zip(one, two):
        for name in ("cloud.ply", "scan.json", "rgb/000001.png", "depth/000001.png"):
            assert (a / name).read_bytes() == (b / name).read_bytes()


def test_point_sampled_config_manifest_has_no_render_fields():
    assert "frames" not in SimConfig().to_json()
    assert SimConfig(render=True).to_json()["conditions"] == [
        "daylight", "dim", "warm", "directional"
    ]  # fmt: skip


@pytest.mark.slow
def test_cloud_lies_on_the_room_in_the_scan_frame(dataset):
    _, folders = dataset
    for folder in folders[:2]:
        info = read_scan_info(folder)
        pose = np.asarray(info.extra["sim"]["pose"])
        size = np.asarray(info.extra["sim"]["room_size"])
        cloud = read_ply(folder / "cloud.ply")
        inst = cloud.properties["instance"]
        room_pts = (cloud.points[inst == 0] - pose[:3, 3]) @ pose[:3, :3]  # scan -> room
        dist = np.minimum(np.abs(room_pts), np.abs(room_pts - size)).min(axis=1)
        # sensor noise (1.2 mm + 1.9 mm/m^2 (z - 0.4)^2: 14 mm at 3 m) averaged in 2 cm
        # voxels; a wrong pose or intrinsics would put walls decimetres off
        assert np.median(dist) < 0.015 and np.percentile(dist, 90) < 0.05


def test_check_reports_a_missing_label_image(tmp_path):
    config = SimConfig(rooms=1, scans=1, seed=8, render=True, frames=2)
    folder = write_rgbd_scan(next(plan_rgbd(config)), config, tmp_path / "s")
    (folder / "labels" / "000001.png").unlink()
    problems = check_scan(folder)
    assert len(problems) == 1 and "1 files for 2 poses" in problems[0].message
    assert problems[0].path == folder / "labels"
