"""Voxel grids: points reduced to one centroid (and colour, and voted label) per voxel."""

from __future__ import annotations

import numpy as np

from ..errors import ExtentError, check_shape
from . import unique_values

_PACK_BITS = 21
_PACK_OFF = 1 << (_PACK_BITS - 1)


def pack_keys(keys: np.ndarray) -> np.ndarray | None:
    """(N,) int64 keys that sort like the (N, 3) int64 voxel indices ``keys`` sort
    lexicographically, or None when an index is beyond +-2^20 voxels."""
    if len(keys) and (keys.min() < -_PACK_OFF or keys.max() >= _PACK_OFF):
        return None
    k = keys + _PACK_OFF
    return (k[:, 0] << (2 * _PACK_BITS)) | (k[:, 1] << _PACK_BITS) | k[:, 2]


class VoxelGrid:
    """Accumulates points into voxels; :meth:`result` gives one centroid per voxel.

    Colours are averaged the same way; integer ``labels`` given with the points are
    voted on (:meth:`labels`: the most frequent per voxel, ties to the smaller value).
    Vectorised: each batch is reduced with ``np.unique`` on voxel keys (packed into one
    int64 when they fit, which sorts the same way and is much faster), and batches are
    merged when they pile up. ``voxel == 0`` keeps every point.
    """

    def __init__(self, voxel: float, merge_every: int = 2_000_000) -> None:
        self.voxel = voxel
        self.merge_every = merge_every
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._votes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending = 0
        self._packed: bool | None = None

    @staticmethod
    def _reduce(keys, sums, csums, counts):
        if keys.ndim == 1:
            uk, inv = np.unique(keys, return_inverse=True)
        else:
            uk, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        n = len(uk)
        s = np.stack([np.bincount(inv, sums[:, d], n) for d in range(3)], axis=1)
        c = np.stack([np.bincount(inv, csums[:, d], n) for d in range(3)], axis=1)
        k = np.bincount(inv, counts, n)
        return uk, s, c, k

    @staticmethod
    def _reduce_votes(keys, labels, counts):
        """Sum ``counts`` per distinct (key, label), sorted by key then label."""
        order = np.lexsort((labels, keys))
        keys, labels, counts = keys[order], labels[order], counts[order]
        new = np.ones(len(keys), dtype=bool)
        new[1:] = (keys[1:] != keys[:-1]) | (labels[1:] != labels[:-1])
        start = np.flatnonzero(new)
        return keys[start], labels[start], np.add.reduceat(counts, start)

    def _keys(self, points: np.ndarray) -> np.ndarray:
        keys = np.floor(points / self.voxel).astype(np.int64)
        if self._packed is not False:
            packed = pack_keys(keys)
            if packed is not None:
                self._packed = True
                return packed
            if self._packed:  # earlier batches were packed: unpack them
                self._chunks = [(_unpack(c[0]), *c[1:]) for c in self._chunks]
                self._votes = [(_unpack(v[0]), *v[1:]) for v in self._votes]
            self._packed = False
        return keys

    def add(
        self, points: np.ndarray, colors: np.ndarray | None, labels: np.ndarray | None = None
    ) -> None:
        """Add (N, 3) points with (N, 3) colours (or None) and (N,) integer labels (or
        None; give them with every batch or with none)."""
        if len(points) == 0:
            return
        cols = np.zeros_like(points) if colors is None else colors.astype(np.float64)
        ones = np.ones(len(points))
        if self.voxel > 0:
            keys = self._keys(points)
            self._chunks.append(self._reduce(keys, points, cols, ones))
            if labels is not None:
                if keys.ndim == 2:
                    raise ExtentError(
                        f"label voting needs voxel indices within +-2^20 voxels of "
                        f"{self.voxel:g} m: the coordinates are too large for the voxel size"
                    )
                lab = np.asarray(labels, dtype=np.int64)
                self._votes.append(self._reduce_votes(keys, lab, np.ones(len(lab), np.int64)))
        else:
            self._chunks.append((np.zeros((len(points), 3), np.int64), points, cols, ones))
            if labels is not None:
                lab = np.asarray(labels, dtype=np.int64)
                self._votes.append((np.zeros(len(lab), np.int64), lab, np.ones(len(lab))))
        self._pending += len(self._chunks[-1][0])
        if self.voxel > 0 and self._pending > self.merge_every:
            self._merge()

    def _merge(self) -> None:
        if len(self._chunks) > 1:
            parts = [np.concatenate(x) for x in zip(*self._chunks)]
            self._chunks = [self._reduce(*parts)]
        if len(self._votes) > 1:
            parts = [np.concatenate(x) for x in zip(*self._votes)]
            self._votes = [self._reduce_votes(*parts)]
        self._pending = len(self._chunks[0][0]) if self._chunks else 0

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._chunks:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        if self.voxel > 0:
            self._merge()
            _, s, c, k = self._chunks[0]
        else:
            s, c, k = (np.concatenate([ch[i] for ch in self._chunks]) for i in (1, 2, 3))
        pts = s / k[:, None]
        cols = np.clip(np.rint(c / k[:, None]), 0, 255).astype(np.uint8)
        return pts, cols

    def labels(self) -> np.ndarray:
        """(M,) int64: per voxel of :meth:`result` (same order), its most voted label."""
        if not self._votes:
            return np.zeros(0, np.int64)
        if self.voxel <= 0:
            return np.concatenate([v[1] for v in self._votes])
        self._merge()
        keys, labels, counts = self._votes[0]
        # per key, the label with the most votes: sort by key, then count descending
        order = np.lexsort((labels, -counts, keys))
        keys, labels = keys[order], labels[order]
        first = np.ones(len(keys), dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        return labels[first]


def _unpack(packed: np.ndarray) -> np.ndarray:
    mask = (1 << _PACK_BITS) - 1
    return (
        np.stack([packed >> (2 * _PACK_BITS), (packed >> _PACK_BITS) & mask, packed & mask], axis=1)
        - _PACK_OFF
    )


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M,) int64: the packed key (:func:`pack_keys`) of the voxel of side ``voxel``
    (metres) each of ``points`` (M, 3) falls in, repeats kept."""
    keys = pack_keys(np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64))
    if keys is None:
        raise ExtentError(
            f"a point lies beyond 2^20 voxels of {voxel:g} m from the origin: the "
            "coordinates are too large for the voxel size"
        )
    return keys


def voxel_set(points: np.ndarray, pose: np.ndarray, voxel: float) -> np.ndarray:
    """The voxels of side ``voxel`` (metres) that ``points`` (M, 3) occupy once moved by
    ``pose`` (4, 4): (K,) sorted unique int64 keys, one per voxel (:func:`pack_keys`)."""
    check_shape("points", points, (None, 3))
    check_shape("pose", pose, (4, 4))
    moved = np.asarray(points, np.float64) @ pose[:3, :3].T + pose[:3, 3]
    return unique_values(voxel_keys(moved, voxel))


def shared_fraction(a: np.ndarray, b: np.ndarray) -> float:
    """``|a ∩ b| / min(|a|, |b|)`` of two voxel sets from :func:`voxel_set`; 0 when
    either is empty."""
    if len(a) == 0 or len(b) == 0:
        return 0.0
    common = np.intersect1d(a, b, assume_unique=True).size
    return common / min(len(a), len(b))
