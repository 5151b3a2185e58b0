"""The data that flows between stages: frames, objects and places (no I/O, no stage logic)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .labels import N_WORDS


@dataclass
class Frame:
    """One RGB-D frame in memory, as the stages hand it on: the simulator renders it, a
    segmenter reads it, the loop closer fuses it. Every image is optional; a stage reads
    what it needs (a segmenter lists it in ``needs``) and says so when it is missing.

    index: position in the scan's or sequence's frame order; name: file stem ("" when
    none); scan: the scan's name; place: its place (None if unset); stamp: seconds (None:
    unknown); pose: (4, 4) float64 camera-to-world (None: unknown);
    rgb: (H, W, 3) uint8; depth: (H', W') depth readings, 0 = none, in units of
    ``1 / depth_scale`` metres (``depth_scale`` 1.0: float metres; 1000.0: the 16-bit
    millimetres of a depth PNG); labels: (H, W) ground-truth sunrgbd37 ids (0 = none);
    instances: (H, W) object instance ids (0 = none); probs: (h, w, 37) class
    probabilities from a segmenter, sunrgbd37 order.
    """

    index: int = 0
    name: str = ""
    scan: str = ""
    place: str | None = None
    stamp: float | None = None
    pose: np.ndarray | None = None
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    depth_scale: float = 1.0
    labels: np.ndarray | None = None
    instances: np.ndarray | None = None
    probs: np.ndarray | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frame's images (rgb, labels or instances)."""
        from .errors import InputError

        for a in (self.rgb, self.labels, self.instances):
            if a is not None:
                return int(a.shape[1]), int(a.shape[0])
        raise InputError(f"frame {self.name or self.index}: no image")

    def depth_metres(self) -> np.ndarray:
        """The depth in metres, (H', W') float32 (0 = no reading)."""
        from .errors import InputError

        if self.depth is None:
            raise InputError(f"frame {self.name or self.index}: no depth")
        d = np.asarray(self.depth, np.float32)
        return d if self.depth_scale == 1.0 else d / np.float32(self.depth_scale)


@dataclass
class Objects:
    """Objects found in one scan (M objects).

    words: (M,) int16 word index in 0..33; centers: (M, 3) float64 geometric centre
    (middle of the object's extent along its principal axes); radii: (M,) float64, half of the
    object's largest dimension (its bounding sphere); counts: (M,) int64 point count.
    Graph node attributes, None when unknown (a place read from the database):
    extents: (M, 3) float64 size along the object's principal axes, largest first;
    colors: (M, 3) float64 mean CIE Lab colour; hists: (M, 8) float64 colour histogram
    (:func:`semloc.color.color_histogram`), each row summing to 1 (or 0: no colour).
    """

    words: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    counts: np.ndarray
    extents: np.ndarray | None = None
    colors: np.ndarray | None = None
    hists: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.words)

    @classmethod
    def empty(cls) -> Objects:
        return cls(np.empty(0, np.int16), np.empty((0, 3)), np.empty(0), np.empty(0, np.int64))


@dataclass
class ScanDescription:
    """The description of one scan: what `describe` writes to place.json.

    bosw: (34,) int64 point counts per word; boswp: (34, 34) int64 directed pair counts
    (``boswp[i, j]``: ordered object pairs A of word i, B of word j, B's centre inside
    A's bounding sphere); edges: (E, 3) float64 rows ``[a, b, distance]``; boswd:
    (3570,) int64 word pairs by distance (:mod:`semloc.descriptors.pairs`), derived from
    the objects when None; up: (3,) unit vector opposite to gravity in the cloud's frame
    (None: unknown, taken as z).
    """

    scan: str
    place: str | None
    bosw: np.ndarray
    boswp: np.ndarray
    objects: Objects
    edges: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    condition: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    boswd: np.ndarray | None = None
    up: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.bosw = np.asarray(self.bosw, dtype=np.int64).reshape(N_WORDS)
        self.boswp = np.asarray(self.boswp, dtype=np.int64).reshape(N_WORDS, N_WORDS)
        if self.boswd is not None:
            self.boswd = np.asarray(self.boswd, dtype=np.int64).ravel()
        if self.up is not None:
            self.up = np.asarray(self.up, dtype=np.float64).reshape(3)
            self.up = self.up / np.linalg.norm(self.up)

    def get_boswd(self) -> np.ndarray:
        """BoSWD counts (3570,), computed from the objects when not stored."""
        if self.boswd is None:
            from .descriptors.pairs import boswd

            self.boswd = boswd(self.objects)
        return self.boswd

    @property
    def place_id(self) -> str:
        """The place this scan belongs to (its own name when ``place`` is unset)."""
        return self.place if self.place else self.scan


#: the former name of :class:`ScanDescription` (a scan's description was called a place
#: before a place came to mean the group of scans of one room); kept for older code
Place = ScanDescription
