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
    time, the same stretch of the map, which odometry already links. max_gap: a pause
    longer than this many seconds between two frames (tracking lost, a jump) closes the
    submap before it, without overlap (2.0: ten frames at the simulator's rate).
    """

    distance: float = 3.0
    rotation: float = 270.0
    max_frames: int = 30
    min_frames: int = 10
    overlap: float = 0.33
    exclude_seconds: float = 20.0
    max_gap: float = 2.0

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
        if self.exclude_seconds < 0 or not self.max_gap > 0:
            raise InputError("submap exclude_seconds must be >= 0 and max_gap > 0")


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


class SubmapCutter:
    """Cuts a trajectory as it comes: :meth:`push` each frame's pose, get the submaps it
    closes; :meth:`finish` closes the rest. :func:`cut_submaps` is this over a whole
    trajectory, so the offline and the incremental cuts are the same."""

    def __init__(self, config: SubmapConfig | None = None) -> None:
        self.config = config or SubmapConfig()
        self._poses: dict[int, np.ndarray] = {}
        self._first = 0  # first frame of the open submap
        self._latest = -1
        self._walk = (0, 0.0, 0.0)  # (frame reached, metres, degrees) from _first
        self._closed_until = -1  # last frame of the last closed submap
        self._stamp: float | None = None
        self._floor = 0  # no submap reaches back before this frame (the last pause)
        self.submaps: list[Submap] = []

    @property
    def open_first(self) -> int:
        """First frame of the submap being gathered."""
        return self._first

    def push(self, index: int, pose: np.ndarray, stamp: float | None = None) -> list[Submap]:
        """Add frame ``index`` (0, 1, 2, ... in order) with its (4, 4) pose and time
        (seconds; None: no pause is ever seen)."""
        if index != self._latest + 1:
            raise InputError(f"frames must come in order: got {index} after {self._latest}")
        pose = np.asarray(pose, dtype=np.float64)
        check_shape("pose", pose, (4, 4))
        out: list[Submap] = []
        gap = stamp is not None and self._stamp is not None
        if gap and float(stamp) - self._stamp > self.config.max_gap and index > 0:
            out += self._close_at_gap()
        self._stamp = None if stamp is None else float(stamp)
        self._poses[index] = pose
        self._latest = index
        if index == self._first:
            self._walk = (index, 0.0, 0.0)
        return out + self._scan()

    def _close_at_gap(self) -> list[Submap]:
        """Close the open submap at the last frame (no overlap across a pause)."""
        out = []
        if self._latest > self._closed_until:
            first = self._first
            if self.submaps:
                first = max(first, self.submaps[-1].first + 1)
            sub = Submap(len(self.submaps), first, self._latest)
            self.submaps.append(sub)
            out.append(sub)
            self._closed_until = self._latest
        self._first = self._floor = self._latest + 1
        self._poses.clear()
        self._walk = (self._first, 0.0, 0.0)
        return out

    def _scan(self) -> list[Submap]:
        cfg = self.config
        out = []
        k, metres, degrees = self._walk
        while k <= self._latest:
            size = k - self._first + 1
            full = size >= cfg.max_frames
            moved = metres >= cfg.distance or degrees >= cfg.rotation
            if size >= 1 and (full or (size >= cfg.min_frames and moved)):
                sub = Submap(len(self.submaps), self._first, k)
                self.submaps.append(sub)
                out.append(sub)
                self._closed_until = k
                keep = min(round(cfg.overlap * size), size - 1)
                self._first = k + 1 - keep
                for old in [i for i in self._poses if i < self._first]:
                    del self._poses[old]
                k, metres, degrees = self._first, 0.0, 0.0
                continue
            if k >= self._latest:
                break
            step = np.linalg.inv(self._poses[k]) @ self._poses[k + 1]
            metres += float(np.linalg.norm(step[:3, 3]))
            degrees += float(np.degrees(rotation_angle(step[:3, :3])))
            k += 1
        self._walk = (k, metres, degrees)
        return out

    def finish(self) -> list[Submap]:
        """Close the frames no submap holds yet into one last submap (started earlier
        when needed to hold ``min_frames``); [] when every frame is in a submap."""
        if self._latest <= self._closed_until:
            return []
        first = max(self._floor, min(self._first, self._latest - self.config.min_frames + 1))
        if self.submaps:
            first = max(first, self.submaps[-1].first + 1)
        sub = Submap(len(self.submaps), first, self._latest)
        self.submaps.append(sub)
        self._closed_until = self._latest
        return [sub]


def cut_submaps(
    poses: np.ndarray, config: SubmapConfig | None = None, stamps: np.ndarray | None = None
) -> list[Submap]:
    """Cut a trajectory into submaps (see the module docstring).

    poses: (N, 4, 4) camera-to-world odometry; stamps: (N,) seconds (None: no pauses).
    Returns submaps in time order covering
    every frame, each new one starting ``overlap`` of the previous one's frames before
    its end; the last one starts early enough to hold ``min_frames`` when the trajectory
    has them. The same cut as :class:`SubmapCutter` gives frame by frame.
    """
    poses = np.asarray(poses, dtype=np.float64)
    check_shape("poses", poses, (None, 4, 4))
    cutter = SubmapCutter(config)
    for i, T in enumerate(poses):
        cutter.push(i, T, None if stamps is None else float(stamps[i]))
    cutter.finish()
    return cutter.submaps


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
