"""ROS bag importer: ``semloc import rosbag BAG OUT --rgb T --depth T --camera-info T
[--odom T | --tf PARENT:CHILD]``, extra ``semloc[rosbag]`` (the ``rosbags`` package).

BAG is a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` with sqlite3 or
mcap storage) or a single ``.db3`` / ``.mcap`` file. Messages read:

* ``sensor_msgs/Image`` colour (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG bytes, kept as they are);
* depth as ``sensor_msgs/Image`` ``16UC1`` / ``mono16`` (millimetres) or ``32FC1``
  (metres), or ``CompressedImage`` from ``compressed_depth_image_transport`` (a 12-byte
  header then a PNG: 16-bit millimetres, or 32-bit inverse depth ``a / (v - b)``); depth
  is taken as registered to the colour camera;
* ``sensor_msgs/CameraInfo``: the first message gives width, height and K;
* poses: ``--odom`` (``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped`` or
  ``PoseWithCovarianceStamped``; the pose of its child frame, followed by the
  ``/tf_static`` transform from that frame to the colour image's frame when the bag has
  one), or ``--tf PARENT:CHILD`` (the transform chain from ``/tf`` and ``/tf_static``,
  CHILD normally the colour image's optical frame). Poses are interpolated to each image
  stamp (linear in translation, spherical in rotation) between the two samples around
  it, if neither is more than 0.5 s away.

Colour and depth are paired by header stamp within ``max_dt`` (0.02 s), as TUM's
``associate.py`` does; colour frames without a depth or a pose are skipped and counted.
Without ``--rgb`` the command lists the bag's topics with their types and counts.
"""

from __future__ import annotations

import io
import logging
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DependencyError, FormatError, InputError
from ..io.poses import quat_to_matrix
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan
from .tum import associate

log = logging.getLogger(__name__)

MAX_DT = 0.02
MAX_POSE_GAP = 0.5
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
ODOM_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
TF_TYPE = "tf2_msgs/msg/TFMessage"


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise DependencyError(
            "reading ROS bags needs rosbags: pip install 'semloc[rosbag]'"
        ) from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


class _Bag:
    """An open bag; errors of the reader become FormatError naming the bag."""

    def __init__(self, path: Path) -> None:
        AnyReader, typestore = _rosbags()
        self.path = Path(path)
        try:
            self.reader = AnyReader([self.path], default_typestore=typestore)
            self.reader.open()
        except FileNotFoundError as exc:
            raise FormatError(f"not a ROS bag ({_first(exc)})", self.path) from None
        except Exception as exc:  # rosbags raises its own error classes, and others on junk
            raise FormatError(f"not a readable ROS bag ({_first(exc)})", self.path) from None

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # pragma: no cover - closing a broken reader
            pass

    def topics(self) -> dict[str, tuple[str, int]]:
        out: dict[str, tuple[str, int]] = {}
        for c in self.reader.connections:
            typ, n = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (typ, n + int(c.msgcount))
        return out

    def messages(self, topics: set[str]):
        conns = [c for c in self.reader.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, t, raw in self.reader.messages(connections=conns):
                try:
                    msg = self.reader.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    raise FormatError(
                        f"{conn.topic}: cannot decode a {conn.msgtype} message ({_first(exc)})",
                        self.path,
                    ) from None
                yield conn.topic, conn.msgtype, t, msg
        except FormatError:
            raise
        except Exception as exc:
            raise FormatError(f"cannot read messages ({_first(exc)})", self.path) from None


def _first(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0][:200] if text else type(exc).__name__) or type(exc).__name__


def list_topics(path: Path) -> list[dict[str, Any]]:
    """[{topic, type, count}] of a bag, by topic name."""
    path = Path(path)
    if not path.exists():
        raise FormatError("source not found", path)
    bag = _Bag(path)
    try:
        return [
            {"topic": t, "type": typ, "count": n} for t, (typ, n) in sorted(bag.topics().items())
        ]
    finally:
        bag.close()


# ------------------------------------------------------------------------------ stamps


def _stamp(msg: Any) -> float:
    st = msg.header.stamp
    sec = getattr(st, "sec", None)
    if sec is None:
        sec = getattr(st, "secs", 0)
    nsec = getattr(st, "nanosec", None)
    if nsec is None:
        nsec = getattr(st, "nsecs", 0)
    return float(sec) + float(nsec) * 1e-9


def _pose_matrix(position: Any, orientation: Any, where: str, path: Path) -> np.ndarray:
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], float)
    t = np.array([position.x, position.y, position.z], float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or not np.isfinite(t).all() or abs(n - 1) > 1e-2:
        raise FormatError(f"{where}: not a pose (quaternion norm {n:.4f})", path)
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q / n)
    T[:3, 3] = t
    return T


# ------------------------------------------------------------------------- TF buffer


class PoseSeries:
    """Timed poses (4x4) of one frame, interpolated to any stamp inside their span."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.T: list[np.ndarray] = []

    def add(self, t: float, T: np.ndarray) -> None:
        self.t.append(t)
        self.T.append(T)

    def at(self, t: float, max_gap: float = MAX_POSE_GAP) -> np.ndarray | None:
        """The pose at ``t``: linear / spherical interpolation between the samples
        around it, None outside the span or across a gap of more than ``max_gap``."""
        from scipy.spatial.transform import Rotation, Slerp

        if not self.t:
            return None
        ts = np.asarray(self.t)
        order = np.argsort(ts, kind="stable")
        ts = ts[order]
        j = int(np.searchsorted(ts, t))
        if j < len(ts) and ts[j] == t:
            return self.T[order[j]].copy()
        if j == 0 or j == len(ts):
            return None
        t0, t1 = ts[j - 1], ts[j]
        if t - t0 > max_gap or t1 - t > max_gap:
            return None
        A, B = self.T[order[j - 1]], self.T[order[j]]
        a = (t - t0) / (t1 - t0)
        rots = Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]]))
        out = np.eye(4)
        out[:3, :3] = Slerp([0.0, 1.0], rots)([a]).as_matrix()[0]
        out[:3, 3] = (1 - a) * A[:3, 3] + a * B[:3, 3]
        return out


class TfBuffer:
    """/tf and /tf_static transforms (parent -> child edges), looked up at a stamp."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, tuple[str, PoseSeries]] = {}

    def add(self, msg: Any, static: bool, path: Path) -> None:
        for tr in msg.transforms:
            parent = tr.header.frame_id.lstrip("/")
            child = tr.child_frame_id.lstrip("/")
            T = _pose_matrix(tr.transform.translation, tr.transform.rotation, "tf", path)
            if static:
                self.static[child] = (parent, T)
            else:
                if child not in self.dynamic:
                    self.dynamic[child] = (parent, PoseSeries())
                self.dynamic[child][1].add(_stamp(tr), T)

    def _parent(self, frame: str, t: float) -> tuple[str, np.ndarray | None] | None:
        if frame in self.static:
            return self.static[frame]
        if frame in self.dynamic:
            parent, series = self.dynamic[frame]
            return parent, series.at(t)
        return None

    def _to_root(self, frame: str, t: float) -> tuple[list[str], list[np.ndarray | None]]:
        chain, mats = [frame], []
        seen = {frame}
        while True:
            up = self._parent(chain[-1], t)
            if up is None:
                return chain, mats
            parent, T = up
            if parent in seen:
                return chain, mats
            seen.add(parent)
            chain.append(parent)
            mats.append(T)

    def lookup(self, parent: str, child: str, t: float) -> np.ndarray | None:
        """T_parent_child at ``t``, or None (not connected, or no sample near ``t``)."""
        ca, ma = self._to_root(child, t)
        pa, mp = self._to_root(parent, t)
        common = next((f for f in ca if f in set(pa)), None)
        if common is None:
            return None

        def up_to(chain: list[str], mats: list[np.ndarray | None]) -> np.ndarray | None:
            T = np.eye(4)
            for k in range(chain.index(common)):
                if mats[k] is None:
                    return None
                T = mats[k] @ T
            return T

        root_child, root_parent = up_to(ca, ma), up_to(pa, mp)
        if root_child is None or root_parent is None:
            return None
        return np.linalg.inv(root_parent) @ root_child

    def connected(self, parent: str, child: str) -> bool:
        ca, _ = self._to_root(child, 0.0)
        pa, _ = self._to_root(parent, 0.0)
        return bool(set(ca) & set(pa))


# ---------------------------------------------------------------------------- images


def _raw_image(msg: Any, where: str, path: Path) -> tuple[str, np.ndarray]:
    """(encoding, array) of a sensor_msgs/Image, rows taken at its ``step``."""
    enc = str(msg.encoding).lower()
    chans = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3,
             "16uc1": 1, "mono16": 1, "32fc1": 1}.get(enc)  # fmt: skip
    if chans is None:
        raise FormatError(f"{where}: image encoding {msg.encoding!r} is not supported", path)
    dtype = np.dtype(
        np.uint8 if enc.endswith("8") or enc in ("8uc1", "8uc3") else
        np.uint16 if enc in ("16uc1", "mono16") else np.float32
    )  # fmt: skip
    dtype = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    row = w * chans * dtype.itemsize
    if h <= 0 or w <= 0 or step < row or len(data) < step * (h - 1) + row:
        raise FormatError(
            f"{where}: {h}x{w} {msg.encoding} image with step {step} holds {len(data)} bytes",
            path,
        )
    buf = np.frombuffer(data[: step * h].ljust(step * h, b"\0"), np.uint8).reshape(h, step)
    arr = buf[:, :row].copy().view(dtype).reshape(h, w, chans) if chans > 1 else (
        buf[:, :row].copy().view(dtype).reshape(h, w)
    )  # fmt: skip
    return enc, arr.astype(dtype.newbyteorder("="))


def _rgb(msg: Any, msgtype: str, where: str, path: Path) -> tuple[bytes | np.ndarray, str]:
    """(JPEG/PNG bytes or an (H, W, 3) uint8 array, file suffix) of a colour message."""
    if msgtype.endswith("CompressedImage"):
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        if data[:3] == b"\xff\xd8\xff":
            return data, ".jpg"
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return data, ".png"
        raise FormatError(f"{where}: compressed image is neither JPEG nor PNG", path)
    enc, arr = _raw_image(msg, where, path)
    if enc in ("mono8", "8uc1"):
        arr = np.repeat(arr[..., None], 3, axis=2)
    elif enc in ("bgr8", "bgra8", "8uc3"):
        arr = arr[..., [2, 1, 0]]
    elif enc in ("rgb8", "rgba8"):
        arr = arr[..., :3]
    else:
        raise FormatError(f"{where}: {msg.encoding!r} is not a colour encoding", path)
    return np.ascontiguousarray(arr.astype(np.uint8)), ".png"


def _metres_to_mm(m: np.ndarray) -> np.ndarray:
    mm = np.where(np.isfinite(m) & (m > 0), np.rint(m * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def _depth(msg: Any, msgtype: str, where: str, path: Path) -> np.ndarray:
    """(H, W) uint16 millimetres of a depth message."""
    from PIL import Image

    if msgtype.endswith("CompressedImage"):
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        fmt = str(msg.format).lower()
        if "compresseddepth" not in fmt or "rvl" in fmt:
            raise FormatError(
                f"{where}: compressed depth format {msg.format!r} not supported", path
            )
        if len(data) < 12:
            raise FormatError(f"{where}: compressed depth too short", path)
        _, a, b = struct.unpack_from("<iff", data, 0)
        try:
            with Image.open(io.BytesIO(data[12:])) as im:
                im.load()
                v = np.asarray(im)
        except Exception as exc:
            raise FormatError(f"{where}: cannot decode ({type(exc).__name__})", path) from None
        if "32fc1" in fmt:
            v = v.astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                m = np.where(v > 0, a / (v - b), 0.0)
            return _metres_to_mm(m)
        if v.ndim != 2:
            raise FormatError(f"{where}: compressed depth is not single-channel", path)
        return np.clip(v, 0, 65535).astype(np.uint16)
    enc, arr = _raw_image(msg, where, path)
    if enc in ("16uc1", "mono16"):
        return arr.astype(np.uint16)
    if enc == "32fc1":
        return _metres_to_mm(arr.astype(np.float64))
    raise FormatError(f"{where}: depth encoding {msg.encoding!r} (16UC1 or 32FC1 expected)", path)


def _intrinsics(msg: Any, path: Path) -> dict[str, float]:
    K = getattr(msg, "k", None)
    if K is None:
        K = getattr(msg, "K", None)
    K = np.asarray(K, float).ravel() if K is not None else np.zeros(0)
    if K.size != 9 or not np.isfinite(K).all() or K[0] <= 0 or K[4] <= 0:
        raise FormatError("camera_info: K is not a camera matrix with fx, fy > 0", path)
    w, h = int(msg.width), int(msg.height)
    if w <= 0 or h <= 0:
        raise FormatError(f"camera_info: image size {w}x{h}", path)
    return {"width": w, "height": h, "fx": K[0], "fy": K[4], "cx": K[2], "cy": K[5]}


@register_importer
class RosbagImporter(Importer):
    name = "rosbag"
    options = frozenset({"rgb", "depth", "camera_info", "odom", "tf", "max_dt"})
    source_kind = "path"

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        for key in ("rgb", "depth", "camera_info"):
            if not opts.get(key):
                raise InputError(f"--{key.replace('_', '-')} TOPIC is needed")
        if bool(opts.get("odom")) == bool(opts.get("tf")):
            raise InputError("give one of --odom TOPIC or --tf PARENT:CHILD for the poses")
        tf_pair = None
        if opts.get("tf"):
            parts = str(opts["tf"]).split(":")
            if len(parts) != 2 or not all(p.strip() for p in parts):
                raise InputError(f"--tf must be PARENT:CHILD, found {opts['tf']!r}")
            tf_pair = (parts[0].strip().lstrip("/"), parts[1].strip().lstrip("/"))
        max_dt = float(opts.get("max_dt") or MAX_DT)
        if not max_dt > 0:
            raise InputError(f"--max-dt must be > 0, found {max_dt}")
        bag = _Bag(src)
        try:
            return self._build(bag, src, tmp, name, opts, tf_pair, max_dt)
        finally:
            bag.close()

    def _build(self, bag, src, tmp, name, opts, tf_pair, max_dt) -> ImportSummary:
        topics = bag.topics()
        want = {
            "rgb": (opts["rgb"], IMAGE_TYPES),
            "depth": (opts["depth"], IMAGE_TYPES),
            "camera_info": (opts["camera_info"], (INFO_TYPE,)),
        }
        if opts.get("odom"):
            want["odom"] = (opts["odom"], ODOM_TYPES)
        for key, (topic, types) in want.items():
            if topic not in topics:
                raise InputError(
                    f"--{key.replace('_', '-')}: no topic {topic!r} in the bag "
                    f"(it has {', '.join(sorted(topics)) or 'none'})",
                    src,
                )
            if topics[topic][0] not in types:
                raise InputError(
                    f"--{key.replace('_', '-')}: {topic} is {topics[topic][0]}, expected "
                    f"{' or '.join(types)}",
                    src,
                )
        read = {opts["rgb"], opts["depth"], opts["camera_info"]}
        tf_topics = {t for t, (typ, _) in topics.items() if typ == TF_TYPE}
        read |= tf_topics
        if opts.get("odom"):
            read.add(opts["odom"])
        stage = Path(tempfile.mkdtemp(prefix=".bag.", dir=tmp))
        try:
            return self._read(bag, src, tmp, stage, name, opts, tf_pair, max_dt, read)
        finally:
            shutil.rmtree(stage, ignore_errors=True)

    def _read(self, bag, src, tmp, stage, name, opts, tf_pair, max_dt, read) -> ImportSummary:
        from PIL import Image

        rgb_t, rgb_files, dep_t, dep_files = [], [], [], []
        intr = None
        rgb_frame = ""
        tf = TfBuffer()
        odom = PoseSeries()
        odom_child = ""
        for topic, msgtype, _t, msg in bag.messages(read):
            if topic == opts["camera_info"]:
                if intr is None:
                    intr = _intrinsics(msg, src)
            elif msgtype == TF_TYPE:
                tf.add(msg, topic.rstrip("/").endswith("tf_static"), src)
            elif topic == opts.get("odom"):
                if msgtype.endswith("Odometry"):
                    p = msg.pose.pose
                    odom_child = str(getattr(msg, "child_frame_id", "")).lstrip("/")
                elif msgtype.endswith("WithCovarianceStamped"):
                    p = msg.pose.pose
                else:
                    p = msg.pose
                odom.add(_stamp(msg), _pose_matrix(p.position, p.orientation, topic, src))
            if topic == opts["rgb"]:
                k = len(rgb_t)
                img, suffix = _rgb(msg, msgtype, f"{topic} message {k}", src)
                f = stage / f"rgb{k:06d}{suffix}"
                if isinstance(img, bytes):
                    f.write_bytes(img)
                else:
                    Image.fromarray(img).save(f)
                rgb_t.append(_stamp(msg))
                rgb_files.append(f)
                rgb_frame = rgb_frame or str(msg.header.frame_id).lstrip("/")
            elif topic == opts["depth"]:
                k = len(dep_t)
                d = _depth(msg, msgtype, f"{topic} message {k}", src)
                f = stage / f"depth{k:06d}.png"
                Image.fromarray(d).save(f)
                dep_t.append(_stamp(msg))
                dep_files.append(f)
        if intr is None:
            raise InputError(f"no message on {opts['camera_info']}", src)
        if not rgb_t:
            raise InputError(f"no message on {opts['rgb']}", src)
        extra: dict[str, Any] = {"bag": Path(src).name, "rgb": opts["rgb"], "depth": opts["depth"]}
        mount = None
        if tf_pair is None:
            extra["poses"] = f"odometry {opts['odom']}"
            if odom_child and rgb_frame and odom_child != rgb_frame:
                if tf.connected(odom_child, rgb_frame):
                    mount = tf.lookup(odom_child, rgb_frame, rgb_t[0])
                if mount is None:
                    log.warning(
                        "%s: no /tf_static from %s to %s: the odometry is taken as the "
                        "pose of the camera's optical frame",
                        src,
                        odom_child,
                        rgb_frame,
                    )
                else:
                    extra["camera_on_base"] = np.round(mount, 9).tolist()
        else:
            extra["poses"] = f"tf {tf_pair[0]} -> {tf_pair[1]}"
            if not tf.connected(*tf_pair):
                raise InputError(
                    f"--tf: no transform chain from {tf_pair[0]} to {tf_pair[1]} in the bag", src
                )
        pairs = associate(np.asarray(rgb_t), np.asarray(dep_t), max_dt)
        skipped = {"no_depth": len(rgb_t) - len(pairs), "no_pose": 0}
        frames = []
        for i, j in pairs:
            t = rgb_t[i]
            if tf_pair is None:
                T = odom.at(t)
                if T is not None and mount is not None:
                    T = T @ mount
            else:
                T = tf.lookup(tf_pair[0], tf_pair[1], t)
            if T is None:
                skipped["no_pose"] += 1
                continue
            frames.append(FrameFiles(stamp=t, pose=T, rgb=rgb_files[i], depth=dep_files[j]))
        frames = frames[:: opts["stride"]]
        if not frames:
            raise InputError(
                f"no colour frame has a depth image within {max_dt} s and a pose "
                f"({skipped['no_depth']} without depth, {skipped['no_pose']} without pose)",
                src,
            )
        return write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics=intr,
            depth_scale=float(opts.get("depth_scale") or 1000.0),
            cloud=None,
            voxel=opts["voxel"],
            link=opts["link"],
            skipped=skipped,
            extra=extra,
        )
