"""PlaceDatabase: storage round trip, statistics, queries, replace, crash safety, locking,
files that are not (this kind of) database."""

from __future__ import annotations

import logging
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.bench.synth import synthetic_places
from semloc.database import CLOUD_VOXEL, FORMAT, PlaceArrays, PlaceDatabase
from semloc.database.codec import (
    decode_cloud,
    decode_objects,
    decode_sparse,
    encode_cloud,
    encode_objects,
    encode_sparse,
)
from semloc.descriptors.pairs import boswd_many
from semloc.errors import DatabaseError, InputError
from semloc.geometry import voxel_indices
from semloc.labels import N_WORDS
from semloc.matching.config import DEFAULT, PAPER, MatchConfig, RankConfig
from semloc.matching.index import DIMS, PlaceIndex
from semloc.matching.matcher import ListStore, Matcher
from semloc.types import Objects, ScanDescription

BASE_KEYS = {"query", "match", "accepted", "ratio", "candidates", "pose"}
CANDIDATE_KEYS = {"scan", "place", "z_sw", "z_swp", "L_sw", "L_swp", "L", "score"}


def _place(scan, bosw=None, pairs=(), objects=None, place=None, condition=None):
    b = np.zeros(N_WORDS, np.int64)
    for w, c in (bosw or {}).items():
        b[w] = c
    p = np.zeros((N_WORDS, N_WORDS), np.int64)
    for i, j, c in pairs:
        p[i, j] = c
    return ScanDescription(scan, place, b, p, objects or Objects.empty(), condition=condition)


def _objects(rng, m):
    return Objects(
        rng.integers(0, N_WORDS, m).astype(np.int16),
        rng.normal(0, 3, (m, 3)),
        rng.uniform(0.05, 1.5, m),
        rng.integers(1, 100_000, m),
    )


def _random_places(n, seed=0, prefix="p"):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        bosw = {int(w): int(rng.integers(1, 50_000)) for w in rng.choice(N_WORDS, 8, False)}
        pairs = [(int(i), int(j), int(rng.integers(1, 9))) for i, j in rng.integers(0, 34, (6, 2))]
        out.append(
            _place(f"{prefix}{k}", bosw, pairs, _objects(rng, int(rng.integers(0, 40))),
                   place=f"room{k // 2}", condition=("day", None)[k % 2])
        )  # fmt: skip
    return out


@pytest.fixture
def db_path(tmp_path):
    return tmp_path / "places.db"


# ---------------------------------------------------------------------------- the codec


@st.composite
def sparse_rows(draw, dim):
    n = draw(st.integers(0, 6))
    rows, cols, vals = [], [], []
    for r in range(n):
        for c in draw(st.sets(st.integers(0, dim - 1), max_size=12)):
            rows.append(r)
            cols.append(c)
            vals.append(draw(st.integers(1, 2**32 - 1)))
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, dim), dtype=np.int64)


@settings(max_examples=60, deadline=None)
@given(sparse_rows(N_WORDS * N_WORDS))
def test_sparse_codec_round_trips(m):
    blobs = encode_sparse(m)
    assert len(blobs) == m.shape[0]
    back = decode_sparse(blobs, m.shape[1])
    assert back.shape == m.shape
    np.testing.assert_array_equal(back.toarray(), m.toarray())


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 30), max_size=6), st.integers(0, 2**31))
def test_objects_codec_round_trips(sizes, seed):
    rng = np.random.default_rng(seed)
    places = [_place(f"s{k}", objects=_objects(rng, m)) for k, m in enumerate(sizes)]
    batch = PlaceArrays.from_places(places)
    indptr, (words, centers, radii, points) = decode_objects(encode_objects(batch))
    np.testing.assert_array_equal(indptr, batch.obj_indptr)
    np.testing.assert_array_equal(words, batch.obj_words)
    np.testing.assert_array_equal(centers, batch.obj_centers.astype(np.float32))
    np.testing.assert_array_equal(radii, batch.obj_radii.astype(np.float32))
    np.testing.assert_array_equal(points, batch.obj_points)


@pytest.mark.parametrize("blob", [b"\x00\xff", b"", encode_sparse(sp.csr_matrix([[1]]))[0][:-1]])
def test_damaged_record_is_a_database_error(db_path, blob):
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(_random_places(3))
    conn = sqlite3.connect(db_path)
    conn.execute("UPDATE places SET bosw = ? WHERE scan = 'p1'", (blob,))
    conn.commit()
    conn.close()
    with PlaceDatabase.open(db_path) as db:
        with pytest.raises(DatabaseError, match=r"damaged|undecodable") as err:
            db.index()
        assert str(err.value).startswith(str(db_path))
        with pytest.raises(DatabaseError, match=r"damaged|undecodable"):
            db.get("p1")


def test_boswd_many_equals_boswd_of_each_place():
    from semloc.descriptors import boswd

    rng = np.random.default_rng(11)
    places = [_place(f"s{k}", objects=_objects(rng, m)) for k, m in enumerate([0, 1, 2, 7, 40])]
    edge = Objects(  # centres exactly on the bin edges 0.5, 1.0 and the 3.0 cut
        np.array([0, 1, 2, 3], np.int16),
        np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [3.0, 0, 0]], float),
        np.ones(4),
        np.ones(4, np.int64),
    )
    places.append(_place("edge", objects=edge))
    batch = PlaceArrays.from_places(places)
    m = boswd_many(batch.obj_indptr, batch.obj_words, batch.obj_centers)
    for i, p in enumerate(places):
        np.testing.assert_array_equal(m[i].toarray().ravel(), boswd(p.objects))


@pytest.mark.skipif("boswd" not in DIMS, reason="the index has no boswd")
def test_index_derives_boswd_from_the_stored_objects(db_path):
    from semloc.descriptors import boswd

    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(_random_places(5))
        cached = db.index().counts("boswd").toarray()
        db.add(_random_places(3, seed=1, prefix="n"))  # the cached index grows
        grown = db.index().counts("boswd").toarray()
    with PlaceDatabase.open(db_path) as db:
        fresh = db.index().counts("boswd").toarray()
        expect = np.stack([boswd(db.get(s).objects) for s in db.scans()])
    np.testing.assert_array_equal(fresh, expect)
    np.testing.assert_array_equal(grown, expect)
    np.testing.assert_array_equal(cached, expect[:5])


# ---------------------------------------------------------------------------- round trip


def test_places_round_trip(db_path):
    places = _random_places(7)
    with PlaceDatabase.open(db_path, create=True) as db:
        assert db.add(places) == 7
    with PlaceDatabase.open(db_path) as db:
        assert len(db) == 7
        assert db.scans() == [p.scan for p in places]
        assert "p3" in db and "nope" not in db
        for p in places:
            got = db.get(p.scan)
            assert (got.scan, got.place, got.condition) == (p.scan, p.place, p.condition)
            np.testing.assert_array_equal(got.bosw, p.bosw)
            np.testing.assert_array_equal(got.boswp, p.boswp)
            np.testing.assert_array_equal(got.objects.words, p.objects.words)
            np.testing.assert_array_equal(got.objects.counts, p.objects.counts)
            np.testing.assert_array_equal(
                got.objects.centers, p.objects.centers.astype(np.float32).astype(np.float64)
            )
            np.testing.assert_array_equal(
                got.objects.radii, p.objects.radii.astype(np.float32).astype(np.float64)
            )
            assert got.objects.centers.shape == (len(p.objects), 3)
        with pytest.raises(DatabaseError, match="no scan 'nope'"):
            db.get("nope")
        assert [p.scan for p in db.places()] == db.scans()
        assert db.check() == []


def test_the_query_store_reads_the_stored_places(db_path):
    """A query's candidates take their BoSW and BoSWP counts from the index (not decoded
    again from the rows): the same places as the rows hold, in the order asked, a
    repeated row included, after an add that the index has not merged yet too."""
    places = _random_places(9)
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(places[:6])
        db.index()
        db.add(places[6:])
        store = db.store()
        index = db.index()
        rows = [7, 2, 2, 5, 0]
        store.prefetch(rows)
        for i in [*rows, 8]:
            got, want = store.place(i), db.get(index.scans[i])
            assert got.scan == want.scan == places[i].scan
            assert got.bosw.dtype == np.int64 and got.boswp.shape == (N_WORDS, N_WORDS)
            np.testing.assert_array_equal(got.bosw, want.bosw)
            np.testing.assert_array_equal(got.boswp, want.boswp)
            np.testing.assert_array_equal(got.objects.centers, want.objects.centers)
            np.testing.assert_array_equal(got.objects.words, want.objects.words)


def test_a_query_store_names_the_row_whose_objects_are_damaged(db_path):
    """The store reads no descriptor blobs, and blames none: a damaged objects blob of a
    candidate is named as such (the row and the objects), after the index was built."""
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(_random_places(4))
        db.index()
        conn = sqlite3.connect(db_path)
        conn.execute("UPDATE places SET objects = ? WHERE scan = 'p2'", (b"\x00\xff",))
        conn.commit()
        conn.close()
        store = db.store()
        with pytest.raises(DatabaseError, match=r"p2.*undecodable") as err:
            store.prefetch([0, 2, 3])
        assert "bosw" not in str(err.value)


def test_place_without_place_id_uses_scan_name(db_path):
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add([_place("lonely", {0: 5}), _place("other", {1: 5})])
        assert db.get("lonely").place is None
        assert db.index().places == ["lonely", "other"]


def test_invalid_counts_are_rejected(db_path):
    bad = _place("x", {0: 5})
    bad.bosw[3] = -1
    with PlaceDatabase.open(db_path, create=True) as db:
        with pytest.raises(InputError, match="bosw: counts must lie in"):
            db.add([bad])
        with pytest.raises(InputError, match="appears more than once"):
            db.add([_place("a", {0: 1}), _place("a", {1: 1})])
        assert len(db) == 0


def test_synthetic_places_take_under_1kb_each(db_path):
    batch = synthetic_places(3000, seed=1)
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add_arrays(batch)
    assert db_path.stat().st_size / len(batch) < 1024


# ---------------------------------------------------------------------------- statistics


def test_stats_hand_checked(db_path):
    a = _place("a", {0: 3, 2: 1}, [(0, 2, 1), (2, 0, 2)])
    b = _place("b", {0: 2, 1: 5}, [(0, 2, 4)])
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add([a])
        db.add([b])
        s = db.stats()
    sw, swp = s["bosw"], s["boswp"]
    assert sw.places == 2 and swp.places == 2
    expect_total = np.zeros(N_WORDS, np.int64)
    expect_total[:3] = [5, 5, 1]
    expect_df = np.zeros(N_WORDS, np.int64)
    expect_df[:3] = [2, 1, 1]
    np.testing.assert_array_equal(sw.col_total, expect_total)
    np.testing.assert_array_equal(sw.doc_freq, expect_df)
    assert sw.total == 11  # N
    pair_total = np.zeros(N_WORDS * N_WORDS, np.int64)
    pair_total[0 * N_WORDS + 2] = 5
    pair_total[2 * N_WORDS + 0] = 2
    pair_df = np.zeros(N_WORDS * N_WORDS, np.int64)
    pair_df[0 * N_WORDS + 2] = 2
    pair_df[2 * N_WORDS + 0] = 1
    np.testing.assert_array_equal(swp.col_total, pair_total)
    np.testing.assert_array_equal(swp.doc_freq, pair_df)


def _stats_from_scratch(places):
    sw = np.stack([p.bosw for p in places])
    swp = np.stack([p.boswp.ravel() for p in places])
    return {
        "bosw": (len(places), sw.sum(0), (sw > 0).sum(0)),
        "boswp": (len(places), swp.sum(0), (swp > 0).sum(0)),
    }


def test_incremental_stats_equal_stats_from_scratch(db_path):
    places = _random_places(30, seed=3)
    with PlaceDatabase.open(db_path, create=True) as db:
        for lo in range(0, 30, 7):
            db.add(places[lo : lo + 7])
        stored = db.stats()
    for d, (m, total, df) in _stats_from_scratch(places).items():
        assert stored[d].places == m
        np.testing.assert_array_equal(stored[d].col_total, total)
        np.testing.assert_array_equal(stored[d].doc_freq, df)


def test_stats_that_disagree_with_rows_are_reported(db_path):
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(_random_places(4))
    conn = sqlite3.connect(db_path)
    conn.execute("UPDATE stats SET places = 99 WHERE descriptor = 'bosw'")
    conn.commit()
    conn.close()
    with PlaceDatabase.open(db_path) as db:
        assert any("bosw" in p for p in db.check())
        with pytest.raises(DatabaseError, match="statistics of bosw"):
            db.index()


# ---------------------------------------------------------------------------- queries


@pytest.mark.parametrize(
    "config", [DEFAULT, PAPER, MatchConfig(rank=RankConfig(tf="sqrt", weighting="none"))]
)
def test_query_equals_place_index(db_path, config):
    batch = synthetic_places(40, seed=2)
    places = list(batch)  # float32 centres: stored exactly, so verification agrees too
    queries = list(synthetic_places(6, seed=2, prefix="q"))  # same rooms: revisits
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(places)
        reference = PlaceIndex.from_places(places)
        for q in queries:
            doc = db.query(q, config, top_k=4)
            m = Matcher(config).match(q, reference, ListStore(places), top_k=4)
            scores, dec = m.scores, m.decision
            assert BASE_KEYS <= doc.keys()
            assert doc["query"] == q.scan
            assert doc["accepted"] == dec.accepted
            assert doc["ratio"] == pytest.approx(dec.ratio)
            assert [c["scan"] for c in doc["candidates"]] == [reference.scans[i] for i in dec.order]
            for c, i in zip(doc["candidates"], dec.order):
                assert CANDIDATE_KEYS <= c.keys()
                assert c["z_sw"] == pytest.approx(scores.z["bosw"][i], abs=1e-12)
                assert c["z_swp"] == pytest.approx(scores.z["boswp"][i], abs=1e-12)
                assert c["L"] == pytest.approx(scores.L_joint[i])
                assert c["score"] == pytest.approx(dec.score[i])
            expected = reference.places[dec.best] if dec.accepted else None
            assert doc["match"] == expected
            assert doc["config"] == config.to_json()
            if doc["accepted"] and dec.verification is not None:
                np.testing.assert_allclose(doc["pose"], dec.verification.pose)
            elif not doc["accepted"]:
                assert doc["pose"] is None


def test_accepted_revisit_has_the_pose_between_the_scans(db_path):
    """Synthetic scans of a room differ by a yaw and a shift: p_match = pose @ p_query."""
    batch = synthetic_places(20, seed=6)
    query = batch.place(1)  # room 0, second scan; its first scan is row 0
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add_arrays(batch.take([0, *range(2, 20)]))
        doc = db.query(query, DEFAULT)
        assert doc["accepted"] and doc["match_scan"] == batch.scans[0]
        assert doc["verification"]["scan"] == batch.scans[0]
        pose = np.asarray(doc["pose"])
        assert pose.shape == (4, 4)
        np.testing.assert_allclose(pose[3], [0, 0, 0, 1])
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
        match = db.get(batch.scans[0]).objects
        moved = query.objects.centers @ pose[:3, :3].T + pose[:3, 3]
        # most query objects land on an object of their word in the matched scan
        hits = 0
        for w, c in zip(query.objects.words, moved):
            same = match.centers[match.words == w]
            hits += bool(same.size) and np.min(np.linalg.norm(same - c, axis=1)) < 0.15
        assert hits >= 0.7 * len(query.objects)


def test_query_document_details(db_path):
    with PlaceDatabase.open(db_path, create=True) as db:
        empty = db.query(_place("q", {0: 1}))
        assert empty["candidates"] == [] and empty["match"] is None
        assert empty["accepted"] is False
        places = list(synthetic_places(20, seed=5))
        db.add(places)
        doc = db.query(places[0], PAPER, top_k=3)
        assert doc["preset"] == "paper" and len(doc["candidates"]) == 3
        assert doc["candidates"][0]["scan"] == places[0].scan  # itself
        loo = db.query(places[0], PAPER, top_k=3, exclude_self=True)
        assert places[0].scan not in [c["scan"] for c in loo["candidates"]]
        assert loo["scans"] == 19
        scores = [c["score"] for c in doc["candidates"]]
        assert scores == sorted(scores, reverse=True)


def test_index_is_cached_and_kept_in_step(db_path):
    places = _random_places(12, seed=4)
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(places[:6])
        index = db.index()
        assert db.index() is index
        db.add(places[6:9])  # same object: the cached index grows in place
        assert db.index() is index and len(index) == 9
        fresh = PlaceIndex.from_places(places[:9])
        q = places[10]
        a, b = index.scores(q, DEFAULT), fresh.scores(q, DEFAULT)
        np.testing.assert_allclose(a.z["bosw"], b.z["bosw"], atol=1e-12)
        np.testing.assert_allclose(a.z["boswp"], b.z["boswp"], atol=1e-12)
        with PlaceDatabase.open(db_path) as other:  # another connection writes
            other.add(places[9:])
        again = db.index()
        assert again is not index and len(again) == 12
        db.add([places[0]], replace=True)  # a replaced row: rebuilt from the file
        assert len(db.index()) == 12 and db.index().scans[-1] == places[0].scan


# ---------------------------------------------------------------------------- replace


def test_scan_already_present_is_an_error_unless_replace(db_path):
    old = _place("x", {0: 10}, [(0, 1, 1)], place="r1")
    new = _place("x", {1: 4}, [(1, 1, 2)], place="r2")
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add([old, _place("y", {0: 1})])
        with pytest.raises(DatabaseError, match=r"scan 'x' already in the database"):
            db.add([_place("z", {2: 1}), new])
        assert len(db) == 2 and "z" not in db  # nothing of the batch was added
        assert db.add([new], replace=True) == 1
        assert len(db) == 2
        got = db.get("x")
        np.testing.assert_array_equal(got.bosw, new.bosw)
        assert got.place == "r2"
        stored = db.stats()
        assert db.check() == []
    for d, (m, total, df) in _stats_from_scratch([_place("y", {0: 1}), new]).items():
        assert stored[d].places == m
        np.testing.assert_array_equal(stored[d].col_total, total)
        np.testing.assert_array_equal(stored[d].doc_freq, df)


def test_remove(db_path):
    places = _random_places(5)
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add(places)
        with pytest.raises(DatabaseError, match="no scan 'nope'"):
            db.remove(["p1", "nope"])
        assert len(db) == 5
        assert db.remove(["p1", "p3"]) == 2
        assert db.scans() == ["p0", "p2", "p4"]
        assert db.check() == []
        assert len(db.index()) == 3


# ---------------------------------------------------------------------------- files


def test_missing_file_without_create(tmp_path):
    path = tmp_path / "nope.db"
    with pytest.raises(DatabaseError, match="no such database") as err:
        PlaceDatabase.open(path)
    assert str(path) in str(err.value)
    assert not path.exists()
    with pytest.raises(DatabaseError, match="is a folder"):
        PlaceDatabase.open(tmp_path)


def test_random_bytes_are_not_a_database(tmp_path):
    path = tmp_path / "noise.db"
    path.write_bytes(np.random.default_rng(0).bytes(5000))
    for create in (False, True):
        with pytest.raises(DatabaseError, match="not an SQLite database") as err:
            PlaceDatabase.open(path, create=create)
        assert str(err.value).startswith(str(path))


def test_empty_file(tmp_path):
    path = tmp_path / "empty.db"
    path.write_bytes(b"")
    with pytest.raises(DatabaseError, match="empty file, not a semloc database"):
        PlaceDatabase.open(path)
    with PlaceDatabase.open(path, create=True) as db:  # nothing to lose: initialised
        assert len(db) == 0


def test_sqlite_file_with_other_tables(tmp_path):
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE songs (title TEXT)")
    conn.commit()
    conn.close()
    for create in (False, True):
        with pytest.raises(DatabaseError, match=r"not a semloc database \(no meta table"):
            PlaceDatabase.open(path, create=create)


def _set_meta(path, key, value):
    conn = sqlite3.connect(path)
    if value is None:
        conn.execute("DELETE FROM meta WHERE key = ?", (key,))
    else:
        conn.execute("UPDATE meta SET value = ? WHERE key = ?", (value, key))
    conn.commit()
    conn.close()


def test_other_format_versions_and_vocabularies(db_path):
    PlaceDatabase.open(db_path, create=True).close()
    _set_meta(db_path, "format", "semloc-db/3")
    with pytest.raises(DatabaseError, match="format semloc-db/3, this semloc reads semloc-db/2"):
        PlaceDatabase.open(db_path)
    _set_meta(db_path, "format", "elsewhere/1")
    with pytest.raises(DatabaseError, match="not a semloc database"):
        PlaceDatabase.open(db_path)
    _set_meta(db_path, "format", None)
    with pytest.raises(DatabaseError, match="meta table has no format"):
        PlaceDatabase.open(db_path)
    conn = sqlite3.connect(db_path)
    conn.execute("INSERT INTO meta VALUES ('format', ?)", (FORMAT,))
    conn.execute("UPDATE meta SET value = 'a,b,c' WHERE key = 'words'")
    conn.commit()
    conn.close()
    with pytest.raises(DatabaseError, match="another vocabulary"):
        PlaceDatabase.open(db_path)


def test_new_database_layout(db_path):
    PlaceDatabase.open(db_path, create=True).close()
    conn = sqlite3.connect(db_path)
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    meta = dict(conn.execute("SELECT key, value FROM meta"))
    mode = conn.execute("PRAGMA journal_mode").fetchone()[0]
    conn.close()
    assert {"meta", "places", "stats"} <= tables
    assert meta["format"] == FORMAT and meta["words"].count(",") == N_WORDS - 1
    assert mode == "delete"
    assert sorted(os.listdir(db_path.parent)) == ["places.db"]  # one file at rest


# ---------------------------------------------------------------------------- concurrency

_SLOW_ADD = """
import sys, time
import semloc.database.store as D
from semloc.bench.synth import synthetic_places

path, n = sys.argv[1], int(sys.argv[2])
D._CHUNK = 50
real = D._encode_chunk
calls = []

def slow(*args):
    calls.append(1)
    if len(calls) == 4:  # three chunks of rows are in the transaction already
        print("MID", flush=True)
        time.sleep(60)
    return real(*args)

D._encode_chunk = slow
batch = synthetic_places(n, seed=9, prefix="new")
with D.PlaceDatabase.open(path) as db:
    db._conn.execute("PRAGMA cache_size = 2")  # spill pages to the file before COMMIT
    db.add_arrays(batch)
print("DONE", flush=True)
"""


def test_killed_writer_leaves_the_database_as_before(db_path):
    old = synthetic_places(30, seed=8, prefix="old")
    with PlaceDatabase.open(db_path, create=True) as db:
        db.add_arrays(old)
    before = db_path.read_bytes()
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW_ADD, str(db_path), "400"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == "MID"
        journal = Path(str(db_path) + "-journal")
        assert journal.exists()  # mid-transaction: a hot journal guards the old pages
        assert db_path.read_bytes() != before  # and new pages already reached the file
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    with PlaceDatabase.open(db_path) as db:
        assert db.scans() == old.scans  # rolled back: exactly the old rows
        assert db.check() == []
        conn = sqlite3.connect(db_path)
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        conn.close()
        assert len(db.index()) == 30
    # and a writer that is not killed commits everything
    done = subprocess.run(
        [sys.executable, "-c", _SLOW_ADD.replace("== 4", "== -1"), str(db_path), "120"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.stdout.strip() == "DONE", done.stderr
    with PlaceDatabase.open(db_path) as db:
        assert len(db) == 150 and db.check() == []


def test_second_writer_fails_clearly_while_the_first_holds_the_lock(db_path):
    PlaceDatabase.open(db_path, create=True).close()
    holder = sqlite3.connect(db_path, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # another writer in the middle of its transaction
    try:
        with PlaceDatabase.open(db_path, timeout=0.3) as db:
            assert len(db) == 0  # readers are not blocked by a pending writer
            t = time.perf_counter()
            with pytest.raises(DatabaseError, match="locked by another writer") as err:
                db.add([_place("a", {0: 1})])
            waited = time.perf_counter() - t
            assert waited >= 0.25  # it waited out its timeout before giving up
            assert str(err.value).startswith(str(db_path))
            assert len(db) == 0
    finally:
        holder.execute("ROLLBACK")
        holder.close()


def test_writers_are_serialised_within_the_timeout(db_path):
    PlaceDatabase.open(db_path, create=True).close()
    holder = sqlite3.connect(db_path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")
    holder.execute(
        "INSERT INTO meta VALUES ('note', 'held')"
    )  # the holder's own change, committed later
    release = threading.Timer(0.3, lambda: holder.execute("COMMIT"))
    release.start()
    try:
        with PlaceDatabase.open(db_path, timeout=10) as db:
            assert db.add([_place("a", {0: 1})]) == 1  # waited for the holder, then wrote
            assert db.scans() == ["a"]
    finally:
        release.join()
        holder.close()


def _assert_same_voxels(back, back_labels, pts, labs, voxel):
    """A decoded cloud keeps the first point of every voxel (its label too), within 1/16
    of a voxel per axis."""
    keep = voxel_indices(pts, voxel)
    assert len(back) == len(keep)
    order = np.lexsort(np.floor(pts[keep] / voxel).T)
    back_order = np.lexsort(np.floor(back / voxel).T)
    np.testing.assert_array_equal(
        np.floor(back[back_order] / voxel), np.floor(pts[keep][order] / voxel)
    )
    assert np.abs(back[back_order] - pts[keep][order]).max() <= voxel / 16 + 1e-7
    np.testing.assert_array_equal(back_labels[back_order], labs[keep][order])


def test_clouds_are_stored_replaced_and_removed(tmp_path, box_room):
    pts, labs = box_room()
    places = list(synthetic_places(3, seed=1))
    path = tmp_path / "s.db"
    with PlaceDatabase.open(path, create=True) as db:
        db.add(places[:2], clouds={places[0].scan: (pts, labs)})
        c = db.cloud(places[0].scan)
        assert db.cloud(places[1].scan) is None and db.has_clouds()
        # one point per 4 cm voxel, each within 1/16 voxel per axis of a kept point
        _assert_same_voxels(c.points, c.labels, pts, labs, CLOUD_VOXEL)
        info = db.info()
        assert info["clouds"] == 1 and info["cloud_bytes_per_scan"] < 64 * 1024
        moved = pts + np.array([1.0, 0.0, 0.0])
        db.add(places[:1], replace=True, clouds={places[0].scan: (moved, labs)})
        assert db.cloud(places[0].scan).points[:, 0].min() > pts[:, 0].min() + 0.9
        db.remove([places[0].scan])
        assert db.cloud(places[0].scan) is None and not db.has_clouds()
        with pytest.raises(DatabaseError, match="not added"):
            db.add(places[2:], clouds={"elsewhere": (pts, labs)})
        with pytest.raises(DatabaseError, match="cannot store a cloud"):
            db.add(places[2:], clouds={places[2].scan: (pts, labs + 300)})
        assert places[2].scan not in db  # nothing of a failed add lands


def test_cloud_codec_round_trip_and_damage():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-3, 3, (5000, 3))
    labs = rng.integers(0, 38, 5000)
    blob = encode_cloud(pts, labs, 0.05)
    back, lab, voxel = decode_cloud(blob)
    assert voxel == pytest.approx(0.05)
    _assert_same_voxels(back, lab, pts, labs, 0.05)
    empty = decode_cloud(encode_cloud(np.empty((0, 3)), np.empty(0, np.int64), 0.04))
    assert empty[0].shape == (0, 3)
    for bad in (blob[:10], b"XXXX" + blob[4:], blob[:-3], blob[:40] + bytes(len(blob) - 40)):
        with pytest.raises((ValueError, zlib.error)):
            decode_cloud(bad)


def test_a_database_of_the_earlier_format_opens_read_only(tmp_path, caplog):
    path = tmp_path / "v1.db"
    places = list(synthetic_places(6, seed=1))
    with PlaceDatabase.open(path, create=True) as db:
        db.add(places[:5])
        answer = db.query(places[5], DEFAULT)
    with sqlite3.connect(path) as conn:  # as an earlier semloc wrote it
        conn.execute("UPDATE meta SET value = 'semloc-db/1' WHERE key = 'format'")
        conn.execute("DELETE FROM meta WHERE key = 'generation'")
        conn.execute("DROP TABLE clouds")
        conn.execute("DROP TABLE index_cache")
    with caplog.at_level("WARNING"), PlaceDatabase.open(path) as db:
        assert db.read_only and "read-only" in caplog.text
        assert db.query(places[5], DEFAULT)["candidates"] == answer["candidates"]
        with pytest.raises(DatabaseError, match=r"read-only.*semloc db add"):
            db.add(places[5:])
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE meta SET value = 'semloc-db/0' WHERE key = 'format'")
    with pytest.raises(DatabaseError, match=r"semloc-db/0.*rebuild"):
        PlaceDatabase.open(path)


def test_index_cache_is_written_once_and_follows_changes(tmp_path):
    path = tmp_path / "c.db"
    batch = synthetic_places(30, seed=4)
    with PlaceDatabase.open(path, create=True) as db:
        db.add_arrays(batch.take(range(20)))
    with PlaceDatabase.open(path) as db:  # a fresh process: builds and caches
        built = db.index()
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT COUNT(*) FROM index_cache").fetchone()[0] == 1
    with PlaceDatabase.open(path) as db:
        cached = db.index()
        assert db._cached_index(db._generation()) is not None
    assert cached.scans == built.scans and cached.places == built.places
    for d in DIMS:
        assert (cached.counts(d) != built.counts(d)).nnz == 0
    q = batch.place(25)
    with PlaceDatabase.open(path) as db:
        before = db.query(q, DEFAULT)
        db.add_arrays(batch.take(range(20, 30)))  # a change makes the cache stale
    with PlaceDatabase.open(path) as db:
        assert db._cached_index(db._generation()) is None
        after = db.query(q, DEFAULT)
        assert len(db.index()) == 30
    assert after["scans"] == 30 and before["scans"] == 20


def test_check_lists_every_damaged_row(tmp_path):
    path = tmp_path / "d.db"
    places = list(synthetic_places(6, seed=2))
    with PlaceDatabase.open(path, create=True) as db:
        db.add(places)
        assert db.check() == []
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE places SET bosw = 7 WHERE scan = ?", (places[1].scan,))
        conn.execute("UPDATE places SET objects = x'00ff' WHERE scan = ?", (places[3].scan,))
        conn.execute("UPDATE places SET scan = x'ff00' WHERE id = 6")
    with PlaceDatabase.open(path) as db:
        problems = db.check()
        assert any(repr(places[1].scan) in p and "bosw is an integer" in p for p in problems)
        assert any(repr(places[3].scan) in p and "undecodable" in p for p in problems)
        assert any("row id 6: scan name is a blob" in p for p in problems)
        with pytest.raises(DatabaseError, match=r"row .*semloc db check"):
            db.query(places[0], DEFAULT)
    with sqlite3.connect(path) as conn:  # statistics of the wrong type
        conn.execute("UPDATE stats SET places = x'01' WHERE descriptor = 'bosw'")
        conn.execute("UPDATE stats SET col_total = 2.5 WHERE descriptor = 'boswp'")
    with PlaceDatabase.open(path) as db:
        problems = db.check()
        assert any("statistics row 'bosw' damaged" in p for p in problems), problems
        with pytest.raises(DatabaseError, match="statistics row"):
            db.index()


def test_graph_sizes_and_up_round_trip(tmp_path):
    """Sizes along the principal axes (to 1/255 of the largest) and up survive storage;
    a database from before the graph column gains it on the next add."""
    from semloc.types import Objects, ScanDescription

    rng = np.random.default_rng(0)
    ext = np.sort(rng.uniform(0.1, 2.0, (5, 3)), axis=1)[:, ::-1]
    objs = Objects(np.arange(5, dtype=np.int16), rng.normal(size=(5, 3)), ext[:, 0] / 2,
                   np.full(5, 10), extents=ext)  # fmt: skip
    place = ScanDescription("g1", "p", np.ones(N_WORDS), np.zeros((N_WORDS, N_WORDS)), objs,
                  up=[0.1, 0.0, 1.0])  # fmt: skip
    bare = ScanDescription("g0", "p", np.ones(N_WORDS), np.zeros((N_WORDS, N_WORDS)),
                 Objects(objs.words, objs.centers, objs.radii, objs.counts))  # fmt: skip
    path = tmp_path / "g.db"
    with PlaceDatabase.open(path, create=True) as db:
        db.add([bare])
    with sqlite3.connect(path) as conn:  # as written before the column existed
        conn.execute("ALTER TABLE places DROP COLUMN graph")
    with PlaceDatabase.open(path) as db:
        assert db.get("g0").objects.extents is None
        db.add([place])
        back = db.get("g1")
        assert db.get("g0").objects.extents is None and db.get("g0").up is None
    assert np.all(np.abs(back.objects.extents - ext) <= ext[:, :1] / 255 + 1e-6)
    np.testing.assert_allclose(back.up, place.up, atol=1e-3)


@settings(max_examples=40)
@given(
    st.dictionaries(
        st.text("abcdefgh_", min_size=1, max_size=8),
        st.tuples(
            st.sampled_from(["<u1", "<u2", "<i4", "<i8", "<f8", "|b1"]),
            st.lists(st.integers(0, 5), min_size=0, max_size=3),
        ),
        max_size=5,
    )
)
def test_array_container_round_trip(spec):
    from semloc.database.codec import pack_arrays, unpack_arrays

    rng = np.random.default_rng(0)
    arrays = {
        k: (rng.integers(0, 100, size=tuple(shape)) % 2 if dt == "|b1"
            else rng.integers(0, 100, size=tuple(shape))).astype(dt)
        for k, (dt, shape) in spec.items()
    }  # fmt: skip
    got = unpack_arrays(pack_arrays(arrays))
    assert list(got) == list(arrays)
    for k, a in arrays.items():
        assert got[k].dtype == a.dtype and got[k].shape == a.shape
        np.testing.assert_array_equal(got[k], a)


def test_array_container_rejects_damage():
    from semloc.database.codec import pack_arrays, unpack_arrays

    blob = pack_arrays({"a": np.arange(10, dtype=np.int64), "b": np.ones(3)})
    for bad in (b"", b"PK\x03\x04" + blob[4:], blob[:40], blob[:-16]):
        with pytest.raises(ValueError):
            unpack_arrays(bad)


def test_a_damaged_index_cache_is_rebuilt(tmp_path, caplog):
    path = tmp_path / "c.db"
    batch = synthetic_places(12, seed=5)
    with PlaceDatabase.open(path, create=True) as db:
        db.add_arrays(batch)
        built = db.index()
    with PlaceDatabase.open(path) as db:
        db.index()  # writes the cache
    with sqlite3.connect(path) as conn:
        blob = conn.execute("SELECT blob FROM index_cache").fetchone()[0]
        conn.execute("UPDATE index_cache SET blob = ?", (blob[: len(blob) // 2],))
    with PlaceDatabase.open(path) as db:  # db check lists it; a query rebuilds it quietly
        assert any("index cache unreadable" in p for p in db.check()), db.check()
    with caplog.at_level("INFO"), PlaceDatabase.open(path) as db:
        again = db.index()
    assert "index cache unreadable" in caplog.text
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert again.scans == built.scans
    for d in DIMS:
        assert (again.counts(d) != built.counts(d)).nnz == 0


def test_a_large_cloud_is_kept_within_the_byte_budget(box_room):
    from semloc.database.codec import decode_cloud, encode_cloud, encode_cloud_within

    pts, labs = box_room(spacing=0.01)  # a dense 4 x 3 x 2.5 m room
    at4 = encode_cloud(pts, labs, 0.04)
    # fits: the same record as encode_cloud
    assert encode_cloud_within(pts, labs, 0.04, len(at4)) == at4
    budget = len(at4) // 3
    small = encode_cloud_within(pts, labs, 0.04, budget)
    assert len(small) <= budget
    p, lab, voxel = decode_cloud(small)
    assert voxel > 0.04 * 1.5  # about sqrt(3) coarser
    # still the same room: every kept point lies within a voxel of an original point
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(p)
    assert d.max() <= voxel * np.sqrt(3)
    assert set(np.unique(lab)) <= set(np.unique(labs))
    # a budget no voxel can meet stops at max_voxel
    tiny = encode_cloud_within(pts, labs, 0.04, 10, max_voxel=0.2)
    assert decode_cloud(tiny)[2] == pytest.approx(0.2)


def test_replacing_or_removing_a_damaged_row_names_it(tmp_path):
    """The write path reads old rows through the same decoder as queries: a damaged row
    to replace or remove is one error naming it, and nothing changes."""
    path = tmp_path / "r.db"
    places = list(synthetic_places(4, seed=3))
    with PlaceDatabase.open(path, create=True) as db:
        db.add(places)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE places SET boswp = 2.5 WHERE scan = ?", (places[2].scan,))
    name = repr(places[2].scan)
    with PlaceDatabase.open(path) as db:
        with pytest.raises(DatabaseError, match=rf"row {name}: boswp is a real, not a blob"):
            db.add([places[2]], replace=True)
        with pytest.raises(DatabaseError, match=rf"row {name}: boswp is a real"):
            db.remove([places[2].scan])
        assert len(db) == 4
        db.remove([places[0].scan])  # a sound row still goes
        assert len(db) == 3
        assert [p for p in db.check() if name in p]
