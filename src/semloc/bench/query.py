"""``bench query``: database build, size on disk, index load and query latency.

For each size n, n synthetic places (:mod:`semloc.bench.synth`) go into a fresh database
in a temporary folder; ``queries`` further scans of the same rooms (revisits, held out
of the database) are then matched against it. Reported per size: build seconds, bytes per
place on disk, index load seconds, query latency p50 / p99 (the default and the paper
preset, through :meth:`PlaceDatabase.query` on the loaded index), top-1 accuracy, and a
straightforward reference timed in the same run on a few queries: every query reads every
row from SQLite, expands it to dense vectors and recomputes its tf-idf vector and cosine
row by row (the database's stored n_w / df_w statistics give the weights; a descriptor
derived from the objects, boswd, is recomputed per row with its statistics). The
reference's similarities and decision are compared with the index's
(``reference_max_abs_diff``, ``reference_same_decision``).
"""

from __future__ import annotations

import gc
import logging
import os
import sqlite3
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..database import DESCRIPTORS, PlaceDatabase, decode_objects, decode_sparse
from ..labels import N_WORDS
from ..matching.config import DEFAULT, GRAPH, PAPER, MatchConfig
from ..matching.index import DIMS, Scores, place_vectors
from ..matching.likelihood import joint_likelihood, likelihood, zscore
from ..matching.tfidf import cosine, idf_weights, term_frequency
from ..types import Objects, ScanDescription
from .synth import synthetic_places

log = logging.getLogger(__name__)
_REF_CHUNK = 2048


def _rows(conn: sqlite3.Connection, columns: str):
    """The places rows in chunks: (chunk of rows, per stored descriptor (k, W) dense counts,
    and the chunk's objects as (indptr, words, centres)). Blobs are decoded a chunk at a
    time (the codec is vectorised); the arithmetic on them then runs row by row."""
    cursor = conn.execute(f"SELECT {columns} FROM places ORDER BY id")
    while chunk := cursor.fetchmany(_REF_CHUNK):
        dense = {
            d: decode_sparse([r[2 + k] for r in chunk], DIMS[d]).toarray().astype(np.float64)
            for k, d in enumerate(DESCRIPTORS)
        }
        indptr, (words, centers, radii, points) = decode_objects([r[4] for r in chunk])
        yield chunk, dense, (indptr, words, centers.astype(np.float64), radii, points)


def _derived_row(d: str, objects: tuple, i: int) -> np.ndarray:
    """Row i's counts of a descriptor derived from its objects (boswd), computed alone."""
    from ..descriptors import boswd

    if d != "boswd":
        raise ValueError(f"no reference for descriptor {d!r}")
    indptr, words, centers, radii, points = objects
    a, b = indptr[i], indptr[i + 1]
    return boswd(Objects(words[a:b], centers[a:b], radii[a:b], points[a:b])).astype(np.float64)


def reference_scores(db_path: str | os.PathLike[str], query: ScanDescription, config: MatchConfig):
    """The straightforward query: loop over the SQLite rows, dense vectors, per-row tf-idf.

    The stored descriptors take their statistics from the stats table; a descriptor the
    index derives from the objects (boswd) is recomputed per row, in a first pass that
    also sums its statistics. Returns (Scores over all rows, groups (M,), scans).
    """
    conn = sqlite3.connect(db_path)
    names = list(DIMS)  # every descriptor the index scores
    derived = [d for d in names if d not in DESCRIPTORS]
    columns = "scan, place, bosw, boswp, objects"
    try:
        stats = {
            d: (np.frombuffer(tot, "<i8"), np.frombuffer(df, "<i8"), m)
            for d, m, tot, df in conn.execute(
                "SELECT descriptor, places, col_total, doc_freq FROM stats"
            )
        }
        for d in derived:
            total, df, m = np.zeros(DIMS[d]), np.zeros(DIMS[d]), 0
            for chunk, _, objects in _rows(conn, columns):
                for i in range(len(chunk)):
                    v = _derived_row(d, objects, i)
                    total += v
                    df += v > 0
                    m += 1
            stats[d] = (total, df, m)
        idf = {d: idf_weights(*stats[d], config.rank.weighting) for d in names}
        qvec = place_vectors(query)
        qw = {d: term_frequency(qvec[d], config.rank.tf) * idf[d] for d in names}
        sims: dict[str, list[float]] = {d: [] for d in names}
        scans, places = [], []
        for chunk, dense, objects in _rows(conn, columns):
            for i, row in enumerate(chunk):
                scans.append(row[0])
                places.append(row[1] or row[0])
                for d in names:
                    counts = dense[d][i] if d in dense else _derived_row(d, objects, i)
                    v = term_frequency(counts, config.rank.tf) * idf[d]
                    sims[d].append(float(cosine(qw[d], v[None, :])[0]))
    finally:
        conn.close()
    z = {d: np.asarray(sims[d]) for d in names}
    L = {d: likelihood(z[d]) for d in names}
    zs = {d: zscore(z[d]) for d in names}
    codes: dict[str, int] = {}
    groups = np.array([codes.setdefault(p, len(codes)) for p in places], dtype=np.int64)
    scores = Scores(np.arange(len(scans)), z, L, joint_likelihood(L["bosw"], L["boswp"]), zs)
    return scores, groups, scans


def _reference(db: PlaceDatabase, path: Path, queries: Sequence[ScanDescription]) -> dict[str, Any]:
    """Time the reference on ``queries`` (default preset, geometric verification on top
    as :meth:`PlaceDatabase.query` does) and compare it with the database's answers."""
    from ..matching.matcher import Matcher

    index = db.index()
    matcher = Matcher(DEFAULT)
    times, diff, same = [], 0.0, 0
    for q in queries:
        t = time.perf_counter()
        scores, groups, scans = reference_scores(path, q, DEFAULT)
        ref = matcher.decide(q, scores, groups, _ByName(db, scans)).decision
        times.append(time.perf_counter() - t)
        fast = index.scores(q, DEFAULT)
        for d in scores.z:
            diff = max(diff, float(np.max(np.abs(fast.z[d] - scores.z[d]), initial=0.0)))
        doc = db.query(q, DEFAULT)
        ref_scan = scans[ref.best] if ref.accepted and ref.best is not None else None
        same += doc["accepted"] == ref.accepted and doc["match_scan"] == ref_scan
    p50 = _ms(times, 50)
    return {
        "reference_queries": len(queries),
        "reference_p50_ms": p50,
        "reference_max_abs_diff": diff,
        "reference_same_decision": same == len(queries),
    }


class _ByName:
    """The reference's candidate store: each place read by its scan name."""

    def __init__(self, db: PlaceDatabase, scans: Sequence[str]) -> None:
        self.db, self.scans = db, scans

    def row(self, i: int) -> tuple[str, str, str | None]:
        return self.scans[i], self.scans[i], None

    def place(self, i: int) -> ScanDescription:
        return self.db.get(self.scans[i])

    def cloud(self, i: int) -> None:
        return None

    def prefetch(self, rows: Sequence[int]) -> None:
        return None


def _ms(seconds: Sequence[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(seconds) * 1e3, q)), 3)


def build_database(n: int, queries: int, seed: int, path: str) -> tuple[float, float, list]:
    """Synthesise n + queries places, store n of them at ``path``; the others are the
    queries. Returns (synth seconds, build seconds, query places)."""
    t = time.perf_counter()
    batch = synthetic_places(n + queries, seed)
    synth_s = time.perf_counter() - t
    rng = np.random.default_rng(seed + 1)
    held = np.sort(rng.choice(n + queries, size=queries, replace=False))
    rest = np.setdiff1d(np.arange(n + queries), held)
    t = time.perf_counter()
    with PlaceDatabase.open(path, create=True) as db:
        db.add_arrays(batch.take(rest))
    build_s = time.perf_counter() - t
    qbatch = batch.take(held)
    return synth_s, build_s, [qbatch.place(i) for i in range(len(qbatch))]


def bench_size(
    n: int,
    queries: int,
    seed: int,
    workdir: Path,
    reference_queries: int,
    report: Callable[[str], None],
) -> dict[str, Any]:
    """One size: build, measure, reference. Returns the result row.

    The database is built in a child process (``sys.executable -c``), so the queries are
    timed in a process that did nothing but load the database (as ``semloc db query``
    does), not in one whose heap a 100k-place build just churned through (measured: that
    alone made p50 ~1.5x slower).
    """
    import pickle
    import subprocess
    import sys

    path = workdir / f"bench-{n}.db"
    out = workdir / f"queries-{n}.pickle"
    report(f"{n} places: synthesising and building {path.name}")
    code = (
        "import pickle, sys; from semloc.bench.query import build_database; "
        f"r = build_database({n}, {queries}, {seed}, sys.argv[1]); "
        "pickle.dump(r, open(sys.argv[2], 'wb'))"
    )
    subprocess.run([sys.executable, "-c", code, str(path), str(out)], check=True)
    with open(out, "rb") as fh:  # written just now by our own child process
        synth_s, build_s, query_places = pickle.load(fh)
    out.unlink()
    size = path.stat().st_size
    report(f"{n} places: synthesised in {synth_s:.1f} s, built in {build_s:.1f} s")

    t = time.perf_counter()
    with PlaceDatabase.open(path) as first:
        first.index()  # decodes every row, then writes the index cache
    load_s = time.perf_counter() - t
    t = time.perf_counter()
    db = PlaceDatabase.open(path)  # as a fresh process: reads the cache
    db.index()
    open_s = time.perf_counter() - t
    row: dict[str, Any] = {
        "places": n,
        "queries": queries,
        "synth_s": round(synth_s, 3),
        "build_s": round(build_s, 3),
        "bytes": size,
        "bytes_per_place": round(size / n, 1),
        "index_load_s": round(load_s, 3),  # decoding every row (no cache yet)
        "index_open_s": round(open_s, 3),  # from the index cache
    }
    try:
        presets = (
            ("", DEFAULT),  # the default decision: ranking + geometric verification
            ("_ranking", DEFAULT.updated({"verify": {"top": 0}})),  # the default's ranking alone
            ("_paper", PAPER),
            ("_graph", GRAPH),  # ranking, then graph matching of the 10 best places
        )
        for label, config in presets:
            report(f"{n} places: {queries} queries, {label.strip('_') or 'default'}")
            t = time.perf_counter()
            db.query(query_places[0], config)  # builds the per-config caches
            row[f"first_query_ms{label}"] = round((time.perf_counter() - t) * 1e3, 3)
            times, cpu, correct, docs = [], [], 0, []
            gc.collect()
            for q in query_places:
                t, c = time.perf_counter(), time.thread_time()
                doc = db.query(q, config)
                times.append(time.perf_counter() - t)
                cpu.append(time.thread_time() - c)
                docs.append(doc)
                correct += bool(doc["candidates"]) and doc["candidates"][0]["place"] == q.place
            row[f"p50_ms{label}"] = _ms(times, 50)
            row[f"p99_ms{label}"] = _ms(times, 99)
            row[f"p50_cpu_ms{label}"] = _ms(cpu, 50)  # this thread's CPU time: robust to
            # waiting for a core on a busy machine, not to sharing caches with its neighbours
            row[f"top1_accuracy{label}"] = round(correct / max(1, queries), 4)
            row[f"accepted{label}"] = round(sum(d["accepted"] for d in docs) / max(1, queries), 4)
        k = min(reference_queries, queries)
        if k:
            report(f"{n} places: reference on {k} queries (row by row from SQLite)")
            row.update(_reference(db, path, query_places[:k]))
            row["speedup_vs_reference"] = round(row["reference_p50_ms"] / row["p50_ms"], 1)
    finally:
        db.close()
    return row


def run_query_bench(
    sizes: Sequence[int] = (10_000, 100_000),
    queries: int = 200,
    seed: int = 0,
    *,
    reference_queries: int = 1,
    workdir: str | os.PathLike[str] | None = None,
    report: Callable[[str], None] | None = None,
    appearance: bool = True,
) -> dict[str, Any]:
    """Run the benchmark; ``{"bench": "query", "results": [row per size], ...}``;
    ``appearance`` adds :mod:`semloc.bench.appearance`'s ``appearance`` and
    ``bytes_per_place``.

    workdir: where the databases go (default: a temporary folder, removed afterwards).
    report: called with a line of progress text (default: logged at INFO).
    """
    report = report or log.info
    results = []
    with tempfile.TemporaryDirectory(prefix="semloc-bench-", dir=workdir) as tmp:
        for n in sizes:
            results.append(bench_size(int(n), queries, seed, Path(tmp), reference_queries, report))
    doc = {
        "bench": "query",
        "seed": seed,
        "words": N_WORDS,
        "cpus": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],  # at the end: was it busy?
        "results": results,
    }
    if appearance:  # the appearance baseline at the same sizes, bytes per place per method
        from .appearance import add_to_query_doc

        add_to_query_doc(doc, [int(n) for n in sizes], seed, report)
    return doc
