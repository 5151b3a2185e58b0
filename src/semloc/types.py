"""The data that flows between stages: objects and places (no I/O, no stage logic)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .labels import N_WORDS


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
        return cls(
            np.empty(0, np.int16), np.empty((0, 3)), np.empty(0), np.empty(0, np.int64)
        )


@dataclass
class Place:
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
