"""``semloc bench icp``: the document and that both ICPs refine the start."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from semloc.bench.icp import run
from semloc.cli.app import main


@pytest.fixture(scope="module")
def cli_doc():
    """The document of one `semloc bench icp --repeats 1 --json`, for the tests that read
    it (the run is the same for each)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["bench", "icp", "--repeats", "1", "--json"]) == 0
    return json.loads(out.getvalue())


@pytest.mark.slow
def test_bench_icp_refines_and_reports(cli_doc):
    doc = cli_doc
    assert {"ms_per_refinement", "reference_ms", "speedup_vs_reference", "error"} <= doc.keys()
    assert doc["error"]["rotation_deg_max"] < 0.5 and doc["error"]["translation_m_max"] < 0.02
    ref = doc["reference_error"]
    assert ref["rotation_deg_max"] < 0.5 and ref["translation_m_max"] < 0.02
    assert doc["start_error"]["translation_m_max"] > doc["error"]["translation_m_max"]


@pytest.mark.slow
def test_bench_icp_is_deterministic():
    a, b = run(1, seed=3), run(1, seed=3)
    assert a["error"] == b["error"] and a["points"] == b["points"]


@pytest.mark.slow
def test_bench_icp_nearest_gives_the_kdtree_answers(cli_doc):
    near = cli_doc["nearest"]
    assert near["engine"] in ("numba", "kdtree") and near["points"] > 0
    assert [r["radius"] for r in near["radii"]] == [0.4, 0.2, 0.1, 0.05]
    for row in near["radii"]:
        assert row["same_answers"] and 0 < row["found"] <= 1
