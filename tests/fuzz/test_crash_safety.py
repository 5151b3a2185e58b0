"""``semloc db add`` killed at any moment, or racing another writer, loses nothing.

Through the command line only: each trial runs ``semloc db add DB SCAN...`` in a child
process and SIGKILLs it, at a random moment or exactly when it issues ``COMMIT`` (the
child's sqlite3 connections get a trace callback that kills the process when the
statement starts). Afterwards the file must pass SQLite's integrity check and hold
either every place of that add or none of them (``semloc db info --json``, run in this
process once the writers have ended).
"""

from __future__ import annotations

import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fuzz_support import FUZZ_EXAMPLES, make_labelled_scan, run_cli

pytestmark = pytest.mark.slow

# kills per run: 8 under `make test` (4 at COMMIT, 4 at random moments), 40 under
# `make fuzz` (SEMLOC_FUZZ_EXAMPLES of 100 or more)
TRIALS = 8 if FUZZ_EXAMPLES < 100 else 40

# The child: `semloc` with, when SEMLOC_TEST_KILL_AT_COMMIT=K, a SIGKILL of itself as the
# K-th COMMIT statement starts (the transaction is complete, the commit not yet done).
CHILD = r"""
import os, signal, sqlite3, sys
k = int(os.environ.get("SEMLOC_TEST_KILL_AT_COMMIT", "0"))
if k:
    seen = [0]
    connect = sqlite3.connect
    def traced(*args, **kwargs):
        conn = connect(*args, **kwargs)
        def trace(sql):
            if sql.lstrip().upper().startswith(("COMMIT", "END")):
                seen[0] += 1
                if seen[0] == k:
                    os.kill(os.getpid(), signal.SIGKILL)
        conn.set_trace_callback(trace)
        return conn
    sqlite3.connect = traced
from semloc.cli.app import main
sys.exit(main(sys.argv[1:]))
"""


def _semloc(*argv, env=None, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
        **kw,
    )


def _scans(db: Path) -> set[str]:
    """The scans a database holds, by the CLI (empty set when there is no database: no
    file, or the empty file a writer killed while creating it leaves, which `db add` then
    takes as a new database)."""
    if not db.exists() or db.stat().st_size == 0:
        return set()
    # `semloc db info` in this process: the writers are child processes that have ended
    # (killed or done), so this reads the file as a new process would, without starting
    # one more interpreter per check
    rc, out, err = run_cli("db", "info", db, "--json")
    assert rc == 0, err
    return set(json.loads(out)["names"])


def _integrity(db: Path) -> None:
    if not db.exists():
        return
    conn = sqlite3.connect(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        conn.close()


@pytest.fixture(scope="module")
def scans(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("crash")
    return [make_labelled_scan(root / f"room-{k}", place=True) for k in range(5)]


def test_sigkill_during_db_add_is_all_or_nothing(tmp_path, scans):
    import shutil

    rng = random.Random(16)
    first, batch = scans[:1], scans[1:]
    names = {s.name for s in batch}
    seed_db = tmp_path / "seed.db"  # a database that already holds one place
    p = _semloc("db", "add", seed_db, *first)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    before_seed = _scans(seed_db)
    assert before_seed == {first[0].name}
    # how long one uninterrupted add takes here, to aim the random kills inside it
    t0 = time.perf_counter()
    p = _semloc("db", "add", tmp_path / "timing.db", *batch)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    duration = time.perf_counter() - t0
    kills = {"random": 0, "commit": 0}
    outcomes = {"none": 0, "all": 0}
    for trial in range(TRIALS):
        db = tmp_path / f"t{trial}.db"
        fresh = trial % 4 == 3  # a quarter of the trials create the database
        if not fresh:
            shutil.copyfile(seed_db, db)
        before = set() if fresh else before_seed
        at_commit = trial % 2 == 1
        env = {"SEMLOC_TEST_KILL_AT_COMMIT": "1"} if at_commit else None
        p = _semloc("db", "add", db, *batch, env=env)
        if at_commit:
            p.communicate(timeout=300)
        else:
            time.sleep(rng.uniform(0.3, 1.0) * duration)
            p.send_signal(signal.SIGKILL)
            p.communicate(timeout=300)
        killed = p.returncode == -signal.SIGKILL
        kills["commit" if at_commit else "random"] += killed
        if at_commit:
            assert killed, "the child should have died at COMMIT"
        _integrity(db)
        after = _scans(db)
        assert after in (before, before | names), (trial, before, after)
        outcomes["all" if after == before | names else "none"] += 1
        if at_commit:
            assert after == before  # killed before the commit took effect: nothing added
        if trial % 5 == 0:  # the database still takes the same add afterwards
            p = _semloc("db", "add", db, *batch, "--replace")
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
            assert _scans(db) == before | names
            _integrity(db)
    assert kills["commit"] == TRIALS // 2
    print(f"kills: {kills}, outcomes: {outcomes}, one add takes {duration:.2f} s")


def test_two_concurrent_writers_lose_nothing(tmp_path, scans):
    for trial in range(5):
        db = tmp_path / f"c{trial}.db"
        if trial % 2:
            p = _semloc("db", "add", db, scans[0])
            p.communicate(timeout=300)
            assert p.returncode == 0
        a = _semloc("db", "add", db, scans[1], scans[2])
        b = _semloc("db", "add", db, scans[3], scans[4])
        (_, err_a), (_, err_b) = a.communicate(timeout=300), b.communicate(timeout=300)
        _integrity(db)
        held = _scans(db)
        for proc, err, group in ((a, err_a, scans[1:3]), (b, err_b, scans[3:5])):
            names = {s.name for s in group}
            if proc.returncode == 0:
                assert names <= held, (trial, err)
            else:  # a clean refusal (e.g. locked too long): one line, nothing added
                assert proc.returncode == 1 and len(err.strip().splitlines()) == 1, err
                assert not names & held
        assert a.returncode == 0 and b.returncode == 0, (err_a, err_b)
