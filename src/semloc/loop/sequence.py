"""Read a trajectory sequence folder (``semloc-sequence/1``, docs/loop.md).

A sequence is a scan folder whose frames are in time order, plus ``timestamps.txt``
(seconds, strictly increasing), ``poses.txt`` (the odometry, camera-to-world, one per
frame), optionally ``groundtruth.txt`` (true poses) and, from the simulator,
``sim.json`` (rooms per frame, visits and revisits). Every problem is a
:class:`~semloc.errors.FormatError` or :class:`~semloc.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.scan import IMAGE_SUFFIXES, INTRINSIC_KEYS, ScanInfo, read_scan_info
from ..io.text import read_json, read_lines

SEQUENCE_FORMAT = "semloc-sequence/1"
SIM_SEQUENCE_FORMAT = "semloc-sim-sequence/1"


@dataclass
class Sequence:
    """A sequence folder, read and checked (frames are not loaded).

    poses: (N, 4, 4) odometry camera-to-world; stamps: (N,) seconds; truth: (N, 4, 4)
    ground truth or None; rgb, depth, labels: (N,) frame files (labels None when absent);
    sim: sim.json's document or None.
    """

    path: Path
    info: ScanInfo
    poses: np.ndarray
    stamps: np.ndarray
    rgb: list[Path]
    depth: list[Path]
    labels: list[Path] | None = None
    truth: np.ndarray | None = None
    sim: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def up(self) -> np.ndarray | None:
        """(3,) up of the odometry's world frame (scan.json ``up``), else None."""
        return self.info.up

    @property
    def frame_room(self) -> list[str | None] | None:
        """Room id (or None) per frame, from sim.json."""
        return None if self.sim is None else list(self.sim["frame_room"])


def _tum_poses(path: Path, what: str) -> tuple[np.ndarray, np.ndarray]:
    from ..io.poses import quat_to_matrix, read_tum

    if not path.is_file():
        raise InputError(f"missing ({what}: one pose per frame, TUM format)", path)
    rows = read_tum(path)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        poses[:, :3, :3] = quat_to_matrix(rows[:, 4:8])
        poses[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0], poses


#: seconds two files' times of one frame may differ by (printing rounds them)
TIME_TOLERANCE = 1e-4


def _same_times(found: np.ndarray, stamps: np.ndarray, path: Path) -> None:
    """The first column of a TUM file (``found``) must be timestamps.txt's ``stamps``,
    line by line (so in order too): a FormatError naming the first line that differs."""
    off = np.flatnonzero(np.abs(np.asarray(found) - np.asarray(stamps)) > TIME_TOLERANCE)
    if len(off):
        k = int(off[0])
        raise FormatError(
            f"pose {k + 1} is at time {found[k]:.6f}, but timestamps.txt has frame {k + 1} at "
            f"{stamps[k]:.6f} (one pose per frame, in the frames' order)",
            path,
        )


def read_timestamps(path: Path) -> np.ndarray:
    """(N,) seconds from a timestamps.txt (one number a line; ``#`` comments); strictly
    increasing, else FormatError naming the first line out of order."""
    if not path.is_file():
        raise InputError("missing (one time in seconds per frame)", path)
    vals: list[float] = []
    lines: list[int] = []
    for lineno, line in read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = float(s.split()[0])
        except ValueError:
            raise FormatError(f"line {lineno}: not a number in {s!r}", path) from None
        if not np.isfinite(v):
            raise FormatError(f"line {lineno}: non-finite time", path)
        vals.append(v)
        lines.append(lineno)
    stamps = np.asarray(vals, dtype=np.float64)
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise FormatError(
            f"line {lines[k]}: timestamps must be strictly increasing "
            f"({stamps[k]:g} after {stamps[k - 1]:g})",
            path,
        )
    return stamps


def _frames(folder: Path, n: int, required: bool) -> list[Path] | None:
    if not folder.is_dir():
        if required:
            raise InputError(f"missing ({n} frames expected)", folder)
        return None
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(files) != n:
        raise InputError(f"{len(files)} images for {n} poses in poses.txt", folder)
    return files


def _check_sim(doc: Any, n: int, path: Path) -> dict[str, Any]:
    if not isinstance(doc, dict) or doc.get("format") != SIM_SEQUENCE_FORMAT:
        raise FormatError(f"not a {SIM_SEQUENCE_FORMAT} document", path)
    fr = doc.get("frame_room")
    if not isinstance(fr, list) or len(fr) != n:
        found = len(fr) if isinstance(fr, list) else type(fr).__name__
        raise FormatError(f"frame_room must list one room (or null) per frame, {n}; "
                          f"found {found}", path)  # fmt: skip
    if any(r is not None and not isinstance(r, str) for r in fr):
        raise FormatError("frame_room entries must be room ids (strings) or null", path)
    for key in ("rooms", "visits", "revisits"):
        if not isinstance(doc.get(key, []), list):
            raise FormatError(f"field {key!r} must be a list", path)
    visits = doc.get("visits", [])
    for k, v in enumerate(visits):
        ok = isinstance(v, dict) and isinstance(v.get("room"), str)
        span = [v.get("first"), v.get("last")] if ok else []
        if not ok or not all(isinstance(x, int) and not isinstance(x, bool) for x in span):
            raise FormatError(f"visits[{k}] must hold a room id and whole first, last frames",
                              path)  # fmt: skip
    for k, r in enumerate(doc.get("revisits", [])):
        vi = r.get("visit") if isinstance(r, dict) else None
        if not isinstance(vi, int) or isinstance(vi, bool) or not 0 <= vi < len(visits):
            raise FormatError(f"revisits[{k}].visit must index visits (0..{len(visits) - 1}), "
                              f"found {vi!r}", path)  # fmt: skip
    return doc


def read_sequence(path: str | os.PathLike[str]) -> Sequence:
    """Read and check a sequence folder (docs/loop.md); raises naming the file."""
    path = Path(path)
    info = read_scan_info(path)
    seq = info.extra.get("sequence")
    if not isinstance(seq, dict) or seq.get("format") != SEQUENCE_FORMAT:
        raise FormatError(
            f'not a trajectory sequence (scan.json needs "sequence": '
            f'{{"format": "{SEQUENCE_FORMAT}", "frames": N}})',
            path / "scan.json",
        )
    intr = info.intrinsics
    if intr is None or any(k not in intr for k in INTRINSIC_KEYS):
        raise FormatError(f"intrinsics missing (need {', '.join(INTRINSIC_KEYS)})",
                          path / "scan.json")  # fmt: skip
    pose_stamps, poses = _tum_poses(path / "poses.txt", "the odometry")
    if len(poses) == 0:
        raise InputError("no poses (the odometry needs one per frame)", path / "poses.txt")
    frames = seq.get("frames")
    if isinstance(frames, int) and frames != len(poses):
        raise InputError(
            f"{len(poses)} poses, but scan.json's sequence says {frames} frames",
            path / "poses.txt",
        )
    stamps = read_timestamps(path / "timestamps.txt")
    if len(stamps) != len(poses):
        raise InputError(f"{len(stamps)} times for {len(poses)} poses in poses.txt",
                         path / "timestamps.txt")  # fmt: skip
    _same_times(pose_stamps, stamps, path / "poses.txt")
    rgb = _frames(path / "rgb", len(poses), required=True)
    depth = _frames(path / "depth", len(poses), required=True)
    labels = _frames(path / "labels", len(poses), required=False)
    truth = None
    if (path / "groundtruth.txt").is_file():
        truth_stamps, truth = _tum_poses(path / "groundtruth.txt", "the true poses")
        if len(truth) != len(poses):
            raise InputError(f"{len(truth)} poses for {len(poses)} frames",
                             path / "groundtruth.txt")  # fmt: skip
        _same_times(truth_stamps, stamps, path / "groundtruth.txt")
    sim = None
    sim_path = path / "sim.json"
    if sim_path.is_file():
        doc = read_json(sim_path)
        sim = _check_sim(doc, len(poses), sim_path)
    assert rgb is not None and depth is not None
    return Sequence(path, info, poses, stamps, rgb, depth, labels, truth, sim)
