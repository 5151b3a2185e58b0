"""A batch of places as flat arrays: what the database stores and loads in bulk."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..descriptors import pair_edges
from ..descriptors.pairs import boswd_many
from ..errors import DatabaseError, InputError
from ..labels import N_WORDS
from ..matching.index import DIMS
from ..types import Objects, ScanDescription

DESCRIPTORS = ("bosw", "boswp")  # stored; the others (boswd) derive from the objects
_MAX_COUNT = 2**32 - 1


@dataclass
class PlaceArrays:
    """A batch of n places as flat arrays: what the database stores and loads in bulk.

    scans, places, conditions: n names (``places[i]`` / ``conditions[i]`` may be None);
    bosw: (n, 34) int64 csr point counts; boswp: (n, 1156) int64 csr directed pair
    counts, column ``i * 34 + j``; obj_indptr: (n + 1,) int64, place i's objects are
    ``obj_indptr[i]:obj_indptr[i + 1]`` of obj_words (T,) int word index, obj_centers
    (T, 3) float, obj_radii (T,) float, obj_points (T,) int point counts; obj_extents
    (T, 3) float sizes along the principal axes (NaN rows: unknown) and ups (n, 3) float
    up directions (NaN rows: unknown), both None when no place has them.
    """

    scans: list[str]
    places: list[str | None]
    conditions: list[str | None]
    bosw: sp.csr_matrix
    boswp: sp.csr_matrix
    obj_indptr: np.ndarray
    obj_words: np.ndarray
    obj_centers: np.ndarray
    obj_radii: np.ndarray
    obj_points: np.ndarray
    obj_extents: np.ndarray | None = None
    ups: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scans)

    @classmethod
    def from_places(cls, places: Sequence[ScanDescription]) -> PlaceArrays:
        objs = [p.objects for p in places]
        sizes = np.array([len(o) for o in objs], dtype=np.int64)
        indptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

        def cat(attr: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
            parts = [np.asarray(getattr(o, attr)).reshape(-1, *shape) for o in objs]
            return np.concatenate(parts).astype(dtype) if parts else np.empty((0, *shape), dtype)

        return cls(
            scans=[p.scan for p in places],
            places=[p.place for p in places],
            conditions=[p.condition for p in places],
            bosw=_sparse_rows([p.bosw for p in places], N_WORDS),
            boswp=_sparse_rows([p.boswp.ravel() for p in places], N_WORDS * N_WORDS),
            obj_indptr=indptr,
            obj_words=cat("words", (), np.int64),
            obj_centers=cat("centers", (3,), np.float64),
            obj_radii=cat("radii", (), np.float64),
            obj_points=cat("counts", (), np.int64),
            obj_extents=_extents_of(objs, int(indptr[-1])),
            ups=_ups_of(places),
        )

    def take(self, rows: Sequence[int] | np.ndarray) -> PlaceArrays:
        """The batch of the given rows, in that order."""
        rows = np.asarray(rows, dtype=np.int64)
        lo, hi = self.obj_indptr[rows], self.obj_indptr[rows + 1]
        k = hi - lo
        sel = np.repeat(lo - np.concatenate([[0], np.cumsum(k)[:-1]]), k) + np.arange(k.sum())
        return PlaceArrays(
            scans=[self.scans[r] for r in rows],
            places=[self.places[r] for r in rows],
            conditions=[self.conditions[r] for r in rows],
            bosw=self.bosw[rows],
            boswp=self.boswp[rows],
            obj_indptr=np.concatenate([[0], np.cumsum(k)]).astype(np.int64),
            obj_words=self.obj_words[sel],
            obj_centers=self.obj_centers[sel],
            obj_radii=self.obj_radii[sel],
            obj_points=self.obj_points[sel],
            obj_extents=None if self.obj_extents is None else self.obj_extents[sel],
            ups=None if self.ups is None else self.ups[rows],
        )

    def objects(self, i: int) -> Objects:
        a, b = int(self.obj_indptr[i]), int(self.obj_indptr[i + 1])
        ext = None if self.obj_extents is None else self.obj_extents[a:b].astype(np.float64)
        if ext is not None and (b == a or np.isnan(ext).any()):
            ext = None
        return Objects(
            self.obj_words[a:b].astype(np.int16),
            self.obj_centers[a:b].astype(np.float64),
            self.obj_radii[a:b].astype(np.float64),
            self.obj_points[a:b].astype(np.int64),
            extents=ext,
        )

    def up(self, i: int) -> np.ndarray | None:
        if self.ups is None or np.isnan(self.ups[i]).any():
            return None
        return self.ups[i].astype(np.float64)

    def place(self, i: int, edges: bool = True) -> ScanDescription:
        """Row i as a :class:`ScanDescription` (edges recomputed from the objects unless not
        ``edges``)."""
        objects = self.objects(i)
        return ScanDescription(
            scan=self.scans[i],
            place=self.places[i],
            condition=self.conditions[i],
            bosw=_dense_row(self.bosw, i),
            boswp=_dense_row(self.boswp, i).reshape(N_WORDS, N_WORDS),
            objects=objects,
            edges=pair_edges(objects) if edges else np.empty((0, 3)),
            up=self.up(i),
        )

    def __iter__(self) -> Iterator[ScanDescription]:
        return (self.place(i) for i in range(len(self)))

    def validate(self) -> None:
        """Raise :class:`InputError` unless every array has the documented shape and range."""
        n = len(self.scans)
        if len(self.places) != n or len(self.conditions) != n:
            raise InputError("scans, places and conditions must have the same length")
        for name, m, dim in (("bosw", self.bosw, N_WORDS), ("boswp", self.boswp, N_WORDS**2)):
            if m.shape != (n, dim):
                raise InputError(f"{name}: expected shape ({n}, {dim}), found {m.shape}")
            if m.nnz and (m.data.min() < 0 or m.data.max() > _MAX_COUNT):
                raise InputError(f"{name}: counts must lie in 0..{_MAX_COUNT}")
            if m.nnz and not np.all(np.mod(m.data, 1) == 0):
                raise InputError(f"{name}: counts must be whole numbers")
        ip = np.asarray(self.obj_indptr)
        if ip.shape != (n + 1,) or ip[0] != 0 or np.any(np.diff(ip) < 0):
            raise InputError(f"obj_indptr: expected a non-decreasing ({n + 1},) array from 0")
        t = int(ip[-1])
        for name, a, shape in (
            ("obj_words", self.obj_words, (t,)),
            ("obj_centers", self.obj_centers, (t, 3)),
            ("obj_radii", self.obj_radii, (t,)),
            ("obj_points", self.obj_points, (t,)),
        ):
            if np.shape(a) != shape:
                raise InputError(f"{name}: expected shape {shape}, found {np.shape(a)}")
        if t and (self.obj_words.min() < 0 or self.obj_words.max() >= N_WORDS):
            raise InputError(f"object words must lie in 0..{N_WORDS - 1}")
        if t and (self.obj_points.min() < 0 or self.obj_points.max() > _MAX_COUNT):
            raise InputError(f"object point counts must lie in 0..{_MAX_COUNT}")
        finite = np.all(np.isfinite(self.obj_centers)) and np.all(np.isfinite(self.obj_radii))
        if t and not finite:
            raise InputError("object centres and radii must be finite")
        if len(set(self.scans)) != n:
            seen: set[str] = set()
            dup = next(s for s in self.scans if s in seen or seen.add(s))
            raise InputError(f"scan {dup!r} appears more than once in the batch")


def _dense_row(m: sp.csr_matrix, i: int) -> np.ndarray:
    """Row i of a csr matrix as a dense int64 (W,) array (cheaper than m[i].toarray())."""
    out = np.zeros(m.shape[1], dtype=np.int64)
    a, b = m.indptr[i], m.indptr[i + 1]
    np.add.at(out, m.indices[a:b], m.data[a:b])
    return out


def _sparse_rows(rows: Sequence[np.ndarray], dim: int) -> sp.csr_matrix:
    """(n, dim) int64 csr from n dense (dim,) rows, without an (n, dim) dense array."""
    cols = [np.flatnonzero(r) for r in rows]
    indptr = np.concatenate([[0], np.cumsum([c.size for c in cols])]).astype(np.int64)
    idx = np.concatenate(cols) if cols else np.empty(0, np.int64)
    data = np.concatenate([r[c] for r, c in zip(rows, cols)]) if cols else np.empty(0)
    return sp.csr_matrix(
        (data.astype(np.int64), idx, indptr), shape=(len(rows), dim), dtype=np.int64
    )


def _extents_of(objs: Sequence[Objects], total: int) -> np.ndarray | None:
    if not any(o.extents is not None for o in objs):
        return None
    out = np.full((total, 3), np.nan)
    at = 0
    for o in objs:
        if o.extents is not None:
            out[at : at + len(o)] = np.asarray(o.extents, dtype=np.float64).reshape(-1, 3)
        at += len(o)
    return out


def _ups_of(places: Sequence[ScanDescription]) -> np.ndarray | None:
    if not any(p.up is not None for p in places):
        return None
    return np.array([p.up if p.up is not None else [np.nan] * 3 for p in places], np.float64)


def derived_counts(
    indptr: np.ndarray, words: np.ndarray, centers: np.ndarray
) -> dict[str, sp.csr_matrix]:
    """The counts of the index's descriptors that are not stored but derive from the
    objects (``boswd``), for all places at once. Unknown ones raise :class:`DatabaseError`."""
    out = {}
    for d in DIMS:
        if d in DESCRIPTORS:
            continue
        if d != "boswd":
            raise DatabaseError(f"descriptor {d!r} is neither stored nor derivable")
        out[d] = boswd_many(indptr, words, centers)
    return out


def _column_stats(counts: sp.csr_matrix, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(dim,) int64 column totals n_w and (dim,) int64 document frequencies df_w."""
    counts = sp.csr_matrix(counts)
    data = np.asarray(counts.data, dtype=np.int64)
    # float64 sums of integers are exact below 2**53
    total = np.rint(np.bincount(counts.indices, weights=data, minlength=dim)).astype(np.int64)
    df = np.bincount(counts.indices[data > 0], minlength=dim).astype(np.int64)
    return total, df
