"""``bench query --dense`` on a tiny size: keys, and the cache never changes a decision."""

from __future__ import annotations

import json

import pytest

from semloc.bench.dense import run_dense_bench
from semloc.cli.app import main

KEYS = {"scans", "clouds", "queries", "p50_ms", "p90_ms", "reference_p50_ms",
        "same_decisions", "speedup_vs_reference", "accepted_right", "p50_cpu_ms",
        "first_p50_ms", "reference_p50_cpu_ms", "same_decisions_first"}  # fmt: skip


@pytest.mark.slow
def test_dense_bench_small(tmp_path):
    doc = run_dense_bench([40], queries=2, rooms=2, seed=3, workdir=tmp_path)
    (row,) = doc["results"]
    assert doc["bench"] == "query-dense" and KEYS <= row.keys()
    assert row["scans"] == 40 and row["queries"] == 2 and row["clouds"] == 4
    # prepared once or per query, hashed cubes or the KD-tree: the same answers
    assert row["same_decisions"] == row["same_decisions_first"] == 2
    assert list(tmp_path.iterdir()) == []


def test_dense_bench_cli_rejects_bad_sizes(capsys):
    assert main(["bench", "query", "--dense", "--sizes", "x"]) == 1
    err = capsys.readouterr().err
    assert "--sizes" in err and err.count("\n") == 1


@pytest.mark.slow
def test_dense_bench_cli_json(capsys):
    code = main(["bench", "query", "--dense", "--sizes", "30", "--queries", "1",
                 "--rooms", "2", "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert KEYS <= doc["results"][0].keys()
