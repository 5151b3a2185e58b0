"""The place database's SQLite store (format ``semloc-db/2``, one file).

Layout (stdlib :mod:`sqlite3`, one file, rollback journal):

``meta(key, value)``
    ``format`` = ``semloc-db/2``, ``created`` (ISO time), ``words`` (the 34 vocabulary
    words joined by ``,``: a database is only read by a semloc with the same vocabulary),
    ``generation`` (a counter every write raises: the index cache's key).
``places(id, scan UNIQUE, place, condition, bosw, boswp, objects, added, graph)``
    One row per *scan* (``place`` groups the scans of one place), ``id`` in insertion
    order. The BLOBs use the byte-plane codec of :mod:`semloc.database.codec`:
    ``bosw`` / ``boswp`` the nonzero entries of the count vector as (index delta uint16,
    count uint32), the index being the word ``w`` resp. the pair ``i * 34 + j``;
    ``objects`` (word uint8, centre float32 x 3, radius float32, points uint32) per
    object; ``graph`` (optional) the scan's up direction (3 float16) and per object its
    two smaller sizes along the principal axes as fractions of the largest (uint8). A
    realistic scan (12 words, 25 pairs, 36 objects) takes ~860 bytes. Descriptors that
    derive from the objects (boswd) are not stored but computed at index load.
``clouds(scan, cloud)``
    Optional per scan: its labelled cloud reduced to one point per 4 cm voxel
    (:func:`semloc.database.codec.encode_cloud`, about 20 KB for a rendered room; a room
    whose record would pass 64 KB is kept at a coarser voxel), what
    the align stage registers and refines; ``semloc db add --no-clouds`` leaves it out.
    A query never reads the scan folders a database was built from.
``stats(descriptor, places, col_total, doc_freq)``
    Per descriptor the column statistics tf-idf needs: ``n_w`` (col_total, (W,) int64)
    and ``df_w`` (doc_freq, (W,) int64) over the rows. Every add / replace / remove
    updates them in the same transaction as the rows (checked when the index loads).
``map_poses(scan, pose)``
    Optional per scan: its pose in a map's frame (16 float64, ``p_map = pose @ p_scan``),
    from scan.json's ``map_pose`` (``semloc loop --export-submaps`` writes it), so that
    ``semloc relocalise`` answers in the map's frame from the database alone.
``hashes(scan, hash)``
    Optional per scan: the content hash of what its row was built from
    (:func:`semloc.database.rows.content_hash`: the scan folder's input files and the
    stages that ran), so that ``semloc batch`` skips a scan already added from the same
    content and resumes a run that was killed.
``index_cache(generation, blob)``
    The in-memory index's arrays (counts of every descriptor, boswd included) in one
    blob (:func:`semloc.database.codec.pack_arrays`: raw arrays behind a JSON header,
    read without a copy), written by the first reader after a change, so that a fresh process opens
    a large database without decoding every row (``index_open_s`` in ``semloc bench
    query``). A cache of another generation is ignored.

Databases of format ``semloc-db/1`` (no clouds, no cache; an optional ``sources``
table naming scan folders, which is no longer read) open read-only.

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

import logging
import os
import sqlite3
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import DatabaseError
from ..labels import N_WORDS, WORDS
from ..matching.config import DEFAULT, MatchConfig
from ..matching.icp import LabelledCloud
from ..matching.index import DIMS, PlaceIndex
from ..matching.matcher import Match, Matcher
from ..types import ScanDescription
from .arrays import DESCRIPTORS, PlaceArrays, _column_stats, derived_counts
from .codec import (
    decode_cloud,
    decode_graph,
    decode_objects,
    decode_sparse,
    encode_cloud_within,
    encode_graph,
    encode_objects,
    encode_sparse,
    pack_arrays,
    unpack_arrays,
)
from .rows import is_rigid


def _pose_of(blob: Any) -> np.ndarray | None:
    """A map_poses blob (16 little-endian float64) as a (4, 4) pose, None when it is not
    one (the wrong type or length)."""
    if not isinstance(blob, bytes) or len(blob) != 128:
        return None
    return np.frombuffer(blob, "<f8").reshape(4, 4).astype(np.float64)


# the BoSW and BoSWP counts (csr, in that order) of the named scans, from the index
_CountsOf = Callable[[Sequence[str]], tuple[sp.csr_matrix, sp.csr_matrix]]

log = logging.getLogger(__name__)

FORMAT = "semloc-db/2"
FORMAT_PREFIX = "semloc-db/"
READ_ONLY_FORMATS = ("semloc-db/1",)  # earlier formats this semloc reads but never writes
APPLICATION_ID = 0x53454D4C  # "SEML" in PRAGMA application_id: `file` can tell what it is
VOCABULARY = ",".join(WORDS)
DEFAULT_TIMEOUT = 5.0  # seconds a writer waits for another writer
CLOUD_VOXEL = 0.04  # metres: the voxel a stored cloud keeps one point of (the ICP's)
#: bytes a stored cloud may take: a larger room is kept at a coarser voxel
#: (:func:`semloc.database.codec.encode_cloud_within`)
CLOUD_MAX_BYTES = 64 * 1024
CLOUD_CACHE = 64  # prepared clouds a database keeps in memory (least recently used out)
_CHUNK = 4096  # rows encoded and inserted per executemany inside the one transaction

_MAP_POSES = "CREATE TABLE IF NOT EXISTS map_poses (scan TEXT PRIMARY KEY, pose BLOB NOT NULL)"
_HASHES = "CREATE TABLE IF NOT EXISTS hashes (scan TEXT PRIMARY KEY, hash TEXT NOT NULL)"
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
    "CREATE TABLE clouds (scan TEXT PRIMARY KEY, cloud BLOB NOT NULL)",
    "CREATE TABLE index_cache (generation INTEGER NOT NULL, blob BLOB NOT NULL)",
    _MAP_POSES,
    _HASHES,
)
_TABLES = ("meta", "places", "stats")

# SQLite primary result codes (sqlite3 exposes them as exc.sqlite_errorcode, extended)
_SQLITE_BUSY, _SQLITE_LOCKED, _SQLITE_CORRUPT, _SQLITE_NOTADB = 5, 6, 11, 26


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
        self.read_only = False
        self._index: PlaceIndex | None = None
        self._index_version: int | None = None
        self._clouds: OrderedDict[str, LabelledCloud | None] = OrderedDict()
        self._graph_column = False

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
            what = "is a file, not a folder" if path.parent.exists() else "does not exist"
            raise DatabaseError(f"cannot create: {path.parent} {what}", path)
        empty = exists and path.stat().st_size == 0
        if empty and not create:
            raise DatabaseError("empty file, not a semloc database", path)
        try:
            conn = sqlite3.connect(path, timeout=timeout, isolation_level=None)
        except sqlite3.Error as exc:
            raise DatabaseError(f"cannot open ({exc})", path) from None
        conn.text_factory = _text  # text that is not UTF-8: a damaged value, not an error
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
        if fmt in READ_ONLY_FORMATS:
            self.read_only = True
            log.warning(
                "%s: format %s (an earlier semloc's) opens read-only, without stored clouds; "
                "rebuild it with `semloc db add NEW.db SCAN...` for the dense decision",
                self.path,
                fmt,
            )
        elif fmt != FORMAT:
            raise DatabaseError(
                f"format {fmt}, this semloc reads {FORMAT} (rebuild the database with "
                "`semloc db add` from the scan folders)",
                self.path,
            )
        missing = [t for t in _TABLES if t not in tables]
        if missing:
            raise DatabaseError(f"damaged semloc database (no table {missing[0]})", self.path)
        if meta.get("words") != VOCABULARY:
            raise DatabaseError(
                f"built with another vocabulary than this semloc's {N_WORDS} words", self.path
            )
        damaged = [k for k, v in meta.items() if not isinstance(k, str) or not isinstance(v, str)]
        if damaged:
            k = damaged[0]
            raise DatabaseError(
                f"damaged semloc database (meta {k!r} holds {_kind(meta[k])}, not text)",
                self.path,
            )
        self.meta = meta

    def _tables(self) -> set[str]:
        rows = self._conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        return {r[0] for r in rows}

    def _create(self) -> None:
        with self._write():
            if self._tables():  # another process created it meanwhile
                return
            for stmt in _SCHEMA:
                self._conn.execute(stmt)
            created = datetime.now(UTC).isoformat(timespec="seconds")
            self._conn.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?)",
                [
                    ("format", FORMAT),
                    ("created", created),
                    ("words", VOCABULARY),
                    ("generation", "0"),
                ],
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
        if self.read_only:
            raise DatabaseError(
                f"format {self.meta.get('format')} is read-only in this semloc; rebuild the "
                "database with `semloc db add NEW.db SCAN...`",
                self.path,
            )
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
        return [r[1] for r in self._names()]

    def _names(self) -> list[tuple[int, str, str | None, str | None]]:
        """(id, scan, place, condition) of every row, in insertion order; a name that is
        not text is a :class:`DatabaseError` naming its row."""
        rows = self._execute("SELECT id, scan, place, condition FROM places ORDER BY id").fetchall()
        for row in rows:
            problem = _names_problem(row[1], row[2], row[3])
            if problem:
                raise self._damaged_row(row, problem)
        return rows

    def _damaged_row(self, row: Sequence[Any], problem: str) -> DatabaseError:
        return DatabaseError(
            f"row {_row_name(row)}: {problem} (semloc db check lists every damaged row)",
            self.path,
        )

    def get(self, scan: str) -> ScanDescription:
        """The stored place of ``scan`` (centres and radii at float32 precision; graph
        edges recomputed from the objects; describe's params are not stored)."""
        batch = self._load_arrays("WHERE scan = ?", (scan,))
        if not len(batch):
            raise DatabaseError(f"no scan {scan!r} in the database", self.path)
        return batch.place(0)

    def places(self) -> Iterator[ScanDescription]:
        """Every stored place, in insertion order."""
        return iter(self._load_arrays())

    def arrays(self) -> PlaceArrays:
        """Every stored place as one :class:`PlaceArrays` batch, in insertion order."""
        return self._load_arrays()

    def _has_graph_column(self) -> bool:
        # once there, the column stays (only a database from before it lacks it, until
        # an add puts it in, maybe from another process): a yes is kept, a no asked again
        if self._graph_column:
            return True
        cols = self._execute("PRAGMA table_info(places)").fetchall()
        self._graph_column = any(c[1] == "graph" for c in cols)
        return self._graph_column

    def _load_arrays(
        self, where: str = "", args: Sequence[Any] = (), counts: _CountsOf | None = None
    ) -> PlaceArrays:
        """The rows ``where`` selects, decoded; counts: where the rows' BoSW and BoSWP
        counts come from instead of their blobs (the index holds them), given the rows'
        scan names."""
        graph = "graph" if self._has_graph_column() else "NULL"
        descriptors = "NULL, NULL" if counts is not None else "bosw, boswp"
        sql = (
            f"SELECT id, scan, place, condition, {descriptors}, objects, {graph} FROM places "
            f"{where} ORDER BY id"
        )
        rows = self._execute(sql, args).fetchall()
        known = None if counts is None else counts([r[1] for r in rows])
        return self._decode_rows(rows, counts=known)

    def _decode_rows(
        self,
        rows: Sequence[Sequence[Any]],
        graphs: bool = True,
        counts: tuple[sp.csr_matrix, sp.csr_matrix] | None = None,
    ) -> PlaceArrays:
        """``places`` rows (id, scan, place, condition, bosw, boswp, objects, graph) as one
        batch, decoded in bulk. A damaged row (a value of the wrong type, a blob that does
        not decode, an object out of range) is a :class:`DatabaseError` naming the first
        one, as :meth:`check` lists them all. graphs: decode the graph column (else the
        batch has no extents nor ups); counts: the rows' BoSW and BoSWP counts (csr, in
        the rows' order) when known, the rows' bosw and boswp then None and not read."""
        for row in rows:  # the types first: cheap, and the bulk decoders need them
            problem = _types_problem(row, descriptors=counts is None)
            if problem:
                raise self._damaged_row(row, problem)
        cols = list(zip(*rows)) if rows else [[] for _ in range(8)]
        try:
            if counts is not None:
                bosw, boswp = counts
            else:
                bosw = decode_sparse(cols[4], DIMS["bosw"])
                boswp = decode_sparse(cols[5], DIMS["boswp"])
            indptr, (words, centers, radii, points) = decode_objects(cols[6])
            bad = _objects_problem(words, centers, radii)
            extents, ups = None, None
            if graphs and any(g is not None for g in cols[7]):
                extents = np.full((len(words), 3), np.nan)
                ups = np.full((len(rows), 3), np.nan)
                for i, blob in enumerate(cols[7]):
                    a, b = int(indptr[i]), int(indptr[i + 1])
                    ext, up = decode_graph(blob, radii[a:b])
                    if ext is not None:
                        extents[a:b] = ext
                    if up is not None:
                        ups[i] = up
        except (zlib.error, ValueError) as exc:
            bad = f"undecodable ({exc})"
        if bad is not None:
            for row in rows:  # which row: the first one that fails on its own
                problem = _row_problem(row if graphs else (*row[:7], None), counts is None)
                if problem:
                    raise self._damaged_row(row, problem)
            raise DatabaseError(
                f"damaged scan record ({bad}; semloc db check lists every damaged row)",
                self.path,
            )
        return PlaceArrays(
            list(cols[1]), list(cols[2]), list(cols[3]), bosw, boswp, indptr,
            words.astype(np.int16), centers.astype(np.float64).reshape(-1, 3),
            radii.astype(np.float64), points.astype(np.int64), extents, ups,
        )  # fmt: skip

    def stats(self) -> dict[str, DescriptorStats]:
        """The stored tf-idf statistics per descriptor (``bosw``, ``boswp``)."""
        rows = self._execute("SELECT descriptor, places, col_total, doc_freq FROM stats")
        out = {}
        for d, m, tot, df in rows:
            ok = (
                isinstance(d, str) and isinstance(m, int) and m >= 0 and isinstance(tot, bytes)
                and isinstance(df, bytes) and len(tot) % 8 == 0 and len(df) % 8 == 0
            )  # fmt: skip
            if not ok:
                raise DatabaseError(
                    f"statistics row {d!r} damaged (semloc db check lists every damaged row)",
                    self.path,
                )
            out[d] = DescriptorStats(
                int(m),
                np.frombuffer(tot, dtype="<i8").astype(np.int64),
                np.frombuffer(df, dtype="<i8").astype(np.int64),
            )
        return out

    def info(self) -> dict[str, Any]:
        """A summary: path, format, created, scans (rows), places (distinct), bytes on
        disk, with and without the stored clouds."""
        rows = self._names()
        n = len(rows)
        distinct = len({p if p is not None else s for _, s, p, _ in rows})
        conditions: dict[str, int] = {}
        for c in sorted(r[3] or "" for r in rows):
            conditions[c] = conditions.get(c, 0) + 1
        size = self.path.stat().st_size
        clouds, cloud_bytes = 0, 0
        if "clouds" in self._tables():
            clouds, cloud_bytes = self._execute(
                "SELECT COUNT(*), COALESCE(SUM(LENGTH(cloud)), 0) FROM clouds"
            ).fetchone()
        descriptor_bytes = self._execute(
            "SELECT COALESCE(SUM(LENGTH(bosw) + LENGTH(boswp) + LENGTH(objects)"
            " + COALESCE(LENGTH(graph), 0)), 0) FROM places"
        ).fetchone()[0]
        return {
            "db": str(self.path),
            "format": self.meta.get("format"),
            "read_only": self.read_only,
            "created": self.meta.get("created"),
            "scans": n,
            "places": int(distinct),
            "conditions": conditions,
            "bytes": size,
            "bytes_per_scan": round(size / n, 1) if n else None,
            "descriptor_bytes_per_scan": round(descriptor_bytes / n, 1) if n else None,
            "clouds": int(clouds),
            "cloud_bytes_per_scan": round(cloud_bytes / clouds, 1) if clouds else None,
            "names": [r[1] for r in rows],
        }

    def check(self) -> list[str]:
        """Every problem found, one line each: SQLite's integrity check, every damaged
        row (named by its scan, or its id when the scan name itself is damaged), and
        statistics that disagree with the rows. A file SQLite itself cannot read through
        is one problem, and the check stops there."""
        try:
            return self._check()
        except sqlite3.Error as exc:  # a damaged page met while reading the rows
            return [f"SQLite cannot read the file: {exc} (restore it from a copy)"]

    def _check(self) -> list[str]:
        problems = [
            r[0] for r in self._execute("PRAGMA integrity_check").fetchall() if r[0] != "ok"
        ]
        graph = "graph" if self._has_graph_column() else "NULL"
        with self._read():
            rows = self._execute(
                f"SELECT id, scan, place, condition, bosw, boswp, objects, {graph} "
                "FROM places ORDER BY id"
            ).fetchall()
            try:
                stored = self.stats()
            except DatabaseError as exc:
                problems.append(exc.message)
                stored = {}
            clouds = []
            if "clouds" in self._tables():
                clouds = self._execute("SELECT scan, cloud FROM clouds").fetchall()
        good: dict[str, list] = {"bosw": [], "boswp": []}
        for row in rows:
            issue = _row_problem(row)
            if issue:
                problems.append(f"row {_row_name(row)}: {issue}")
            else:
                good["bosw"].append(row[4])
                good["boswp"].append(row[5])
        if len(good["bosw"]) == len(rows):
            for d in DESCRIPTORS:
                counts = decode_sparse(good[d], DIMS[d])
                problems += _stats_problems(d, stored.get(d), counts)
        elif stored:  # damaged rows: the statistics can only be missing
            problems += [f"statistics of {d} missing" for d in DESCRIPTORS if d not in stored]
        if not problems:  # rows and statistics sound: the cache must be their index
            try:
                problem = self._cache_problem(self._build_index())
            except DatabaseError as exc:
                problem = exc.message
            if problem:
                problems.append(problem)
        names = {r[1] for r in rows}
        for scan, blob in clouds:
            try:
                if not isinstance(blob, bytes):
                    raise ValueError(f"{_kind(blob)} where a blob belongs")
                decode_cloud(blob)
            except (ValueError, zlib.error) as exc:
                problems.append(f"cloud of {scan!r}: damaged ({exc})")
            if scan not in names:
                problems.append(f"cloud of {scan!r}: no such scan in the database")
        if "map_poses" in self._tables():
            for scan, blob in self._execute("SELECT scan, pose FROM map_poses").fetchall():
                if not is_rigid(_pose_of(blob)):
                    problems.append(f"map pose of {scan!r}: damaged, not a rigid 4x4 pose")
                if scan not in names:
                    problems.append(f"map pose of {scan!r}: no such scan in the database")
        return problems

    # -- the in-memory index

    def index(self) -> PlaceIndex:
        """All scans in a :class:`PlaceIndex` (rows in insertion order), cached.

        Read from the index cache when it is of the database's generation, else built in
        bulk from the stored blobs (and the cache written for the next process); kept in
        step with :meth:`add` on this object and reloaded when another process changed
        the file.
        """
        if self._index is not None and self._data_version() == self._index_version:
            return self._index
        t0 = time.perf_counter()
        with self._read():
            version = self._data_version()  # inside the read: the state these rows are
            generation = self._generation()
            index = self._cached_index(generation)
            if index is None:
                index = self._build_index()
                fresh = True
            else:
                fresh = False
        if fresh and not self.read_only and len(index):
            self._write_cache(index, generation)
        self._index, self._index_version = index, self._data_version() if fresh else version
        log.debug("loaded %d scans in %.3f s", len(index), time.perf_counter() - t0)
        return index

    def _generation(self) -> int | None:
        row = self._execute("SELECT value FROM meta WHERE key = 'generation'").fetchone()
        try:
            return int(row[0]) if row is not None else None
        except (TypeError, ValueError):
            return None

    def _build_index(self) -> PlaceIndex:
        rows = self._execute(
            "SELECT id, scan, place, condition, bosw, boswp, objects, NULL FROM places ORDER BY id"
        ).fetchall()
        stored = self.stats()
        batch = self._decode_rows(rows, graphs=False)
        counts = {"bosw": batch.bosw, "boswp": batch.boswp}
        counts.update(derived_counts(batch.obj_indptr, batch.obj_words, batch.obj_centers))
        for d in DESCRIPTORS:
            problems = _stats_problems(d, stored.get(d), counts[d])
            if problems:
                raise DatabaseError(problems[0] + " (modified outside semloc?)", self.path)
        index = PlaceIndex()
        place_ids = [p if p else s for s, p in zip(batch.scans, batch.places)]
        index.add_matrices(batch.scans, place_ids, batch.conditions, counts)
        return index

    def _cached_index(self, generation: int | None) -> PlaceIndex | None:
        """The index from the cache table when it is of ``generation`` and readable, else
        None (a damaged cache is rebuilt from the rows, see :meth:`_cache_problem`)."""
        index, problem = self._read_cache(generation)
        if problem:
            log.info("%s: %s; rebuilding it", self.path, problem)
        return index

    def _read_cache(self, generation: int | None) -> tuple[PlaceIndex | None, str | None]:
        """(index from the cache of ``generation`` or None, what is wrong with it or None)."""
        if generation is None or "index_cache" not in self._tables():
            return None, None
        row = self._execute(
            "SELECT blob FROM index_cache WHERE generation = ?", (generation,)
        ).fetchone()
        if row is None:
            return None, None
        try:
            if not isinstance(row[0], bytes):
                raise ValueError(f"{_kind(row[0])} where a blob belongs")
            z = unpack_arrays(row[0])
            names = z["names"].tobytes().decode("utf-8").split("\0")
            n = len(names) // 3
            if len(names) != 3 * n:
                raise ValueError("names do not come in threes")
            scans, places = names[:n], names[n : 2 * n]
            conditions = [c if c != "\x01" else None for c in names[2 * n :]]
            counts = {
                d: sp.csr_matrix(
                    (z[f"{d}_data"], z[f"{d}_indices"], z[f"{d}_indptr"]),
                    shape=(n, DIMS[d]),
                )
                for d in DIMS
            }
            stats = {d: (z[f"{d}_col_total"], z[f"{d}_doc_freq"]) for d in DIMS}
            index = PlaceIndex()
            index.add_matrices(scans, places, conditions, counts, canonical=True, stats=stats)
        except Exception as exc:
            msg = str(exc).splitlines()[0][:100] if str(exc) else type(exc).__name__
            return None, f"index cache unreadable ({msg})"
        return index, None

    def _cache_problem(self, rows_index: PlaceIndex) -> str | None:
        """What is wrong with the index cache of the current generation (unreadable, or
        not the index ``rows_index`` built from the rows), or None."""
        cached, problem = self._read_cache(self._generation())
        if problem or cached is None:
            return problem
        same = (
            cached.scans == rows_index.scans
            and cached.places == rows_index.places
            and cached.conditions == rows_index.conditions
            and all((cached.counts(d) != rows_index.counts(d)).nnz == 0 for d in DIMS)
        )
        return (
            None if same else "index cache disagrees with the place rows (modified outside semloc?)"
        )

    def _write_cache(self, index: PlaceIndex, generation: int | None) -> None:
        """Store ``index`` as the cache of ``generation`` (skipped when another writer
        holds the database, or when the generation moved on meanwhile)."""
        if generation is None or "index_cache" not in self._tables():
            return
        conditions = [c if c is not None else "\x01" for c in index.conditions]
        names = [*index.scans, *index.places, *conditions]
        if any("\0" in x for x in names):
            return  # a name the cache cannot separate: every process rebuilds
        arrays: dict[str, np.ndarray] = {
            "names": np.frombuffer("\0".join(names).encode("utf-8"), np.uint8)
        }
        for d in DIMS:
            m = index.counts(d).tocsr()
            m.sum_duplicates()
            top = int(m.data.max()) if m.nnz else 0
            kind = next(t for t in (np.uint8, np.uint16, np.uint32, np.float64)
                        if t is np.float64 or top <= np.iinfo(t).max)  # fmt: skip
            arrays[f"{d}_data"] = m.data.astype(kind)
            arrays[f"{d}_indices"] = m.indices.astype(np.uint16 if DIMS[d] <= 2**16 else np.int32)
            arrays[f"{d}_indptr"] = m.indptr.astype(np.int64)
            total, df = index.column_stats(d)
            arrays[f"{d}_col_total"] = np.asarray(total, np.float64)
            arrays[f"{d}_doc_freq"] = np.asarray(df, np.int64)
        blob = pack_arrays(arrays)
        try:
            self._conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 100)}")
            with self._write():
                if self._generation() != generation:
                    return
                self._conn.execute("DELETE FROM index_cache")
                self._conn.execute("INSERT INTO index_cache VALUES (?, ?)", (generation, blob))
        except DatabaseError as exc:  # a busy or read-only file: the next reader tries
            log.debug("index cache not written: %s", exc)
        except sqlite3.Error as exc:  # pragma: no cover - e.g. a read-only file system
            log.debug("index cache not written: %s", exc)
        finally:
            self._conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 1000)}")

    # -- querying

    def store(self) -> DatabaseStore:
        """The database as a :class:`semloc.matching.matcher.CandidateStore` over the
        rows of :meth:`index`."""
        return DatabaseStore(self, self.index())

    def match(
        self,
        place: ScanDescription,
        config: MatchConfig | Matcher = DEFAULT,
        top_k: int = 5,
        *,
        exclude_self: bool = False,
        query_cloud: LabelledCloud | None = None,
    ) -> Match:
        """Match ``place`` against the database by the :class:`Matcher` of ``config``.

        Ranks every row, then (as the config says) shortlists, verifies from the stored
        objects and aligns on the stored clouds when ``query_cloud`` (the query's
        labelled cloud, see :func:`prepared_cloud`) is given. exclude_self: leave the
        row whose scan is ``place.scan`` (if any) out, with the statistics of the
        database without it (what ``evaluate`` does).
        """
        matcher = config if isinstance(config, Matcher) else Matcher(config)
        index = self.index()
        exclude = None
        if exclude_self and place.scan in index.scans:
            exclude = index.scans.index(place.scan)
        return matcher.match(
            place, index, self.store(), query_cloud=query_cloud, exclude=exclude, top_k=top_k
        )

    def query(
        self,
        place: ScanDescription,
        config: MatchConfig | Matcher = DEFAULT,
        top_k: int = 5,
        *,
        exclude_self: bool = False,
        query_cloud: LabelledCloud | None = None,
    ) -> dict[str, Any]:
        """:meth:`match`, as the ``db query --json`` document (docs/formats.md)."""
        return self.match(
            place, config, top_k, exclude_self=exclude_self, query_cloud=query_cloud
        ).to_json()

    def has_clouds(self) -> bool:
        """Whether any scan has a stored labelled cloud."""
        if "clouds" not in self._tables():
            return False
        return self._execute("SELECT 1 FROM clouds LIMIT 1").fetchone() is not None

    def cloud(self, scan: str) -> LabelledCloud | None:
        """The stored labelled cloud of ``scan`` prepared for ICP (None: none stored),
        kept in a bounded least-recently-used cache."""
        if scan in self._clouds:
            self._clouds.move_to_end(scan)
            return self._clouds[scan]
        blob = None
        if "clouds" in self._tables():
            row = self._execute("SELECT cloud FROM clouds WHERE scan = ?", (scan,)).fetchone()
            blob = None if row is None else row[0]
        cloud = None
        if blob is not None:
            try:
                if not isinstance(blob, bytes):
                    raise ValueError(f"{_kind(blob)} where a blob belongs")
                points, labels, voxel = decode_cloud(blob)
            except (ValueError, zlib.error) as exc:
                raise DatabaseError(
                    f"cloud of {scan!r}: damaged ({exc}; semloc db check lists every damaged row)",
                    self.path,
                ) from None
            cloud = LabelledCloud(points, labels, voxel)
        self._clouds[scan] = cloud
        while len(self._clouds) > CLOUD_CACHE:
            self._clouds.popitem(last=False)
        return cloud

    def map_pose(self, scan: str) -> np.ndarray | None:
        """(4, 4) pose of ``scan`` in a map's frame (``p_map = pose @ p_scan``), None when
        none was stored."""
        if "map_poses" not in self._tables():
            return None
        row = self._execute("SELECT pose FROM map_poses WHERE scan = ?", (scan,)).fetchone()
        T = None if row is None else _pose_of(row[0])
        if T is None:
            return None
        if not is_rigid(T):
            raise DatabaseError(
                f"map pose of {scan!r}: damaged, not a rigid pose (semloc db check lists "
                "every damaged row)",
                self.path,
            )
        return T

    def content_hashes(self, scans: Sequence[str] | None = None) -> dict[str, str]:
        """{scan: content hash} of the given scans (all when None) that were added with
        one (``semloc db add`` and ``semloc batch`` record it; an earlier semloc did not)."""
        if "hashes" not in self._tables():
            return {}
        if scans is None:
            return dict(self._execute("SELECT scan, hash FROM hashes").fetchall())
        out: dict[str, str] = {}
        scans = list(scans)
        for lo in range(0, len(scans), 500):
            part = scans[lo : lo + 500]
            marks = ",".join("?" * len(part))
            sql = f"SELECT scan, hash FROM hashes WHERE scan IN ({marks})"
            out.update(self._execute(sql, part).fetchall())
        return out

    def _places_of(
        self, scans: Sequence[str], counts: _CountsOf | None = None
    ) -> list[ScanDescription | None]:
        """The stored places of ``scans`` (None where absent), in that order, without
        graph edges (what verification needs), read and decoded together; counts: as
        in :meth:`_load_arrays`."""
        if not scans:
            return []
        marks = ",".join("?" * len(scans))
        batch = self._load_arrays(f"WHERE scan IN ({marks})", list(scans), counts)
        at = {s: k for k, s in enumerate(batch.scans)}
        return [batch.place(at[s], edges=False) if s in at else None for s in scans]

    # -- writing

    def add(
        self,
        places: Sequence[ScanDescription],
        replace: bool = False,
        clouds: Mapping[str, tuple[np.ndarray, np.ndarray] | bytes] | None = None,
        map_poses: Mapping[str, np.ndarray] | None = None,
        hashes: Mapping[str, str] | None = None,
    ) -> int:
        """Add scans in one transaction; returns how many. A scan already present is an
        error (nothing is added) unless ``replace``, which swaps its row, statistics and
        cloud. clouds: scan name -> (points (N, 3), labels (N,) sunrgbd37 ids), its
        labelled cloud, stored reduced (:func:`semloc.database.codec.encode_cloud`) for
        the align stage, or the bytes :func:`cloud_record` makes of them (encoded where
        the row was built); map_poses: scan name -> (4, 4) its
        pose in a map's frame; hashes: scan name -> the content hash its row was built
        from."""
        if not places:
            return 0
        return self.add_arrays(
            PlaceArrays.from_places(places),
            replace=replace,
            clouds=clouds,
            map_poses=map_poses,
            hashes=hashes,
        )

    def add_arrays(
        self,
        batch: PlaceArrays,
        replace: bool = False,
        clouds: Mapping[str, tuple[np.ndarray, np.ndarray] | bytes] | None = None,
        map_poses: Mapping[str, np.ndarray] | None = None,
        hashes: Mapping[str, str] | None = None,
    ) -> int:
        """:meth:`add` for a batch given as arrays (the bulk path; same encoding)."""
        batch.validate()
        n = len(batch)
        if n == 0:
            return 0
        clouds = dict(clouds or {})
        unknown = [s for s in clouds if s not in set(batch.scans)]
        if unknown:
            raise DatabaseError(f"a cloud for scan {unknown[0]!r}, which is not added", self.path)
        try:  # encoded before the write lock is taken (bytes: encoded already)
            blobs = [
                (s, c if isinstance(c, bytes) else cloud_record(c[0], c[1]))
                for s, c in clouds.items()
            ]
        except ValueError as exc:
            raise DatabaseError(f"cannot store a cloud: {exc}", self.path) from None
        poses = []
        for s, T in (map_poses or {}).items():
            T = np.asarray(T, dtype=np.float64)
            if s not in set(batch.scans) or not is_rigid(T):
                raise DatabaseError(f"map pose of {s!r}: not a rigid 4x4 pose of an added scan",
                                    self.path)  # fmt: skip
            poses.append((s, T.astype("<f8").tobytes()))
        digests = []
        for s, h in (hashes or {}).items():
            if s not in set(batch.scans) or not isinstance(h, str) or not h:
                raise DatabaseError(f"content hash of {s!r}: not a string of an added scan",
                                    self.path)  # fmt: skip
            digests.append((s, h))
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
                    f"scan {shown}{more} already in the database (use --replace)", self.path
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
            if blobs:
                self._conn.executemany("INSERT INTO clouds (scan, cloud) VALUES (?, ?)", blobs)
            if poses:
                self._conn.execute(_MAP_POSES)
                self._conn.executemany("INSERT INTO map_poses (scan, pose) VALUES (?, ?)", poses)
            if digests:
                self._conn.execute(_HASHES)
                self._conn.executemany("INSERT INTO hashes (scan, hash) VALUES (?, ?)", digests)
            self._bump_generation()
        for s in batch.scans:
            self._clouds.pop(s, None)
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
            self._bump_generation()
        self._index = None
        self._clouds.clear()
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
        """Delete rows by id; returns their counts per descriptor (to take off the stats).
        A damaged row is a :class:`DatabaseError` naming it (inside the caller's write:
        nothing is deleted)."""
        parts: dict[str, list[sp.csr_matrix]] = {d: [] for d in DESCRIPTORS}
        for lo in range(0, len(ids), 500):
            part = list(ids[lo : lo + 500])
            marks = ",".join("?" * len(part))
            rows = self._conn.execute(
                "SELECT id, scan, place, condition, bosw, boswp, objects, NULL FROM places "
                f"WHERE id IN ({marks}) ORDER BY id",
                part,
            ).fetchall()
            batch = self._decode_rows(rows, graphs=False)  # the one row decoder
            parts["bosw"].append(batch.bosw)
            parts["boswp"].append(batch.boswp)
            scans = batch.scans
            self._conn.execute(f"DELETE FROM places WHERE id IN ({marks})", part)
            for table in ("clouds", "map_poses", "hashes"):
                if table in self._tables():
                    self._conn.execute(
                        f"DELETE FROM {table} WHERE scan IN ({','.join('?' * len(scans))})",
                        scans,
                    )
        return {
            d: sp.vstack(parts[d], format="csr") if parts[d] else decode_sparse([], DIMS[d])
            for d in DESCRIPTORS
        }

    def _bump_generation(self) -> None:
        """Raise the generation (inside the write): the index cache is then stale."""
        self._conn.execute(
            "INSERT INTO meta (key, value) VALUES ('generation', '1') ON CONFLICT(key) "
            "DO UPDATE SET value = CAST(CAST(value AS INTEGER) + 1 AS TEXT)"
        )
        if "index_cache" in self._tables():
            self._conn.execute("DELETE FROM index_cache")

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


class NotText:
    """A TEXT value that is not UTF-8, as read from a damaged row (the connection's
    ``text_factory``): reading it is not an error, using it as a name is."""

    __slots__ = ("raw",)

    def __init__(self, raw: bytes) -> None:
        self.raw = bytes(raw)

    def __repr__(self) -> str:
        return f"<text that is not UTF-8: {self.raw[:32]!r}>"


def _text(raw: bytes) -> str | NotText:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return NotText(raw)


def _kind(v: Any) -> str:
    """What a stored value is, in SQLite's words."""
    if v is None:
        return "NULL"
    if isinstance(v, NotText):
        return "text that is not UTF-8"
    return {bool: "an integer", int: "an integer", float: "a real", str: "text",
            bytes: "a blob"}.get(type(v), f"a {type(v).__name__}")  # fmt: skip


#: objects of a stored place lie within this many metres of its origin (as the readers
#: of clouds and place.json require)
_MAX_COORD = 1e6


def _row_name(row: Sequence[Any]) -> str:
    """A row named by its scan (or its id when the scan name is damaged)."""
    scan = row[1]
    return repr(scan) if isinstance(scan, str) else f"id {row[0]}"


def _names_problem(scan: Any, place: Any, condition: Any) -> str | None:
    for name, v in (("scan name", scan), ("place", place), ("condition", condition)):
        if isinstance(v, str) or (v is None and name != "scan name"):
            continue
        if isinstance(v, NotText):
            return f"{name} is not UTF-8 text"
        return f"{name} is {_kind(v)}, not text"
    return None


def _types_problem(row: Sequence[Any], descriptors: bool = True) -> str | None:
    """A ``places`` row's value of the wrong type (row as in :func:`_row_problem`;
    without ``descriptors``, its bosw and boswp are not read)."""
    _, scan, place, condition, sw, swp, obj, graph = row
    problem = _names_problem(scan, place, condition)
    if problem:
        return problem
    blobs = (("bosw", sw), ("boswp", swp)) if descriptors else ()
    for name, v in (*blobs, ("objects", obj)):
        if not isinstance(v, bytes):
            return f"{name} is {_kind(v)}, not a blob"
    if graph is not None and not isinstance(graph, bytes):
        return f"graph is {_kind(graph)}, not a blob"
    return None


def _objects_problem(words: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> str | None:
    """Decoded objects out of range: a word beyond the vocabulary, a centre or radius
    that is not finite or lies beyond 1e6 m."""
    if words.size and int(words.max()) >= N_WORDS:
        return f"an object's word {int(words.max())} is beyond the {N_WORDS} words"
    with np.errstate(invalid="ignore"):
        if not (np.isfinite(centers).all() and np.isfinite(radii).all()):
            return "objects hold non-finite centres or radii"
        if centers.size and np.abs(centers).max() > _MAX_COORD:
            return f"an object's centre lies beyond {_MAX_COORD:g} m"
        if radii.size and (radii.min() < 0 or radii.max() > _MAX_COORD):
            return f"an object's radius lies outside 0..{_MAX_COORD:g} m"
    return None


def _row_problem(row: Sequence[Any], descriptors: bool = True) -> str | None:
    """What is wrong with one ``places`` row (id, scan, place, condition, bosw, boswp,
    objects, graph), or None: every column of its type, every blob decodable, every
    object in range (without ``descriptors``, its bosw and boswp are not read)."""
    problem = _types_problem(row, descriptors)
    if problem:
        return problem
    _, _, _, _, sw, swp, obj, graph = row
    try:
        if descriptors:
            decode_sparse([sw], DIMS["bosw"])
            decode_sparse([swp], DIMS["boswp"])
        _, (words, centers, radii, _) = decode_objects([obj])
        problem = _objects_problem(words, centers, radii)
        if problem:
            return problem
        decode_graph(graph, radii)
    except (ValueError, zlib.error) as exc:
        return f"undecodable ({exc})"
    return None


class DatabaseStore:
    """A :class:`semloc.matching.matcher.CandidateStore` over a database's rows (those
    of ``index``): places read from the rows in batches, clouds from the clouds table
    (prepared once per process and kept by the database, see :meth:`PlaceDatabase.cloud`)."""

    def __init__(self, db: PlaceDatabase, index: PlaceIndex) -> None:
        self.db = db
        self.index = index
        self._places: dict[int, ScanDescription] = {}

    def row(self, i: int) -> tuple[str, str, str | None]:
        return self.index.scans[i], self.index.places[i], self.index.conditions[i]

    def prefetch(self, rows: Sequence[int]) -> None:
        want = [int(i) for i in rows if int(i) not in self._places]
        at = {self.index.scans[i]: i for i in want}

        def counts(scans: Sequence[str]) -> tuple[sp.csr_matrix, sp.csr_matrix]:
            # the index holds every row's counts: read from it, not decoded again
            rows_ = [at[s] for s in scans]
            return self.index.counts_of("bosw", rows_), self.index.counts_of("boswp", rows_)

        found = self.db._places_of([self.index.scans[i] for i in want], counts)
        self._places.update({i: p for i, p in zip(want, found) if p is not None})

    def place(self, i: int) -> ScanDescription:
        if i not in self._places:
            self.prefetch([i])
        if i not in self._places:
            # the index (from its cache) names a scan the rows do not hold: the rows were
            # changed outside semloc; a damaged row is named by building from the rows
            with self.db._read():
                self.db._build_index()
            raise DatabaseError(
                f"scan {self.index.scans[i]!r} of the index is not in the places table "
                "(modified outside semloc? semloc db check lists every damaged row)",
                self.db.path,
            )
        return self._places[i]

    def cloud(self, i: int) -> LabelledCloud | None:
        return self.db.cloud(self.index.scans[i])


def prepared_cloud(points: np.ndarray, labels: np.ndarray) -> LabelledCloud:
    """A labelled cloud as the database stores it (reduced and encoded, then decoded),
    prepared for ICP: a query side compared with stored clouds sees what they see.
    points: (N, 3); labels: (N,) sunrgbd37 ids."""
    p, lab, voxel = decode_cloud(cloud_record(points, labels))
    return LabelledCloud(p, lab, voxel)


def cloud_record(points: np.ndarray, labels: np.ndarray) -> bytes:
    """The stored record of a labelled cloud: :data:`CLOUD_VOXEL`, coarser for a room
    whose record would exceed :data:`CLOUD_MAX_BYTES`."""
    return encode_cloud_within(points, labels, CLOUD_VOXEL, CLOUD_MAX_BYTES)
