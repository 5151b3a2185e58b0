"""3RScan importer: annotated mesh -> labelled cloud, sequence/ frames, depth intrinsics,
3RScan.json place and ground-truth pose, malformed inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from plyfile import PlyData, PlyElement

from semloc.cli.app import main
from semloc.importers.rscan import read_meta
from semloc.io.ply import read_ply
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan, read_scan_info

SCAN = "0988ea72-eb32-2e61-8344-99e2283c2728"
REF = "0988ea78-eb32-2e61-80ee-e4a44170bce9"
CW, CH = 16, 9  # colour (3RScan: 960x540)
DW, DH = 8, 6  # depth (3RScan: 224x172), its own calibration
K_COLOR = (14.0, 14.0, 7.5, 4.0)
K_DEPTH = (7.0, 9.0, 3.5, 2.5)


def _k4(fx, fy, cx, cy) -> str:
    return " ".join(f"{v:g}" for v in (fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0, 0, 0, 0, 1))


def _info(**drop) -> str:
    lines = {
        "m_versionNumber": "4",
        "m_sensorName": "Tango",
        "m_colorWidth": str(CW),
        "m_colorHeight": str(CH),
        "m_depthWidth": str(DW),
        "m_depthHeight": str(DH),
        "m_depthShift": "1000",
        "m_calibrationColorIntrinsic": _k4(*K_COLOR),
        "m_calibrationColorExtrinsic": _k4(1, 1, 0, 0),
        "m_calibrationDepthIntrinsic": _k4(*K_DEPTH),
        "m_calibrationDepthExtrinsic": _k4(1, 1, 0, 0),
        "m_frames.size": "3",
    }
    lines.update(drop)
    return "".join(f"{k} = {v}\n" for k, v in lines.items() if v is not None)


def _pose(k: int) -> np.ndarray:
    a = 0.3 * k
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.1 * k, -0.2, 1.4]
    return T


def write_mesh(
    path: Path,
    n: int = 30,
    *,
    props=("objectId", "globalId", "NYU40", "Eigen13", "RIO27"),
    object_ids=None,
):
    """A tiny ascii mesh PLY with the v2 annotated mesh's vertex properties and faces
    (object_ids: (n,) float ids instead of the whole ones)."""
    rng = np.random.default_rng(1)
    types = {"objectId": "u2", "globalId": "u2", "NYU40": "u1", "Eigen13": "u1", "RIO27": "u1"}
    if object_ids is not None:
        types["objectId"] = "f4"
    dt = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    dt += [(p, types[p]) for p in props]
    v = np.empty(n, dtype=dt)
    pts = rng.uniform(-1, 1, (n, 3))
    for k, a in enumerate("xyz"):
        v[a] = pts[:, k]
    for c in ("red", "green", "blue"):
        v[c] = rng.integers(0, 256, n)
    labels = rng.integers(0, 41, n)
    for p in props:
        ids = np.arange(n) % 5 + 1 if object_ids is None else object_ids
        v[p] = {"NYU40": labels, "objectId": ids}.get(p, np.arange(n) % 3)
    faces = np.array([([0, 1, 2],), ([1, 2, 3],)], dtype=[("vertex_indices", "i4", (3,))])
    PlyData(
        [PlyElement.describe(v, "vertex"), PlyElement.describe(faces, "face")], text=True
    ).write(str(path))
    return pts.astype(np.float32), labels, np.arange(n) % 5 + 1


def make_scan(root: Path, scan_id: str = SCAN, n_frames: int = 3) -> tuple[Path, dict]:
    src = root / scan_id
    seq = src / "sequence"
    seq.mkdir(parents=True)
    pts, labels, inst = write_mesh(src / "labels.instances.annotated.v2.ply")
    (seq / "_info.txt").write_text(_info())
    depths = []
    for i in range(n_frames):
        stem = seq / f"frame-{i:06d}"
        Image.fromarray(np.full((CH, CW, 3), 40 * i, np.uint8)).save(f"{stem}.color.jpg")
        d = (np.arange(DW * DH, dtype=np.uint16).reshape(DH, DW) * 10 + 1000 + i).astype(np.uint16)
        Image.fromarray(d).save(f"{stem}.depth.pgm")
        depths.append(d)
        np.savetxt(f"{stem}.pose.txt", _pose(i))
    return src, {"points": pts, "labels": labels, "instance": inst, "depths": depths}


def _run(args, capsys):
    rc = main(args)
    return rc, capsys.readouterr()


def test_3rscan_import(tmp_path, capsys):
    src, truth = make_scan(tmp_path)
    out = tmp_path / "scan"
    rc, cap = _run(["import", "3rscan", str(src), str(out), "--json"], capsys)
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 3 and doc["skipped"] == 0 and doc["label_set"] == "nyu40"
    assert doc["cloud"] == "given" and doc["points"] == 30
    assert check_scan(out) == []
    info = read_scan_info(out)
    assert info.label_set == "nyu40" and info.depth_scale == 1000.0
    np.testing.assert_array_equal(info.up, [0.0, 0.0, 1.0])
    fx, fy, cx, cy = K_COLOR
    assert info.intrinsics == {"width": CW, "height": CH, "fx": fx, "fy": fy, "cx": cx, "cy": cy}
    fx, fy, cx, cy = K_DEPTH
    assert info.depth_intrinsics == {
        "width": DW,
        "height": DH,
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
    }
    assert "place" not in json.loads((out / "scan.json").read_text())
    cloud = read_ply(out / "cloud.ply")
    np.testing.assert_allclose(cloud.points, truth["points"], atol=1e-6)
    np.testing.assert_array_equal(cloud.properties["label"], truth["labels"])
    np.testing.assert_array_equal(cloud.properties["instance"], truth["instance"])
    # depth PGMs became 16-bit PNGs with the same values, in frame order
    for i, d in enumerate(truth["depths"]):
        png = out / "depth" / f"{i:06d}.png"
        with Image.open(png) as im:
            np.testing.assert_array_equal(np.asarray(im), d)
    rows = read_tum(out / "poses.txt")
    for i, r in enumerate(rows):
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(r[4:8])
        T[:3, 3] = r[1:4]
        np.testing.assert_allclose(T, _pose(i), atol=1e-6)


def _rescan_to_ref() -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    M[:3, 3] = [1.0, 2.0, 0.0]
    return M


def _index(tmp_path: Path, *, with_transform: bool = True) -> Path:
    rescan = {"reference": SCAN, "rigid": [], "removed": []}
    if with_transform:
        rescan["transform"] = _rescan_to_ref().ravel(order="F").tolist()  # column-major
    path = tmp_path / "3RScan.json"
    path.write_text(json.dumps([{"reference": REF, "type": "train", "scans": [rescan]}]))
    return path


def test_meta_rescan_truth_pose(tmp_path, capsys):
    src, _ = make_scan(tmp_path)
    out = tmp_path / "scan"
    meta = _index(tmp_path)
    rc, cap = _run(["import", "3rscan", str(src), str(out), "--meta", str(meta)], capsys)
    assert rc == 0, cap.err
    doc = json.loads((out / "scan.json").read_text())
    assert doc["place"] == REF and doc["truth"]["frame"] == REF
    T = np.asarray(doc["truth"]["pose"])
    # the rescan point (1, 0, 0) lies at M @ (1, 0, 0) = (1, 3, 0) in the reference frame;
    # truth.pose maps it back: p_scan = T @ p_reference
    np.testing.assert_allclose(T @ [1.0, 3.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(T @ _rescan_to_ref(), np.eye(4), atol=1e-12)
    assert read_scan_info(out).place == REF


def test_meta_reference_is_identity_and_missing_transform(tmp_path):
    meta = _index(tmp_path)
    ref, T = read_meta(meta, REF)
    assert ref == REF
    np.testing.assert_array_equal(T, np.eye(4))
    ref, T = read_meta(_index(tmp_path, with_transform=False), SCAN)
    assert ref == REF and T is None


def test_meta_unlisted_scan_and_bad_transform(tmp_path, capsys):
    src, _ = make_scan(tmp_path, scan_id="not-listed")
    meta = _index(tmp_path)
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o"), "--meta", str(meta)], capsys)
    assert rc == 1
    assert "not listed" in cap.err and "3RScan.json" in cap.err
    meta.write_text(
        json.dumps([{"reference": REF, "scans": [{"reference": SCAN, "transform": [1, 2]}]}])
    )
    with pytest.raises(Exception, match="16 numbers"):
        read_meta(meta, SCAN)


def test_stride_and_skipped_frames(tmp_path, capsys):
    src, _ = make_scan(tmp_path, n_frames=4)
    (src / "sequence" / "frame-000001.pose.txt").unlink()
    (src / "sequence" / "frame-000002.depth.pgm").unlink()
    np.savetxt(src / "sequence" / "frame-000003.pose.txt", np.full((4, 4), -np.inf))
    out = tmp_path / "scan"
    rc, cap = _run(["import", "3rscan", str(src), str(out), "--json"], capsys)
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 1
    assert doc["skipped_by_reason"] == {"no_pose": 1, "invalid_pose": 1, "no_depth": 1}


def _one_line_error(cap, name: str) -> None:
    lines = [s for s in cap.err.splitlines() if s.strip()]
    assert len(lines) == 1, cap.err
    assert name in lines[0]
    assert "Traceback" not in cap.err


def test_missing_info(tmp_path, capsys):
    src, _ = make_scan(tmp_path)
    (src / "sequence" / "_info.txt").unlink()
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "_info.txt")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"m_depthWidth": None}, "m_depthWidth"),
        ({"m_calibrationColorIntrinsic": "1 2 3"}, "16 numbers"),
        ({"m_colorHeight": "abc"}, "not a number"),
    ],
)
def test_malformed_info(tmp_path, capsys, change, message):
    src, _ = make_scan(tmp_path)
    (src / "sequence" / "_info.txt").write_text(_info(**change))
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "_info.txt")
    assert message in cap.err


def test_bad_pose_file(tmp_path, capsys):
    src, _ = make_scan(tmp_path)
    (src / "sequence" / "frame-000001.pose.txt").write_text("1 0 0\n0 1 x\n")
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "frame-000001.pose.txt")


def test_missing_label_property(tmp_path, capsys):
    src, _ = make_scan(tmp_path)
    write_mesh(src / "labels.instances.annotated.v2.ply", props=("objectId", "globalId"))
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "labels.instances.annotated.v2.ply")
    assert "NYU40" in cap.err


@pytest.mark.parametrize("bad", [float("nan"), 1e20, 2.5, -1.0])
def test_object_ids_must_be_whole_instance_ids(tmp_path, capsys, bad):
    src, _ = make_scan(tmp_path)
    ids = np.arange(30, dtype=np.float64) % 5 + 1
    ids[3] = bad  # a float property: NaN, huge or fractional ids were cast to garbage
    write_mesh(src / "labels.instances.annotated.v2.ply", object_ids=ids)
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "labels.instances.annotated.v2.ply")
    assert "objectId" in cap.err and not (tmp_path / "o").exists()


def test_depth_size_disagrees_with_info(tmp_path, capsys):
    src, _ = make_scan(tmp_path)
    (src / "sequence" / "_info.txt").write_text(_info(m_depthWidth="9"))
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "frame-000000.depth.pgm")


def test_zipped_sequence_named(tmp_path, capsys):
    import shutil

    src, _ = make_scan(tmp_path)
    shutil.make_archive(str(src / "sequence"), "zip", src / "sequence")
    shutil.rmtree(src / "sequence")
    rc, cap = _run(["import", "3rscan", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1
    _one_line_error(cap, "sequence.zip")
    assert "unzip" in cap.err
