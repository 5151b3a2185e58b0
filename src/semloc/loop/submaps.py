"""Cut a trajectory into overlapping submaps, and which earlier submaps a query may match.

Pure functions over (N, 4, 4) camera-to-world odometry poses and (N,) timestamps.

A submap is a run of consecutive frames ``first..last`` (inclusive) whose cloud is built
in the frame of its *anchor*, its first frame. A submap is closed when, since its first
frame, the camera has travelled ``distance`` metres, or turned ``rotation`` degrees in
total, or ``max_frames`` frames have been taken (whichever comes first), and it has at
least ``min_frames``. The next submap starts ``overlap`` of the closed submap's frames
before its end, so a place seen at a cut is whole in one of the two submaps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, check_shape
from ..geometry import rotation_angle


@dataclass(frozen=True)
class SubmapConfig:
    """How a trajectory is cut (see the module docstring).

    distance: metres travelled that close a submap (3.0: about half of a room's
    diagonal, so a submap holds a good share of a room's furniture, as the whole-room
    scans the default decision was calibrated on do, but stays inside one or two rooms).
    rotation: degrees turned in total that close a submap (270: a camera panning round
    a room sees most of it after three quarters of a turn; more mixes in the next room).
    max_frames: frames that close a submap (30: a simulated room scan; fusing 30 frames
    takes well under a second). min_frames: a submap is never closed before this many
    frames (10), so a fast turn does not make submaps too small to recognise.
    overlap: share of a closed submap's frames the next one starts with (0.33: a
    furniture group cut at a submap's end is whole in the next one; more costs fusion
    time for little gain). exclude_seconds: a query skips earlier submaps that end less
    than this many seconds before it starts (20): those are its recent neighbours in
    time, the same stretch of the map, which odometry already links.
    """

    distance: float = 3.0
    rotation: float = 270.0
    max_frames: int = 30
    min_frames: int = 10
    overlap: float = 0.33
    exclude_seconds: float = 20.0

    def __post_init__(self) -> None:
        if not self.distance > 0 or not self.rotation > 0:
            raise InputError("submap distance and rotation must be positive")
        if self.min_frames < 1 or self.max_frames < self.min_frames:
            raise InputError(
                f"submap frames: need 1 <= min_frames <= max_frames, found "
                f"{self.min_frames}, {self.max_frames}"
            )
        if not 0 <= self.overlap < 1:
            raise InputError(f"submap overlap must lie in [0, 1), found {self.overlap}")
        if self.exclude_seconds < 0:
            raise InputError("submap exclude_seconds must be >= 0")


@dataclass(frozen=True)
class Submap:
    """A run of frames ``first..last`` (inclusive); ``index`` counts submaps from 0.
    The anchor is frame ``first``."""

    index: int
    first: int
    last: int

    @property
    def frames(self) -> range:
        return range(self.first, self.last + 1)

    @property
    def anchor(self) -> int:
        return self.first

    def __len__(self) -> int:
        return self.last - self.first + 1


def step_motion(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (metres) and rotation (degrees) from each frame to the next.

    poses: (N, 4, 4) camera-to-world. Returns two (N - 1,) arrays.
    """
    poses = np.asarray(poses, dtype=np.float64)
    check_shape("poses", poses, (None, 4, 4))
    if len(poses) < 2:
        return np.zeros(0), np.zeros(0)
    dist = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    rot = np.degrees([rotation_angle(R) for R in rel])
    return dist, np.asarray(rot)


def cut_submaps(poses: np.ndarray, config: SubmapConfig | None = None) -> list[Submap]:
    """Cut a trajectory into submaps (see the module docstring).

    poses: (N, 4, 4) camera-to-world odometry. Returns submaps in time order covering
    every frame; the last one may be shorter than ``min_frames`` only when the whole
    trajectory is. Deterministic, and a function of the motion only (not of the frame
    rate beyond ``max_frames``).
    """
    cfg = config or SubmapConfig()
    n = len(np.asarray(poses))
    if n == 0:
        return []
    dist, rot = step_motion(poses)
    out: list[Submap] = []
    first = 0
    while True:
        last = _close(first, n, dist, rot, cfg)
        out.append(Submap(len(out), first, last))
        if last >= n - 1:
            return out
        size = last - first + 1
        keep = min(int(round(cfg.overlap * size)), size - 1)
        nxt = last + 1 - keep
        if n - nxt < cfg.min_frames:  # too little left for a submap of its own
            remaining_new = n - 1 - last
            if remaining_new <= 0:
                return out
            # the tail becomes one submap that starts early enough to hold min_frames
            nxt = max(first + 1, n - cfg.min_frames)
        first = nxt


def _close(first: int, n: int, dist: np.ndarray, rot: np.ndarray, cfg: SubmapConfig) -> int:
    """The last frame of the submap starting at ``first``."""
    travelled = turned = 0.0
    last = first
    while last + 1 < n:
        size = last - first + 1
        if size >= cfg.max_frames:
            break
        if size >= cfg.min_frames and (travelled >= cfg.distance or turned >= cfg.rotation):
            break
        travelled += float(dist[last])
        turned += float(rot[last])
        last += 1
    return last


def queryable(
    submaps: list[Submap], k: int, stamps: np.ndarray, exclude_seconds: float
) -> list[int]:
    """Indices of the submaps before ``submaps[k]`` it may be matched with: those that
    share no frame with it and end at least ``exclude_seconds`` before it starts
    (its recent neighbours in time are left out). stamps: (N,) seconds per frame."""
    q = submaps[k]
    start = float(stamps[q.first])
    return [
        s.index
        for s in submaps[:k]
        if s.last < q.first and float(stamps[s.last]) <= start - exclude_seconds
    ]
