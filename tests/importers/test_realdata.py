"""`import tum` and `import rtabmap` on real files: ../shared/realdata (skipped when absent).

- tum-fr1-rpy: the first 90 frames of TUM RGB-D freiburg1_rpy (CC BY 4.0, Sturm et al.,
  IROS 2012), in the dataset's own layout.
- rtabmap-rgbd: RTAB-Map's own exported test frames of nodes 17 and 154 (BSD-3), with
  one calibration file per image (``calib/<id>.yaml``, with ``local_transform``) and a
  raw base-frame ``poses.txt`` in node-id order.

Expected values are read from the source files here, independently of the importers.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from data_paths import RTAB, TUM
from semloc.cli.app import main
from semloc.io.ply import read_ply
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan, read_scan_info

REPO = Path(__file__).resolve().parents[2]

_has_tum = pytest.mark.skipif(not TUM.is_dir(), reason=f"real TUM sample not found at {TUM}")


def needs_tum(test):
    """The real TUM sample, imported once for the module (90 frames fused: slow)."""
    return pytest.mark.slow(_has_tum(test))


needs_rtab = pytest.mark.skipif(
    not RTAB.is_dir(), reason=f"real RTAB-Map sample not found at {RTAB}"
)


def _list(path: Path) -> list[tuple[float, str]]:
    rows = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            t, name = line.split()[:2]
            rows.append((float(t), name))
    return rows


@pytest.fixture(scope="module")
def tum_scan(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("tum") / "fr1-rpy"
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(
            [
                "import",
                "tum",
                str(TUM),
                str(out),
                "--intrinsics",
                "517.3,516.5,318.6,255.3",
                "--voxel",
                "0.05",
                "--json",
            ]
        )
    assert rc == 0
    return out, json.loads(buf.getvalue())


@needs_tum
def test_tum_frame_order_and_count(tum_scan):
    out, doc = tum_scan
    assert check_scan(out) == []
    rgb = _list(TUM / "rgb.txt")
    assert len(rgb) == 90
    # every rgb frame has a depth frame within 20 ms in this sample
    assert doc["frames"] == 90 and doc["skipped"] == 0
    got = read_tum(out / "poses.txt")
    np.testing.assert_allclose(got[:, 0], [t for t, _ in rgb], atol=1e-6)
    assert np.all(np.diff(got[:, 0]) > 0)
    # frame k is rgb.txt's k-th image, byte for byte
    for k in (0, 1, 45, 89):
        assert (out / "rgb" / f"{k:06d}.png").read_bytes() == (TUM / rgb[k][1]).read_bytes()


@needs_tum
def test_tum_every_pose_is_the_nearest_ground_truth_within_5ms(tum_scan):
    out, _ = tum_scan
    gt = np.array(
        [
            [float(v) for v in line.split()]
            for line in (TUM / "groundtruth.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")
        ]
    )
    got = read_tum(out / "poses.txt")
    for row in got:
        k = int(np.argmin(np.abs(gt[:, 0] - row[0])))
        assert abs(gt[k, 0] - row[0]) < 0.005
        np.testing.assert_allclose(row[1:4], gt[k, 1:4], atol=1e-6)
        R_got, R_gt = quat_to_matrix(row[4:8]), quat_to_matrix(gt[k, 4:8])
        np.testing.assert_allclose(R_got, R_gt, atol=1e-6)


@needs_tum
def test_tum_intrinsics_and_cloud_extent(tum_scan):
    out, doc = tum_scan
    info = read_scan_info(out)
    assert info.intrinsics == {
        "width": 640,
        "height": 480,
        "fx": 517.3,
        "fy": 516.5,
        "cx": 318.6,
        "cy": 255.3,
    }
    assert info.depth_scale == 5000.0
    cloud = read_ply(out / "cloud.ply")
    assert doc["cloud"] == "depth" and len(cloud.points) == doc["points"] > 10_000
    # the cloud surrounds the camera: fr1_rpy turns on the spot; no point is farther from
    # the camera track than the farthest depth reading (plus the track's own spread and
    # the image corner's ray factor), none closer than the nearest
    poses = read_tum(out / "poses.txt")
    centre = poses[:, 1:4].mean(axis=0)
    spread = np.ptp(poses[:, 1:4], axis=0).max()
    assert spread < 0.3  # rpy: rotation, little translation
    depths = [np.asarray(Image.open(p)) for p in sorted((out / "depth").glob("*.png"))]
    far = max(float(d.max()) for d in depths) / 5000
    near = min(float(d[d > 0].min()) for d in depths) / 5000
    ray = np.hypot(np.hypot(320 / 516.5, 240 / 516.5), 1.0)
    d = np.linalg.norm(cloud.points - centre, axis=1)
    assert d.max() <= far * ray + spread + 0.05
    assert d.min() >= near - spread - 0.05
    extent = np.ptp(cloud.points, axis=0)
    assert (extent > 1.0).all()
    # points seen in the first frame lie in front of its camera
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(poses[0, 4:8])
    T[:3, 3] = poses[0, 1:4]
    pc = (cloud.points - T[:3, 3]) @ T[:3, :3]
    assert (pc[:, 2] > 0.3).mean() > 0.2


def _yaml(path: Path, key: str) -> np.ndarray:
    text = path.read_text()
    block = text[text.index(key) :]
    data = re.search(r"data:\s*\[([^\]]*)\]", block, re.S).group(1)
    return np.array([float(v) for v in data.replace(",", " ").split()])


def _rtab_import(tmp_path, capsys, *args) -> tuple[int, Path, str]:
    out = tmp_path / "rtab"
    rc = main(["import", "rtabmap", str(RTAB), str(out), "--voxel", "0.05", "--json", *args])
    cap = capsys.readouterr()
    return rc, out, cap


@needs_rtab
def test_rtabmap_frames_follow_node_ids(tmp_path, capsys):
    rc, out, cap = _rtab_import(tmp_path, capsys, "--pose-frame", "base")
    assert rc == 0, cap.err
    assert check_scan(out) == []
    doc = json.loads(cap.out)
    assert doc["frames"] == 2 and doc["skipped"] == 0
    # frame 0 is node 17, frame 1 node 154 (text order would put 154 first)
    for k, node in enumerate((17, 154)):
        assert (out / "rgb" / f"{k:06d}.jpg").read_bytes() == (
            RTAB / "rgb" / f"{node}.jpg"
        ).read_bytes()
        got = np.asarray(Image.open(out / "depth" / f"{k:06d}.png"))
        want = np.asarray(Image.open(RTAB / "depth" / f"{node}.png"))
        np.testing.assert_array_equal(got, want)


@needs_rtab
def test_rtabmap_base_poses_carry_each_frames_local_transform(tmp_path, capsys):
    rc, out, cap = _rtab_import(tmp_path, capsys, "--pose-frame", "base")
    assert rc == 0, cap.err
    raw = np.loadtxt(RTAB / "poses.txt").reshape(-1, 3, 4)
    got = read_tum(out / "poses.txt")
    for k, node in enumerate((17, 154)):
        P = np.vstack([raw[k], [0, 0, 0, 1]])
        L = np.vstack([_yaml(RTAB / "calib" / f"{node}.yaml", "local_transform").reshape(3, 4),
                       [0, 0, 0, 1]])  # fmt: skip
        want = P @ L
        np.testing.assert_allclose(got[k, 1:4], want[:3, 3], atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(got[k, 4:8]), want[:3, :3], atol=1e-5)
    # node 17's base is the map origin: its camera is the local transform itself,
    # 0.43 m above the base, looking forward, tilted up by about 3.4 degrees
    assert got[0, 3] == pytest.approx(0.4289, abs=1e-3)
    z_axis = quat_to_matrix(got[0, 4:8])[:, 2]
    assert np.degrees(np.arcsin(z_axis[2])) == pytest.approx(3.44, abs=0.05)
    src = json.loads((out / "scan.json").read_text())["source"]
    assert src["paired_by"] == "order" and src["local_transform"] is True


@needs_rtab
def test_rtabmap_intrinsics_and_cloud_extent(tmp_path, capsys):
    rc, out, cap = _rtab_import(tmp_path, capsys, "--pose-frame", "base")
    assert rc == 0, cap.err
    info = read_scan_info(out)
    K = _yaml(RTAB / "calib" / "17.yaml", "camera_matrix")
    assert info.intrinsics == {
        "width": 640,
        "height": 480,
        "fx": K[0],
        "fy": K[4],
        "cx": K[2],
        "cy": K[5],
    }
    cloud = read_ply(out / "cloud.ply").points
    # the frames look along the base's +x: the cloud lies ahead of the camera, from
    # the floor (z ~ 0) up, within the Kinect's range
    assert np.percentile(cloud[:, 0], 5) > 0.3
    assert np.percentile(cloud[:, 0], 95) < 8.0
    assert np.percentile(cloud[:, 2], 2) > -0.3
    assert (np.ptp(cloud, axis=0) > 0.5).all()


@needs_rtab
def test_rtabmap_camera_frame_assumption_differs(tmp_path, capsys):
    """The same poses read as camera-frame poses are not moved by local_transform."""
    rc, out, cap = _rtab_import(tmp_path, capsys)
    assert rc == 0, cap.err
    got = read_tum(out / "poses.txt")
    np.testing.assert_allclose(got[0, 1:4], 0.0, atol=1e-9)


@needs_rtab
def test_rtabmap_ids_pair_and_warn_when_not_one_to_one(tmp_path, capsys, caplog):
    """Poses with node ids pair with the image of the same id, whatever the line order;
    an id with no image is skipped with a warning."""
    src = tmp_path / "src"
    src.mkdir()
    for d in ("rgb", "depth", "calib"):
        (src / d).symlink_to(RTAB / d)
    raw = np.loadtxt(RTAB / "poses.txt").reshape(-1, 3, 4)
    from semloc.geometry import matrix_to_quat

    lines = ["#timestamp x y z qx qy qz qw id"]
    for node, k in ((154, 1), (99, 0), (17, 0)):
        q = matrix_to_quat(raw[k][:, :3])
        lines.append(f"{node}.0 " + " ".join(f"{v:.9f}" for v in [*raw[k][:, 3], *q]) + f" {node}")
    (src / "poses.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    rc = main(["import", "rtabmap", str(src), str(out), "--pose-frame", "base", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("do not pair one to one" in m and "1 pose without image" in m for m in warned)
    doc = json.loads(cap.out)
    assert doc["frames"] == 2 and doc["skipped"] == 1
    # pose order is kept: frame 0 is node 154, frame 1 node 17
    assert (out / "rgb" / "000000.jpg").read_bytes() == (RTAB / "rgb" / "154.jpg").read_bytes()
    assert (out / "rgb" / "000001.jpg").read_bytes() == (RTAB / "rgb" / "17.jpg").read_bytes()
    source = json.loads((out / "scan.json").read_text())["source"]
    assert source["paired_by"] == "id" and source["node_ids"] == [154, 17]
