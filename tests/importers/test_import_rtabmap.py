"""RTAB-Map importer: pose formats, OpenCV YAML, matrix_to_quat, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

from semloc.cli.app import main
from semloc.geometry import matrix_to_quat
from semloc.importers import get_importer
from semloc.importers.rtabmap import read_calibration, read_poses
from semloc.io.ply import write_ply
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan, read_scan_info

W, H = 8, 6

YAML = """%YAML:1.0
---
camera_name: "test_cam"
image_width: 8
image_height: 6
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.5, 0., 3.5, 0.,
       4.25, 2.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
"""


def _poses(n: int = 3) -> list[np.ndarray]:
    out = []
    for k in range(n):
        q = np.array([0.1 * k, -0.2, 0.3, 1.0])
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(q / np.linalg.norm(q))
        T[:3, 3] = [k, 2.0 * k, -1.0]
        out.append(T)
    return out


def _write_poses(path: Path, fmt: str, poses: list[np.ndarray]) -> None:
    lines = []
    if fmt == "tum":
        lines.append("#timestamp x y z qx qy qz qw")
    for k, T in enumerate(poses):
        if fmt == "tum":
            q = matrix_to_quat(T[:3, :3])
            lines.append(f"{10 + k:.3f} " + " ".join(f"{v:.9f}" for v in [*T[:3, 3], *q]))
        else:
            lines.append(" ".join(f"{v:.9f}" for v in T[:3].ravel()))
    path.write_text("\n".join(lines) + "\n")


def make_export(root: Path, fmt: str = "raw", *, cloud: bool = True, images: str = "rgb") -> Path:
    src = root / "export"
    (src / images).mkdir(parents=True)
    (src / "depth").mkdir()
    poses = _poses()
    for k in range(len(poses)):
        Image.fromarray(np.full((H, W, 3), 40 * k, np.uint8)).save(src / images / f"{k + 1}.jpg")
        Image.fromarray(np.full((H, W), 1000 + k, np.uint16)).save(src / "depth" / f"{k + 1}.png")
    _write_poses(src / "poses.txt", fmt, poses)
    (src / "rtabmap_calib.yaml").write_text(YAML)
    if cloud:
        rng = np.random.default_rng(1)
        write_ply(
            src / "cloud.ply",
            rng.normal(size=(20, 3)),
            rng.integers(0, 255, (20, 3)).astype(np.uint8),
        )
    return src


@pytest.mark.parametrize(("fmt", "detected"), [("raw", "3x4"), ("kitti", "3x4"), ("tum", "tum")])
def test_pose_formats_detected(tmp_path, fmt, detected):
    src = make_export(tmp_path, fmt)
    got_fmt, stamps, poses = read_poses(src / "poses.txt")
    assert got_fmt == detected
    np.testing.assert_allclose(poses, np.stack(_poses()), atol=1e-7)
    if fmt == "tum":
        np.testing.assert_allclose(stamps, [10, 11, 12])


@pytest.mark.parametrize("fmt", ["raw", "tum"])
def test_rtabmap_import(tmp_path, capsys, fmt):
    src = make_export(tmp_path, fmt)
    out = tmp_path / "lab-rtab"
    assert main(["import", "rtabmap", str(src), str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 3 and doc["points"] == 20 and doc["skipped"] == 0
    assert check_scan(out) == []
    info = read_scan_info(out)
    assert info.name == "lab-rtab"
    assert info.intrinsics == {"width": 8, "height": 6, "fx": 4.5, "fy": 4.25, "cx": 3.5, "cy": 2.5}
    got = read_tum(out / "poses.txt")
    for row, T in zip(got, _poses()):
        np.testing.assert_allclose(row[1:4], T[:3, 3], atol=1e-7)
        np.testing.assert_allclose(quat_to_matrix(row[4:8]), T[:3, :3], atol=1e-7)
    assert len(list((out / "depth").glob("*.png"))) == 3


def test_rtabmap_without_cloud_backprojects(tmp_path):
    src = make_export(tmp_path, cloud=False, images="image")
    s = get_importer("rtabmap").run(src, tmp_path / "o", voxel=0.0, stride=2)
    assert s.cloud_source == "depth" and s.frames == 2 and s.points == 2 * W * H
    assert check_scan(tmp_path / "o") == []


def test_yaml_parsed():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.yaml"
        p.write_text(YAML)
        assert read_calibration(p) == {
            "width": 8, "height": 6, "fx": 4.5, "fy": 4.25, "cx": 3.5, "cy": 2.5
        }  # fmt: skip
        p.write_text(YAML.replace("camera_matrix", "camera_mat"))
        with pytest.raises(Exception, match="camera_matrix"):
            read_calibration(p)


def test_malformed_pose_line(tmp_path, capsys):
    src = make_export(tmp_path)
    with open(src / "poses.txt", "a") as fh:
        fh.write("1 2 3 4 5 6 7\n")
    out = tmp_path / "o"
    assert main(["import", "rtabmap", str(src), str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses.txt" in err[0] and "line 4" in err[0]
    assert not out.exists()


def test_non_rotation_and_count_mismatch(tmp_path, capsys):
    src = make_export(tmp_path)
    T = _poses()
    T[1] = T[1].copy()
    T[1][:3, :3] *= 1.5
    _write_poses(src / "poses.txt", "raw", T)
    assert main(["import", "rtabmap", str(src), str(tmp_path / "a")]) == 1
    err = capsys.readouterr().err
    assert "poses.txt" in err and "line 2" in err and "rotation" in err
    _write_poses(src / "poses.txt", "raw", _poses(2))
    assert main(["import", "rtabmap", str(src), str(tmp_path / "b")]) == 1
    assert "2 poses for 3 images" in capsys.readouterr().err


def test_corrupt_calibration_and_image(tmp_path, capsys):
    src = make_export(tmp_path)
    (src / "rgb" / "2.jpg").write_bytes(b"\xff\xd8garbage")
    assert main(["import", "rtabmap", str(src), str(tmp_path / "a")]) == 1
    assert "2.jpg" in capsys.readouterr().err
    (src / "rtabmap_calib.yaml").write_text(
        "%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  data: [1, 2]\n"
    )
    assert main(["import", "rtabmap", str(src), str(tmp_path / "b")]) == 1
    assert "rtabmap_calib.yaml" in capsys.readouterr().err


_unit = st.floats(-1, 1, allow_nan=False)


@given(st.tuples(_unit, _unit, _unit, _unit).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_matrix_to_quat_round_trip(q):
    q = np.asarray(q) / np.linalg.norm(q)
    R = quat_to_matrix(q)
    got = matrix_to_quat(R)
    assert abs(np.linalg.norm(got) - 1) < 1e-12 and got[3] >= 0
    np.testing.assert_allclose(quat_to_matrix(got), R, atol=1e-10)
    assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9


def test_matrix_to_quat_half_turns_and_batches():
    Rs = np.stack(
        [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.eye(3)]
    )
    q = matrix_to_quat(Rs)
    np.testing.assert_allclose(np.abs(q), np.eye(4)[[0, 1, 2, 3]], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), Rs, atol=1e-12)


def test_a_node_id_too_large_for_an_integer(tmp_path):
    from semloc.errors import FormatError
    from semloc.importers.rtabmap import read_pose_file

    p = tmp_path / "poses.txt"
    p.write_text("0.0 0 0 0 0 0 0 1 7\n1.0 0 0 0 0 0 0 1 1e30\n")
    with pytest.raises(FormatError, match="line 2: node id") as err:
        read_pose_file(p)
    assert str(p) in str(err.value)
