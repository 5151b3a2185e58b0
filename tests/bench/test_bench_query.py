"""``bench query`` on a tiny size: the document's keys and the reference agreeing."""

from __future__ import annotations

import json

import pytest

from semloc.bench.query import run_query_bench
from semloc.cli.app import main

KEYS = {"places", "p50_ms", "p99_ms", "p50_ms_paper", "p99_ms_paper", "bytes_per_place",
        "build_s", "index_load_s", "index_open_s", "reference_p50_ms",
        "speedup_vs_reference"}  # fmt: skip


@pytest.mark.slow
def test_run_query_bench_small(tmp_path):
    doc = run_query_bench([300], queries=6, seed=1, reference_queries=2, workdir=tmp_path)
    assert doc["bench"] == "query" and len(doc["results"]) == 1
    row = doc["results"][0]
    assert KEYS <= row.keys() and row["places"] == 300
    assert row["reference_max_abs_diff"] < 1e-9 and row["reference_same_decision"]
    assert row["p50_ms"] <= row["p99_ms"]
    assert list(tmp_path.iterdir()) == []  # the temporary databases are gone


@pytest.mark.slow
def test_bench_query_cli_json(capsys):
    code = main(["bench", "query", "--sizes", "200", "--queries", "3",
                 "--reference-queries", "1", "--json"])  # fmt: skip
    out, _ = capsys.readouterr()
    assert code == 0
    doc = json.loads(out)
    assert doc["bench"] == "query" and KEYS <= doc["results"][0].keys()


def test_bench_query_bad_sizes(capsys):
    assert main(["bench", "query", "--sizes", "ten"]) == 1
    assert "--sizes" in capsys.readouterr().err
