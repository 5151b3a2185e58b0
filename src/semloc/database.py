"""The place database: every known place in one SQLite file (format ``semloc-db/1``).

Layout (stdlib :mod:`sqlite3`, one file, rollback journal):

``meta(key, value)``
    ``format`` = ``semloc-db/1``, ``created`` (ISO time), ``words`` (the 34 vocabulary
    words joined by ``,``: a database is only read by a semloc with the same vocabulary).
``places(id, scan UNIQUE, place, condition, bosw, boswp, objects, added)``
    One row per scan, ``id`` in insertion order. The three BLOBs use one codec
    (:func:`encode_planes`, :class:`Layout`): a row's elements as fixed-width
    little-endian fields, split into byte planes (byte 0 of every element, then byte 1,
    ...); the near-constant planes are raw-DEFLATEd, the near-random ones (low mantissa
    bytes of floats, low byte of point counts: DEFLATE cannot shrink them) follow as
    they are. ``bosw`` / ``boswp`` hold the nonzero entries of the count vector as
    (index delta uint16, count uint32) -- the index is the word ``w`` resp. the pair
    ``i * 34 + j``, stored as the gap to the previous index of the row. ``objects``
    holds (word uint8, centre float32 x 3, radius float32, points uint32) per object, in
    object order. A realistic place (12 words, 25 pairs, 36 objects) takes ~860 bytes
    on disk, row, scan-name index and page slack included. Descriptors the index needs
    that derive from the objects (boswd) are not stored: :func:`boswd_rows` computes
    them for all rows at index load.
``places.graph``
    Optional (NULL for places described without it, and absent from databases written
    before it): the place's up direction (3 float16) and, per object, its two smaller sizes
    along the principal axes as fractions of the largest (uint8), raw-DEFLATEd
    (:func:`encode_graph`); about 2 bytes per object. Graph matching needs the sizes.
``sources(scan, path)``
    Optional: the scan folder each place was added from (ICP refinement reads its
    labelled cloud).
``stats(descriptor, places, col_total, doc_freq)``
    Per descriptor the column statistics tf-idf needs: ``n_w`` (col_total, (W,) int64)
    and ``df_w`` (doc_freq, (W,) int64) over the ``places`` rows. Every add / replace /
    remove updates them in the same transaction as the rows, so they are always those of
    the rows (checked when the index is loaded).

Crash safety: the rollback journal (``journal_mode=DELETE``) with ``synchronous=FULL``.
Every change is one transaction (``BEGIN IMMEDIATE`` ... ``COMMIT``); a process killed in
the middle leaves a hot journal that the next opener rolls back, so the file holds the
database as it was before or after, never half a batch. DELETE rather than WAL keeps the
database one self-contained file at rest (WAL keeps committed data in ``-wal`` / ``-shm``
side files until a checkpoint and needs shared memory, so it breaks on network file
systems and when the one file is copied); the workload -- batch adds, read-mostly
queries that load the whole index once -- gains nothing from WAL's concurrent readers.

Concurrency: writers are serialised. A writer waits up to ``timeout`` seconds for another
writer's transaction to end, then fails with :class:`DatabaseError` ("database is locked
by another writer").
"""

from __future__ import annotations

import functools
import logging
import os
import sqlite3
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import DatabaseError, InputError
from .labels import N_WORDS, WORDS
from .matching.config import DEFAULT, PRESETS, MatchConfig
from .matching.index import DIMS, Decision, PlaceIndex, Scores
from .types import Objects, Place

log = logging.getLogger(__name__)

FORMAT = "semloc-db/1"
FORMAT_PREFIX = "semloc-db/"
APPLICATION_ID = 0x53454D4C  # "SEML" in PRAGMA application_id: `file` can tell what it is
VOCABULARY = ",".join(WORDS)
# the descriptors a row stores, with their stats (others, such as boswd, derive from objects)
DESCRIPTORS = ("bosw", "boswp")
DEFAULT_TIMEOUT = 5.0  # seconds a writer waits for another writer
_CHUNK = 4096  # rows encoded and inserted per executemany inside the one transaction
_MAX_COUNT = 2**32 - 1

_SCHEMA = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    """CREATE TABLE places (
        id INTEGER PRIMARY KEY,
        scan TEXT NOT NULL UNIQUE,
        place TEXT,
        condition TEXT,
        bosw BLOB NOT NULL,
        boswp BLOB NOT NULL,
        objects BLOB NOT NULL,
        added REAL NOT NULL,
        graph BLOB
    )""",
    """CREATE TABLE stats (
        descriptor TEXT PRIMARY KEY,
        places INTEGER NOT NULL,
        col_total BLOB NOT NULL,
        doc_freq BLOB NOT NULL
    )""",
)
_TABLES = ("meta", "places", "stats")
# where each scan's folder was when added (for ICP refinement on its labelled cloud);
# databases written before this table existed simply have no sources
_SOURCES = "CREATE TABLE IF NOT EXISTS sources (scan TEXT PRIMARY KEY, path TEXT NOT NULL)"

# SQLite primary result codes (sqlite3 exposes them as exc.sqlite_errorcode, extended)
_SQLITE_BUSY, _SQLITE_LOCKED, _SQLITE_CORRUPT, _SQLITE_NOTADB = 5, 6, 11, 26

# ---------------------------------------------------------------------------- the codec


@dataclass(frozen=True)
class Layout:
    """How one kind of record is laid out: fixed-width little-endian fields per element.

    fields: (name, dtype[, count]) in element order; raw: byte planes stored as they are
    (bytes that are close to uniformly random, such as the low mantissa bytes of floats,
    which DEFLATE cannot shrink and only spends time on); every other plane is DEFLATEd.
    """

    fields: tuple[tuple, ...]
    raw: tuple[int, ...] = ()

    @property
    def widths(self) -> list[int]:
        return [np.dtype(f[1]).itemsize * (f[2] if len(f) > 2 else 1) for f in self.fields]

    @property
    def width(self) -> int:
        return sum(self.widths)

    @property
    def order(self) -> np.ndarray:
        """Plane permutation: the compressed planes first, then the raw ones."""
        packed = [p for p in range(self.width) if p not in self.raw]
        return np.array(packed + list(self.raw), dtype=np.int64)

    def pack(self, columns: Sequence[np.ndarray]) -> np.ndarray:
        """(T, P) uint8 planes from per-field arrays (T,) or (T, c), cast to field dtypes."""
        parts = []
        for col, f in zip(columns, self.fields):
            a = np.ascontiguousarray(np.asarray(col).astype(f[1], copy=False))
            parts.append(a.reshape(len(a), f[2] if len(f) > 2 else 1).view(np.uint8))
        return np.hstack(parts)

    def unpack(self, planes: np.ndarray) -> list[np.ndarray]:
        """Inverse of :meth:`pack`: per field a (T,) or (T, c) array of the field dtype."""
        out, at = [], 0
        for f, w in zip(self.fields, self.widths):
            a = np.ascontiguousarray(planes[:, at : at + w]).view(f[1])
            out.append(a if len(f) > 2 else a.reshape(-1))
            at += w
        return out


# bosw / boswp: nonzero entries as (gap to the previous index, count)
SPARSE = Layout((("delta", "<u2"), ("count", "<u4")))
# objects: word, centre, radius, points; the three low bytes of each float32 and the low
# byte of the point count are raw
OBJECTS = Layout(
    (("word", "u1"), ("center", "<f4", 3), ("radius", "<f4"), ("points", "<u4")),
    raw=(1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17),
)


_inflate = functools.partial(zlib.decompress, wbits=-15)


def _plane_offsets(indptr: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Byte c of element j of row r (k_r elements from s_r) sits at ``base + c * step``:
    returns (T,) int64 base ``width * s_r + j`` and (T,) int64 step ``k_r``."""
    k = np.diff(indptr)
    start = np.repeat(indptr[:-1], k)
    base = (width - 1) * start + np.arange(int(indptr[-1]), dtype=np.int64)
    return base, np.repeat(k, k)


def encode_planes(planes: np.ndarray, indptr: np.ndarray, layout: Layout) -> list[bytes]:
    """Per row: DEFLATE(its compressed planes) followed by its raw planes, as is.

    planes: (T, P) uint8, element t's P bytes (:meth:`Layout.pack`); indptr: (n + 1,)
    row partition of the T elements. Inside a row the planes follow ``layout.order``,
    each plane holding that byte of every element of the row (plane-major), so the
    near-constant bytes (high bytes of counts, float exponents) sit side by side.
    Returns n ``bytes``.
    """
    planes = np.ascontiguousarray(planes, dtype=np.uint8)[:, layout.order]
    width = layout.width
    indptr = np.asarray(indptr, dtype=np.int64)
    out = np.empty(planes.size, dtype=np.uint8)
    base, step = _plane_offsets(indptr, width)
    for c in range(width):
        out[base + c * step] = planes[:, c]
    view = memoryview(out)
    starts = (width * indptr[:-1]).tolist()
    splits = (width * indptr[:-1] + (width - len(layout.raw)) * np.diff(indptr)).tolist()
    ends = (width * indptr[1:]).tolist()
    # raw DEFLATE (no zlib header / checksum: SQLite guards its pages)
    compress = functools.partial(zlib.compress, level=6, wbits=-15)
    if not layout.raw:
        return [compress(view[a:b]) for a, b in zip(starts, ends)]
    return [compress(view[a:m]) + view[m:b] for a, m, b in zip(starts, splits, ends)]


def _split_inflate(blob: bytes) -> tuple[bytes, bytes]:
    """(inflated compressed part, raw tail) of one record."""
    d = zlib.decompressobj(wbits=-15)
    head = d.decompress(blob)
    if not d.eof:
        raise ValueError("truncated compressed record")
    return head, d.unused_data


def decode_planes(blobs: Sequence[bytes], layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_planes`: n blobs -> (T, P) uint8 planes, (n+1,) indptr.

    Raises ValueError (or zlib.error) when a blob is not a record of this layout.
    """
    width, n_raw = layout.width, len(layout.raw)
    if n_raw:
        parts = list(map(_split_inflate, blobs))
        raw = [h + t for h, t in parts]
        k = np.fromiter((len(h) for h, _ in parts), np.int64, len(parts)) // (width - n_raw)
        tails = np.fromiter((len(t) for _, t in parts), np.int64, len(parts))
        nbytes = np.fromiter(map(len, raw), np.int64, len(raw))
        bad = np.flatnonzero((tails != n_raw * k) | (nbytes != width * k))
    else:
        raw = list(map(_inflate, blobs))
        nbytes = np.fromiter(map(len, raw), np.int64, len(raw))
        k = nbytes // width
        bad = np.flatnonzero(nbytes % width)
    if bad.size:
        raise ValueError(f"record {int(bad[0])} does not hold whole {width}-byte elements")
    indptr = np.zeros(k.size + 1, dtype=np.int64)
    np.cumsum(k, out=indptr[1:])
    buf = np.frombuffer(b"".join(raw), dtype=np.uint8)
    planes = np.empty((int(indptr[-1]), width), dtype=np.uint8)
    base, step = _plane_offsets(indptr, width)
    for c, p in enumerate(layout.order.tolist()):
        planes[:, p] = buf[base + c * step]
    return planes, indptr


def encode_sparse(counts: sp.csr_matrix) -> list[bytes]:
    """The blobs of a sparse count matrix (n, W), W <= 65536: one per row."""
    counts = sp.csr_matrix(counts, copy=True)  # the caller's matrix stays as it was
    counts.eliminate_zeros()
    counts.sort_indices()
    indptr = counts.indptr.astype(np.int64)
    idx = counts.indices.astype(np.int64)
    delta = idx.copy()
    starts = indptr[:-1][np.diff(indptr) > 0]
    delta[1:] -= idx[:-1]
    delta[starts] = idx[starts]
    return encode_planes(SPARSE.pack([delta, counts.data]), indptr, SPARSE)


def decode_sparse(blobs: Sequence[bytes], dim: int) -> sp.csr_matrix:
    """Inverse of :func:`encode_sparse`: n blobs -> (n, dim) int64 csr (sorted indices)."""
    planes, indptr = decode_planes(blobs, SPARSE)
    delta, data = SPARSE.unpack(planes)
    csum = np.cumsum(delta, dtype=np.int64)
    k = np.diff(indptr)
    before = np.concatenate([[0], csum])[indptr[:-1]]
    idx = csum - np.repeat(before, k)
    first = np.zeros(idx.size, dtype=bool)
    first[indptr[:-1][k > 0]] = True
    if idx.size and (idx.max() >= dim or np.any(delta[~first] == 0)):
        raise ValueError(f"sparse blob holds an index outside 0..{dim - 1} or a repeated one")
    return sp.csr_matrix(
        (data.astype(np.int64), idx.astype(np.int32), indptr), shape=(len(blobs), dim)
    )


# ------------------------------------------------------------------------ place batches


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
    def from_places(cls, places: Sequence[Place]) -> PlaceArrays:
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

    def place(self, i: int, edges: bool = True) -> Place:
        """Row i as a :class:`Place` (edges recomputed from the objects unless not
        ``edges``)."""
        from .descriptors import pair_edges

        objects = self.objects(i)
        return Place(
            scan=self.scans[i],
            place=self.places[i],
            condition=self.conditions[i],
            bosw=_dense_row(self.bosw, i),
            boswp=_dense_row(self.boswp, i).reshape(N_WORDS, N_WORDS),
            objects=objects,
            edges=pair_edges(objects) if edges else np.empty((0, 3)),
            up=self.up(i),
        )

    def __iter__(self) -> Iterator[Place]:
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


def _ups_of(places: Sequence[Place]) -> np.ndarray | None:
    if not any(p.up is not None for p in places):
        return None
    return np.array([p.up if p.up is not None else [np.nan] * 3 for p in places], np.float64)


def encode_graph(batch: PlaceArrays) -> list[bytes | None]:
    """The ``graph`` blobs of a batch, one per place (None: the place has no sizes):
    up as 3 float16 (NaN: unknown), then per object its two smaller sizes along the
    principal axes as fractions of the largest (uint8 in 1/255; the largest is twice the
    stored radius), raw-DEFLATEd."""
    out: list[bytes | None] = []
    ip = batch.obj_indptr
    for i in range(len(batch)):
        a, b = int(ip[i]), int(ip[i + 1])
        ext = None if batch.obj_extents is None else batch.obj_extents[a:b]
        if ext is None or np.isnan(ext).any():
            out.append(None)
            continue
        up = batch.ups[i] if batch.ups is not None else np.full(3, np.nan)
        big = np.maximum(ext[:, :1], 1e-9)
        frac = np.clip(np.round(ext[:, 1:] / big * 255), 0, 255).astype(np.uint8)
        raw = np.asarray(up, "<f2").tobytes() + frac.T.tobytes()  # plane by plane
        comp = zlib.compressobj(9, zlib.DEFLATED, -15)
        out.append(comp.compress(raw) + comp.flush())
    return out


def decode_graph(
    blob: bytes | None, radii: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Inverse of :func:`encode_graph` for one place: (extents (M, 3) or None, up (3,)
    or None); ``radii``: the place's (M,) stored radii."""
    if blob is None:
        return None, None
    raw = _inflate(blob)
    m = len(radii)
    if len(raw) != 6 + 2 * m:
        raise ValueError(f"graph record of {len(raw)} bytes for {m} objects")
    up = np.frombuffer(raw[:6], "<f2").astype(np.float64)
    frac = np.frombuffer(raw[6:], np.uint8).reshape(2, m).T / 255.0
    big = 2 * np.asarray(radii, dtype=np.float64)
    ext = np.column_stack([big, big * frac[:, 0], big * frac[:, 1]])
    return ext, (None if np.isnan(up).any() else up)


def encode_objects(batch: PlaceArrays) -> list[bytes]:
    """The ``objects`` blobs of a batch, one per place (see the module doc)."""
    planes = OBJECTS.pack([batch.obj_words, batch.obj_centers, batch.obj_radii, batch.obj_points])
    return encode_planes(planes, batch.obj_indptr, OBJECTS)


def decode_objects(blobs: Sequence[bytes]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Inverse of :func:`encode_objects`: (indptr, [words, centers, radii, points])."""
    planes, indptr = decode_planes(blobs, OBJECTS)
    return indptr, OBJECTS.unpack(planes)


_PAIR_BLOCK = 32  # places per block in the pair distance computation


def boswd_rows(indptr: np.ndarray, words: np.ndarray, centers: np.ndarray) -> sp.csr_matrix:
    """BoSWD of many places at once: (n, BOSWD_DIM) int64 csr.

    indptr (n+1,), words (T,), centers (T, 3) float64: the objects of n places. Row i
    equals ``semloc.descriptors.boswd`` of place i's objects (same pairs, same float64
    arithmetic: the norm of the centre difference, ``< MAX_DISTANCE``, ``np.digitize``
    into ``DISTANCE_EDGES``). Places are processed in blocks of similar object counts
    as dense (block, k, k) distance arrays.
    """
    from .labels.vocab import BOSWD_DIM, DISTANCE_EDGES, MAX_DISTANCE, N_BINS, pair_index

    indptr = np.asarray(indptr, dtype=np.int64)
    words = np.asarray(words, dtype=np.int64)
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    n = indptr.size - 1
    k = np.diff(indptr)
    by_size = np.argsort(k, kind="stable")
    parts = []
    for lo in range(0, n, _PAIR_BLOCK):
        block = by_size[lo : lo + _PAIR_BLOCK]
        kk = k[block]
        width = int(kk.max()) if block.size else 0
        if width < 2:
            parts.append(sp.csr_matrix((block.size, BOSWD_DIM), dtype=np.int64))
            continue
        slot = np.arange(width)
        valid = slot[None, :] < kk[:, None]
        obj = np.where(valid, indptr[block, None] + slot[None, :], 0)
        far = 1e9 + 1e7 * slot  # padding slots: far from everything and from each other
        d2 = np.zeros((block.size, width, width))
        for axis in range(3):
            c = np.where(valid, centers[obj, axis], far)
            diff = c[:, :, None] - c[:, None, :]
            d2 += diff * diff
        # d < MAX_DISTANCE implies d2 < MAX_DISTANCE**2 (sqrt is monotonic): prefilter on
        # d2, then the exact test on the norm itself, as descriptors.boswd computes it
        keep = d2 <= MAX_DISTANCE * MAX_DISTANCE * (1 + 1e-12)
        keep &= np.triu(np.ones((width, width), dtype=bool), 1)[None]
        flat = np.flatnonzero(keep)
        d = np.sqrt(d2.ravel()[flat])
        exact = d < MAX_DISTANCE
        flat, d = flat[exact], d[exact]
        r, ab = np.divmod(flat, width * width)
        a, b = np.divmod(ab, width)
        bins = np.zeros(d.size, dtype=np.int64)  # np.digitize(d, DISTANCE_EDGES), cheaper
        for edge in DISTANCE_EDGES:
            bins += d >= edge
        key = pair_index(words[obj[r, a]], words[obj[r, b]]) * N_BINS + bins
        dense = np.bincount(r * BOSWD_DIM + key, minlength=block.size * BOSWD_DIM)
        nz = np.flatnonzero(dense)  # row-major: rows in order, columns sorted
        row_ptr = np.zeros(block.size + 1, dtype=np.int64)
        np.cumsum(np.bincount(nz // BOSWD_DIM, minlength=block.size), out=row_ptr[1:])
        parts.append(
            sp.csr_matrix((dense[nz], nz % BOSWD_DIM, row_ptr), shape=(block.size, BOSWD_DIM))
        )
    if not parts:
        return sp.csr_matrix((n, BOSWD_DIM), dtype=np.int64)
    stacked = sp.vstack(parts, format="csr")
    inverse = np.empty(n, dtype=np.int64)
    inverse[by_size] = np.arange(n)
    return stacked[inverse].astype(np.int64)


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
        out[d] = boswd_rows(indptr, words, centers)
    return out


def _column_stats(counts: sp.csr_matrix, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(dim,) int64 column totals n_w and (dim,) int64 document frequencies df_w."""
    counts = sp.csr_matrix(counts)
    data = np.asarray(counts.data, dtype=np.int64)
    # float64 sums of integers are exact below 2**53
    total = np.rint(np.bincount(counts.indices, weights=data, minlength=dim)).astype(np.int64)
    df = np.bincount(counts.indices[data > 0], minlength=dim).astype(np.int64)
    return total, df


# ------------------------------------------------------------------------- the database


@dataclass
class DescriptorStats:
    """tf-idf statistics of one descriptor: places M, col_total (W,) n_w, doc_freq (W,) df_w."""

    places: int
    col_total: np.ndarray
    doc_freq: np.ndarray

    @property
    def total(self) -> int:
        """N: all occurrences of all words over all places."""
        return int(self.col_total.sum())


class PlaceDatabase:
    """The places of one SQLite file; open with :meth:`open`, use as a context manager.

    >>> with PlaceDatabase.open("places.db", create=True) as db:   # doctest: +SKIP
    ...     db.add(places)
    ...     result = db.query(place)
    """

    def __init__(self, conn: sqlite3.Connection, path: Path, timeout: float) -> None:
        self._conn = conn
        self.path = path
        self.timeout = timeout
        self.meta: dict[str, str] = {}
        self._index: PlaceIndex | None = None
        self._index_version: int | None = None

    def __repr__(self) -> str:
        return f"PlaceDatabase({str(self.path)!r})"

    # -- opening, validating, closing

    @classmethod
    def open(
        cls,
        path: str | os.PathLike[str],
        create: bool = False,
        *,
        timeout: float = DEFAULT_TIMEOUT,
    ) -> PlaceDatabase:
        """Open the database at ``path``; with ``create``, make one if there is no file.

        An existing file must be a semloc database of this format (an empty file counts as
        no database yet when ``create``). timeout: seconds to wait for another writer.
        Raises :class:`DatabaseError` naming the file and what is wrong.
        """
        path = Path(path)
        if path.is_dir():
            raise DatabaseError("is a folder, not a database file", path)
        exists = path.exists()
        if not exists and not create:
            raise DatabaseError("no such database (semloc db add creates one)", path)
        if not exists and not path.parent.is_dir():
            raise DatabaseError(f"cannot create: folder {path.parent} does not exist", path)
        empty = exists and path.stat().st_size == 0
        if empty and not create:
            raise DatabaseError("empty file, not a semloc database", path)
        try:
            conn = sqlite3.connect(path, timeout=timeout, isolation_level=None)
        except sqlite3.Error as exc:
            raise DatabaseError(f"cannot open ({exc})", path) from None
        db = cls(conn, path, timeout)
        try:
            db._validate(create=create and (not exists or empty))
        except BaseException:
            conn.close()
            raise
        return db

    def _validate(self, create: bool) -> None:
        try:
            self._conn.execute("PRAGMA synchronous=FULL")  # fsync the journal and the file
            tables = self._tables()
            if not tables and create:
                self._create()
                tables = self._tables()
        except sqlite3.Error as exc:
            raise self._error(exc, "cannot read") from None
        if not tables:
            raise DatabaseError("not a semloc database (an SQLite file with no tables)", self.path)
        if "meta" not in tables:
            shown = ", ".join(sorted(tables)[:5])
            raise DatabaseError(
                f"not a semloc database (no meta table; it holds {shown})", self.path
            )
        try:
            meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.Error as exc:
            raise DatabaseError(
                f"not a semloc database (meta table unreadable: {exc})", self.path
            ) from None
        fmt = meta.get("format")
        if fmt is None:
            raise DatabaseError("not a semloc database (meta table has no format)", self.path)
        if not str(fmt).startswith(FORMAT_PREFIX):
            raise DatabaseError(f"not a semloc database (format {fmt!r})", self.path)
        if fmt != FORMAT:
            raise DatabaseError(f"format {fmt}, this semloc reads {FORMAT}", self.path)
        missing = [t for t in _TABLES if t not in tables]
        if missing:
            raise DatabaseError(f"damaged semloc database (no table {missing[0]})", self.path)
        if meta.get("words") != VOCABULARY:
            raise DatabaseError(
                f"built with another vocabulary than this semloc's {N_WORDS} words", self.path
            )
        self.meta = meta

    def _tables(self) -> set[str]:
        rows = self._conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        return {r[0] for r in rows}

    def _create(self) -> None:
        with self._write():
            if self._tables():  # another process created it meanwhile
                return
            for stmt in (*_SCHEMA, _SOURCES):
                self._conn.execute(stmt)
            created = datetime.now(UTC).isoformat(timespec="seconds")
            self._conn.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?)",
                [("format", FORMAT), ("created", created), ("words", VOCABULARY)],
            )
            for d in DESCRIPTORS:
                zero = np.zeros(DIMS[d], dtype="<i8").tobytes()
                self._conn.execute("INSERT INTO stats VALUES (?, 0, ?, ?)", (d, zero, zero))
            self._conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            self._conn.execute("PRAGMA user_version = 1")
        log.info("created place database %s", self.path)

    def close(self) -> None:
        self._conn.close()
        self._index = None

    def __enter__(self) -> PlaceDatabase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _error(self, exc: sqlite3.Error, doing: str) -> DatabaseError:
        code = (getattr(exc, "sqlite_errorcode", None) or 0) & 0xFF
        if code in (_SQLITE_BUSY, _SQLITE_LOCKED) or "locked" in str(exc):
            return DatabaseError(
                f"database is locked by another writer (waited {self.timeout:g} s)", self.path
            )
        if code == _SQLITE_NOTADB:
            return DatabaseError("not an SQLite database (nor a semloc one)", self.path)
        if code == _SQLITE_CORRUPT:
            return DatabaseError(f"database file is damaged ({exc})", self.path)
        return DatabaseError(f"{doing}: {exc}", self.path)

    @contextmanager
    def _write(self) -> Iterator[None]:
        """One write transaction: ``BEGIN IMMEDIATE`` (waits for other writers) ... COMMIT."""
        try:
            self._conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._error(exc, "cannot start a write") from None
        try:
            yield
            self._conn.execute("COMMIT")
        except BaseException as exc:
            if self._conn.in_transaction:
                self._conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error):
                raise self._error(exc, "write failed") from None
            raise

    @contextmanager
    def _read(self) -> Iterator[None]:
        """A read transaction: everything read inside sees one state of the file."""
        try:
            self._conn.execute("BEGIN")
            try:
                yield
            finally:
                if self._conn.in_transaction:
                    self._conn.execute("COMMIT")
        except sqlite3.Error as exc:
            raise self._error(exc, "read failed") from None

    def _data_version(self) -> int:
        return int(self._conn.execute("PRAGMA data_version").fetchone()[0])

    # -- reading

    def __len__(self) -> int:
        return int(self._execute("SELECT COUNT(*) FROM places").fetchone()[0])

    def __contains__(self, scan: object) -> bool:
        row = self._execute("SELECT 1 FROM places WHERE scan = ?", (scan,)).fetchone()
        return row is not None

    def _execute(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor:
        try:
            return self._conn.execute(sql, args)
        except sqlite3.Error as exc:
            raise self._error(exc, "read failed") from None

    def scans(self) -> list[str]:
        """Every scan name, in insertion order."""
        return [r[0] for r in self._execute("SELECT scan FROM places ORDER BY id")]

    def get(self, scan: str) -> Place:
        """The stored place of ``scan`` (centres and radii at float32 precision; graph
        edges recomputed from the objects; describe's params are not stored)."""
        batch = self._load_arrays("WHERE scan = ?", (scan,))
        if not len(batch):
            raise DatabaseError(f"no scan {scan!r} in the database", self.path)
        return batch.place(0)

    def places(self) -> Iterator[Place]:
        """Every stored place, in insertion order."""
        return iter(self._load_arrays())

    def arrays(self) -> PlaceArrays:
        """Every stored place as one :class:`PlaceArrays` batch, in insertion order."""
        return self._load_arrays()

    def _has_graph_column(self) -> bool:
        cols = self._execute("PRAGMA table_info(places)").fetchall()
        return any(c[1] == "graph" for c in cols)

    def _load_arrays(self, where: str = "", args: Sequence[Any] = ()) -> PlaceArrays:
        graph = "graph" if self._has_graph_column() else "NULL"
        sql = (
            f"SELECT scan, place, condition, bosw, boswp, objects, {graph} FROM places "
            f"{where} ORDER BY id"
        )
        rows = self._execute(sql, args).fetchall()
        cols = list(zip(*rows)) if rows else [[] for _ in range(7)]
        try:
            bosw = decode_sparse(cols[3], DIMS["bosw"])
            boswp = decode_sparse(cols[4], DIMS["boswp"])
            indptr, (words, centers, radii, points) = decode_objects(cols[5])
            extents, ups = None, None
            if any(g is not None for g in cols[6]):
                extents = np.full((len(words), 3), np.nan)
                ups = np.full((len(rows), 3), np.nan)
                for i, blob in enumerate(cols[6]):
                    a, b = int(indptr[i]), int(indptr[i + 1])
                    ext, up = decode_graph(blob, radii[a:b])
                    if ext is not None:
                        extents[a:b] = ext
                    if up is not None:
                        ups[i] = up
        except (zlib.error, ValueError) as exc:
            raise DatabaseError(f"damaged place record ({exc})", self.path) from None
        return PlaceArrays(
            list(cols[0]), list(cols[1]), list(cols[2]), bosw, boswp, indptr,
            words.astype(np.int16), centers.astype(np.float64).reshape(-1, 3),
            radii.astype(np.float64), points.astype(np.int64), extents, ups,
        )  # fmt: skip

    def stats(self) -> dict[str, DescriptorStats]:
        """The stored tf-idf statistics per descriptor (``bosw``, ``boswp``)."""
        rows = self._execute("SELECT descriptor, places, col_total, doc_freq FROM stats")
        return {
            d: DescriptorStats(
                int(m),
                np.frombuffer(tot, dtype="<i8").astype(np.int64),
                np.frombuffer(df, dtype="<i8").astype(np.int64),
            )
            for d, m, tot, df in rows
        }

    def info(self) -> dict[str, Any]:
        """A summary: path, format, created, places (rows), distinct places, bytes on disk."""
        n = len(self)
        distinct = self._execute(
            "SELECT COUNT(DISTINCT COALESCE(place, scan)) FROM places"
        ).fetchone()[0]
        conditions = dict(
            self._execute(
                "SELECT COALESCE(condition, ''), COUNT(*) FROM places GROUP BY 1 ORDER BY 1"
            ).fetchall()
        )
        size = self.path.stat().st_size
        return {
            "db": str(self.path),
            "format": self.meta.get("format"),
            "created": self.meta.get("created"),
            "places": n,
            "distinct_places": int(distinct),
            "conditions": conditions,
            "bytes": size,
            "bytes_per_place": round(size / n, 1) if n else None,
            "scans": self.scans(),
        }

    def check(self) -> list[str]:
        """Every problem found: SQLite's integrity check, and stats that disagree with rows."""
        problems = [
            r[0] for r in self._execute("PRAGMA integrity_check").fetchall() if r[0] != "ok"
        ]
        with self._read():
            batch = self._load_arrays()
            stored = self.stats()
        for d, counts in (("bosw", batch.bosw), ("boswp", batch.boswp)):
            problems += _stats_problems(d, stored.get(d), counts)
        return problems

    # -- the in-memory index

    def index(self) -> PlaceIndex:
        """All places in a :class:`PlaceIndex` (rows in insertion order), cached.

        Built in bulk from the stored blobs (no per-row arithmetic); kept in step with
        :meth:`add` on this object and reloaded when another process changed the file.
        """
        if self._index is not None and self._data_version() == self._index_version:
            return self._index
        t0 = time.perf_counter()
        derive = any(d not in DESCRIPTORS for d in DIMS)  # e.g. boswd, from the objects
        columns = "scan, place, condition, bosw, boswp" + (", objects" if derive else "")
        with self._read():
            rows = self._execute(f"SELECT {columns} FROM places ORDER BY id").fetchall()
            stored = self.stats()
            version = self._data_version()  # inside the read: the state these rows are
        cols = list(zip(*rows)) if rows else [[] for _ in range(6)]
        try:
            counts = {
                "bosw": decode_sparse(cols[3], DIMS["bosw"]),
                "boswp": decode_sparse(cols[4], DIMS["boswp"]),
            }
            if derive:
                indptr, (words, centers, _, _) = decode_objects(cols[5])
                counts.update(derived_counts(indptr, words, centers.reshape(-1, 3)))
        except (zlib.error, ValueError) as exc:
            raise DatabaseError(f"damaged place record ({exc})", self.path) from None
        for d in DESCRIPTORS:
            problems = _stats_problems(d, stored.get(d), counts[d])
            if problems:
                raise DatabaseError(problems[0] + " (modified outside semloc?)", self.path)
        index = PlaceIndex()
        scans = list(cols[0])
        place_ids = [p if p else s for s, p in zip(scans, cols[1])]
        index.add_matrices(scans, place_ids, list(cols[2]), counts)
        self._index, self._index_version = index, version
        log.debug("loaded %d places in %.3f s", len(rows), time.perf_counter() - t0)
        return index

    def query(
        self,
        place: Place,
        config: MatchConfig = DEFAULT,
        top_k: int = 5,
        *,
        exclude_self: bool = False,
        query_cloud: Any = None,
        clouds: Any = None,
    ) -> dict[str, Any]:
        """Match ``place`` against the database; DESIGN.md's ``db query --json`` document.

        Ranks every row (the in-memory index), then, when ``config.verify_top > 0``,
        verifies the best places geometrically from the stored objects
        (:func:`semloc.matching.match.verified_decision`), which also gives the pose.
        exclude_self: leave the row whose scan is ``place.scan`` (if any) out, with the
        statistics of the database without it (what ``evaluate`` does).
        query_cloud, clouds: the query's ICP-ready labelled cloud and a
        :class:`semloc.pipeline.CloudCache`; with both (and ``config.refine`` icp or dense)
        the pose of an accepted match is refined by ICP on the matched scan's labelled
        cloud, read from the folder it was added from.
        """
        from .matching.index import decide
        from .matching.match import DENSE_GRAPH_TOP, top_places, verified_decision

        index = self.index()
        exclude = None
        if exclude_self and place.scan in index.scans:
            exclude = index.scans.index(place.scan)
        scores = index.scores(place, config, exclude)
        rows = scores.rows
        groups = index.groups if rows.size == len(index) else index.groups[rows]

        fetched: dict[int, Place] = {}
        refine = query_cloud is not None and clouds is not None
        # the dense check re-ranks the best places by graph similarity
        dense = DENSE_GRAPH_TOP if refine and config.refine == "dense" else 0
        shortlist = max(config.verify_top, config.graph_top, dense)
        if shortlist > 0 and rows.size:
            # fetch the candidates verification (or graph matching) will ask for in one
            # read (a guess at its choice; a candidate beyond these is read on its own)
            first = decide(scores, groups, config, top_k)
            if first.best is not None:
                want = top_places(first.score, groups, shortlist)
                found = self._places_of([index.scans[int(rows[i])] for i in want])
                fetched = {i: p for i, p in zip(want, found) if p is not None}

        def candidate(i: int) -> Place:
            if i not in fetched:
                (fetched[i],) = self._places_of([index.scans[int(rows[i])]])
            if fetched[i] is None:
                raise DatabaseError("a candidate scan vanished from the database", self.path)
            return fetched[i]

        def cloud_of(i: int):
            return clouds.get(self.source(index.scans[int(rows[i])]))

        decision = verified_decision(
            place,
            scores,
            groups,
            config,
            candidate,
            top_k,
            query_cloud=query_cloud if refine else None,
            get_cloud=cloud_of if refine else None,
        )
        return query_document(index, place.scan, scores, decision, config)

    def source(self, scan: str) -> Path | None:
        """The scan folder ``scan`` was added from (None: not recorded)."""
        if "sources" not in self._tables():
            return None
        row = self._execute("SELECT path FROM sources WHERE scan = ?", (scan,)).fetchone()
        return Path(row[0]) if row else None

    def _places_of(self, scans: Sequence[str]) -> list[Place | None]:
        """The stored places of ``scans`` (None where absent), in that order, without
        graph edges (what verification needs), read and decoded together."""
        marks = ",".join("?" * len(scans))
        batch = self._load_arrays(f"WHERE scan IN ({marks})", list(scans))
        at = {s: k for k, s in enumerate(batch.scans)}
        return [batch.place(at[s], edges=False) if s in at else None for s in scans]

    # -- writing

    def add(
        self,
        places: Sequence[Place],
        replace: bool = False,
        sources: Mapping[str, str | os.PathLike[str]] | None = None,
    ) -> int:
        """Add places in one transaction; returns how many. A scan already present is an
        error (nothing is added) unless ``replace``, which swaps its row and statistics.
        sources: scan name -> its scan folder, recorded so that a later query can refine
        its pose on that folder's labelled cloud."""
        if not places:
            return 0
        return self.add_arrays(PlaceArrays.from_places(places), replace=replace, sources=sources)

    def add_arrays(
        self,
        batch: PlaceArrays,
        replace: bool = False,
        sources: Mapping[str, str | os.PathLike[str]] | None = None,
    ) -> int:
        """:meth:`add` for a batch given as arrays (the bulk path; same encoding)."""
        batch.validate()
        n = len(batch)
        if n == 0:
            return 0
        now = time.time()
        replaced = 0
        with self._write():
            old = self._existing(batch.scans)
            # under the write lock nobody else commits: did anyone since the index loaded?
            version = self._data_version()
            if old and not replace:
                shown = ", ".join(repr(s) for s in list(old)[:3])
                more = f" and {len(old) - 3} more" if len(old) > 3 else ""
                raise DatabaseError(
                    f"scan {shown}{more} already in the database (use replace)", self.path
                )
            stats = self.stats()
            if old:
                removed = self._delete(list(old.values()))
                for d in DESCRIPTORS:
                    _apply(stats[d], removed[d], -1)
                replaced = len(old)
            if not self._has_graph_column():  # a database from before the column
                self._conn.execute("ALTER TABLE places ADD COLUMN graph BLOB")
            sql = (
                "INSERT INTO places (scan, place, condition, bosw, boswp, objects, added, graph)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?)"
            )
            for lo in range(0, n, _CHUNK):
                rows = _encode_chunk(batch, lo, min(lo + _CHUNK, n), now)
                self._conn.executemany(sql, rows)
            for d, counts in (("bosw", batch.bosw), ("boswp", batch.boswp)):
                _apply(stats[d], counts, +1)
            self._write_stats(stats)
            if sources:
                self._conn.execute(_SOURCES)
                self._conn.executemany(
                    "INSERT OR REPLACE INTO sources (scan, path) VALUES (?, ?)",
                    [(s, str(Path(p).resolve())) for s, p in sources.items()],
                )
        if self._index is not None:
            if replaced or version != self._index_version:
                self._index = None
            else:
                counts = {"bosw": batch.bosw, "boswp": batch.boswp}
                # derived descriptors from the objects as stored (float32 centres)
                centers = np.asarray(batch.obj_centers, np.float32).astype(np.float64)
                counts.update(derived_counts(batch.obj_indptr, batch.obj_words, centers))
                self._index.add_matrices(
                    batch.scans,
                    [p if p else s for s, p in zip(batch.scans, batch.places)],
                    batch.conditions,
                    counts,
                )
        log.info("added %d places to %s (%d replaced)", n, self.path, replaced)
        return n

    def remove(self, scans: Iterable[str]) -> int:
        """Remove scans in one transaction; unknown names are an error (nothing removed)."""
        scans = list(scans)
        if not scans:
            return 0
        with self._write():
            old = self._existing(scans)
            missing = [s for s in scans if s not in old]
            if missing:
                raise DatabaseError(f"no scan {missing[0]!r} in the database", self.path)
            stats = self.stats()
            removed = self._delete(list(old.values()))
            for d in DESCRIPTORS:
                _apply(stats[d], removed[d], -1)
            self._write_stats(stats)
        self._index = None
        return len(old)

    def _existing(self, scans: Sequence[str]) -> dict[str, int]:
        """{scan: id} of the given scans that are in the database."""
        out: dict[str, int] = {}
        for lo in range(0, len(scans), 500):
            part = scans[lo : lo + 500]
            marks = ",".join("?" * len(part))
            sql = f"SELECT scan, id FROM places WHERE scan IN ({marks})"
            out.update(self._conn.execute(sql, part).fetchall())
        return out

    def _delete(self, ids: Sequence[int]) -> dict[str, sp.csr_matrix]:
        """Delete rows by id; returns their counts per descriptor (to take off the stats)."""
        blobs: dict[str, list[bytes]] = {d: [] for d in DESCRIPTORS}
        for lo in range(0, len(ids), 500):
            part = list(ids[lo : lo + 500])
            marks = ",".join("?" * len(part))
            for sw, swp in self._conn.execute(
                f"SELECT bosw, boswp FROM places WHERE id IN ({marks})", part
            ):
                blobs["bosw"].append(sw)
                blobs["boswp"].append(swp)
            self._conn.execute(f"DELETE FROM places WHERE id IN ({marks})", part)
        return {d: decode_sparse(blobs[d], DIMS[d]) for d in DESCRIPTORS}

    def _write_stats(self, stats: dict[str, DescriptorStats]) -> None:
        self._conn.executemany(
            "UPDATE stats SET places = ?, col_total = ?, doc_freq = ? WHERE descriptor = ?",
            [
                (
                    s.places,
                    s.col_total.astype("<i8").tobytes(),
                    s.doc_freq.astype("<i8").tobytes(),
                    d,
                )
                for d, s in stats.items()
            ],
        )


def _encode_chunk(batch: PlaceArrays, lo: int, hi: int, added: float) -> list[tuple]:
    """The ``places`` rows of batch rows lo..hi: (scan, place, condition, 3 blobs, added,
    graph blob)."""
    part = batch.take(np.arange(lo, hi))
    sw = encode_sparse(part.bosw)
    swp = encode_sparse(part.boswp)
    obj = encode_objects(part)
    graph = encode_graph(part)
    return list(
        zip(part.scans, part.places, part.conditions, sw, swp, obj, [added] * (hi - lo), graph)
    )


def _apply(stats: DescriptorStats, counts: sp.csr_matrix, sign: int) -> None:
    total, df = _column_stats(counts, stats.col_total.size)
    stats.col_total = stats.col_total + sign * total
    stats.doc_freq = stats.doc_freq + sign * df
    stats.places += sign * counts.shape[0]


def _stats_problems(d: str, stored: DescriptorStats | None, counts: sp.csr_matrix) -> list[str]:
    if stored is None:
        return [f"statistics of {d} missing"]
    total, df = _column_stats(counts, DIMS[d])
    out = []
    if stored.places != counts.shape[0]:
        out.append(f"statistics of {d} count {stored.places} places, the table holds "
                   f"{counts.shape[0]}")  # fmt: skip
    if not np.array_equal(stored.col_total, total) or not np.array_equal(stored.doc_freq, df):
        out.append(f"statistics of {d} disagree with the place rows")
    return out


# ------------------------------------------------------------------------ query results


# DESIGN.md's key suffixes: z_sw / z_swp (and z_swd for boswd)
_SHORT = {"bosw": "sw", "boswp": "swp", "boswd": "swd"}


def preset_name(config: MatchConfig) -> str | None:
    """The name of the preset ``config`` equals, else None."""
    return next((name for name, c in PRESETS.items() if c == config), None)


def _round_or_none(x: float, digits: int = 4) -> float | None:
    return round(float(x), digits) if np.isfinite(x) else None


def query_document(
    index: PlaceIndex,
    query: str,
    scores: Scores,
    decision: Decision,
    config: MatchConfig,
) -> dict[str, Any]:
    """DESIGN.md's ``db query --json`` document for one query's scores and decision.

    Keys: query, match (place id or None), accepted, ratio, candidates (best first:
    scan, place, z_sw, z_swp, L_sw, L_swp, L, score, z_/L_ of further descriptors, and
    ``verified`` {inliers, fraction} when verified by RANSAC, ``aligned``
    {object_overlap, covisible_overlap} when aligned on the clouds), pose (4x4 query ->
    matched scan when accepted after a verification or alignment that found one, else
    None), then match_scan, margin, verification (RANSAC, of the best candidate, when it
    was verified), refinement (ICP), places (rows), preset, config.
    """
    candidates = []
    short = {d: _SHORT.get(d, d) for d in scores.z}
    for r in decision.order.tolist():
        row = int(scores.rows[r])
        c: dict[str, Any] = {"scan": index.scans[row], "place": index.places[row]}
        c.update({f"z_{short[d]}": float(z[r]) for d, z in scores.z.items()})
        c.update({f"L_{short[d]}": float(v[r]) for d, v in scores.L.items()})
        c["L"] = float(scores.L_joint[r])
        c["score"] = float(decision.score[r])
        if r in decision.verified:
            v = decision.verified[r]
            c["verified"] = {"inliers": int(v.inliers), "fraction": float(v.fraction)}
        if r in decision.graph:
            g = decision.graph[r]
            c["graph"] = {"similarity": round(float(g.similarity), 4), "pairs": len(g.pairs)}
        if r in decision.screened:
            a = decision.screened[r]
            c["aligned"] = {
                "object_overlap": _round_or_none(a.object_overlap),
                "covisible_overlap": _round_or_none(a.covisible_overlap),
            }
        candidates.append(c)
    best_row = None if decision.best is None else int(scores.rows[decision.best])
    accepted = bool(decision.accepted and best_row is not None)
    v = decision.verification
    pose = None
    if accepted and v is not None and v.pose is not None:
        pose = np.asarray(v.pose, dtype=np.float64).tolist()
    verification = None
    if v is not None and best_row is not None and decision.best in decision.verified:
        verification = {
            "scan": index.scans[best_row],
            "inliers": int(v.inliers),
            "fraction": float(v.fraction),
            "rmse": _round_or_none(v.rmse, 6),
        }
    refinement = None
    if decision.refinement is not None:
        r = decision.refinement
        refinement = {
            "method": "dense" if config.refine == "dense" else "icp",
            "overlap": round(float(r.overlap), 4),
            "object_overlap": _round_or_none(r.object_overlap),  # what the decision uses
            "covisible_overlap": _round_or_none(r.covisible_overlap),
            "rmse": float(r.rmse),
            "iterations": int(r.iterations),
            "converged": bool(r.converged),
        }
    return {
        "query": query,
        "match": index.places[best_row] if accepted else None,
        "accepted": accepted,
        "ratio": float(decision.ratio),
        "candidates": candidates,
        "pose": pose,
        "inliers": int(v.inliers) if (accepted and v is not None) else None,
        "match_scan": index.scans[best_row] if accepted else None,
        "margin": float(decision.margin),
        "verification": verification,
        "refinement": refinement,
        "places": len(scores.rows),
        "preset": preset_name(config),
        "config": config.to_json(),
    }
