"""RTAB-Map exports: each pose format's frame conventions undone to optical camera-to-map."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.cli.app import main
from semloc.geometry import matrix_to_quat
from semloc.importers.rtabmap import to_optical_camera
from semloc.io.poses import quat_to_matrix, read_tum

# written out here, independently of the importer: RTAB-Map's optical rotation (optical
# camera axes in base coordinates) and the motion-capture world change of format 1
O = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)  # noqa: E741
W = np.array([[0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)


def rtabmap_export(P: np.ndarray, fmt: str) -> np.ndarray:
    """What RTAB-Map's graph::exportPoses writes for a map-frame pose P."""
    if fmt in ("raw", "ros"):
        return P
    if fmt == "kitti":
        return np.linalg.inv(O) @ P @ O
    if fmt == "rgbdslam":
        return np.linalg.inv(O) @ np.linalg.inv(W) @ P @ O
    raise ValueError(fmt)


def _robot() -> np.ndarray:
    """Robot base at (1, 2, 0) in the map, yawed 90 degrees: facing map +y."""
    P = np.eye(4)
    P[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    P[:3, 3] = [1.0, 2.0, 0.0]
    return P


def test_base_pose_hand_computed():
    C = to_optical_camera(_robot()[None], "raw", "base")[0]
    # optical z (forward) = base x = map +y; optical x (right) = -base y = map +x;
    # optical y (down) = -base z = map -z
    want = np.eye(4)
    want[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    want[:3, 3] = [1.0, 2.0, 0.0]
    np.testing.assert_allclose(C, want, atol=1e-12)
    # a point 3 m in front of the robot lies on the camera's optical axis, 3 m deep
    p_cam = np.linalg.inv(C) @ [1.0, 5.0, 0.0, 1.0]
    np.testing.assert_allclose(p_cam, [0, 0, 3, 1], atol=1e-12)


def test_camera_frame_raw_is_unchanged():
    C = _robot() @ O
    np.testing.assert_allclose(to_optical_camera(C[None], "raw", "camera")[0], C)


def _rotation(draw_angles) -> np.ndarray:
    a, b, c = draw_angles
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(c), -np.sin(c)], [0, np.sin(c), np.cos(c)]])
    return Rz @ Ry @ Rx


@settings(max_examples=50)
@given(
    angles=st.tuples(*[st.floats(-3.1, 3.1)] * 3),
    t=st.tuples(*[st.floats(-10, 10)] * 3),
    fmt=st.sampled_from(["raw", "ros", "kitti", "rgbdslam"]),
    frame=st.sampled_from(["camera", "base"]),
)
def test_every_format_and_frame_round_trips(angles, t, fmt, frame):
    base = np.eye(4)
    base[:3, :3] = _rotation(angles)
    base[:3, 3] = t
    camera = base @ O  # the camera's pose in the map (local transform = optical rotation)
    written = rtabmap_export(base if frame == "base" else camera, fmt)
    got = to_optical_camera(written[None], fmt, frame)[0]
    np.testing.assert_allclose(got, camera, atol=1e-9)


def _tum_lines(poses, *, ids: bool = False) -> str:
    out = ["#timestamp x y z qx qy qz qw" + (" id" if ids else "")]
    for k, T in enumerate(poses):
        q = matrix_to_quat(T[:3, :3])
        vals = " ".join(f"{v:.12f}" for v in [*T[:3, 3], *q])
        out.append(f"{k:.6f} {vals}" + (f" {k + 1}" if ids else ""))
    return "\n".join(out) + "\n"


def _import(tmp_path, capsys, *extra):
    from test_import_rtabmap import make_export  # the export folder of the importer tests

    src = make_export(tmp_path, "raw")
    return src, lambda text, *args: _run(src, tmp_path, capsys, text, *args, *extra)


def _run(src, tmp_path, capsys, text, *args):
    (src / "poses.txt").write_text(text)
    out = tmp_path / f"scan{len(list(tmp_path.iterdir()))}"
    rc = main(["import", "rtabmap", str(src), str(out), "--json", *args])
    cap = capsys.readouterr()
    return rc, cap, out


def _poses_out(out):
    rows = read_tum(out / "poses.txt")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = quat_to_matrix(rows[:, 4:8])
    T[:, :3, 3] = rows[:, 1:4]
    return T


def test_cli_motion_capture_base_frame(tmp_path, capsys):
    _, run = _import(tmp_path, capsys)
    shifted = _robot()
    shifted[:3, 3] = [0.5, -1.0, 0.3]
    bases = [_robot(), shifted, np.eye(4)]
    written = [rtabmap_export(P, "rgbdslam") for P in bases]
    rc, cap, out = run(_tum_lines(written), "--pose-format", "rgbdslam", "--pose-frame", "base")
    assert rc == 0, cap.err
    np.testing.assert_allclose(_poses_out(out), np.stack([P @ O for P in bases]), atol=1e-7)
    source = json.loads((out / "scan.json").read_text())["source"]
    assert source["pose_format"] == "rgbdslam" and source["pose_frame"] == "base"


def test_cli_auto_ros_with_ids_and_kitti(tmp_path, capsys):
    _, run = _import(tmp_path, capsys)
    cams = [_robot() @ O, O.copy(), np.eye(4)]
    rc, cap, out = run(_tum_lines(cams, ids=True))
    assert rc == 0, cap.err
    assert json.loads((out / "scan.json").read_text())["source"]["pose_format"] == "ros"
    np.testing.assert_allclose(_poses_out(out), np.stack(cams), atol=1e-7)
    kitti = "\n".join(
        " ".join(f"{v:.12f}" for v in rtabmap_export(C, "kitti")[:3].ravel()) for C in cams
    )
    rc, cap, out = run(kitti + "\n", "--pose-format", "kitti")
    assert rc == 0, cap.err
    np.testing.assert_allclose(_poses_out(out), np.stack(cams), atol=1e-7)


@pytest.mark.parametrize(
    ("args", "name", "message"),
    [
        (("--pose-format", "kitti"), "poses.txt", "12 values"),
        (("--pose-format", "euroc"), "pose-format", "euroc"),
        (("--pose-frame", "gps"), "pose-frame", "gps"),
    ],
)
def test_cli_bad_pose_options(tmp_path, capsys, args, name, message):
    _, run = _import(tmp_path, capsys)
    rc, cap, out = run(_tum_lines([np.eye(4)] * 3), *args)
    assert rc == 1
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and message in lines[0]
    assert not out.exists()


def test_pose_options_rejected_for_other_importers(tmp_path, capsys):
    rc = main(["import", "tum", str(tmp_path), str(tmp_path / "o"), "--pose-frame", "base"])
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not apply" in err[0]


def test_view_share_tells_a_wrong_frame():
    from semloc.importers.rtabmap import view_share

    intr = {"width": 8, "height": 6, "fx": 4.5, "fy": 4.25, "cx": 3.5, "cy": 2.5}
    # four points 3 m in front of the robot (facing map +y), one behind it
    pts = np.array([[1, 5, 0], [1.2, 5, 0.1], [0.8, 5, -0.1], [1, 6, 0], [1, 0, 0]], float)
    right = to_optical_camera(_robot()[None], "raw", "base")
    wrong = to_optical_camera(_robot()[None], "raw", "camera")  # base pose read as optical
    assert view_share(pts, right, intr) == pytest.approx(0.8)
    assert view_share(pts, wrong, intr) == 0.0  # it looks straight up


def test_cli_records_cloud_in_view(tmp_path, capsys):
    _, run = _import(tmp_path, capsys)
    rc, cap, out = run(_tum_lines([np.eye(4)] * 3))
    assert rc == 0, cap.err
    share = json.loads((out / "scan.json").read_text())["source"]["cloud_in_view"]
    from semloc.io.ply import read_ply

    p = read_ply(out / "cloud.ply").points  # every camera at the origin, looking along +z
    z = p[:, 2]
    u, v = 4.5 * p[:, 0] / z + 3.5, 4.25 * p[:, 1] / z + 2.5
    inside = (z > 0.1) & (u >= -0.5) & (u < 7.5) & (v >= -0.5) & (v < 5.5)
    assert inside.any() and not inside.all()
    assert share == pytest.approx(inside.mean(), abs=1e-4)
