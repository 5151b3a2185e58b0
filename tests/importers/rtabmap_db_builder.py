"""Small RTAB-Map databases for the tests, written after RTAB-Map's public schema.

Tables and columns follow ``DatabaseSchema.sql`` of the RTAB-Map version named (the
columns the importer reads, and the ones around them that changed between versions);
blobs use RTAB-Map's encodings, written out here independently of the importer:
3x4 float32 transforms, serialised camera models (0.18.0 on) or float calibration
arrays (before), zlib + (rows, cols, type) compressed matrices, JPEG colour and 16-bit
PNG or DEPTHRVL depth.
"""

from __future__ import annotations

import io
import sqlite3
import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

O = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)  # noqa: E741


def schema(version: str) -> list[str]:
    major_minor = tuple(int(v) for v in version.split(".")[:2])
    v = tuple(int(x) for x in version.split("."))
    node = (
        "CREATE TABLE Node (id INTEGER NOT NULL, map_id INTEGER NOT NULL, weight INTEGER, "
        "stamp FLOAT, pose BLOB, ground_truth_pose BLOB, "
        + ("velocity BLOB, " if v >= (0, 13, 0) else "")
        + "label TEXT, "
        + ("gps BLOB, " if v >= (0, 14, 0) else "")
        + ("env_sensors BLOB, " if v >= (0, 19, 0) else "")
        + "time_enter DATE, PRIMARY KEY (id))"
    )
    data = (
        "CREATE TABLE Data (id INTEGER NOT NULL, image BLOB, depth BLOB, calibration BLOB, "
        "scan_info BLOB, scan BLOB, ground_cells BLOB, obstacle_cells BLOB, "
        + ("empty_cells BLOB, " if v >= (0, 16, 0) else "")
        + "cell_size FLOAT, view_point_x FLOAT, view_point_y FLOAT, view_point_z FLOAT, "
        "user_data BLOB, time_enter DATE, PRIMARY KEY (id))"
    )
    if v >= (0, 13, 0):
        link = (
            "CREATE TABLE Link (from_id INTEGER NOT NULL, to_id INTEGER NOT NULL, "
            "type INTEGER NOT NULL, information_matrix BLOB NOT NULL, transform BLOB, "
            "user_data BLOB)"
        )
    else:
        link = (
            "CREATE TABLE Link (from_id INTEGER NOT NULL, to_id INTEGER NOT NULL, "
            "type INTEGER NOT NULL, rot_variance FLOAT NOT NULL, trans_variance FLOAT NOT NULL, "
            "transform BLOB, user_data BLOB)"
        )
    if v >= (0, 16, 0):
        admin = (
            "CREATE TABLE Admin (version TEXT, preview_image BLOB, opt_cloud BLOB, "
            "opt_ids BLOB, opt_poses BLOB, "
            + ("opt_last_localization BLOB, " if major_minor >= (0, 19) else "")
            + "opt_polygons_size INTEGER, opt_polygons BLOB, opt_tex_coords BLOB, "
            "opt_tex_materials BLOB, opt_map BLOB, opt_map_x_min FLOAT, opt_map_y_min FLOAT, "
            + ("opt_map_resolution FLOAT, " if major_minor >= (0, 17) else "")
            + "time_enter DATE)"
        )
    else:
        admin = "CREATE TABLE Admin (version TEXT, time_enter DATE)"
    return [node, data, link, admin]


def transform_blob(T: np.ndarray) -> bytes:
    return np.asarray(T[:3, :4], "<f4").tobytes()


def compress(m: np.ndarray) -> bytes:
    m = np.ascontiguousarray(m)
    cv = {np.dtype(np.int32): 4, np.dtype(np.float32): 5, np.dtype(np.uint8): 0}[m.dtype]
    rows, cols = m.shape if m.ndim == 2 else (1, m.size)
    return zlib.compress(m.tobytes()) + struct.pack("<iii", rows, cols, cv)


def camera_model_blob(intr: dict, L: np.ndarray | None, version=(0, 20, 16)) -> bytes:
    """CameraModel serialisation (0.18.0 on): int32 header, float64 K, D, R, P, float32 L."""
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]], "<f8")
    D = np.zeros(5, "<f8")
    R = np.eye(3, dtype="<f8")
    P = np.array(
        [[intr["fx"], 0, intr["cx"], 0], [0, intr["fy"], intr["cy"], 0], [0, 0, 1, 0]], "<f8"
    )
    nl = 0 if L is None else 12
    head = struct.pack("<11i", *version, 0, intr["width"], intr["height"], 9, 5, 9, 12, nl)
    body = K.tobytes() + D.tobytes() + R.tobytes() + P.tobytes()
    if L is not None:
        body += np.asarray(L[:3, :4], "<f4").tobytes()
    return head + body


def float_calibration_blob(intr: dict, L: np.ndarray, with_size: bool) -> bytes:
    vals = [intr["fx"], intr["fy"], intr["cx"], intr["cy"]]
    if with_size:
        vals += [intr["width"], intr["height"]]
    return np.asarray([*vals, *L[:3, :4].ravel()], "<f4").tobytes()


def rvl_encode(depth: np.ndarray) -> bytes:
    """DEPTHRVL: the RVL code written from its description (Wilson 2017)."""
    flat = depth.astype(np.int64).ravel()
    nibbles: list[int] = []

    def vle(value: int) -> None:
        while True:
            part = value & 7
            value >>= 3
            nibbles.append(part | (8 if value else 0))
            if not value:
                return

    i, n, prev = 0, len(flat), 0
    while i < n:
        z = 0
        while i < n and flat[i] == 0:
            z += 1
            i += 1
        vle(z)
        j = i
        while j < n and flat[j] != 0:
            j += 1
        vle(j - i)
        for k in range(i, j):
            delta = int(flat[k]) - prev
            vle((delta << 1) ^ (delta >> 63) if delta < 0 else delta << 1)
            prev = int(flat[k])
        i = j
    while len(nibbles) % 8:
        nibbles.append(0)
    words = []
    for k in range(0, len(nibbles), 8):
        w = 0
        for nb in nibbles[k : k + 8]:
            w = (w << 4) | nb
        words.append(w)
    h, w_ = depth.shape
    return b"DEPTHRVL" + struct.pack("<II", w_, h) + np.asarray(words, "<u4").tobytes()


def jpeg(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def png(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


def rot(yaw: float, pitch: float = 0.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zy", [yaw, pitch], degrees=True).as_matrix()
    return T


W, H = 16, 12
INTR = {"width": W, "height": H, "fx": 14.0, "fy": 13.5, "cx": 7.5, "cy": 5.5}


def local_transform() -> np.ndarray:
    L = rot(0, -3.4) @ O
    L[:3, 3] = [0.06, 0.0, 0.43]
    return L


def node_images(nid: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(nid)
    rgb = rng.integers(0, 255, (H, W, 3)).astype(np.uint8)
    depth = rng.integers(500, 4000, (H, W)).astype(np.uint16)
    depth[rng.random((H, W)) < 0.2] = 0
    return rgb, depth


def build(
    path: Path,
    version: str = "0.20.16",
    *,
    ids=(1, 2, 10),
    optimised: bool = True,
    depth_codec: str = "png",
    drop_depth: tuple[int, ...] = (),
    links: bool = True,
) -> dict:
    """Write a database; returns what went in (odometry, optimised poses, L, images)."""
    v = tuple(int(x) for x in version.split("."))
    con = sqlite3.connect(path)
    for sql in schema(version):
        con.execute(sql)
    L = local_transform()
    truth: dict = {"odom": {}, "opt": {}, "rgb": {}, "depth": {}, "jpeg": {}, "L": L}
    for k, nid in enumerate(ids):
        odom = rot(15 * k)
        odom[:3, 3] = [0.5 * k, 0.1 * k, 0.0]
        opt = rot(15 * k + 2)
        opt[:3, 3] = [0.5 * k + 0.05, 0.1 * k - 0.02, 0.0]
        truth["odom"][nid], truth["opt"][nid] = odom, opt
        rgb, depth = node_images(nid)
        truth["rgb"][nid], truth["depth"][nid] = rgb, depth
        truth["jpeg"][nid] = jpeg(rgb)
        con.execute(
            "INSERT INTO Node (id, map_id, weight, stamp, pose, label) VALUES (?, 0, 1, ?, ?, ?)",
            (nid, 100.0 + k, transform_blob(odom), None),
        )
        if v >= (0, 18, 0):
            calib = camera_model_blob(INTR, L, v)
        else:
            calib = float_calibration_blob(INTR, L, with_size=v >= (0, 11, 2))
        dblob = None
        if nid not in drop_depth:
            dblob = rvl_encode(depth) if depth_codec == "rvl" else png(depth)
        con.execute(
            "INSERT INTO Data (id, image, depth, calibration) VALUES (?, ?, ?, ?)",
            (nid, truth["jpeg"][nid], dblob, calib),
        )
    if links:
        info_cols = "information_matrix" if v >= (0, 13, 0) else "rot_variance, trans_variance"
        for a, b, t in zip(ids[:-1], ids[1:], [0] * (len(ids) - 1)):
            T = np.linalg.inv(truth["odom"][a]) @ truth["odom"][b]
            vals = (np.eye(6).tobytes(),) if v >= (0, 13, 0) else (0.01, 0.01)
            con.execute(
                f"INSERT INTO Link (from_id, to_id, type, {info_cols}, transform) VALUES "
                f"(?, ?, ?, {', '.join('?' * len(vals))}, ?)",
                (a, b, t, *vals, transform_blob(T)),
            )
        T = np.linalg.inv(truth["opt"][ids[-1]]) @ truth["opt"][ids[0]]
        vals = (np.eye(6).tobytes(),) if v >= (0, 13, 0) else (0.01, 0.01)
        con.execute(
            f"INSERT INTO Link (from_id, to_id, type, {info_cols}, transform) VALUES "
            f"(?, ?, 1, {', '.join('?' * len(vals))}, ?)",
            (ids[-1], ids[0], *vals, transform_blob(T)),
        )
    if v >= (0, 16, 0) and optimised:
        opt_ids = np.asarray(ids, np.int32).reshape(1, -1)
        opt_poses = np.concatenate([truth["opt"][n][:3] for n in ids]).astype(np.float32)
        con.execute(
            "INSERT INTO Admin (version, opt_ids, opt_poses) VALUES (?, ?, ?)",
            (version, compress(opt_ids), compress(opt_poses)),
        )
    else:
        con.execute("INSERT INTO Admin (version) VALUES (?)", (version,))
    con.commit()
    con.close()
    return truth
