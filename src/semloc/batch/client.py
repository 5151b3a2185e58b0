"""The client loop of ``semloc batch``: submit every scan to Dask, add each finished one.

The client is the database's only writer: it adds each scan's row in its own transaction
as the scan's task completes (:func:`semloc.database.rows.add_rows`), so that a client
killed at any moment leaves every finished scan in the database and none half-added.
Before submitting, scans already in the database with the same content hash are skipped:
re-running a killed batch continues where it stopped. A task that raises is reported
with its one-line error and the others go on; a worker that dies mid-task loses nothing
(the scheduler reruns the task elsewhere, and ``retries`` resubmits a task that failed).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DependencyError, InputError, SemlocError
from .core import STAGE_NAMES, BatchConfig, TaskFailure, TaskResult, one_line, scan_task

DEFAULT_RETRIES = 2  # extra attempts of a task that raised (a flaky file system, a worker)
CONNECT_TIMEOUT = 10.0  # seconds to reach a scheduler given by its address

#: the environment a local cluster's worker processes start with: one OpenMP / BLAS
#: thread per worker thread (as Dask sets it), and none of Dask's MALLOC_TRIM_THRESHOLD_.
#: Setting that variable at all turns off glibc's adaptive mmap threshold, so every
#: array above 128 KiB (a 640x480 frame's probabilities, a fusion buffer) is mapped
#: fresh and its pages zeroed again at every allocation: measured on the segment + fuse
#: + describe task, 1.6x its CPU time (0.54 s of it in the kernel) and 44x the page
#: faults per scan (docs/benchmarks.md, batch). None removes a variable Dask would set.
WORKER_ENV: dict[str, str | None] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MALLOC_TRIM_THRESHOLD_": None,
}


def require_dask():
    """``distributed`` (imported lazily), or a DependencyError naming the extra."""
    try:
        import distributed
    except ImportError:
        raise DependencyError(
            "semloc batch and --scheduler need Dask: pip install 'semloc[dask]'"
        ) from None
    return distributed


def worker_environment(trim_memory: bool = False) -> dict[str, str | None]:
    """Dask's ``distributed.nanny.pre-spawn-environ`` for a local cluster's workers:
    :data:`WORKER_ENV`, with Dask's own MALLOC_TRIM_THRESHOLD_ kept when
    ``trim_memory`` (workers hand freed memory back to the system sooner, and spend
    1.3-1.8x the CPU time on a scan)."""
    env = dict(WORKER_ENV)
    if trim_memory:
        env["MALLOC_TRIM_THRESHOLD_"] = "65536"  # Dask's default
    return env


@contextmanager
def local_cluster(workers: int, *, processes: bool = True, trim_memory: bool = False):
    """A ``distributed.LocalCluster`` of ``workers`` single-threaded workers started with
    :func:`worker_environment` (a worker its nanny restarts gets it again), closed on
    exit. The variables the environment removes are also kept out of this process's
    environment while the cluster runs: a nanny copies what it sets into it, and the
    workers of a cluster started later would inherit it."""
    import dask

    distributed = require_dask()
    if workers < 1:
        raise InputError(f"--workers must be >= 1, found {workers}")
    env = worker_environment(trim_memory)
    removed = {k: os.environ.pop(k) for k, v in env.items() if v is None and k in os.environ}
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
            cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=processes,
                dashboard_address=None,
                silence_logs=50,  # logging.CRITICAL: a restarted worker, a worker closing
            )
        with cluster:
            yield cluster
    finally:
        os.environ.update(removed)


@contextmanager
def dask_client(
    scheduler: str = "local", workers: int = 2, *, processes: bool = True,
    trim_memory: bool = False,
):  # fmt: skip
    """A ``distributed.Client``: ``local`` starts a LocalCluster of ``workers`` worker
    processes (one thread each, :func:`local_cluster`; ``processes=False``: threads of
    this process), anything else is the address of a running ``dask scheduler``
    (``tcp://HOST:8786``), whose workers have the environment they were started with
    (docs/batch.md)."""
    distributed = require_dask()
    if scheduler == "local":
        with (
            local_cluster(workers, processes=processes, trim_memory=trim_memory) as cluster,
            distributed.Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = distributed.Client(scheduler, timeout=f"{CONNECT_TIMEOUT}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {scheduler}: cannot connect ({one_line(exc)})") from None
    try:
        yield client
    finally:
        client.close()


@dataclass
class BatchSummary:
    """What a batch did: per scan folder one of added / skipped / failed (with its
    one-line error), the per-stage seconds summed over the added scans (on the workers),
    the client's seconds adding rows (add_seconds: the one writer), wall time; per
    worker (``host:pid``) the added scans' tasks, their wall and CPU seconds
    (``task_seconds`` / ``cpu_seconds``; CPU below wall: the worker waited for a core),
    the CPU seconds in the kernel and the page faults."""

    db: str
    scans: int = 0
    added: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[dict[str, str]] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGE_NAMES, 0.0))
    seconds: float = 0.0
    add_seconds: float = 0.0
    workers: int = 0
    scheduler: str = "local"
    stages: str = "describe"
    in_database: int = 0
    per_worker: dict[str, dict[str, float]] = field(default_factory=dict)

    def count_task(self, result: TaskResult) -> None:
        """Add an added scan's stage, wall and CPU seconds."""
        for k, v in result.seconds.items():
            self.stage_seconds[k] = self.stage_seconds.get(k, 0.0) + v
        w = self.per_worker.setdefault(
            result.worker or str(result.pid),
            {"tasks": 0, "task_seconds": 0.0, "cpu_seconds": 0.0, "system_seconds": 0.0,
             "page_faults": 0},
        )  # fmt: skip
        w["tasks"] += 1
        w["task_seconds"] += result.wall_seconds
        w["cpu_seconds"] += result.cpu_seconds
        w["system_seconds"] += result.system_seconds
        w["page_faults"] += result.page_faults

    def to_json(self) -> dict[str, Any]:
        """The ``semloc batch --json`` document (keys in docs/batch.md)."""
        n = len(self.added)
        return {
            "db": self.db,
            "scheduler": self.scheduler,
            "workers": self.workers,
            "stages": self.stages,
            "scans": self.scans,
            "added": n,
            "skipped": len(self.skipped),
            "failed": len(self.failed),
            "failures": list(self.failed),
            "added_scans": list(self.added),
            "skipped_scans": list(self.skipped),
            "in_database": self.in_database,
            "seconds": round(self.seconds, 3),
            "add_seconds": round(self.add_seconds, 3),
            "scans_per_minute": round(60 * n / self.seconds, 2) if n and self.seconds else None,
            "stage_seconds": {k: round(v, 3) for k, v in self.stage_seconds.items()},
            "task_seconds": round(sum(w["task_seconds"] for w in self.per_worker.values()), 3),
            "task_cpu_seconds": round(sum(w["cpu_seconds"] for w in self.per_worker.values()), 3),
            "per_worker": {
                name: {k: round(v, 3) if isinstance(v, float) else v for k, v in w.items()}
                for name, w in sorted(self.per_worker.items())
            },
        }


def run_batch(
    scans: Sequence[str | os.PathLike[str]],
    db: str | os.PathLike[str],
    config: BatchConfig | None = None,
    *,
    client=None,
    scheduler: str = "local",
    workers: int = 2,
    replace: bool = False,
    retries: int = DEFAULT_RETRIES,
    on_event: Callable[[str, str], None] | None = None,
) -> BatchSummary:
    """Run ``config``'s stages on every scan folder on Dask and add the rows to ``db``.

    client: a ``distributed.Client`` to use (else one from :func:`dask_client` with
    ``scheduler`` and ``workers``). A scan whose name is already in the database is
    skipped when its stored content hash equals the folder's now; with another hash (or
    none stored) it is a failure unless ``replace``, which recomputes and replaces it.
    on_event(kind, scan): ``"skipped"``, ``"added"`` or ``"failed"`` for each scan
    folder as it is decided (progress). Raises only for the database itself (a bad
    file) or the scheduler; every per-scan problem is in the summary's ``failed``.
    """
    from ..database import PlaceDatabase
    from ..database.rows import add_rows, content_hash
    from ..io.scan import read_scan_info

    config = config or BatchConfig()
    require_dask()
    start = time.perf_counter()
    summary = BatchSummary(db=str(db), scans=len(scans), scheduler=scheduler,
                           stages=config.stages)  # fmt: skip
    emit = on_event or (lambda kind, scan: None)

    def fail(scan: Path, error: str) -> None:
        summary.failed.append({"scan": str(scan), "error": error})
        emit("failed", str(scan))

    todo: list[tuple[Path, str]] = []
    seen: dict[str, Path] = {}
    with PlaceDatabase.open(db, create=True) as database:
        names = []
        for s in map(Path, scans):
            try:
                name = read_scan_info(s).name
            except SemlocError as exc:
                fail(s, one_line(exc))
                continue
            if name in seen:
                fail(s, f"scan name {name!r} also used by {seen[name]}")
                continue
            seen[name] = s
            names.append((s, name))
        stored = database.content_hashes([n for _, n in names])
        present = {n for _, n in names if n in database}
        for s, name in names:
            if name not in present:
                todo.append((s, name))
                continue
            try:
                now = content_hash(s, config.stages)
            except SemlocError as exc:
                fail(s, one_line(exc))
                continue
            if stored.get(name) == now:
                summary.skipped.append(str(s))
                emit("skipped", str(s))
            elif replace:
                todo.append((s, name))
            else:
                why = "with other content" if name in stored else "without a content hash"
                fail(s, f"scan {name!r} already in the database {why} (use --replace)")
        if todo:
            with _client(client, scheduler, workers) as c:
                summary.workers = len(c.scheduler_info().get("workers", {}))
                _collect(c, todo, config, database, summary, replace, retries, emit, add_rows)
        summary.in_database = len(database)
    summary.seconds = time.perf_counter() - start
    return summary


def scan_cost(scan: Path, config: BatchConfig) -> int:
    """A scan's work, estimated from its size on disk, to submit the costliest scans
    first: the cloud's bytes, and with ``config.fuse`` its frames' (the rgb/ folder's
    file count times its first file's size: a few system calls, not one per frame).
    Dask starts tasks in the order they were submitted, so the last task to finish is a
    small one and the workers end close together instead of one idling while the other
    runs a large scan. 0 for what cannot be read."""
    try:
        cost = (scan / "cloud.ply").stat().st_size
    except OSError:
        return 0
    for sub in ("rgb", "semantics") if config.fuse else ():
        try:
            with os.scandir(scan / sub) as it:
                entries = [e for e in it if e.is_file()]
            if entries:
                return cost + len(entries) * entries[0].stat().st_size
        except OSError:
            continue
    return cost


@contextmanager
def _client(client, scheduler: str, workers: int):
    if client is not None:
        yield client
        return
    with dask_client(scheduler, workers) as c:
        yield c


def _collect(client, todo, config, database, summary, replace, retries, emit, add_rows) -> None:
    """Submit every scan, the costliest first, add each as it completes (one transaction
    each)."""
    distributed = require_dask()
    futures = {}
    for s, name in sorted(todo, key=lambda t: -scan_cost(t[0], config)):
        f = client.submit(scan_task, str(s), config, retries=retries, pure=False,
                          key=f"semloc-scan-{name}-{os.urandom(4).hex()}")  # fmt: skip
        futures[f] = s
    for f in distributed.as_completed(list(futures)):
        s = futures.pop(f)
        try:
            result: TaskResult | TaskFailure = f.result()
        except Exception as exc:  # raised on every attempt, or the workers kept dying
            result = TaskFailure(one_line(exc))
        finally:
            f.release()
        if isinstance(result, TaskFailure):
            summary.failed.append({"scan": str(s), "error": result.error})
            emit("failed", str(s))
            continue
        t = time.perf_counter()
        try:
            add_rows(database, [result.row], replace=replace)
        except SemlocError as exc:
            summary.failed.append({"scan": str(s), "error": one_line(exc)})
            emit("failed", str(s))
            continue
        finally:
            summary.add_seconds += time.perf_counter() - t
        summary.added.append(str(s))
        summary.count_task(result)
        emit("added", str(s))
