"""``semloc bench batch``: scans per minute of ``semloc batch`` on 1 and 2 local workers.

Two workloads on simulated scans: ``describe`` (point-sampled scans, the row of ``db
add``) and ``segment_fuse_describe`` (rendered scans, the sim segmenter, fusion in
memory, describe). Each is timed on a local cluster of 1, then 2, worker processes
(:func:`semloc.batch.local_cluster`, the one ``semloc batch`` starts, with its worker
environment; ``trim_memory``: with Dask's MALLOC_TRIM_THRESHOLD_), after one untimed
scan per worker (imports, compiled kernels), each time into a new database, and against
the same scans run one after the other in this process without Dask (the reference:
what Dask adds or saves). The per-stage seconds are the means over the scans of the
1-worker run. Every run records its tasks' CPU seconds (``time.process_time`` in the
worker), kernel seconds and page faults per scan, each worker's CPU use over the batch,
the client's CPU seconds and the load average: on a shared machine the 2-vs-1 ratio of
wall times says more about the other load than about semloc, the CPU seconds per scan
much less so.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from ..batch.core import STAGE_NAMES, BatchConfig, run_scan


def make_scans(root: Path, n: int, render: bool, frames: int, seed: int = 0) -> list[Path]:
    """n simulated scan folders (point-sampled, or rendered with ``frames`` frames)."""
    from ..sim.config import SimConfig

    rooms = max(1, (n + 1) // 2)
    config = SimConfig(rooms=rooms, scans=2, seed=seed, twins=0.0, once=0.0, frames=frames)
    if render:
        from ..sim.rgbd import generate_rgbd_dataset

        written = generate_rgbd_dataset(root, config)
    else:
        from ..sim.dataset import generate_dataset

        written = generate_dataset(root, config)
    return sorted(written)[:n]


def _serial(scans: list[Path], config: BatchConfig, db: Path) -> dict[str, Any]:
    """The reference: every scan's task run here, one after the other, rows added."""
    from ..database import PlaceDatabase
    from ..database.rows import add_rows

    run_scan(scans[0], config)  # warm: imports and compiled kernels, as the workers get
    t, cpu = time.perf_counter(), time.process_time()
    with PlaceDatabase.open(db, create=True) as database:
        for s in scans:
            add_rows(database, [run_scan(s, config).row])
    seconds, cpu = time.perf_counter() - t, time.process_time() - cpu
    return {
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu, 3),
        "scans_per_minute": round(60 * len(scans) / seconds, 2),
    }


def _on_cluster(scans: list[Path], config: BatchConfig, db: Path, workers: int, trim_memory):
    """One timed ``run_batch`` on a new local cluster (:func:`semloc.batch.local_cluster`,
    the one ``semloc batch --workers N`` starts), after one untimed scan per worker.

    Besides the throughput: per worker, the share of the batch's wall time its tasks
    ran (``busy``) and used a CPU (``cpu``: ``time.process_time`` of the worker over its
    tasks, divided by the batch's seconds; 1.0 is one core all along), the CPU seconds
    of the client process (this one: the client loop, the database writer and, with a
    local cluster, the scheduler), and the load average before and after."""
    import distributed

    from ..batch.client import local_cluster, run_batch

    load_before = os.getloadavg()
    with (
        local_cluster(workers, trim_memory=trim_memory) as cluster,
        distributed.Client(cluster) as client,
    ):
        addresses = list(client.scheduler_info()["workers"])
        warm = [client.submit(run_scan, str(scans[0]), config, workers=[a], pure=False)
                for a in addresses]  # fmt: skip
        client.gather(warm)
        cpu = time.process_time()
        summary = run_batch(scans, db, config, client=client)
        client_cpu = time.process_time() - cpu
    if summary.failed:
        raise RuntimeError(f"bench scan failed: {summary.failed[0]}")
    n = len(summary.added)
    per_stage = {k: round(v / n, 4) for k, v in summary.stage_seconds.items()}
    wall = summary.seconds
    task = sum(w["task_seconds"] for w in summary.per_worker.values())
    task_cpu = sum(w["cpu_seconds"] for w in summary.per_worker.values())
    return {
        "workers": workers,
        "seconds": round(wall, 3),
        "scans_per_minute": round(60 * n / wall, 2),
        "stage_seconds_per_scan": per_stage,
        "client_add_seconds_per_scan": round(summary.add_seconds / n, 4),
        "task_seconds_per_scan": round(task / n, 4),
        "task_cpu_seconds_per_scan": round(task_cpu / n, 4),
        "task_system_seconds_per_scan": round(
            sum(w["system_seconds"] for w in summary.per_worker.values()) / n, 4
        ),
        "page_faults_per_scan": round(
            sum(w["page_faults"] for w in summary.per_worker.values()) / n
        ),
        "worker_utilisation": [
            {
                "tasks": w["tasks"],
                "busy": round(w["task_seconds"] / wall, 3),
                "cpu": round(w["cpu_seconds"] / wall, 3),
            }
            for _, w in sorted(summary.per_worker.items())
        ],
        "client_cpu_seconds": round(client_cpu, 3),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }


def run_workload(
    name: str,
    scans: list[Path],
    config: BatchConfig,
    tmp: Path,
    workers=(1, 2),
    trim_memory: bool = False,
) -> dict[str, Any]:
    serial = _serial(scans, config, tmp / f"{name}-serial.db")
    runs = {
        str(w): _on_cluster(scans, config, tmp / f"{name}-{w}.db", w, trim_memory) for w in workers
    }
    one = runs[str(workers[0])]
    doc: dict[str, Any] = {
        "scans": len(scans),
        "stages": config.stages,
        "reference_serial": serial,
        "workers": runs,
        "stage_seconds_per_scan": one["stage_seconds_per_scan"],
        "client_add_seconds_per_scan": one["client_add_seconds_per_scan"],
    }
    if len(workers) > 1:
        last = runs[str(workers[-1])]
        doc[f"speedup_{workers[-1]}_vs_{workers[0]}"] = round(
            last["scans_per_minute"] / one["scans_per_minute"], 3
        )
    doc["speedup_1_worker_vs_serial"] = round(
        runs[str(workers[0])]["scans_per_minute"] / serial["scans_per_minute"], 3
    )
    stages = one["stage_seconds_per_scan"]
    doc["bottleneck_stage"] = max(STAGE_NAMES, key=lambda k: stages.get(k, 0.0))
    return doc


def run(
    scans: int = 16,
    rendered: int = 12,
    frames: int = 12,
    seed: int = 0,
    workers=(1, 2),
    trim_memory: bool = False,
) -> dict[str, Any]:
    """Both workloads (``rendered = 0``: describe only). trim_memory: start the workers
    with Dask's MALLOC_TRIM_THRESHOLD_ (:func:`semloc.batch.worker_environment`), to
    measure what it costs. Returns the JSON document."""
    load_before = os.getloadavg()
    doc: dict[str, Any] = {"cpu_count": os.cpu_count(), "load_average_before": load_before,
                           "trim_memory": trim_memory}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="semloc-bench-batch-") as tmp:
        root = Path(tmp)
        pts = make_scans(root / "points", scans, render=False, frames=frames, seed=seed)
        doc["describe"] = run_workload("describe", pts, BatchConfig(), root, workers, trim_memory)
        if rendered:
            ren = make_scans(root / "rendered", rendered, render=True, frames=frames, seed=seed)
            config = BatchConfig(segment="sim", fuse=True, seed=seed)
            doc["segment_fuse_describe"] = run_workload("sfd", ren, config, root, workers,
                                                        trim_memory)  # fmt: skip
            doc["frames_per_scan"] = frames
    doc["load_average_after"] = os.getloadavg()
    return doc
