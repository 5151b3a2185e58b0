"""TUM RGB-D importer: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` and their images.

Frames are associated as TUM's ``associate.py`` does: rgb and depth stamps are paired
greedily by smallest time difference (each stamp used once) within ``max_difference``
(0.02 s); each pair then takes the ground-truth pose nearest to the rgb stamp, if within
the same tolerance. Frames without a depth or pose match are skipped and counted. The
folder does not say which camera took it, so intrinsics come from ``intrinsics=(fx, fy,
cx, cy)`` (default TUM's ROS default 525, 525, 319.5, 239.5); depth_scale is 5000. The
cloud is back-projected from the depth images unless ``cloud=PATH`` is given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.images import image_size
from ..io.ply import read_ply
from ..io.poses import quat_to_matrix, read_tum
from ..io.text import read_lines
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan

DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
MAX_DIFFERENCE = 0.02


def _is_file(path: Path) -> bool:
    """Whether ``path`` is a file; False for a name the system cannot look up (too long)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """A TUM ``timestamp filename`` list; FormatError naming the file and line."""
    if not path.is_file():
        raise FormatError("file not found", path)
    stamps, names = [], []
    for lineno, line in read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) < 2:
            raise FormatError(f"line {lineno}: expected 'timestamp filename', found {s!r}", path)
        try:
            t = float(parts[0])
        except ValueError:
            raise FormatError(
                f"line {lineno}: timestamp is not a number: {parts[0]!r}", path
            ) from None
        if not np.isfinite(t):
            raise FormatError(f"line {lineno}: non-finite timestamp", path)
        stamps.append(t)
        names.append(parts[1])
    return np.asarray(stamps, dtype=np.float64), names


def associate(a: np.ndarray, b: np.ndarray, max_difference: float) -> list[tuple[int, int]]:
    """Greedy unique matching of two stamp lists, closest pairs first (TUM associate.py).

    Returns (index in a, index in b) pairs sorted by ``a``'s index.
    """
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - max_difference, side="left")
    hi = np.searchsorted(bs, a + max_difference, side="right")
    cands = []
    for i in range(len(a)):
        for jj in range(lo[i], hi[i]):
            d = abs(a[i] - bs[jj])
            if d < max_difference:
                cands.append((d, i, int(order[jj])))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest(a: np.ndarray, b: np.ndarray, max_difference: float) -> np.ndarray:
    """For each stamp in ``a`` the index of the nearest in sorted ``b``, or -1 if too far."""
    if len(b) == 0:
        return np.full(len(a), -1)
    idx = np.clip(np.searchsorted(b, a), 1, len(b) - 1) if len(b) > 1 else np.zeros(len(a), int)
    if len(b) > 1:
        left = idx - 1
        idx = np.where(np.abs(a - b[left]) <= np.abs(a - b[idx]), left, idx)
    return np.where(np.abs(a - b[idx]) < max_difference, idx, -1)


def parse_intrinsics(value: Any) -> tuple[float, float, float, float]:
    if value is None:
        return DEFAULT_INTRINSICS
    if isinstance(value, str):
        try:
            value = [float(v) for v in value.split(",")]
        except ValueError:
            raise InputError(f"--intrinsics must be fx,fy,cx,cy numbers, found {value!r}") from None
    vals = tuple(float(v) for v in value)
    if len(vals) != 4 or not all(np.isfinite(vals)) or min(vals) <= 0:
        raise InputError(f"--intrinsics must be four positive numbers fx,fy,cx,cy: {value!r}")
    return vals  # type: ignore[return-value]


@register_importer
class TumImporter(Importer):
    name = "tum"
    options = frozenset({"intrinsics", "cloud"})

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        fx, fy, cx, cy = parse_intrinsics(opts.get("intrinsics"))
        depth_scale = float(opts.get("depth_scale") or 5000.0)
        rgb_t, rgb_n = read_file_list(src / "rgb.txt")
        dep_t, dep_n = read_file_list(src / "depth.txt")
        gt_path = src / "groundtruth.txt"
        gt = read_tum(gt_path)
        gt = gt[np.argsort(gt[:, 0], kind="stable")]
        pairs = associate(rgb_t, dep_t, MAX_DIFFERENCE)
        skipped = {"no_depth": len(rgb_t) - len(pairs), "no_pose": 0}
        pose_idx = nearest(np.array([rgb_t[i] for i, _ in pairs]), gt[:, 0], MAX_DIFFERENCE)
        frames = []
        for (i, j), k in zip(pairs, pose_idx):
            if k < 0:
                skipped["no_pose"] += 1
                continue
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(gt[k, 4:8])
            T[:3, 3] = gt[k, 1:4]
            rgb, dep = src / rgb_n[i], src / dep_n[j]
            for p, lst in ((rgb, "rgb.txt"), (dep, "depth.txt")):
                if not _is_file(p):
                    raise FormatError(f"image listed in {lst} not found", str(p)[:300])
            frames.append(FrameFiles(stamp=rgb_t[i], pose=T, rgb=rgb, depth=dep))
        frames = frames[:: opts["stride"]]
        if not frames:
            raise InputError("no rgb frame has both a depth image and a pose within 0.02 s", src)
        w, h = image_size(frames[0].rgb)
        intr = {"width": w, "height": h, "fx": fx, "fy": fy, "cx": cx, "cy": cy}
        cloud = None
        if opts.get("cloud"):
            c = read_ply(opts["cloud"])
            cloud = (c.points, c.colors, {})
        return write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics=intr,
            depth_scale=depth_scale,
            cloud=cloud,
            voxel=opts["voxel"],
            link=opts["link"],
            skipped=skipped,
        )
