"""TUM RGB-D importer: association, back-projection, voxels, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.geometry.camera import backproject
from semloc.geometry.voxels import VoxelGrid
from semloc.importers import get_importer
from semloc.importers.tum import associate
from semloc.io.ply import read_ply
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan, read_scan_info

W, H = 8, 6
INTR = "4,4,3.5,2.5"


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _quat_y(a: float) -> list[float]:
    return [0.0, np.sin(a / 2), 0.0, np.cos(a / 2)]


def make_tum(root: Path, angle: float = 0.3, t=(1.0, 2.0, 3.0)) -> Path:
    """4 rgb frames at 1.0..1.3 s, depth for all but 1.2 s, a plane at 2 m (value 10000)."""
    src = root / "tum"
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir()
    rgb_lines = ["# color images", "# file: 'test'", "# timestamp filename"]
    depth_lines = ["# depth maps"]
    for k, ts in enumerate([1.0, 1.1, 1.2, 1.3]):
        img = np.full((H, W, 3), (10 * k, 100, 200), np.uint8)
        Image.fromarray(img).save(src / "rgb" / f"{ts:.6f}.png")
        rgb_lines.append(f"{ts:.6f} rgb/{ts:.6f}.png")
    for ts in [1.005, 1.104, 1.31]:
        d = np.full((H, W), 10000, np.uint16)
        Image.fromarray(d).save(src / "depth" / f"{ts:.6f}.png")
        depth_lines.append(f"{ts:.6f} depth/{ts:.6f}.png")
    (src / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (src / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    q = _quat_y(angle)
    gt = ["# ground truth trajectory"]
    for ts in np.arange(0.95, 1.45, 0.01):
        gt.append(f"{ts:.4f} {t[0]} {t[1]} {t[2]} {q[0]} {q[1]} {q[2]} {q[3]}")
    (src / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return src


def _run(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_associate_greedy_unique():
    a = np.array([1.0, 1.1, 1.2, 1.3])
    b = np.array([1.31, 1.005, 1.104, 1.295])
    assert associate(a, b, 0.02) == [(0, 1), (1, 2), (3, 3)]


def test_tum_import_associates_and_backprojects(tmp_path, capsys):
    angle, t = 0.3, np.array([1.0, 2.0, 3.0])
    src = make_tum(tmp_path, angle, tuple(t))
    out = tmp_path / "scans" / "office-tum"
    rc, stdout, err = _run(
        ["import", "tum", str(src), str(out), "--intrinsics", INTR, "--voxel", "0", "--json"],
        capsys,
    )
    assert rc == 0, err
    doc = json.loads(stdout)
    assert doc["frames"] == 3 and doc["skipped"] == 1
    assert doc["skipped_by_reason"]["no_depth"] == 1
    assert check_scan(out) == []
    info = read_scan_info(out)
    assert info.name == "office-tum"
    assert info.depth_scale == 5000.0
    assert info.intrinsics == {"width": 8, "height": 6, "fx": 4, "fy": 4, "cx": 3.5, "cy": 2.5}
    assert sorted(p.name for p in (out / "rgb").iterdir()) == [
        "000000.png",
        "000001.png",
        "000002.png",
    ]
    poses = read_tum(out / "poses.txt")
    np.testing.assert_allclose(poses[:, 0], [1.0, 1.1, 1.3])
    np.testing.assert_allclose(quat_to_matrix(poses[0, 4:8]), _rot_y(angle), atol=1e-8)
    # every point on the plane z_cam = 2 seen from the pose, in world coordinates
    cloud = read_ply(out / "cloud.ply")
    assert len(cloud) == 3 * W * H == doc["points"]
    n = _rot_y(angle)[:, 2]
    np.testing.assert_allclose((cloud.points - t) @ n, 2.0, atol=1e-5)
    assert set(map(tuple, cloud.colors[:, 1:])) == {(100, 200)}


def test_backproject_pixel_rays():
    intr = {"width": W, "height": H, "fx": 4.0, "fy": 4.0, "cx": 3.5, "cy": 2.5}
    depth = np.zeros((H, W), np.uint16)
    depth[2, 7] = 2000  # 2 m at scale 1000
    T = np.eye(4)
    T[:3, 3] = [0, 0, 1]
    pts, _ = backproject(depth, 1000.0, intr, T)
    np.testing.assert_allclose(pts, [[(7 - 3.5) * 2 / 4, (2 - 2.5) * 2 / 4, 3.0]])


def test_voxel_grid_centroids():
    g = VoxelGrid(1.0, merge_every=2)
    g.add(np.array([[0.1, 0.1, 0.1], [0.3, 0.5, 0.9]]), np.array([[0, 0, 0], [100, 100, 100]]))
    g.add(np.array([[1.5, 0.2, 0.2], [0.2, 0.3, 0.2]]), np.array([[9, 9, 9], [50, 50, 50]]))
    pts, cols = g.result()
    order = np.argsort(pts[:, 0])
    np.testing.assert_allclose(pts[order], [[0.2, 0.3, 0.4], [1.5, 0.2, 0.2]])
    np.testing.assert_array_equal(cols[order], [[50, 50, 50], [9, 9, 9]])


def test_voxel_downsampling_through_import(tmp_path):
    src = make_tum(tmp_path, 0.0, (5.0, 5.0, 0.0))
    out = tmp_path / "s"
    s = get_importer("tum").run(src, out, intrinsics=INTR, voxel=10.0)
    assert s.points == 1  # every point of the 2 m plane patch falls in one 10 m voxel
    s2 = get_importer("tum").run(src, tmp_path / "s2", intrinsics=INTR, voxel=0.0, stride=2)
    assert s2.frames == 2 and s2.points == 2 * W * H
    assert check_scan(out) == [] and check_scan(tmp_path / "s2") == []


def test_tum_malformed_list_names_file_and_line(tmp_path, capsys):
    src = make_tum(tmp_path)
    with open(src / "depth.txt", "a") as fh:
        fh.write("notatime depth/x.png\n")
    out = tmp_path / "out"
    rc, _, err = _run(["import", "tum", str(src), str(out)], capsys)
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "depth.txt" in lines[0] and "line 5" in lines[0]
    assert not out.exists() and list(tmp_path.glob(".out*")) == []


def test_tum_corrupt_image_leaves_nothing(tmp_path, capsys):
    src = make_tum(tmp_path)
    bad = src / "depth" / "1.104000.png"
    bad.write_bytes(b"not a png")
    out = tmp_path / "out"
    rc, _, err = _run(["import", "tum", str(src), str(out), "--intrinsics", INTR], capsys)
    assert rc == 1
    assert len(err.strip().splitlines()) == 1 and "1.104000.png" in err
    assert not out.exists() and list(tmp_path.glob(".out*")) == []


def test_tum_missing_groundtruth_and_nonempty_out(tmp_path, capsys):
    src = make_tum(tmp_path)
    (src / "groundtruth.txt").unlink()
    rc, _, err = _run(["import", "tum", str(src), str(tmp_path / "o")], capsys)
    assert rc == 1 and "groundtruth.txt" in err
    out = tmp_path / "full"
    out.mkdir()
    (out / "x").write_text("x")
    rc, _, err = _run(["import", "tum", str(src), str(out)], capsys)
    assert rc == 1 and str(out) in err


@pytest.mark.parametrize(
    "argv",
    [["import", "nope", "a", "b"], ["import", "scannet", "a", "b", "--intrinsics", "1,2,3,4"]],
)
def test_bad_importer_or_option_is_one_line(argv, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("semloc: error: ")


def test_absurd_intrinsics_are_refused_before_the_scan_is_written(tmp_path, capsys):
    src = make_tum(tmp_path)
    out = tmp_path / "out"
    rc, _, err = _run(["import", "tum", str(src), str(out), "--intrinsics", "1e30,1e30,1e30,1e30"],
                      capsys)  # fmt: skip
    assert rc == 1 and len(err.strip().splitlines()) == 1, err
    assert "invalid scan.json" in err and "fx" in err and str(src) in err
    assert not out.exists() and list(tmp_path.glob(".out*")) == []


def test_a_failed_import_holds_back_its_warnings(tmp_path, caplog):
    import logging

    from semloc.importers.base import _HeldWarnings

    caplog.set_level(logging.DEBUG)
    held = _HeldWarnings()
    with held:
        logging.getLogger("semloc.importers.tum").warning("a warning of a failed import")
    # held, not passed on (the old release() override handed each record on at once)
    assert len(held.records) == 1 and not caplog.records
    held.pass_on()  # a successful import passes them on
    assert [r.getMessage() for r in caplog.records] == ["a warning of a failed import"]
