"""RTAB-Map exports: numeric node-id order, per-image calib/<id>.yaml, local_transform,
pairing by id or stamp, and the warning when images and poses do not pair one to one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.geometry import matrix_to_quat
from semloc.importers.rtabmap import _images, read_calibration_file
from semloc.io.poses import quat_to_matrix, read_tum

W, H = 8, 6


def calib_yaml(f: float, local: np.ndarray | None) -> str:
    text = (
        "%YAML:1.0\n---\ncamera_name: x\nimage_width: 8\nimage_height: 6\n"
        f"camera_matrix:\n   rows: 3\n   cols: 3\n   data: [ {f}, 0., 3.5, 0., {f},\n"
        "       2.5, 0., 0., 1. ]\n"
    )
    if local is not None:
        vals = ", ".join(f"{v:.9e}" for v in local[:3].ravel())
        text += f"local_transform:\n   rows: 3\n   cols: 4\n   data: [ {vals} ]\n"
    return text


def yaw_pitch(yaw: float, pitch: float, t) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zy", [yaw, pitch], degrees=True).as_matrix()
    T[:3, 3] = t
    return T


O = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)  # noqa: E741


def export(root: Path, ids=(2, 10, 33), *, per_image=True, local=True, shade=None) -> Path:
    """Images named by node id without padding; node k's image is filled with 7 * id."""
    src = root / "export"
    for d in ("rgb", "depth", "calib"):
        (src / d).mkdir(parents=True)
    for k, n in enumerate(ids):
        Image.fromarray(np.full((H, W, 3), 7 * n, np.uint8)).save(src / "rgb" / f"{n}.png")
        Image.fromarray(np.full((H, W), 1000 + n, np.uint16)).save(src / "depth" / f"{n}.png")
        L = yaw_pitch(0, -3 - k, [0.1 * k, 0, 0.4]) @ O if local else None
        (src / "calib" / f"{n}.yaml").write_text(calib_yaml(4.0 + k, L))
    if not per_image:
        (src / "calib" / f"{ids[0]}.yaml").rename(src / "cam.yaml")
        for n in ids[1:]:
            (src / "calib" / f"{n}.yaml").unlink()
        (src / "calib").rmdir()
    return src


def bases(n: int) -> list[np.ndarray]:
    return [yaw_pitch(20 * k, 0, [k, 2 * k, 0]) for k in range(n)]


def write_raw(path: Path, poses) -> None:
    path.write_text("\n".join(" ".join(f"{v:.12f}" for v in T[:3].ravel()) for T in poses))


def write_ids(path: Path, poses, ids, stamps=None) -> None:
    lines = ["#timestamp x y z qx qy qz qw id"]
    for k, (T, n) in enumerate(zip(poses, ids)):
        q = matrix_to_quat(T[:3, :3])
        t = stamps[k] if stamps is not None else float(k)
        vals = " ".join(f"{v:.12f}" for v in [*T[:3, 3], *q])
        lines.append(f"{t:.6f} {vals}" + ("" if n is None else f" {n}"))
    path.write_text("\n".join(lines) + "\n")


def shade(out: Path, k: int) -> int:
    return int(np.asarray(Image.open(out / "rgb" / f"{k:06d}.png"))[0, 0, 0])


def test_images_are_ordered_by_number_not_text(tmp_path):
    for name in ("154.jpg", "17.jpg", "2.jpg", "1000.jpg", "x.jpg"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in _images(tmp_path)] == [
        "2.jpg",
        "17.jpg",
        "154.jpg",
        "1000.jpg",
        "x.jpg",
    ]


def test_raw_poses_pair_in_numeric_id_order_with_per_image_calibration(tmp_path, capsys):
    src = export(tmp_path)
    P = bases(3)
    write_raw(src / "poses.txt", P)
    out = tmp_path / "o"
    rc = main(["import", "rtabmap", str(src), str(out), "--pose-frame", "base", "--voxel", "0"])
    assert rc == 0, capsys.readouterr().err
    # text order would be 10, 2, 33: frame k must carry node k's image
    assert [shade(out, k) for k in range(3)] == [14, 70, 231]
    doc = json.loads((out / "scan.json").read_text())
    assert doc["intrinsics"]["fx"] == 4.0
    assert [f["fx"] for f in doc["frame_intrinsics"]] == [4.0, 5.0, 6.0]
    got = read_tum(out / "poses.txt")
    for k in range(3):
        want = P[k] @ yaw_pitch(0, -3 - k, [0.1 * k, 0, 0.4]) @ O
        np.testing.assert_allclose(got[k, 1:4], want[:3, 3], atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(got[k, 4:8]), want[:3, :3], atol=1e-6)
    # each frame was back-projected with its own intrinsics: the depth-image corner pixel
    # of frame 2 lies at x = (0 - cx) * z / fx with fx = 6 in its camera
    from semloc.io.ply import read_ply

    pts = read_ply(out / "cloud.ply").points
    assert len(pts) == 3 * W * H
    T2 = np.eye(4)
    T2[:3, :3], T2[:3, 3] = quat_to_matrix(got[2, 4:8]), got[2, 1:4]
    z = (1000 + 33) / 1000
    corner = T2 @ np.array([(0 - 3.5) * z / 6.0, (0 - 2.5) * z / 6.0, z, 1.0])
    assert np.min(np.linalg.norm(pts - corner[:3], axis=1)) < 1e-6


def test_camera_frame_poses_ignore_local_transform(tmp_path, capsys):
    src = export(tmp_path)
    C = [P @ O for P in bases(3)]
    write_raw(src / "poses.txt", C)
    out = tmp_path / "o"
    assert main(["import", "rtabmap", str(src), str(out)]) == 0, capsys.readouterr().err
    got = read_tum(out / "poses.txt")
    np.testing.assert_allclose(got[:, 1:4], np.stack([T[:3, 3] for T in C]), atol=1e-6)


def test_single_calibration_without_local_transform_warns_for_base_frame(tmp_path, capsys, caplog):
    src = export(tmp_path, per_image=False, local=False)
    write_raw(src / "poses.txt", bases(3))
    out = tmp_path / "o"
    assert main(["import", "rtabmap", str(src), str(out), "--pose-frame", "base"]) == 0
    assert any("no local_transform" in r.getMessage() for r in caplog.records)
    got = read_tum(out / "poses.txt")
    np.testing.assert_allclose(quat_to_matrix(got[1, 4:8]), (bases(3)[1] @ O)[:3, :3], atol=1e-6)
    doc = json.loads((out / "scan.json").read_text())
    assert "frame_intrinsics" not in doc and doc["source"]["local_transform"] is False


def test_ids_pair_whatever_the_line_order_and_count_the_unpaired(tmp_path, capsys, caplog):
    src = export(tmp_path)
    P = bases(4)
    # node 5 has no image; node 33 comes first; image 10 has no pose
    write_ids(src / "poses.txt", [P[0], P[1], P[2]], [33, 5, 2])
    out = tmp_path / "o"
    rc = main(["import", "rtabmap", str(src), str(out), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 2
    assert doc["skipped_by_reason"] == {"pose_without_image": 1, "image_without_pose": 1}
    assert [shade(out, k) for k in range(2)] == [231, 14]
    msgs = [r.getMessage() for r in caplog.records if "one to one" in r.getMessage()]
    assert (
        len(msgs) == 1 and "1 pose without image" in msgs[0] and "1 image without pose" in msgs[0]
    )


def test_images_named_by_stamp_pair_by_stamp(tmp_path, capsys):
    src = tmp_path / "e"
    (src / "rgb").mkdir(parents=True)
    stamps = [1305031229.5287, 1305031229.5643, 1305031229.5966]
    for k, t in enumerate(stamps):
        Image.fromarray(np.full((H, W, 3), 10 + k, np.uint8)).save(src / "rgb" / f"{t:.6f}.png")
    (src / "cam.yaml").write_text(calib_yaml(4.0, None))
    from semloc.io.ply import write_ply

    write_ply(src / "cloud.ply", np.random.default_rng(0).normal(size=(10, 3)))
    P = [T @ O for T in bases(3)]
    # poses listed out of order, and one (stamp + 0.5 s) with no image
    write_ids(
        src / "poses.txt",
        [P[2], P[0], P[1]],
        [None, None, None],
        [stamps[2], stamps[0] + 0.5, stamps[1] + 0.0004],
    )
    out = tmp_path / "o"
    rc = main(["import", "rtabmap", str(src), str(out), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert json.loads(cap.out)["frames"] == 2
    assert [shade(out, k) for k in range(2)] == [12, 11]
    assert json.loads((out / "scan.json").read_text())["source"]["paired_by"] == "stamp"


def test_order_pairing_needs_equal_counts(tmp_path, capsys):
    src = export(tmp_path)
    write_raw(src / "poses.txt", bases(2))
    assert main(["import", "rtabmap", str(src), str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 poses for 3 images" in err[0] and "one to one" in err[0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("camera_matrix:\n  data: [1, 0, 1, 0, 1, 1, 0, 0, 1]\nlocal_transform:\n  data: [1, 2]\n",
         "local_transform data needs 12 numbers"),
        ("camera_matrix:\n  data: [1, 0, 1, 0, 1, 1, 0, 0, 1]\nlocal_transform:\n"
         "  data: [2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0]\n", "rotation"),
        ("image_width: -3\ncamera_matrix:\n  data: [1, 0, 1, 0, 1, 1, 0, 0, 1]\n", "positive"),
    ],
)  # fmt: skip
def test_bad_calibration_files(tmp_path, text, message):
    from semloc.errors import FormatError

    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(FormatError, match=message):
        read_calibration_file(p)
    p.write_bytes(b"camera_matrix:\n \xff\xfe")
    with pytest.raises(FormatError, match="line 2: not UTF-8"):
        read_calibration_file(p)


def test_missing_per_image_calibration_is_one_line(tmp_path, capsys):
    src = export(tmp_path)
    write_raw(src / "poses.txt", bases(3))
    (src / "calib" / "10.yaml").unlink()
    assert main(["import", "rtabmap", str(src), str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "10.yaml" in err[0] and "calib" in err[0]
