"""RTAB-Map export importer: cloud .ply, poses file, image folders, OpenCV calibration YAML.

Inputs (in SRC): the cloud (``cloud=PATH`` or the single ``*.ply``; when there is none
the cloud is back-projected from depth), the poses (``poses=PATH`` or the single
``poses*.txt``), the images (``rgb/`` or ``image/``, optional ``depth/``) and the
calibration: one file per image in ``calib/<id>.yaml`` (what a current ``rtabmap-export
--images_id`` writes), else ``calibration=PATH`` or the single ``*.yaml``/``*.yml``.

Pairing. Images are named by node id (``17.jpg``, ``154.jpg``, no zero padding) or by
stamp, and are ordered by that number, never by the text of the name. Poses with node ids
(9 values per line, the id last) pair with the image of the same id; poses with stamps
pair with images named by the same stamp (within 1 ms); otherwise pose k pairs with the
k-th image in numeric order, which needs as many images as poses. Poses or images left
without a partner are skipped, counted, and named in one warning. Each frame keeps its
own calibration: ``scan.json``'s ``intrinsics`` are the first frame's, and when frames
differ ``frame_intrinsics`` lists every frame's (the cloud is back-projected with each
frame's own).

Pose layouts, detected from the number of values per line (``#`` lines skipped):
12 values: a 3x4 row-major ``[R | t]``; 8 values: ``timestamp x y z qx qy qz qw``; 9
values: the same with the node id appended. Depth scale defaults to 1000 (RTAB-Map writes
16-bit depth in mm).

Pose frames. A scan folder needs optical camera-to-world poses (x right, y down, z
forward) in the cloud's frame. RTAB-Map's map frame and its poses follow ROS (x forward,
y left, z up), and an export writes, per node, either the robot base frame (``--poses``;
the database viewer's "Robot (base frame)") or the camera frame (``--poses_camera``;
"Camera"), which is the base pose times the camera's local transform and so includes the
optical rotation ``O`` (columns: the optical axes in base coordinates, rows
``[0 0 1; -1 0 0; 0 -1 0]``). The export formats then apply (E: the written pose, P: the
pose in the map frame):

* ``raw`` (format 0): ``E = P``, 3x4; the world is the map frame.
* ``ros`` (formats 10 and 11, "RGB-D SLAM in ROS coordinate frame" [+ ID]; the export
  tool's default is 11): ``E = P`` as ``t q``; the world is the map frame.
* ``kitti`` (format 2): ``E = O^-1 P O``, 3x4 (world and body both turned to optical).
* ``rgbdslam`` (format 1, "RGB-D SLAM in motion capture coordinate frame"):
  ``E = O^-1 W^-1 P O`` with ``W = [0 0 1; 0 -1 0; 1 0 0]`` (the world taken to the TUM
  motion-capture convention).

The importer inverts the format's transform to get P in the map frame (the frame of the
exported cloud) and, for base-frame poses, appends the frame's ``local_transform`` from
its calibration (``P_camera = P_base L``: the optical camera's pose on the robot base,
optical rotation included; on RTAB-Map's own test frames the camera sits 0.43 m above
the base, tilted 3.4 degrees). A calibration without ``local_transform`` falls back to
``O`` (a camera at the base origin, as for a hand-held sensor), with a warning.
``pose_format`` is ``auto`` (12 values: raw, 8 or 9: ros; a KITTI or motion-capture
export cannot be told from the numbers and must be named) or one of the four names;
``pose_frame`` is ``camera`` (default) or ``base``.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.images import image_size
from ..io.ply import read_ply
from ..io.poses import check_pose, quat_to_matrix
from ..io.scan import IMAGE_SUFFIXES
from ..io.text import read_text
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan

log = logging.getLogger(__name__)


def read_poses(path: Path) -> tuple[str, np.ndarray, np.ndarray]:
    """(format, stamps (P,), poses (P, 4, 4)) of an RTAB-Map poses file (see
    :func:`read_pose_file`, which also gives the node ids)."""
    fmt, stamps, poses, _ = read_pose_file(path)
    return fmt, stamps, poses


def read_pose_file(path: Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray | None]:
    """(format, stamps (P,), poses (P, 4, 4), node ids (P,) int64 or None).

    format is "3x4" (raw / KITTI) or "tum"; ids are given by 9-value lines (``stamp x y z
    qx qy qz qw id``, RTAB-Map's format 11) and must then be on every line. FormatError
    naming the file and line for a line with another count of values, a non-number, a
    mixed file, a non-integer or repeated id, or a non-rotation.
    """
    fmt = None
    stamps, poses, ids = [], [], []
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise FormatError(f"line {lineno}: not a number in {s!r}", path) from None
        this = {12: "3x4", 8: "tum", 9: "tum"}.get(len(vals))
        if this is None:
            raise FormatError(
                f"line {lineno}: expected 12 (raw/KITTI 3x4) or 8 (TUM) values, found {len(vals)}",
                path,
            )
        if fmt is not None and this != fmt:
            raise FormatError(f"line {lineno}: mixes pose formats ({fmt} then {this})", path)
        if poses and (len(vals) == 9) != (ids != []):
            raise FormatError(f"line {lineno}: node ids on some lines only", path)
        fmt = this
        if not np.isfinite(vals).all():
            raise FormatError(f"line {lineno}: non-finite value", path)
        if fmt == "3x4":
            T = np.reshape(vals, (3, 4))
            stamps.append(float(len(poses)))
        else:
            q = np.asarray(vals[4:8])
            qn = float(np.linalg.norm(q))
            if abs(qn - 1) > 1e-2:
                raise FormatError(f"line {lineno}: quaternion norm is {qn:.4f}, expected 1", path)
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(q)
            T[:3, 3] = vals[1:4]
            stamps.append(vals[0])
            if len(vals) == 9:
                whole = math.isfinite(vals[8]) and abs(vals[8]) < 2**63
                if not whole or vals[8] != int(vals[8]):
                    raise FormatError(
                        f"line {lineno}: node id {parts[8]!r} is not an integer", path
                    )
                if int(vals[8]) in ids:
                    raise FormatError(f"line {lineno}: node id {int(vals[8])} repeated", path)
                ids.append(int(vals[8]))
        poses.append(check_pose(T, path, f"line {lineno}"))
    if fmt is None:
        raise FormatError("no poses in file", path)
    node_ids = np.asarray(ids, dtype=np.int64) if ids else None
    return fmt, np.asarray(stamps), np.stack(poses), node_ids


#: RTAB-Map's optical rotation: optical camera frame (x right, y down, z forward) -> base
#: frame (x forward, y left, z up); CameraModel::opticalRotation()
OPTICAL = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
#: the world change of RTAB-Map's "RGB-D SLAM (motion capture)" export (format 1)
MOCAP_WORLD = np.array([[0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
POSE_FORMATS = ("auto", "raw", "ros", "kitti", "rgbdslam")
POSE_FRAMES = ("camera", "base")
_LAYOUT = {"raw": "3x4", "kitti": "3x4", "ros": "tum", "rgbdslam": "tum"}


def to_optical_camera(
    poses: np.ndarray,
    pose_format: str,
    pose_frame: str,
    local_transforms: np.ndarray | None = None,
) -> np.ndarray:
    """Optical camera-to-map poses (P, 4, 4) from RTAB-Map exported poses (P, 4, 4).

    pose_format: raw | ros | kitti | rgbdslam (see the module docstring: the exporter's
    ``E = P``, ``E = P``, ``E = O^-1 P O``, ``E = O^-1 W^-1 P O`` are inverted);
    pose_frame: camera (already optical) or base (``P_base @ L`` appended, L the frame's
    local transform from ``local_transforms`` (P, 4, 4), or ``O`` when None).
    """
    poses = np.asarray(poses, dtype=np.float64)
    opt, opt_inv = OPTICAL, OPTICAL.T
    if pose_format in ("raw", "ros"):
        P = poses.copy()
    elif pose_format == "kitti":
        P = opt @ poses @ opt_inv
    elif pose_format == "rgbdslam":
        P = MOCAP_WORLD @ opt @ poses @ opt_inv
    else:
        raise InputError(
            f"unknown pose format {pose_format!r} (known: {', '.join(POSE_FORMATS[1:])})"
        )
    if pose_frame == "base":
        P = P @ (opt if local_transforms is None else np.asarray(local_transforms, np.float64))
    elif pose_frame != "camera":
        raise InputError(f"unknown pose frame {pose_frame!r} (known: {', '.join(POSE_FRAMES)})")
    return P


def view_share(
    points: np.ndarray, poses: np.ndarray, intr: dict[str, float], *, max_frames: int = 20
) -> float:
    """Share of the cloud inside the view of at least one camera (a sanity check on
    the pose convention: poses in the wrong frame look away from the cloud).

    points: (N, 3); poses: (P, 4, 4) optical camera-to-world; intr: width height fx fy cx
    cy. Up to ``max_frames`` evenly spaced poses and 200k points are tested.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > 200_000:
        pts = pts[:: len(pts) // 200_000 + 1]
    seen = np.zeros(len(pts), bool)
    pick = np.unique(np.linspace(0, len(poses) - 1, min(len(poses), max_frames)).astype(int))
    for T in poses[pick]:
        pc = (pts - T[:3, 3]) @ T[:3, :3]  # world -> camera
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = intr["fx"] * pc[:, 0] / z + intr["cx"]
            v = intr["fy"] * pc[:, 1] / z + intr["cy"]
        inside = (u >= -0.5) & (u < intr["width"] - 0.5) & (v >= -0.5) & (v < intr["height"] - 0.5)
        seen |= (z > 0.1) & inside
    return float(seen.mean()) if len(seen) else 0.0


def _yaml_matrix(text: str, key: str, path: Path, n: int) -> list[float] | None:
    """The ``data: [...]`` numbers of the OpenCV YAML matrix ``key`` (None when absent)."""
    m = re.search(rf"^\s*{key}\s*:", text, re.M)
    if not m:
        return None
    d = re.search(r"data\s*:\s*\[([^\]]*)\]", text[m.end() :], re.S)
    if not d:
        raise FormatError(f"{key} has no 'data: [...]'", path)
    try:
        vals = [float(v) for v in d.group(1).replace(",", " ").split()]
    except ValueError:
        raise FormatError(f"{key} data holds a non-number", path) from None
    if len(vals) != n:
        raise FormatError(f"{key} data needs {n} numbers, found {len(vals)}", path)
    if not np.isfinite(vals).all():
        raise FormatError(f"{key} data holds a non-finite number", path)
    return vals


def read_calibration_file(path: Path) -> tuple[dict[str, float], np.ndarray | None]:
    """(intrinsics, local transform) of an RTAB-Map / OpenCV calibration YAML.

    intrinsics: fx, fy, cx, cy (and width/height when given); local transform: the 4x4
    optical-camera-to-base pose from ``local_transform`` (3x4 row-major), or None.
    A small tolerant text parser (no PyYAML): finds each matrix's ``data: [...]`` (which
    may span lines) and ``image_width`` / ``image_height``.
    """
    text = read_text(path)
    out: dict[str, float] = {}
    for key, name in (("image_width", "width"), ("image_height", "height")):
        m = re.search(rf"^\s*{key}\s*:\s*([0-9.eE+-]+)", text, re.M)
        if m:
            try:
                out[name] = int(float(m.group(1)))
            except (ValueError, OverflowError):
                raise FormatError(f"{key} is not a number", path) from None
            if out[name] <= 0:
                raise FormatError(f"{key} must be positive, found {out[name]}", path)
    vals = _yaml_matrix(text, "camera_matrix", path, 9)
    if vals is None:
        raise FormatError("no camera_matrix in calibration YAML", path)
    out.update(fx=vals[0], fy=vals[4], cx=vals[2], cy=vals[5])
    if min(out[k] for k in ("fx", "fy", "cx", "cy")) <= 0:
        raise FormatError("camera_matrix fx, fy, cx, cy must be positive", path)
    local = _yaml_matrix(text, "local_transform", path, 12)
    L = None
    if local is not None:
        L = check_pose(np.reshape(local, (3, 4)), path, "local_transform", tol=1e-2)
    return out, L


def read_calibration(path: Path) -> dict[str, float]:
    """fx, fy, cx, cy (and width/height when given) from an OpenCV calibration YAML."""
    return read_calibration_file(path)[0]


def _single(src: Path, patterns: tuple[str, ...], what: str, option: str) -> Path:
    found = sorted({p for pat in patterns for p in src.glob(pat) if p.is_file()})
    if len(found) != 1:
        detail = "none" if not found else f"{len(found)}: " + ", ".join(p.name for p in found)
        raise FormatError(f"expected exactly one {what} (found {detail}); give {option}", src)
    return found[0]


def node_key(path: Path) -> float | None:
    """The number an exported image is named by (node id or stamp), or None."""
    try:
        v = float(path.stem)
    except ValueError:
        return None
    return v if np.isfinite(v) else None


def _images(folder: Path) -> list[Path]:
    """Image files ordered by the number in their name (ids, stamps), then by name."""
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    return sorted(files, key=lambda p: (node_key(p) is None, node_key(p) or 0.0, p.name))


def _folder(src: Path, names: tuple[str, ...]) -> Path | None:
    """The first of ``src/NAME`` or ``src/*_NAME`` that is a folder."""
    for n in names:
        if (src / n).is_dir():
            return src / n
    for n in names:
        found = sorted(p for p in src.glob(f"*_{n}") if p.is_dir())
        if len(found) == 1:
            return found[0]
    return None


def pair_frames(
    fmt: str,
    stamps: np.ndarray,
    ids: np.ndarray | None,
    images: list[Path],
    poses_path: Path,
) -> tuple[list[tuple[int, int]], str, dict[str, int]]:
    """Pair poses with images: ([(pose index, image index)] in pose order, how, unpaired).

    how is ``id`` (9-value lines: the image named by the same node id), ``stamp``
    (images named by the pose stamps, within 1 ms; some name has a fraction) or
    ``order`` (k-th pose, k-th image in numeric order; FormatError unless the counts
    match). unpaired counts
    ``pose_without_image`` and ``image_without_pose``.
    """
    keys = [node_key(p) for p in images]
    if ids is not None:
        by_key: dict[int, int] = {}
        for j, k in enumerate(keys):
            if k is not None and k == int(k):
                by_key.setdefault(int(k), j)
        if by_key:
            pairs = [(i, by_key[int(n)]) for i, n in enumerate(ids) if int(n) in by_key]
            used = {j for _, j in pairs}
            return (
                pairs,
                "id",
                {
                    "pose_without_image": len(ids) - len(pairs),
                    "image_without_pose": len(images) - len(used),
                },
            )
    named_by_stamp = all(k is not None for k in keys) and any(k != int(k) for k in keys)
    if fmt == "tum" and images and named_by_stamp:
        ks = np.asarray(keys, dtype=np.float64)
        order = np.argsort(ks, kind="stable")
        pos = np.clip(np.searchsorted(ks[order], stamps), 0, len(ks) - 1)
        pairs = []
        for i, t in enumerate(stamps):
            best = None
            for c in (pos[i] - 1, pos[i]):
                if 0 <= c < len(ks) and abs(ks[order[c]] - t) < 1e-3:
                    if best is None or abs(ks[order[c]] - t) < abs(ks[order[best]] - t):
                        best = int(c)
            if best is not None:
                pairs.append((i, int(order[best])))
        if pairs and len({j for _, j in pairs}) == len(pairs):
            return (
                pairs,
                "stamp",
                {
                    "pose_without_image": len(stamps) - len(pairs),
                    "image_without_pose": len(images) - len(pairs),
                },
            )
    if len(images) != len(stamps):
        raise FormatError(
            f"{len(stamps)} poses for {len(images)} images in {images[0].parent if images else '?'}"
            " cannot be paired one to one: without node ids (9 values per line) or images "
            "named by the pose stamps, pose k goes with the k-th image",
            poses_path,
        )
    return [(i, i) for i in range(len(stamps))], "order", {}


@register_importer
class RtabmapImporter(Importer):
    name = "rtabmap"
    options = frozenset({"cloud", "poses", "calibration", "pose_format", "pose_frame"})

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        poses_path = (
            Path(opts["poses"])
            if opts.get("poses")
            else _single(src, ("poses*.txt",), "poses*.txt file", "--poses")
        )
        pose_format = opts.get("pose_format") or "auto"
        pose_frame = opts.get("pose_frame") or "camera"
        if pose_format not in POSE_FORMATS:
            raise InputError(
                f"--pose-format must be one of {', '.join(POSE_FORMATS)}, found {pose_format!r}"
            )
        if pose_frame not in POSE_FRAMES:
            raise InputError(
                f"--pose-frame must be one of {', '.join(POSE_FRAMES)}, found {pose_frame!r}"
            )
        fmt, stamps, poses, ids = read_pose_file(poses_path)
        if pose_format == "auto":
            pose_format = "raw" if fmt == "3x4" else "ros"
        elif _LAYOUT[pose_format] != fmt:
            want = "12 values (3x4)" if _LAYOUT[pose_format] == "3x4" else "8 or 9 values"
            raise FormatError(
                f"--pose-format {pose_format} needs {want} per line, the file holds "
                f"{'12' if fmt == '3x4' else '8 or 9'}",
                poses_path,
            )
        img_dir = _folder(src, ("rgb", "image"))
        if img_dir is None:
            raise FormatError("no images folder (rgb/ or image/)", src)
        rgbs = _images(img_dir)
        if not rgbs:
            raise FormatError("no .png/.jpg images", img_dir)
        pairs, how, unpaired = pair_frames(fmt, stamps, ids, rgbs, poses_path)
        depth_dir = _folder(src, ("depth",))
        depth_of: dict[int, Path] = {}
        if depth_dir is not None:
            dl = _images(depth_dir)
            if how == "order":
                if len(dl) != len(rgbs):
                    raise FormatError(
                        f"{len(poses)} poses for {len(dl)} depth images in {depth_dir}",
                        poses_path,
                    )
                depth_of = dict(enumerate(dl))
            else:
                by_stem = {p.stem: p for p in dl}
                by_num = {node_key(p): p for p in dl if node_key(p) is not None}
                for j, r in enumerate(rgbs):
                    d = by_stem.get(r.stem) or by_num.get(node_key(r))
                    if d is not None:
                        depth_of[j] = d
                missing = [j for _, j in pairs if j not in depth_of]
                if missing:
                    unpaired["image_without_depth"] = len(missing)
                    pairs = [(i, j) for i, j in pairs if j in depth_of]
        if not pairs:
            raise FormatError(
                f"no pose pairs with an image in {img_dir} (paired by {how})", poses_path
            )
        lost = {k: v for k, v in unpaired.items() if v}
        if lost:
            log.warning(
                "%s: images and poses do not pair one to one (by %s): %s; importing the %d pairs",
                poses_path,
                how,
                ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in lost.items()),
                len(pairs),
            )
        pairs = pairs[:: opts["stride"]]
        intr_list, locals_ = self._calibrations(src, opts, [rgbs[j] for _, j in pairs])
        P = np.stack([poses[i] for i, _ in pairs])
        L = None
        if pose_frame == "base":
            if all(loc is not None for loc in locals_):
                L = np.stack(locals_)  # type: ignore[arg-type]
            else:
                log.warning(
                    "%s: the calibration has no local_transform: base-frame poses are taken "
                    "as a camera at the base origin (give --pose-frame camera if the export "
                    "used --poses_camera)",
                    src,
                )
        cams = to_optical_camera(P, pose_format, pose_frame, L)
        frames = [
            FrameFiles(
                stamp=float(stamps[i]),
                pose=T,
                rgb=rgbs[j],
                depth=depth_of.get(j),
                intrinsics=intr,
            )
            for (i, j), T, intr in zip(pairs, cams, intr_list)
        ]
        if any(f.depth is None for f in frames):
            for f in frames:
                f.depth = None
        cloud_path = Path(opts["cloud"]) if opts.get("cloud") else None
        if cloud_path is None:
            plys = sorted(src.glob("*.ply"))
            if len(plys) > 1:
                raise FormatError(
                    f"{len(plys)} .ply files ({', '.join(p.name for p in plys)}); give --cloud", src
                )
            cloud_path = plys[0] if plys else None
        cloud = None
        if cloud_path is not None:
            c = read_ply(cloud_path)
            cloud = (c.points, c.colors, {})
        elif frames[0].depth is None:
            raise InputError("no cloud .ply and no depth/ images to build one", src)
        intrinsics = dict(intr_list[0])
        extra: dict[str, Any] = {
            "pose_format": pose_format,
            "pose_frame": pose_frame,
            "pose_layout": fmt,
            "paired_by": how,
            "local_transform": L is not None,
        }
        if how != "order":
            extra["node_ids" if how == "id" else "image_stamps"] = [
                node_key(rgbs[j]) if how == "stamp" else int(ids[i])  # type: ignore[index]
                for i, j in pairs
            ]
        if cloud is not None:
            share = view_share(cloud[0], cams, intrinsics)
            extra["cloud_in_view"] = round(share, 4)
            if share < 0.05:
                log.warning(
                    "only %.1f%% of the cloud is in front of any camera: are the poses "
                    "another format or frame (--pose-format, --pose-frame)?",
                    100 * share,
                )
        return write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics=intrinsics,
            depth_scale=float(opts.get("depth_scale") or 1000.0),
            cloud=cloud,
            voxel=opts["voxel"],
            link=opts["link"],
            skipped=dict(unpaired),
            extra=extra,
        )

    @staticmethod
    def _calibrations(
        src: Path, opts: dict[str, Any], images: list[Path]
    ) -> tuple[list[dict[str, float]], list[np.ndarray | None]]:
        """Per image: intrinsics (width and height filled from the image when the file
        has none) and local transform. ``calibration=PATH`` (one file for every image),
        else ``calib/<stem>.yaml`` per image, else the single ``*.yaml`` in SRC."""
        per_image = None if opts.get("calibration") else _folder(src, ("calib",))
        if per_image is not None:
            files = []
            for img in images:
                cands = [per_image / f"{img.stem}{ext}" for ext in (".yaml", ".yml")]
                found = next((c for c in cands if c.is_file()), None)
                if found is None:
                    raise FormatError(
                        f"no calibration {img.stem}.yaml for image {img.name}", per_image
                    )
                files.append(found)
        else:
            one = (
                Path(opts["calibration"])
                if opts.get("calibration")
                else _single(
                    src, ("*.yaml", "*.yml"), "calibration .yaml (or calib/)", "--calibration"
                )
            )
            files = [one] * len(images)
        cache: dict[Path, tuple[dict[str, float], np.ndarray | None]] = {}
        intrs, locs = [], []
        for img, f in zip(images, files):
            if f not in cache:
                cache[f] = read_calibration_file(f)
            intr, loc = cache[f]
            intr = dict(intr)
            if "width" not in intr or "height" not in intr:
                intr["width"], intr["height"] = image_size(img)
            intrs.append({k: intr[k] for k in ("width", "height", "fx", "fy", "cx", "cy")})
            locs.append(loc)
        return intrs, locs
