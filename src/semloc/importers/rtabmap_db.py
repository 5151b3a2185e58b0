"""RTAB-Map database importer: ``semloc import rtabmap-db rtabmap.db OUT``.

Reads the SQLite file RTAB-Map writes (its schema is public, ``DatabaseSchema.sql`` in
RTAB-Map's sources) without RTAB-Map:

* ``Admin.version``: the schema version. Versions 0.10.0 to 0.23.x are read; any other
  is refused with one line naming it.
* ``Node``: ``id``, ``map_id``, ``stamp`` and ``pose``, the odometry pose of the robot
  base, a 3x4 row-major float32 matrix (48 bytes).
* ``Admin.opt_ids`` / ``Admin.opt_poses`` (0.16.0 on): the optimised graph RTAB-Map
  saves with the map, zlib-compressed OpenCV matrices (int32 ids; N 3x4 float32 poses).
  They are used when present; otherwise the odometry poses, with a warning.
* ``Data``: ``image`` (JPEG or PNG bytes), ``depth`` (16-bit PNG in millimetres, a
  32-bit float image in metres stored as an 8-bit 4-channel PNG, or RTAB-Map's
  ``DEPTHRVL`` run-length code) and ``calibration``:

  - 0.18.0 on: one or more serialised camera models, each an int32 header
    ``[major, minor, patch, type, width, height, nK, nD, nR, nP, nL]`` (type 0 mono,
    1 stereo) followed by float64 K (3x3), D, R (3x3), P (3x4) and float32 local
    transform (3x4);
  - 0.11.2 to 0.17.x: per camera 18 float32 ``fx fy cx cy width height`` + local
    transform (3x4); a stereo camera 17 or 19 floats;
  - 0.10.0 to 0.11.1: per camera 16 float32 ``fx fy cx cy`` + local transform.

  The local transform is the optical camera's pose on the base, so a frame's camera
  pose is ``P_base @ local_transform``.
* ``Link`` (with ``links=True``): ``from_id``, ``to_id``, ``type`` (0 neighbour, 1 global
  loop closure, 2 local space, 3 local time, 4 user, 5 virtual, 6 merged neighbour,
  7 pose prior, 8 landmark, 9 gravity) and the 3x4 float32 ``transform``, written to
  ``links.json`` in the scan folder.

Nodes without an image, depth, calibration or pose are skipped and counted; stereo and
multi-camera nodes are skipped (no depth image to back-project). The cloud is
back-projected from the depth images and voxel-downsampled, as ``import tum`` does.
"""

from __future__ import annotations

import io
import logging
import shutil
import sqlite3
import struct
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.atomic import write_json
from ..io.images import image_size
from ..io.poses import check_pose
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan
from .rtabmap import OPTICAL

log = logging.getLogger(__name__)

OLDEST = (0, 10, 0)
NEWEST = (0, 23)  # any patch of 0.23
LINK_TYPES = (
    "neighbor", "global_closure", "local_space_closure", "local_time_closure",
    "user_closure", "virtual_closure", "neighbor_merged", "pose_prior", "landmark",
    "gravity",
)  # fmt: skip
#: OpenCV matrix type codes (depth + 8 * (channels - 1)) -> numpy dtype
_CV_DEPTHS = {0: np.uint8, 1: np.int8, 2: np.uint16, 3: np.int16, 4: np.int32, 5: np.float32,
              6: np.float64}  # fmt: skip


def parse_version(text: Any, path: Path) -> tuple[int, int, int]:
    """(major, minor, patch) of ``Admin.version``; FormatError naming it when it is not
    a version or not one this reader knows."""
    try:
        parts = tuple(int(p) for p in str(text).strip().split("."))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 0:
        raise FormatError(f"RTAB-Map database version {text!r} is not a version", path)
    if parts < OLDEST or parts[:2] > NEWEST:
        raise FormatError(
            f"RTAB-Map database schema version {text} is not supported "
            f"(known: {'.'.join(map(str, OLDEST))} to {NEWEST[0]}.{NEWEST[1]}.x)",
            path,
        )
    return parts  # type: ignore[return-value]


def transform_from_blob(blob: bytes | None, path: Path, where: str) -> np.ndarray | None:
    """4x4 from a 48-byte 3x4 row-major float32 transform blob (None for none)."""
    if blob is None or len(blob) == 0:
        return None
    if len(blob) != 48:
        raise FormatError(f"{where}: transform blob of {len(blob)} bytes, expected 48", path)
    m = np.frombuffer(blob, "<f4").astype(np.float64).reshape(3, 4)
    if not np.isfinite(m).all():
        return None
    if not m.any():  # RTAB-Map's null transform
        return None
    return check_pose(_orthonormal(m), path, where, tol=1e-2)


def _orthonormal(m: np.ndarray) -> np.ndarray:
    """3x4 with its rotation replaced by the nearest rotation (float32 round-off)."""
    u, _, vt = np.linalg.svd(m[:, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        return m  # not a rotation: let check_pose say so
    if np.abs(r - m[:, :3]).max() > 1e-2:
        return m
    out = m.copy()
    out[:, :3] = r
    return out


def uncompress_data(blob: bytes, path: Path, what: str) -> np.ndarray:
    """An OpenCV matrix compressed by RTAB-Map: zlib stream + int32 rows, cols, type."""
    if blob is None or len(blob) < 12:
        raise FormatError(f"{what}: compressed data too short", path)
    rows, cols, cvtype = struct.unpack_from("<iii", blob, len(blob) - 12)
    depth, channels = cvtype & 7, (cvtype >> 3) + 1
    if rows < 0 or cols < 0 or depth not in _CV_DEPTHS or channels > 4:
        raise FormatError(f"{what}: bad matrix header {rows}x{cols} type {cvtype}", path)
    dtype = np.dtype(_CV_DEPTHS[depth]).newbyteorder("<")
    want = rows * cols * channels * dtype.itemsize
    if want > 1 << 31:
        raise FormatError(f"{what}: matrix of {want} bytes", path)
    try:
        raw = zlib.decompress(blob[:-12])
    except zlib.error as exc:
        raise FormatError(f"{what}: not zlib data ({exc})", path) from None
    if len(raw) != want:
        raise FormatError(f"{what}: {len(raw)} bytes for a {rows}x{cols} matrix", path)
    return np.frombuffer(raw, dtype).reshape(rows, cols * channels)


def decode_rvl(blob: bytes, path: Path, what: str) -> np.ndarray:
    """RTAB-Map's ``DEPTHRVL`` depth: magic, uint32 cols, rows, then the RVL code of
    Wilson (2017): nibbles (3 value bits + a continuation bit, low bits first) packed
    8 to a little-endian 32-bit word, high nibble first, coding runs of zeros, runs of
    non-zeros and the zigzag-coded differences of the non-zero values."""
    if len(blob) < 16 or blob[:8] != b"DEPTHRVL":
        raise FormatError(f"{what}: not DEPTHRVL data", path)
    cols, rows = struct.unpack_from("<II", blob, 8)
    n = cols * rows
    if n > 1 << 26:
        raise FormatError(f"{what}: RVL image {cols}x{rows} too large", path)
    payload = blob[16:]
    words = np.frombuffer(payload[: len(payload) // 4 * 4], "<u4")
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nib = ((words[:, None] >> shifts[None, :]) & 0xF).ravel().astype(np.int64)
    ends = np.flatnonzero((nib & 8) == 0)
    if len(ends) == 0:
        raise FormatError(f"{what}: RVL data holds no value", path)
    nib = nib[: ends[-1] + 1]
    starts = np.concatenate([[0], ends[:-1] + 1])
    if (ends - starts).max() > 10:
        raise FormatError(f"{what}: RVL value too long", path)
    group = np.repeat(np.arange(len(starts)), ends - starts + 1)
    shift = 3 * (np.arange(len(nib)) - starts[group])
    vals = np.add.reduceat((nib & 7) << shift, starts)
    out = np.zeros(n, np.uint16)
    pos_out, idx = 0, 0
    runs_at, runs_len, delta_idx = [], [], []
    while pos_out < n:
        if idx + 2 > len(vals):
            raise FormatError(f"{what}: RVL data ends early", path)
        zeros, nonzeros = int(vals[idx]), int(vals[idx + 1])
        idx += 2
        pos_out += zeros
        if pos_out + nonzeros > n or idx + nonzeros > len(vals):
            raise FormatError(f"{what}: RVL runs exceed the {cols}x{rows} image", path)
        if nonzeros:
            runs_at.append(pos_out)
            runs_len.append(nonzeros)
            delta_idx.append(idx)
        idx += nonzeros
        pos_out += nonzeros
        if zeros == 0 and nonzeros == 0 and pos_out < n:
            raise FormatError(f"{what}: RVL run of length 0", path)
    if runs_at:
        take = np.concatenate([np.arange(i, i + k) for i, k in zip(delta_idx, runs_len)])
        p = vals[take]
        delta = (p >> 1) ^ -(p & 1)
        values = np.cumsum(delta) & 0xFFFF
        where = np.concatenate([np.arange(a, a + k) for a, k in zip(runs_at, runs_len)])
        out[where] = values.astype(np.uint16)
    return out.reshape(rows, cols)


def decode_depth(blob: bytes, path: Path, what: str) -> np.ndarray:
    """(H, W) uint16 millimetres from a Data.depth blob."""
    if blob[:8] == b"DEPTHRVL":
        return decode_rvl(blob, path, what)
    from PIL import Image

    try:
        with Image.open(io.BytesIO(blob)) as im:
            im.load()
            arr = np.asarray(im)
    except Exception as exc:
        raise FormatError(
            f"{what}: cannot decode depth image ({type(exc).__name__})", path
        ) from None
    if arr.ndim == 3 and arr.shape[2] == 4 and arr.dtype == np.uint8:
        # a float32 image in metres, stored as 8-bit BGRA: the PNG holds RGBA
        bgra = np.ascontiguousarray(arr[..., [2, 1, 0, 3]])
        metres = bgra.view("<f4")[..., 0]
        mm = np.where(np.isfinite(metres) & (metres > 0), np.rint(metres * 1000.0), 0)
        return np.clip(mm, 0, 65535).astype(np.uint16)
    if arr.ndim != 2 or arr.dtype not in (np.uint16, np.int32, np.uint8):
        raise FormatError(f"{what}: depth is {arr.dtype} {arr.shape}, expected 16-bit", path)
    return np.clip(arr, 0, 65535).astype(np.uint16)


def parse_calibration(
    blob: bytes, version: tuple[int, int, int], path: Path, what: str
) -> tuple[str, list[tuple[dict[str, float], np.ndarray | None]]]:
    """(kind, cameras) of a Data.calibration blob: kind ``mono`` or ``stereo``; each
    camera (intrinsics width height fx fy cx cy, 4x4 local transform or None)."""
    cams: list[tuple[dict[str, float], np.ndarray | None]] = []
    if version >= (0, 18, 0):
        pos = 0
        kind = "mono"
        while pos < len(blob):
            if len(blob) - pos < 44:
                raise FormatError(f"{what}: calibration header cut short", path)
            h = struct.unpack_from("<11i", blob, pos)
            if h[3] == 1:
                return "stereo", []
            if h[3] != 0:
                raise FormatError(f"{what}: unknown calibration type {h[3]}", path)
            nk, nd, nr, np_, nl = h[6:11]
            if nk not in (0, 9) or nr not in (0, 9) or np_ not in (0, 12) or nl not in (0, 12):
                raise FormatError(f"{what}: calibration sizes {h[6:11]} not 3x3/3x4", path)
            if not 0 <= nd <= 16:
                raise FormatError(f"{what}: {nd} distortion coefficients", path)
            pos += 44
            need = 8 * (nk + nd + nr + np_) + 4 * nl
            if len(blob) - pos < need:
                raise FormatError(f"{what}: calibration data cut short", path)
            K = np.frombuffer(blob, "<f8", nk, pos) if nk else None
            pos += 8 * (nk + nd + nr)
            P = np.frombuffer(blob, "<f8", np_, pos) if np_ else None
            pos += 8 * np_
            L = None
            if nl:
                L = np.frombuffer(blob, "<f4", 12, pos).astype(np.float64).reshape(3, 4)
            pos += 4 * nl
            src = (
                K if K is not None else (P[[0, 1, 2, 4, 5, 6, 8, 9, 10]] if P is not None else None)
            )
            if src is None:
                raise FormatError(f"{what}: calibration without K or P", path)
            fx, cx, fy, cy = float(src[0]), float(src[2]), float(src[4]), float(src[5])
            intr = {"width": h[4], "height": h[5], "fx": fx, "fy": fy, "cx": cx, "cy": cy}
            cams.append((intr, _local(L, path, what)))
        return kind, cams
    floats = np.frombuffer(blob[: len(blob) // 4 * 4], "<f4").astype(np.float64)
    if len(blob) % 4:
        raise FormatError(f"{what}: calibration of {len(blob)} bytes", path)
    per = 18 if version >= (0, 11, 2) else 16
    if len(floats) in (17, 19) and len(floats) % per:
        return "stereo", []
    if len(floats) == 0 or len(floats) % per:
        raise FormatError(
            f"{what}: calibration of {len(floats)} floats, expected a multiple of {per}", path
        )
    for k in range(0, len(floats), per):
        v = floats[k : k + per]
        intr = {"fx": v[0], "fy": v[1], "cx": v[2], "cy": v[3]}
        if per == 18:
            # 0 x 0: the size is unknown (filled from the decoded image below)
            if not all(np.isfinite(v[4:6])) or not all(x == 0 or 1 <= x <= 100000 for x in v[4:6]):
                raise FormatError(f"{what}: image size {v[4]} x {v[5]} is not 0 or 1..100000",
                                  path)  # fmt: skip
            intr["width"], intr["height"] = int(v[4]), int(v[5])
        cams.append((intr, _local(v[per - 12 :].reshape(3, 4), path, what)))
    return "mono", cams


def _local(L: np.ndarray | None, path: Path, what: str) -> np.ndarray | None:
    if L is None or not np.isfinite(L).all() or not L.any():
        return None
    return check_pose(_orthonormal(L), path, f"{what}: local transform", tol=1e-2)


def _connect(path: Path) -> sqlite3.Connection:
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        # text that is not UTF-8 (a damaged file) reads with replacement characters
        con.text_factory = lambda b: b.decode("utf-8", "replace")
        con.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except _DB_ERRORS as exc:
        raise FormatError(f"not an SQLite database ({_why(exc)})", path) from None
    return con


#: what reading a damaged SQLite file can raise
_DB_ERRORS = (sqlite3.Error, ValueError, OverflowError, MemoryError)


def _why(exc: BaseException) -> str:
    if isinstance(exc, UnicodeDecodeError):
        return "damaged: text that is not UTF-8"
    text = str(exc).strip().splitlines()
    return text[0][:200] if text and text[0] else type(exc).__name__


def _columns(con: sqlite3.Connection, table: str, path: Path) -> set[str]:
    try:
        return {row[1] for row in con.execute(f"PRAGMA table_info({table})")}
    except _DB_ERRORS as exc:
        raise FormatError(f"cannot read ({_why(exc)})", path) from None


class RtabmapDatabase:
    """Read access to an RTAB-Map database; every method raises FormatError naming it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.con = _connect(self.path)
        tables = {r[0] for r in self._all("SELECT name FROM sqlite_master")}
        missing = {"Admin", "Node", "Data"} - tables
        if missing:
            raise FormatError(
                f"not an RTAB-Map database (no {', '.join(sorted(missing))} table)", self.path
            )
        self.tables = tables
        row = self._one("SELECT version FROM Admin")
        if row is None:
            raise FormatError("not an RTAB-Map database (Admin holds no version)", self.path)
        self.version_text = str(row[0])
        self.version = parse_version(row[0], self.path)

    def _one(self, sql: str, args: tuple = ()):
        try:
            return self.con.execute(sql, args).fetchone()
        except _DB_ERRORS as exc:
            raise FormatError(f"cannot read ({_why(exc)})", self.path) from None

    def _all(self, sql: str, args: tuple = ()):
        try:
            return self.con.execute(sql, args).fetchall()
        except _DB_ERRORS as exc:
            raise FormatError(f"cannot read ({_why(exc)})", self.path) from None

    def nodes(self) -> list[tuple[int, int, float, np.ndarray | None]]:
        """(id, map_id, stamp, odometry base pose 4x4 or None), by id."""
        out = []
        for nid, map_id, stamp, blob in self._all(
            "SELECT id, map_id, stamp, pose FROM Node ORDER BY id"
        ):
            if not isinstance(nid, int):
                raise FormatError(f"Node id {nid!r} is not an integer", self.path)
            what = f"Node {nid} pose"
            T = transform_from_blob(_bytes(blob, self.path, what), self.path, what)
            t = float(stamp) if isinstance(stamp, int | float) else 0.0
            out.append((nid, int(map_id) if isinstance(map_id, int) else 0, t, T))
        return out

    def optimised_poses(self) -> dict[int, np.ndarray] | None:
        """id -> optimised base pose from Admin.opt_ids / opt_poses, or None."""
        cols = _columns(self.con, "Admin", self.path)
        if not {"opt_ids", "opt_poses"} <= cols:
            return None
        row = self._one("SELECT opt_ids, opt_poses FROM Admin")
        if row is None or not row[0] or not row[1]:
            return None
        ids = uncompress_data(
            _bytes(row[0], self.path, "Admin.opt_ids"), self.path, "Admin.opt_ids"
        ).reshape(-1)
        poses = uncompress_data(
            _bytes(row[1], self.path, "Admin.opt_poses"), self.path, "Admin.opt_poses"
        )
        flat = np.asarray(poses, np.float64).reshape(-1)
        if flat.size != 12 * len(ids):
            raise FormatError(
                f"Admin.opt_poses holds {flat.size} values for {len(ids)} opt_ids", self.path
            )
        out = {}
        for k, (nid, m) in enumerate(zip(ids, flat.reshape(-1, 3, 4))):
            out[int(nid)] = check_pose(_orthonormal(m), self.path, f"Admin.opt_poses[{k}]", 1e-2)
        return out

    def data(self, nid: int) -> tuple[bytes | None, bytes | None, bytes | None]:
        row = self._one("SELECT image, depth, calibration FROM Data WHERE id = ?", (nid,))
        if row is None:
            return None, None, None
        what = f"Data {nid}"
        return tuple(_bytes(v, self.path, what) for v in row)  # type: ignore[return-value]

    def links(self) -> list[dict[str, Any]]:
        if "Link" not in self.tables:
            return []
        out = []
        for a, b, t, blob in self._all(
            "SELECT from_id, to_id, type, transform FROM Link ORDER BY from_id, to_id"
        ):
            what = f"Link {a}->{b} transform"
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in (a, b)):
                raise FormatError(f"Link {a!r}->{b!r}: node ids must be integers", self.path)
            T = transform_from_blob(_bytes(blob, self.path, what), self.path, what)
            kind = LINK_TYPES[t] if isinstance(t, int) and 0 <= t < len(LINK_TYPES) else str(t)
            out.append(
                {
                    "from": int(a),
                    "to": int(b),
                    "type": kind,
                    "transform": None if T is None else np.round(T, 9).tolist(),
                }
            )
        return out


def _bytes(v: Any, path: Path, what: str) -> bytes | None:
    if v is None:
        return None
    if isinstance(v, bytes | bytearray | memoryview):
        return bytes(v)
    raise FormatError(f"{what}: expected a blob, found {type(v).__name__}", path)


@register_importer
class RtabmapDbImporter(Importer):
    name = "rtabmap-db"
    options = frozenset({"links"})
    source_kind = "file"

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        db = RtabmapDatabase(src)
        nodes = db.nodes()
        if not nodes:
            raise InputError("the database holds no nodes", src)
        opt = db.optimised_poses()
        if opt is None:
            log.warning(
                "%s: no optimised poses (Admin.opt_poses; saved when RTAB-Map closes the "
                "map): using the odometry poses of Node.pose",
                src,
            )
        skipped = {
            "no_pose": 0,
            "no_image": 0,
            "no_depth": 0,
            "no_calibration": 0,
            "stereo": 0,
            "multi_camera": 0,
        }
        stage = Path(tempfile.mkdtemp(prefix=".blobs.", dir=tmp))
        frames: list[FrameFiles] = []
        node_ids: list[int] = []
        intr0: dict[str, float] | None = None
        for k, (nid, _map_id, stamp, odom) in enumerate(nodes):
            if k % opts["stride"]:
                continue
            base = opt.get(nid) if opt is not None else odom
            if base is None:
                skipped["no_pose"] += 1
                continue
            image, depth, calib = db.data(nid)
            if not image:
                skipped["no_image"] += 1
                continue
            if not depth:
                skipped["no_depth"] += 1
                continue
            if not calib:
                skipped["no_calibration"] += 1
                continue
            what = f"node {nid}"
            kind, cams = parse_calibration(calib, db.version, src, what)
            if kind == "stereo":
                skipped["stereo"] += 1
                continue
            if len(cams) != 1:
                skipped["multi_camera"] += 1
                continue
            intr, local = cams[0]
            rgb_path = stage / f"{nid}{_image_suffix(image)}"
            rgb_path.write_bytes(image)
            try:
                w, h = image_size(rgb_path)
            except FormatError:
                raise FormatError(f"{what}: Data.image is not a decodable image", src) from None
            if not intr.get("width") or not intr.get("height"):
                intr["width"], intr["height"] = w, h
            if (w, h) != (intr["width"], intr["height"]):
                raise FormatError(
                    f"{what}: image is {w}x{h}, its calibration says "
                    f"{intr['width']}x{intr['height']}",
                    src,
                )
            if min(intr[c] for c in ("fx", "fy")) <= 0 or not all(
                np.isfinite([intr[c] for c in ("fx", "fy", "cx", "cy")])
            ):
                raise FormatError(f"{what}: calibration fx, fy must be positive", src)
            d = decode_depth(depth, src, what)
            dpath = stage / f"{nid}.depth.png"
            _save_png16(d, dpath)
            L = local if local is not None else OPTICAL
            frames.append(
                FrameFiles(
                    stamp=stamp,
                    pose=base @ L,
                    rgb=rgb_path,
                    depth=dpath,
                    intrinsics={
                        kk: (int(intr[kk]) if kk in ("width", "height") else float(intr[kk]))
                        for kk in ("width", "height", "fx", "fy", "cx", "cy")
                    },
                )
            )
            node_ids.append(nid)
            if intr0 is None:
                intr0 = frames[-1].intrinsics
        if not frames:
            reasons = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in skipped.items() if v)
            raise InputError(
                f"no node has a pose, an image, depth and calibration ({reasons})", src
            )
        assert intr0 is not None
        extra = {
            "database_version": db.version_text,
            "poses": "optimised" if opt is not None else "odometry",
            "node_ids": node_ids,
        }
        summary = write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics=intr0,
            depth_scale=float(opts.get("depth_scale") or 1000.0),
            cloud=None,
            voxel=opts["voxel"],
            link=False,
            skipped={k: v for k, v in skipped.items() if v},
            extra=extra,
        )
        shutil.rmtree(stage, ignore_errors=True)
        if opts.get("links"):
            write_json(tmp / "links.json", {"format": "semloc-links/1", "links": db.links()})
        return summary


def _image_suffix(blob: bytes) -> str:
    if blob[:3] == b"\xff\xd8\xff":
        return ".jpg"
    return ".png"


def _save_png16(depth: np.ndarray, path: Path) -> None:
    from PIL import Image

    Image.fromarray(depth.astype(np.uint16)).save(path)
