"""3RScan importer: one scan folder ``<scan_id>/`` of the 3RScan dataset (v2 layout).

Reads ``labels.instances.annotated.v2.ply`` (the annotated mesh: vertices ``x y z red
green blue`` and the per-vertex properties ``objectId globalId NYU40 Eigen13 RIO27``;
the vertices become cloud.ply, ``NYU40`` its ``label`` with label_set "nyu40", and
``objectId`` an ``instance`` property) and the RGB-D sequence in ``sequence/`` (unpacked
from the dataset's ``sequence.zip``): ``_info.txt`` (``key = value`` lines:
``m_colorWidth``, ``m_colorHeight``, ``m_depthWidth``, ``m_depthHeight``, ``m_depthShift``,
``m_calibrationColorIntrinsic`` and ``m_calibrationDepthIntrinsic`` as 16 numbers of a
row-major 4x4, ``m_frames.size``), ``frame-XXXXXX.color.jpg``, ``frame-XXXXXX.depth.pgm``
(16-bit, millimetres) and ``frame-XXXXXX.pose.txt`` (4x4 camera-to-world of the colour
camera, metres).

Depth is registered to colour and shares its pose, but the depth image is smaller with
its own calibration (960x540 colour, 224x172 depth on the Tango phones, not a scaled
copy of the colour camera), so scan.json records ``m_calibrationDepthIntrinsic`` as
``depth_intrinsics``. The frames are stored as the sensor captured them (landscape, so they look
rotated by 90 degrees); nothing is rotated, since poses and intrinsics refer to the images
as stored. The dataset's meshes have +z up (gravity-aligned): scan.json gets ``"up": [0,
0, 1]``. Depth PGMs are written as 16-bit PNGs.

``meta=3RScan.json`` (the dataset's index: a list of reference scans, each ``{"reference":
id, "scans": [{"reference": rescan_id, "transform": [16 numbers, column-major 4x4 taking
the rescan into the reference's frame, metres]}, ...]}``) adds ``"place"`` (the reference
scan's id) and ``"truth": {"pose": T, "frame": reference_id}`` with ``p_scan = T @
p_reference`` (the inverse of the rescan-to-reference transform; identity for the
reference itself). A rescan listed without a transform (the hidden test split) gets
``place`` only.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.ply import read_ply
from ..io.poses import check_pose, read_matrix_text
from ..io.text import read_json, read_text
from ..labels import LABEL_SETS
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan

MESH = "labels.instances.annotated.v2.ply"
INFO_INT_KEYS = ("m_colorWidth", "m_colorHeight", "m_depthWidth", "m_depthHeight")
_MAX_COUNT = 1_000_000  # image sides and frame counts: beyond any sensor or sequence
_FRAME = re.compile(r"^frame-(\d+)\.color\.(jpg|jpeg|png)$", re.I)


def read_info(path: Path) -> dict[str, Any]:
    """The fields of a 3RScan ``_info.txt`` that the importer needs.

    Returns ``{"color": intrinsics, "depth": intrinsics, "depth_shift": float,
    "frames": int or None}`` where each intrinsics dict holds ``width height fx fy cx cy``
    (fx = K[0, 0], fy = K[1, 1], cx = K[0, 2], cy = K[1, 2] of the row-major 4x4).
    FormatError naming the file and line for a missing key, a non-number or a bad size.
    """
    if not path.is_file():
        raise FormatError("file not found (3RScan sequence/_info.txt)", path)
    text = read_text(path)
    fields: dict[str, tuple[int, str]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        key, sep, value = line.partition("=")
        if sep:
            fields[key.strip()] = (lineno, value.strip())

    def number(key: str, cast=float, required: bool = True):
        if key not in fields:
            if required:
                raise FormatError(f"no '{key} = ...' line", path)
            return None
        lineno, value = fields[key]
        try:
            v = float(value)
        except ValueError:
            raise FormatError(f"line {lineno}: {key} is not a number: {value!r}", path) from None
        if not np.isfinite(v) or v <= 0:
            raise FormatError(f"line {lineno}: {key} must be positive, found {value!r}", path)
        if cast is int:
            if v > _MAX_COUNT or v != int(v):
                raise FormatError(
                    f"line {lineno}: {key} must be a whole number up to {_MAX_COUNT}, "
                    f"found {value!r}",
                    path,
                )
            return int(v)
        return v

    def matrix(key: str) -> np.ndarray:
        if key not in fields:
            raise FormatError(f"no '{key} = ...' line", path)
        lineno, value = fields[key]
        try:
            vals = [float(v) for v in value.split()]
        except ValueError:
            raise FormatError(f"line {lineno}: {key} holds a non-number", path) from None
        if len(vals) != 16:
            raise FormatError(
                f"line {lineno}: {key} needs 16 numbers (4x4), found {len(vals)}", path
            )
        K = np.reshape(vals, (4, 4))
        if not np.isfinite(K).all() or min(K[0, 0], K[1, 1], K[0, 2], K[1, 2]) <= 0:
            raise FormatError(f"line {lineno}: {key} fx, fy, cx, cy must be positive", path)
        return K

    sizes = {k: number(k, int) for k in INFO_INT_KEYS}
    out: dict[str, Any] = {}
    for cam, key in (
        ("color", "m_calibrationColorIntrinsic"),
        ("depth", "m_calibrationDepthIntrinsic"),
    ):
        K = matrix(key)
        w = sizes["m_colorWidth" if cam == "color" else "m_depthWidth"]
        h = sizes["m_colorHeight" if cam == "color" else "m_depthHeight"]
        out[cam] = {"width": int(w), "height": int(h), "fx": float(K[0, 0]),
                    "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}  # fmt: skip
    shift = number("m_depthShift", required=False)
    out["depth_shift"] = 1000.0 if shift is None else float(shift)
    frames = number("m_frames.size", int, required=False)
    out["frames"] = None if frames is None else int(frames)
    return out


def read_meta(path: Path, scan_id: str) -> tuple[str, np.ndarray | None]:
    """(reference id, T or None) for ``scan_id`` from a 3RScan.json index.

    T (4, 4) takes reference coordinates into this scan's (``p_scan = T @ p_reference``):
    identity for a reference scan, the inverse of the rescan's column-major
    ``transform`` for a rescan, None for a rescan listed without one. FormatError when the
    file does not parse, has the wrong shape, or does not list the scan.
    """
    if not Path(path).is_file():
        raise FormatError("file not found", path)
    doc = read_json(path)
    if not isinstance(doc, list):
        raise FormatError("expected a JSON list of reference scans", path)
    for k, entry in enumerate(doc):
        if not isinstance(entry, dict) or not isinstance(entry.get("reference"), str):
            raise FormatError(f"entry {k}: expected an object with a 'reference' id", path)
        ref = entry["reference"]
        if ref == scan_id:
            return ref, np.eye(4)
        rescans = entry.get("scans")
        if rescans is not None and not isinstance(rescans, list):
            raise FormatError(f"entry {k} ({ref}): 'scans' must be a list", path)
        for j, rescan in enumerate(rescans or []):
            if not isinstance(rescan, dict) or rescan.get("reference") != scan_id:
                continue
            vals = rescan.get("transform")
            if vals is None:
                return ref, None
            where = f"entry {k} ({ref}), scan {j}"
            try:
                arr = np.asarray(vals, dtype=np.float64)
            except (TypeError, ValueError, OverflowError):
                raise FormatError(f"{where}: 'transform' must hold 16 numbers", path) from None
            if arr.shape != (16,):
                raise FormatError(
                    f"{where}: 'transform' must hold 16 numbers, found shape {arr.shape}", path
                )
            to_ref = check_pose(arr.reshape(4, 4, order="F"), path, where)
            return ref, np.linalg.inv(to_ref)
    raise FormatError(f"scan {scan_id!r} is not listed (neither reference nor rescan)", path)


def _frames(seq: Path) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if seq.is_dir():
        for p in seq.iterdir():
            m = _FRAME.match(p.name)
            if m:
                out[int(m.group(1))] = p
    return out


@register_importer
class RScanImporter(Importer):
    name = "3rscan"
    options = frozenset({"meta"})

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        scan_id = src.name
        mesh_path = src / MESH
        if not mesh_path.is_file():
            raise FormatError("3RScan annotated mesh not found", mesh_path)
        mesh = read_ply(mesh_path, require=("NYU40", "objectId"))
        labels = np.asarray(mesh.properties["NYU40"])
        n = LABEL_SETS["nyu40"].n_classes
        if not np.issubdtype(labels.dtype, np.integer) or (
            len(labels) and (labels.min() < 0 or labels.max() > n)
        ):
            raise FormatError(f"'NYU40' must hold nyu40 ids 0..{n}", mesh_path)
        ids = np.asarray(mesh.properties["objectId"])
        whole = np.issubdtype(ids.dtype, np.integer) or bool(
            np.isfinite(ids).all() and (ids == np.round(ids)).all()
        )
        if not whole or (len(ids) and (ids.min() < 0 or ids.max() > np.iinfo(np.int32).max)):
            raise FormatError("'objectId' must hold whole instance ids 0..2^31-1", mesh_path)
        props = {"label": labels.astype(np.int32), "instance": ids.astype(np.int32)}
        seq = src / "sequence"
        if not seq.is_dir() and (src / "sequence.zip").is_file():
            raise FormatError(
                "the RGB-D sequence is still zipped: unzip it into sequence/ first",
                src / "sequence.zip",
            )
        info = read_info(seq / "_info.txt")
        colors = _frames(seq)
        if not colors:
            raise FormatError("no colour frames (sequence/frame-XXXXXX.color.jpg)", seq)
        skipped = {"no_pose": 0, "invalid_pose": 0, "no_depth": 0}
        frames = []
        for i in sorted(colors):
            stem = f"frame-{i:06d}"
            pose_path = seq / f"{stem}.pose.txt"
            depth_path = seq / f"{stem}.depth.pgm"
            if not pose_path.is_file():
                skipped["no_pose"] += 1
                continue
            T = read_matrix_text(pose_path, (4, 4))
            if not np.isfinite(T).all():
                skipped["invalid_pose"] += 1
                continue
            T = check_pose(T, pose_path)
            if not depth_path.is_file():
                skipped["no_depth"] += 1
                continue
            frames.append(FrameFiles(stamp=float(i), pose=T, rgb=colors[i], depth=depth_path))
        frames = frames[:: opts["stride"]]
        if not frames:
            raise InputError("no frame with a pose and a depth image", seq)
        from ..io.images import image_size, read_depth_raw

        w, h = image_size(frames[0].rgb)
        color = info["color"]
        if (w, h) != (color["width"], color["height"]):
            raise FormatError(
                f"colour image is {w}x{h}, _info.txt says {color['width']}x{color['height']}",
                frames[0].rgb,
            )
        assert frames[0].depth is not None
        dh, dw = read_depth_raw(frames[0].depth).shape
        depth = info["depth"]
        if (dw, dh) != (depth["width"], depth["height"]):
            raise FormatError(
                f"depth image is {dw}x{dh}, _info.txt says {depth['width']}x{depth['height']}",
                frames[0].depth,
            )
        meta: dict[str, Any] = {}
        extra: dict[str, Any] = {"scan_id": scan_id}
        if opts.get("meta"):
            ref, T = read_meta(Path(opts["meta"]), scan_id)
            meta["place"] = ref
            extra["reference"] = ref
            if T is not None:
                meta["truth"] = {"pose": T.tolist(), "frame": ref}
        return write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics=color,
            depth_scale=float(opts.get("depth_scale") or info["depth_shift"]),
            cloud=(mesh.points, mesh.colors, props),
            voxel=opts["voxel"],
            link=opts["link"],
            skipped=skipped,
            label_set="nyu40",
            extra=extra,
            up=[0.0, 0.0, 1.0],  # 3RScan meshes: +z upright (the dataset's README)
            depth_intrinsics=depth,
            meta=meta,
        )
