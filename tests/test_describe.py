"""describe: a labelled cloud -> objects -> BoSW / BoSWP / graph, and describe_scan."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.describe import DescribeConfig, describe_cloud, describe_scan
from semloc.errors import FormatError, LabelSetError
from semloc.io.place import read_place
from semloc.io.ply import write_ply
from semloc.labels import SUNRGBD37, WORDS
from semloc.objects import ObjectConfig

ID = {name: k for k, name in enumerate(SUNRGBD37, start=1)}  # sunrgbd37 ids
W = {name: WORDS.index(name) for name in ("table", "chair", "lamp")}


def _box(center, counts, spacing):
    """Grid points filling a box with ``counts`` points per axis."""
    axes = [(np.arange(n) - (n - 1) / 2) * spacing for n in counts]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(center, np.float64)


def scene(spacing=0.02):
    """A table holding a chair's centre, a far lamp, a tiny lamp blob, a wall and a floor.

    Sizes are in grid steps; every box has three distinct side lengths.
    """
    s = spacing
    parts = {
        "table": _box([0, 0, 0.4], (31, 21, 3), s),  # 0.6 x 0.4 x 0.04 at s = 0.02: r = 0.3
        "chair": _box([0.1, 0.05, 0.6], (11, 9, 5), s),  # r = 0.1, 0.213 from the table
        "lamp": _box([3, 0, 1], (5, 7, 15), s),  # r = 0.14
        "lamp_noise": _box([3, 3, 0], (2, 2, 2), s),  # 8 points, below min_points
        "wall": _box([-2, 0, 0.5], (1, 30, 20), s),
        "floor": _box([0, 0, -0.5], (40, 40, 1), s),
    }
    label = {
        "table": ID["table"],
        "chair": ID["chair"],
        "lamp": ID["lamp"],
        "lamp_noise": ID["lamp"],
        "wall": ID["wall"],
        "floor": ID["floor"],
    }
    points = np.vstack(list(parts.values()))
    labels = np.concatenate([np.full(len(p), label[k], np.int32) for k, p in parts.items()])
    return points, labels, {k: len(p) for k, p in parts.items()}


def test_describe_cloud_hand_scene():
    points, labels, n = scene()
    place, point_object = describe_cloud(points, labels, scan="s1", place="room", condition="c")
    assert (place.scan, place.place, place.condition) == ("s1", "room", "c")
    # spacing 0.02 -> distance 2.5 * 0.02 = 0.05, min_points 0.01 / 0.02^2 = 25
    assert place.params["cluster_distance"] == pytest.approx(0.05)
    assert place.params["min_points"] == 25
    assert place.params["point_spacing"] == pytest.approx(0.02)
    assert place.params["points"] == len(points)
    objs = place.objects
    np.testing.assert_array_equal(objs.words, [W["chair"], W["table"], W["lamp"]])
    np.testing.assert_array_equal(objs.counts, [n["chair"], n["table"], n["lamp"]])
    np.testing.assert_allclose(objs.centers, [[0.1, 0.05, 0.6], [0, 0, 0.4], [3, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(objs.radii, [0.1, 0.3, 0.14], atol=1e-9)
    expected_bosw = np.zeros(34, np.int64)
    for k in ("table", "chair", "lamp"):
        expected_bosw[W[k]] = n[k]  # wall, floor and the noise blob count for nothing
    np.testing.assert_array_equal(place.bosw, expected_bosw)
    expected_boswp = np.zeros((34, 34), np.int64)
    expected_boswp[W["table"], W["chair"]] = 1
    np.testing.assert_array_equal(place.boswp, expected_boswp)
    np.testing.assert_allclose(place.edges, [[0, 1, np.sqrt(0.01 + 0.0025 + 0.04)]])
    assert (point_object >= 0).sum() == n["table"] + n["chair"] + n["lamp"]
    assert (point_object[-(n["wall"] + n["floor"] + n["lamp_noise"]) :] == -1).all()


def test_bosw_points_all_counts_every_labelled_point():
    points, labels, n = scene()
    place, _ = describe_cloud(points, labels, config=DescribeConfig(bosw_points="all"))
    assert place.bosw[W["lamp"]] == n["lamp"] + n["lamp_noise"]
    assert place.bosw[W["table"]] == n["table"]
    assert place.bosw.sum() == n["table"] + n["chair"] + n["lamp"] + n["lamp_noise"]
    assert place.params["bosw_points"] == "all"


def test_describe_cloud_nyu40_ignores_other_classes():
    points, labels, _ = scene()
    extra = _box([0, 3, 0.5], (10, 8, 6), 0.02)
    all_points = np.vstack([points, extra])
    all_labels = np.concatenate([labels, np.full(len(extra), 39, np.int32)])  # otherfurniture
    a, _ = describe_cloud(all_points, all_labels, "nyu40")
    b, _ = describe_cloud(points, labels, "sunrgbd37")
    np.testing.assert_array_equal(a.bosw, b.bosw)
    np.testing.assert_array_equal(a.boswp, b.boswp)
    np.testing.assert_array_equal(a.objects.words, b.objects.words)
    assert a.params["label_set"] == "nyu40"
    with pytest.raises(LabelSetError):
        describe_cloud(all_points, all_labels, "sunrgbd37")  # 39 > 37


def test_explicit_object_config():
    points, labels, n = scene()
    cfg = DescribeConfig(objects=ObjectConfig(distance=0.05, min_points=5, method="kdtree"))
    place, _ = describe_cloud(points, labels, config=cfg)
    assert place.params["min_points"] == 5
    assert len(place.objects) == 4  # the 8-point lamp blob is an object now
    assert place.bosw[W["lamp"]] == n["lamp"] + n["lamp_noise"]


@settings(max_examples=15, deadline=None)
@given(
    angle=st.floats(-np.pi, np.pi),
    shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 5)),
)
def test_descriptors_invariant_under_z_rotation_and_translation(angle, shift):
    points, labels, _ = scene(spacing=0.04)
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = points @ r.T + np.asarray(shift)
    a, pa = describe_cloud(points, labels)
    b, pb = describe_cloud(moved, labels)
    assert a.params["cluster_distance"] == b.params["cluster_distance"]
    assert a.params["min_points"] == b.params["min_points"]
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.bosw, b.bosw)
    np.testing.assert_array_equal(a.boswp, b.boswp)
    assert a.boswp.sum() == 1
    np.testing.assert_array_equal(a.objects.words, b.objects.words)
    np.testing.assert_allclose(b.objects.radii, a.objects.radii, atol=1e-8)
    np.testing.assert_allclose(b.objects.centers, a.objects.centers @ r.T + shift, atol=1e-8)
    np.testing.assert_allclose(b.edges, a.edges, atol=1e-8)


# ---------------------------------------------------------------- describe_scan


def _scan(folder, labels_dtype=np.int32, label_set="sunrgbd37", labels=None, props=True):
    folder.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": "semloc-scan/1",
        "name": "office-2-dim",
        "place": "office-2",
        "condition": "dim",
        "label_set": label_set,
    }
    (folder / "scan.json").write_text(json.dumps(doc))
    points, lab, _ = scene(spacing=0.04)
    if labels is not None:
        lab = labels(lab)
    properties = {"label": lab.astype(labels_dtype)} if props else {}
    write_ply(folder / "cloud.ply", points, properties=properties)
    return folder, points, lab


@pytest.mark.parametrize("dtype", [np.uint8, np.int32])
def test_describe_scan_writes_place_json(tmp_path, dtype):
    folder, points, labels = _scan(tmp_path / "scan", dtype)
    place = describe_scan(folder)
    assert (place.scan, place.place, place.condition) == ("office-2-dim", "office-2", "dim")
    back = read_place(folder / "place.json")
    np.testing.assert_array_equal(back.bosw, place.bosw)
    np.testing.assert_array_equal(back.boswp, place.boswp)
    np.testing.assert_array_equal(back.objects.words, place.objects.words)
    np.testing.assert_allclose(back.objects.centers, place.objects.centers, atol=1e-5)
    assert back.place_id == "office-2"
    direct, _ = describe_cloud(points.astype(np.float32).astype(np.float64), labels)
    np.testing.assert_array_equal(place.bosw, direct.bosw)
    assert place.bosw.sum() > 0


def test_describe_scan_write_false(tmp_path):
    folder, _, _ = _scan(tmp_path / "scan")
    describe_scan(folder, write=False)
    assert not (folder / "place.json").exists()


def test_describe_scan_prefers_fused_ply_in_sunrgbd37(tmp_path):
    # cloud.ply is in scannet20 ids; fused.ply (always sunrgbd37) wins when present
    # (in cloud.ply the lamps become scannet20's 20, otherfurniture: no word)
    folder, _, _ = _scan(
        tmp_path / "scan", label_set="scannet20", labels=lambda lab: np.minimum(lab, 20)
    )
    sun_points, sun_labels, _ = scene(spacing=0.04)
    write_ply(folder / "fused.ply", sun_points, properties={"label": sun_labels})
    place = describe_scan(folder)
    direct, _ = describe_cloud(sun_points.astype(np.float32).astype(np.float64), sun_labels)
    np.testing.assert_array_equal(place.bosw, direct.bosw)
    assert place.bosw[W["lamp"]] > 0
    assert place.params["label_set"] == "sunrgbd37"


def test_describe_scan_missing_label_names_cloud(tmp_path):
    folder, _, _ = _scan(tmp_path / "scan", props=False)
    with pytest.raises(FormatError, match="label") as err:
        describe_scan(folder)
    assert str(folder / "cloud.ply") in str(err.value)
    assert not (folder / "place.json").exists()


def test_describe_scan_labels_out_of_range(tmp_path):
    folder, _, _ = _scan(tmp_path / "scan", labels=lambda lab: np.where(lab == ID["lamp"], 50, lab))
    with pytest.raises(FormatError, match="50") as err:
        describe_scan(folder)
    assert str(folder / "cloud.ply") in str(err.value)
    assert not (folder / "place.json").exists()


def test_describe_scan_float_labels(tmp_path):
    folder, _, _ = _scan(tmp_path / "scan", labels_dtype=np.float32)
    with pytest.raises(FormatError, match="integer") as err:
        describe_scan(folder)
    assert str(folder / "cloud.ply") in str(err.value)


def test_describe_scan_without_cloud(tmp_path):
    folder, _, _ = _scan(tmp_path / "scan")
    (folder / "cloud.ply").unlink()
    with pytest.raises(FormatError, match="missing") as err:
        describe_scan(folder)
    assert "cloud.ply" in str(err.value)
    with pytest.raises(FormatError, match=r"scan\.json"):
        describe_scan(tmp_path)
