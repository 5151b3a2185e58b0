"""Scan folders: scan.json, check_scan (every problem at once), find_scans."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semloc.errors import FormatError
from semloc.io.ply import write_ply
from semloc.io.scan import ScanInfo, check_scan, find_scans, read_scan_info, write_scan_info

POSE = "{t} 0 0 0 0 0 0 1\n"


def _write_frames(folder, n_rgb: int, n_poses: int, bad_line: int | None = None):
    (folder / "rgb").mkdir(exist_ok=True)
    for k in range(n_rgb):
        (folder / "rgb" / f"{k:04d}.png").write_bytes(b"")
    lines = [POSE.format(t=k) for k in range(n_poses)]
    if bad_line is not None:
        lines[bad_line] = "1.0 2.0 oops\n"
    (folder / "poses.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(lines))


def _write_labelled_cloud(folder, labels):
    labels = np.asarray(labels, np.int32)
    write_ply(folder / "cloud.ply", np.zeros((len(labels), 3)), properties={"label": labels})


def test_read_scan_info(write_scan_json, good_scan_doc):
    good_scan_doc["operator"] = "ann"
    folder = write_scan_json(good_scan_doc)
    info = read_scan_info(folder)
    assert info.path == folder
    assert info.name == "office-2-dim"
    assert info.place == "office-2" and info.condition == "dim"
    assert info.label_set == "sunrgbd37"
    assert info.intrinsics == good_scan_doc["intrinsics"]
    assert info.depth_scale == 1000.0
    assert info.extra == {"operator": "ann"}
    assert info.cloud_path == folder / "cloud.ply"
    assert info.place_path == folder / "place.json"


def test_read_scan_info_defaults(write_scan_json):
    info = read_scan_info(write_scan_json({"format": "semloc-scan/1", "name": "x"}))
    assert info.place is None and info.condition is None and info.intrinsics is None
    assert info.label_set == "sunrgbd37" and info.depth_scale == 1000.0


def test_write_then_read_scan_info(tmp_path, good_scan_doc):
    info = ScanInfo(
        tmp_path / "s", "n", place="p", label_set="nyu40", depth_scale=5000.0, extra={"k": 1}
    )
    write_scan_info(info)
    back = read_scan_info(tmp_path / "s")
    assert back == info
    assert json.loads((tmp_path / "s" / "scan.json").read_text())["format"] == "semloc-scan/1"


@pytest.mark.parametrize(
    "change,match",
    [
        ({"format": "semloc-scan/2"}, "format"),
        ({"name": ""}, "name"),
        ({"label_set": "coco"}, "coco"),
        ({"intrinsics": {"width": 640}}, "intrinsics.height"),
        ({"depth_intrinsics": [1, 2]}, "'depth_intrinsics' must be an object"),
        (
            {"depth_intrinsics": {"width": 224, "height": 172, "fx": 0, "fy": 1, "cx": 1, "cy": 1}},
            "depth_intrinsics.fx",
        ),
        ({"depth_scale": 0}, "depth_scale"),
        ({"place": 3}, "place"),
    ],
)
def test_read_scan_info_rejects(write_scan_json, good_scan_doc, change, match):
    good_scan_doc.update(change)
    folder = write_scan_json(good_scan_doc)
    with pytest.raises(FormatError, match=match) as err:
        read_scan_info(folder)
    assert str(folder / "scan.json") in str(err.value)


def test_read_scan_info_missing_and_invalid_json(tmp_path):
    with pytest.raises(FormatError, match="not a scan folder"):
        read_scan_info(tmp_path)
    (tmp_path / "scan.json").write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_scan_info(tmp_path)
    with pytest.raises(FormatError, match="not a folder"):
        read_scan_info(tmp_path / "nope")


def test_check_scan_valid_folder(write_scan_json, good_scan_doc):
    folder = write_scan_json(good_scan_doc)
    _write_labelled_cloud(folder, [0, 1, 5, 37])
    _write_frames(folder, 3, 3)
    assert check_scan(folder) == []


def test_check_scan_reports_every_problem(write_scan_json, good_scan_doc):
    good_scan_doc.update(
        format="semloc-scan/9",
        label_set="klingon",
        intrinsics={"width": 640, "height": -480, "fx": "big", "fy": 570.3, "cx": 1, "cy": 1},
    )
    del good_scan_doc["name"]
    folder = write_scan_json(good_scan_doc)
    _write_labelled_cloud(folder, [0, 3, 99])  # 99 > 37
    _write_frames(folder, n_rgb=2, n_poses=4, bad_line=1)  # line 3 of poses.txt is bad
    problems = check_scan(folder)
    text = [str(p) for p in problems]
    by_file: dict[str, list[str]] = {}
    for p in problems:
        by_file.setdefault(p.path.name, []).append(p.message)

    meta = by_file["scan.json"]
    assert any("format" in m and "semloc-scan/9" in m for m in meta)
    assert any("'name'" in m for m in meta)
    assert any("klingon" in m and "sunrgbd37" in m for m in meta)
    assert any("intrinsics.height" in m for m in meta)
    assert any("intrinsics.fx" in m for m in meta)
    assert len(meta) == 5
    assert any("99" in m and "0..37" in m for m in by_file["cloud.ply"])
    assert any("line 3" in m for m in by_file["poses.txt"])
    assert any("2 files for 4 poses" in m for m in by_file["rgb"])
    assert len(problems) == 8, text
    assert all(str(folder) in t for t in text)


def test_check_scan_labels_use_declared_label_set(write_scan_json, good_scan_doc):
    good_scan_doc["label_set"] = "scannet20"
    folder = write_scan_json(good_scan_doc)
    _write_labelled_cloud(folder, [0, 20, 21])
    (problem,) = check_scan(folder)
    assert problem.path == folder / "cloud.ply"
    assert "0..20" in problem.message and "scannet20" in problem.message
    _write_labelled_cloud(folder, [0, 20])
    assert check_scan(folder) == []


def test_check_scan_frame_and_cloud_problems(write_scan_json, good_scan_doc, tmp_path):
    folder = write_scan_json(good_scan_doc)
    problems = check_scan(folder)
    assert [p.path.name for p in problems] == ["cloud.ply"]  # no cloud, no frames
    # frames without poses.txt
    (folder / "rgb").mkdir()
    (folder / "rgb" / "0.png").write_bytes(b"")
    (msg,) = [p for p in check_scan(folder)]
    assert msg.path.name == "poses.txt" and "missing" in msg.message
    # an unlabelled cloud is fine when there are frames; a broken cloud is not
    (folder / "poses.txt").write_text(POSE.format(t=0))
    (folder / "cloud.ply").write_bytes(b"garbage")
    (p,) = check_scan(folder)
    assert p.path.name == "cloud.ply" and "PLY" in p.message
    write_ply(folder / "cloud.ply", np.zeros((3, 3)))
    assert check_scan(folder) == []
    # semantics/ must hold one .npz per pose
    (folder / "semantics").mkdir()
    (p,) = check_scan(folder)
    assert p.path.name == "semantics" and "0 files for 1 poses" in p.message


def test_check_scan_unlabelled_cloud_without_frames(write_scan_json, good_scan_doc):
    folder = write_scan_json(good_scan_doc)
    write_ply(folder / "cloud.ply", np.zeros((3, 3)))
    (p,) = check_scan(folder)
    assert "label" in p.message


def test_check_scan_float_labels_and_bad_place(write_scan_json, good_scan_doc):
    folder = write_scan_json(good_scan_doc)
    write_ply(folder / "cloud.ply", np.zeros((2, 3)), properties={"label": np.ones(2, "f4")})
    (folder / "place.json").write_text('{"format": "nope"}')
    names = sorted(p.path.name for p in check_scan(folder))
    assert names == ["cloud.ply", "place.json"]


def test_check_scan_not_a_folder_and_broken_json(tmp_path):
    (p,) = check_scan(tmp_path / "nope")
    assert "not a folder" in p.message
    (tmp_path / "scan.json").write_text("[1, 2")
    probs = check_scan(tmp_path)
    assert any(p.path.name == "scan.json" and "JSON" in p.message for p in probs)


def test_find_scans(tmp_path, write_scan_json, good_scan_doc):
    a = write_scan_json(good_scan_doc, "b/scan1")
    b = write_scan_json(good_scan_doc, "a")
    c = write_scan_json(good_scan_doc, "b/deeper/x/scan2")
    (tmp_path / "b" / "not_a_scan").mkdir()
    (tmp_path / "b" / "not_a_scan" / "cloud.ply").write_bytes(b"")
    assert find_scans(tmp_path) == sorted([a, b, c])
    assert find_scans(a) == [a]
    assert find_scans(tmp_path / "b" / "not_a_scan") == []
    with pytest.raises(FormatError):
        find_scans(tmp_path / "missing")


def test_up_is_validated_and_read(tmp_path):
    import json as _json

    from semloc.io.scan import check_scan, read_scan_info

    folder = tmp_path / "s"
    folder.mkdir()
    doc = {"format": "semloc-scan/1", "name": "s", "up": [0, 0, 2]}
    (folder / "scan.json").write_text(_json.dumps(doc))
    assert read_scan_info(folder).up.tolist() == [0.0, 0.0, 1.0]
    for bad in ([0, 0, 0], [1, 2], "z", [1, None, 0]):
        doc["up"] = bad
        (folder / "scan.json").write_text(_json.dumps(doc))
        assert any(p.message.startswith("'up") for p in check_scan(folder)), bad


def test_depth_intrinsics_read(write_scan_json, good_scan_doc):
    d = {"width": 224, "height": 172, "fx": 204.7, "fy": 279.5, "cx": 109.7, "cy": 85.7}
    good_scan_doc["depth_intrinsics"] = d
    info = read_scan_info(write_scan_json(good_scan_doc))
    assert info.depth_intrinsics == d
    del good_scan_doc["depth_intrinsics"]
    assert read_scan_info(write_scan_json(good_scan_doc)).depth_intrinsics is None


def test_check_reports_depth_images_of_another_size(write_scan_json, good_scan_doc):
    from PIL import Image

    good_scan_doc["depth_intrinsics"] = {"width": 4, "height": 3, "fx": 2.0, "fy": 2.0,
                                         "cx": 1.5, "cy": 1.0}  # fmt: skip
    folder = write_scan_json(good_scan_doc)
    write_ply(folder / "cloud.ply", np.zeros((3, 3)), properties={"label": np.ones(3, np.int32)})
    (folder / "poses.txt").write_text(POSE.format(t=0) + POSE.format(t=1))
    (folder / "depth").mkdir()
    Image.fromarray(np.zeros((3, 4), np.uint16)).save(folder / "depth" / "000000.png")
    Image.fromarray(np.zeros((3, 5), np.uint16)).save(folder / "depth" / "000001.png")
    problems = check_scan(folder)
    assert [(p.path.name, p.message) for p in problems] == [
        ("000001.png", "depth image is 5x3, depth_intrinsics say 4x3")
    ]


@pytest.mark.parametrize(
    ("truth", "match"),
    [
        ({"pose": [[1, 0], [0, 1]], "frame": "ref"}, "truth.pose"),
        ({"pose": np.eye(4)[::-1].tolist()}, "last row"),
        ({"pose": np.eye(4).tolist(), "frame": 3}, "truth.frame"),
        ("x", "'truth' must be an object"),
    ],
)
def test_check_reports_bad_truth_but_reading_skips_it(write_scan_json, good_scan_doc, truth, match):
    good_scan_doc["truth"] = truth
    folder = write_scan_json(good_scan_doc)
    assert read_scan_info(folder).extra["truth"] == truth  # readers decide what to do
    msgs = [p.message for p in check_scan(folder) if p.path.name == "scan.json"]
    assert any(match in m for m in msgs), msgs
