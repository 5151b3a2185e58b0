"""Damaged database rows: ``db query``, ``db info`` and ``db check`` on a place database
whose rows were changed behind semloc's back with sqlite3 (values of the wrong storage
class, truncated or flipped blobs, names that are not UTF-8 text or not text at all,
NULLs, absurd numbers, rows deleted from one table only).

Every command ends with exit 1 and one line on stderr naming the database (``db check``:
one line per problem), with no traceback and no warning, or with exit 0 and finite
numbers; and whenever ``db query`` fails on a damaged row, ``db check`` exits 1 and lists
that row. ``SEMLOC_FUZZ_EXAMPLES`` cases (40 under `make test`, 1000 under `make fuzz`).
"""

from __future__ import annotations

import json
import re
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from fuzz_support import FUZZ_EXAMPLES, _finite_json, make_labelled_scan, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from semloc.io.atomic import write_json

pytestmark = pytest.mark.slow

FUZZ = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

#: the columns a case may damage, per table
COLUMNS = {
    "places": ("id", "scan", "place", "condition", "bosw", "boswp", "objects", "added", "graph"),
    "stats": ("descriptor", "places", "col_total", "doc_freq"),
    "clouds": ("scan", "cloud"),
    "meta": ("key", "value"),
    "index_cache": ("generation", "blob"),
}
TABLES = tuple(COLUMNS)

#: values of every storage class, and the absurd ones
VALUES = st.one_of(
    st.sampled_from(
        [None, 0, -1, 7, 2**63 - 1, -(2**63), 2.5, 1e308, -1e308, float("inf"),
         float("-inf"), float("nan"), "", "x", "p1", "dim", "bosw", "é", "a\x00b",
         b"", b"\x00", b"\xff\xfe", b"\x00" * 64, b"SLC1" + b"\x00" * 60]
    ),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.binary(max_size=80),
)  # fmt: skip


@pytest.fixture(scope="module")
def place_db(tmp_path_factory) -> tuple[Path, Path]:
    """(database of 4 tiny scans with their clouds, a query scan): built once."""
    root = tmp_path_factory.mktemp("fuzzdb")
    scans = []
    for k in range(4):
        scan = make_labelled_scan(root / f"s{k}")
        if k:  # each scan its own place and condition, its cloud shifted a little
            doc = json.loads((scan / "scan.json").read_text())
            doc.update(place=f"p{k % 2}", condition=["dim", "bright"][k % 2])
            write_json(scan / "scan.json", doc)
        rc, _, err = run_cli("describe", scan)
        assert rc == 0, err
        scans.append(scan)
    db = root / "places.db"
    rc, _, err = run_cli("db", "add", db, *scans)
    assert rc == 0, err
    rc, _, err = run_cli("db", "query", db, scans[1])  # writes the index cache
    assert rc == 0, err
    return db, scans[1]


@st.composite
def damage(draw) -> tuple:
    """One change: (kind, table, column, value, row number or None for every row)."""
    table = draw(st.sampled_from(TABLES))
    column = draw(st.sampled_from(COLUMNS[table]))
    kind = draw(
        st.sampled_from(["set", "set", "set", "not_utf8", "truncate", "flip", "delete", "null"])
    )
    row = draw(st.none() | st.integers(1, 6))
    value = draw(VALUES) if kind == "set" else draw(st.integers(0, 4096))
    return kind, table, column, value, row


def apply_damage(db: Path, changes: list[tuple]) -> list[str]:
    """Change the rows with sqlite3; returns the changes that took (a change SQLite
    refuses, such as a NULL in a NOT NULL column, is skipped)."""
    done = []
    con = sqlite3.connect(db, isolation_level=None)
    con.text_factory = bytes  # read what is stored, whatever it is
    try:
        for kind, table, column, value, row in changes:
            where, args = ("", []) if row is None else (" WHERE rowid = ?", [row])
            try:
                if kind == "delete":
                    con.execute(f"DELETE FROM {table}{where}", args)
                elif kind == "null":
                    con.execute(f"UPDATE {table} SET {column} = NULL{where}", args)
                elif kind == "not_utf8":
                    con.execute(
                        f"UPDATE {table} SET {column} = CAST(x'41ff80c328' AS TEXT){where}", args
                    )
                elif kind == "set":
                    v = value
                    if isinstance(v, int) and not -(2**63) <= v < 2**63:
                        v = str(v)  # what a hostile writer can store: its digits
                    con.execute(f"UPDATE {table} SET {column} = ?{where}", [v, *args])
                else:  # truncate or flip the stored bytes of one or every row
                    sel = f"SELECT rowid, {column} FROM {table}{where}"
                    for rowid, old in con.execute(sel, args).fetchall():
                        if not isinstance(old, bytes) or not old:
                            continue
                        b = bytearray(old)
                        if kind == "truncate":
                            b = b[: value % len(b)]
                        else:
                            b[value % len(b)] ^= 1 << (value % 8)
                        con.execute(
                            f"UPDATE {table} SET {column} = ? WHERE rowid = ?", [bytes(b), rowid]
                        )
            except sqlite3.Error:
                continue
            done.append(f"{kind} {table}.{column} row {row}: {value!r}"[:120])
    finally:
        con.close()
    return done


#: how a message names a damaged row of the places or clouds table
_ROW = re.compile(r"(row (?:'[^']*'|\"[^\"]*\"|id \d+))|(cloud of (?:'[^']*'|\"[^\"]*\"))")


def _one_line(rc: int, err: str, db: Path, what: str) -> str:
    assert "Traceback" not in err, f"{what}: {err}"
    lines = err.strip().splitlines()
    assert rc == 1, f"{what}: exit {rc}: {err}"
    assert len(lines) == 1, f"{what}: expected one stderr line:\n{err}"
    assert lines[0].startswith("semloc: error: "), lines[0]
    assert str(db) in lines[0], f"{what}: the database is not named: {lines[0]}"
    return lines[0]


def _ok(rc: int, out: str, err: str, what: str) -> None:
    assert rc == 0, f"{what}: exit {rc}: {err}"
    assert not err.strip(), f"{what}: {err}"
    _finite_json(json.loads(out), what)


@FUZZ
@given(changes=st.lists(damage(), min_size=1, max_size=3))
def test_damaged_rows(place_db, tmp_path_factory, changes):
    seed, query_scan = place_db
    work = Path(tmp_path_factory.getbasetemp()) / "fuzzdb-case"
    work.mkdir(exist_ok=True)
    db = work / "places.db"
    shutil.copyfile(seed, db)
    done = apply_damage(db, changes)
    note = "; ".join(done)

    rc, out, err = run_cli("db", "info", db, "--json")
    if rc == 0:
        _ok(rc, out, err, f"db info [{note}]")
    else:
        _one_line(rc, err, db, f"db info [{note}]")

    rc_q, out, err = run_cli("db", "query", db, query_scan, "--json")
    query_error = None
    if rc_q == 0:
        _ok(rc_q, out, err, f"db query [{note}]")
    else:
        query_error = _one_line(rc_q, err, db, f"db query [{note}]")

    rc, out, err = run_cli("db", "check", db, "--json")
    assert "Traceback" not in err, err
    if rc == 0:
        _ok(rc, out, err, f"db check [{note}]")
        assert json.loads(out)["ok"] is True
    else:
        assert rc == 1, f"db check [{note}]: exit {rc}: {err}"
        if err.strip():  # the database did not open: one line, as the others
            _one_line(rc, err, db, f"db check [{note}]")
            problems = [err]
        else:
            doc = json.loads(out)
            problems = doc["problems"]
            assert problems and doc["ok"] is False
            _finite_json(doc, "db check")
    if query_error is not None:
        # the database a query refuses is one db check finds damaged, by the same row
        assert rc == 1, f"db query failed ({query_error}) but db check found nothing [{note}]"
        named = _ROW.search(query_error.removeprefix(f"semloc: error: {db}: "))
        if named:
            assert any(named.group(0) in p for p in problems), (query_error, problems, note)
        elif all(_ROW.match(p) for p in problems):  # only damaged rows: it names one
            raise AssertionError(f"{query_error} names no row of {problems} [{note}]")

    rc, _, err = run_cli("db", "check", db)  # the listing for people: one line a problem
    assert rc in (0, 1) and "Traceback" not in err, err
    if rc == 1:
        for line in err.strip().splitlines():
            assert line.startswith((f"{db}: ", "semloc: error: ")), line
    db.unlink()


def test_an_undamaged_copy_passes(place_db, tmp_path):
    """The seed itself: every command exits 0 (so the fuzz damages a working database)."""
    seed, query_scan = place_db
    for argv in (("db", "info", seed, "--json"), ("db", "query", seed, query_scan, "--json"),
                 ("db", "check", seed, "--json")):  # fmt: skip
        rc, out, err = run_cli(*argv)
        _ok(rc, out, err, " ".join(map(str, argv)))
    assert np.isfinite(json.loads(out)["scans"])
