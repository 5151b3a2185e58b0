"""``semloc bench batch``: the document's keys and that every timed run added every scan."""

from __future__ import annotations

import pytest

pytest.importorskip("distributed", reason="needs semloc[dask]")


@pytest.mark.slow
def test_bench_batch_describe_only_document():
    from semloc.bench.batch import run

    doc = run(scans=2, rendered=0, workers=(1, 2))
    assert doc["cpu_count"] >= 1 and len(doc["load_average_before"]) == 3
    w = doc["describe"]
    assert w["scans"] == 2 and w["stages"] == "describe"
    assert set(w["workers"]) == {"1", "2"}
    for run_doc in (w["reference_serial"], *w["workers"].values()):
        assert run_doc["scans_per_minute"] > 0
    stages = w["stage_seconds_per_scan"]
    assert stages["describe"] > 0 and stages["segment"] == stages["fuse"] == 0
    assert w["bottleneck_stage"] == max(stages, key=stages.get)
    assert w["speedup_2_vs_1"] > 0 and w["client_add_seconds_per_scan"] > 0
    assert not doc["trim_memory"] and w["reference_serial"]["cpu_seconds"] > 0
    for n, run_doc in w["workers"].items():
        use = run_doc["worker_utilisation"]
        assert len(use) == int(n) and sum(u["tasks"] for u in use) == 2
        assert all(0 < u["cpu"] and 0 < u["busy"] <= 1 for u in use)
        assert 0 < run_doc["task_cpu_seconds_per_scan"] and run_doc["client_cpu_seconds"] > 0
        assert 0 <= run_doc["task_system_seconds_per_scan"] <= run_doc["task_cpu_seconds_per_scan"]
        assert run_doc["page_faults_per_scan"] > 0  # a worker process, on Linux
        assert len(run_doc["load_average_before"]) == len(run_doc["load_average_after"]) == 3
    assert "segment_fuse_describe" not in doc
