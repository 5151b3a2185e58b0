"""`semloc import rosbag`: bags written with rosbags itself, ROS 1 .bag and ROS 2
sqlite3 and mcap; raw and compressed images, 16UC1 and 32FC1 depth, odometry and TF."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan

pytest.importorskip("rosbags", reason="needs the rosbag extra: pip install 'semloc[rosbag]'")

from rosbags.typesys import Stores, get_typestore

W, H = 8, 6
K = [5.0, 0.0, 3.5, 0.0, 5.5, 2.5, 0.0, 0.0, 1.0]
T0 = 1_700_000_000


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def odom_pose(t: float) -> tuple[np.ndarray, float]:
    """Ground truth: the base moves 1 m/s along x and turns 0.5 rad/s."""
    return np.array([1.0 * t, 0.2, 0.0]), 0.5 * t


def truth(t: float) -> np.ndarray:
    p, yaw = odom_pose(t)
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.array(yaw_quat(yaw)))
    T[:3, 3] = p
    return T


def write_bag(
    path: Path,
    fmt: str,
    *,
    compressed: bool = False,
    depth_float: bool = False,
    tf: bool = False,
    n: int = 5,
    drop_depth: int | None = None,
    odom_n: int | None = None,
    odom_child: str = "cam_optical",
    static: bool = False,
) -> Path:
    """Camera at 10 Hz (rgb, depth 5 ms later), odometry or /tf at 20 Hz from t = -0.05."""
    ros1 = fmt == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # not in rosbags' ROS 1 store
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    M = ts.types
    Header, Time = M["std_msgs/msg/Header"], M["builtin_interfaces/msg/Time"]

    def header(t: float, frame: str):
        sec = T0 + int(np.floor(t))
        ns = round((t - np.floor(t)) * 1e9)
        kw = {"seq": 0} if ros1 else {}
        return Header(**kw, stamp=Time(sec=sec, nanosec=ns), frame_id=frame)

    def ns(t: float) -> int:
        return round((T0 + t) * 1e9)

    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=8, storage_plugin=plugin)
    with writer:
        img_t = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        c_rgb = writer.add_connection("/cam/rgb", img_t, typestore=ts)
        c_dep = writer.add_connection("/cam/depth", img_t, typestore=ts)
        c_info = writer.add_connection("/cam/info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        if tf:
            c_pose = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        else:
            c_pose = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        if tf or static:
            c_static = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        Vec, Quat = M["geometry_msgs/msg/Vector3"], M["geometry_msgs/msg/Quaternion"]
        Point = M["geometry_msgs/msg/Point"]

        def tstamped(t, parent, child, p, q):
            return M["geometry_msgs/msg/TransformStamped"](
                header=header(t, parent),
                child_frame_id=child,
                transform=M["geometry_msgs/msg/Transform"](
                    translation=Vec(x=p[0], y=p[1], z=p[2]),
                    rotation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )

        events = []
        if tf or static:
            # the camera's optical frame on the base: 0.3 m up, optical axes (z forward)
            q_opt = (-0.5, 0.5, -0.5, 0.5)
            msg = M["tf2_msgs/msg/TFMessage"](
                transforms=[tstamped(0.0, "base", "cam_optical", (0.0, 0.0, 0.3), q_opt)]
            )
            events.append((-1.0, c_static, msg))
        for k in range(2 * n + 3 if odom_n is None else odom_n):
            t = -0.05 + 0.05 * k
            p, yaw = odom_pose(t)
            q = yaw_quat(yaw)
            if tf:
                msg = M["tf2_msgs/msg/TFMessage"](transforms=[tstamped(t, "odom", "base", p, q)])
            else:
                pose = M["geometry_msgs/msg/Pose"](
                    position=Point(x=p[0], y=p[1], z=p[2]),
                    orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]),
                )
                msg = M["nav_msgs/msg/Odometry"](
                    header=header(t, "odom"),
                    child_frame_id=odom_child,
                    pose=M["geometry_msgs/msg/PoseWithCovariance"](
                        pose=pose, covariance=np.zeros(36)
                    ),
                    twist=M["geometry_msgs/msg/TwistWithCovariance"](
                        twist=M["geometry_msgs/msg/Twist"](
                            linear=Vec(x=0, y=0, z=0), angular=Vec(x=0, y=0, z=0)
                        ),
                        covariance=np.zeros(36),
                    ),
                )
            events.append((t, c_pose, msg))
        info_kw = {
            "header": header(0.0, "cam_optical"),
            "height": H,
            "width": W,
            "distortion_model": "plumb_bob",
            "binning_x": 0,
            "binning_y": 0,
            "roi": M["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        }
        if ros1:
            info_kw.update(D=np.zeros(5), K=np.array(K), R=np.eye(3).ravel(), P=np.zeros(12))
        else:
            info_kw.update(d=np.zeros(5), k=np.array(K), r=np.eye(3).ravel(), p=np.zeros(12))
        events.append((0.0, c_info, M["sensor_msgs/msg/CameraInfo"](**info_kw)))
        for k in range(n):
            t = 0.1 * k + 0.03
            rgb = np.full((H, W, 3), (10 * k, 100, 200), np.uint8)
            depth_mm = np.full((H, W), 1000 + 100 * k, np.uint16)
            depth_mm[0, 0] = 0
            if compressed:
                buf = io.BytesIO()
                Image.fromarray(rgb).save(buf, format="PNG")
                cmsg = M["sensor_msgs/msg/CompressedImage"]
                rgb_msg = cmsg(
                    header=header(t, "cam_optical"),
                    format="png",
                    data=np.frombuffer(buf.getvalue(), np.uint8),
                )
                dbuf = io.BytesIO()
                Image.fromarray(depth_mm).save(dbuf, format="PNG")
                payload = struct.pack("<iff", 0, 0.0, 0.0) + dbuf.getvalue()
                dep_msg = cmsg(
                    header=header(t + 0.005, "cam_optical"),
                    format="16UC1; compressedDepth png",
                    data=np.frombuffer(payload, np.uint8),
                )
            else:
                imsg = M["sensor_msgs/msg/Image"]
                kw = {"height": H, "width": W, "is_bigendian": 0}
                rgb_msg = imsg(
                    header=header(t, "cam_optical"),
                    encoding="bgr8",
                    step=W * 3,
                    data=rgb[..., ::-1].ravel().copy(),
                    **kw,
                )
                if depth_float:
                    data = (depth_mm.astype(np.float32) / 1000).view(np.uint8).ravel()
                    enc, step = "32FC1", W * 4
                else:
                    data = depth_mm.view(np.uint8).ravel()
                    enc, step = "16UC1", W * 2
                dep_msg = imsg(
                    header=header(t + 0.005, "cam_optical"),
                    encoding=enc,
                    step=step,
                    data=data,
                    **kw,
                )
            events.append((t, c_rgb, rgb_msg))
            if k != drop_depth:
                events.append((t + 0.005, c_dep, dep_msg))
        for t, conn, msg in sorted(events, key=lambda e: e[0]):
            writer.write(conn, ns(t), ser(msg, conn.msgtype))
    return path


FORMATS = {"ros1": "cam.bag", "sqlite3": "cam_sqlite", "mcap": "cam_mcap"}


def _import(tmp_path, capsys, bag, *extra):
    out = tmp_path / "scan"
    args = ["import", "rosbag", str(bag), str(out), "--rgb", "/cam/rgb", "--depth",
            "/cam/depth", "--camera-info", "/cam/info", "--voxel", "0", "--json"]  # fmt: skip
    args += extra
    rc = main(args)
    return rc, out, capsys.readouterr()


def _poses(out):
    got = read_tum(out / "poses.txt")
    T = np.tile(np.eye(4), (len(got), 1, 1))
    for k, row in enumerate(got):
        T[k, :3, :3] = quat_to_matrix(row[4:8])
        T[k, :3, 3] = row[1:4]
    return got[:, 0], T


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_odometry_bag_in_every_format(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / FORMATS[fmt], fmt)
    rc, out, cap = _import(tmp_path, capsys, bag, "--odom", "/odom")
    assert rc == 0, cap.err
    assert check_scan(out) == []
    doc = json.loads(cap.out)
    assert doc["frames"] == 5 and doc["skipped"] == 0
    assert doc["points"] == 5 * (W * H - 1)
    scan = json.loads((out / "scan.json").read_text())
    assert scan["intrinsics"] == {"width": W, "height": H, "fx": 5.0, "fy": 5.5, "cx": 3.5,
                                  "cy": 2.5}  # fmt: skip
    stamps, T = _poses(out)
    np.testing.assert_allclose(stamps - T0, 0.1 * np.arange(5) + 0.03, atol=1e-6)
    for k in range(5):
        # odometry at 20 Hz, images at 0.03 + 0.1 k: interpolated between samples
        np.testing.assert_allclose(T[k], truth(0.1 * k + 0.03), atol=1e-6)
        rgb = np.asarray(Image.open(out / "rgb" / f"{k:06d}.png"))
        assert tuple(rgb[0, 0]) == (10 * k, 100, 200)
        d = np.asarray(Image.open(out / "depth" / f"{k:06d}.png"))
        assert d[0, 0] == 0 and (d.ravel()[1:] == 1000 + 100 * k).all()


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_tf_chain_compressed_images(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / FORMATS[fmt], fmt, compressed=True, tf=True)
    rc, out, cap = _import(tmp_path, capsys, bag, "--tf", "odom:cam_optical")
    assert rc == 0, cap.err
    assert json.loads(cap.out)["frames"] == 5
    _, T = _poses(out)
    mount = np.eye(4)
    mount[:3, :3] = quat_to_matrix(np.array([-0.5, 0.5, -0.5, 0.5]))
    mount[:3, 3] = [0, 0, 0.3]
    for k in range(5):
        np.testing.assert_allclose(T[k], truth(0.1 * k + 0.03) @ mount, atol=1e-6)
    # the optical camera looks along the base's x axis
    np.testing.assert_allclose(T[0][:3, 2], truth(0.03)[:3, 0], atol=1e-6)
    d = np.asarray(Image.open(out / "depth" / "000002.png"))
    assert (d.ravel()[1:] == 1200).all()


MOUNT = np.eye(4)
MOUNT[:3, :3] = quat_to_matrix(np.array([-0.5, 0.5, -0.5, 0.5]))
MOUNT[:3, 3] = [0, 0, 0.3]


@pytest.mark.parametrize("static", [True, False])
def test_odometry_of_the_base_follows_tf_static_to_the_camera(tmp_path, capsys, caplog, static):
    bag = write_bag(tmp_path / "b.bag", "ros1", odom_child="base", static=static)
    rc, out, cap = _import(tmp_path, capsys, bag, "--odom", "/odom")
    assert rc == 0, cap.err
    _, T = _poses(out)
    for k in range(5):
        want = truth(0.1 * k + 0.03) @ (MOUNT if static else np.eye(4))
        np.testing.assert_allclose(T[k], want, atol=1e-6)
    warned = any("no /tf_static from base to cam_optical" in r.getMessage() for r in caplog.records)
    assert warned is not static


def test_float_depth_and_skipped_frames(tmp_path, capsys):
    bag = write_bag(tmp_path / "f", "sqlite3", depth_float=True, drop_depth=2)
    rc, out, cap = _import(tmp_path, capsys, bag, "--odom", "/odom")
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 4 and doc["skipped_by_reason"] == {"no_depth": 1, "no_pose": 0}
    d = np.asarray(Image.open(out / "depth" / "000002.png"))  # frame 3: 1300 mm
    assert (d.ravel()[1:] == 1300).all()


def test_poses_outside_the_odometry_span_are_skipped(tmp_path, capsys):
    # images at 0.03 .. 0.63, odometry from -0.05 to 0.55: the last image has no pose
    bag = write_bag(tmp_path / "c.bag", "ros1", n=7, odom_n=13)
    rc, out, cap = _import(tmp_path, capsys, bag, "--odom", "/odom")
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 6 and doc["skipped_by_reason"] == {"no_depth": 0, "no_pose": 1}
    stamps, _ = _poses(out)
    assert stamps[-1] - T0 == pytest.approx(0.53, abs=1e-6)


def test_list_topics(tmp_path, capsys):
    bag = write_bag(tmp_path / "cam_mcap", "mcap")
    assert main(["import", "rosbag", str(bag), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    got = {t["topic"]: (t["type"], t["count"]) for t in doc["topics"]}
    assert got == {
        "/cam/rgb": ("sensor_msgs/msg/Image", 5),
        "/cam/depth": ("sensor_msgs/msg/Image", 5),
        "/cam/info": ("sensor_msgs/msg/CameraInfo", 1),
        "/odom": ("nav_msgs/msg/Odometry", 13),
    }
    assert main(["import", "rosbag", str(bag)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "/cam/depth\tsensor_msgs/msg/Image\t5" in lines and len(lines) == 4


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--odom", "/nope"], "no topic '/nope'"),
        (["--odom", "/cam/info"], "expected nav_msgs/msg/Odometry"),
        ([], "--odom TOPIC or --tf"),
        (["--tf", "odom"], "PARENT:CHILD"),
        (["--tf", "odom:elsewhere"], "no transform chain"),
    ],
)
def test_bad_options_are_one_line(tmp_path, capsys, extra, needle):
    bag = write_bag(tmp_path / "b.bag", "ros1")
    rc, out, cap = _import(tmp_path, capsys, bag, *extra)
    err = cap.err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and needle in err[0], cap.err
    assert not out.exists()


def test_not_a_bag(tmp_path, capsys):
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    rc, _, cap = _import(tmp_path, capsys, bad, "--odom", "/odom")
    assert rc == 1 and "x.bag" in cap.err and len(cap.err.strip().splitlines()) == 1
