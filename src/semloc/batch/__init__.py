"""``semloc batch``: the per-scan stages (segment, fuse, describe) as Dask tasks.

:mod:`~semloc.batch.core` is the task (a scan folder in, its database row out, nothing
written); :mod:`~semloc.batch.client` the client loop that submits the tasks, adds each
finished scan to the database in its own transaction, skips what is already there and
collects failures. Dask (``pip install 'semloc[dask]'``) is imported only when a batch
runs.
"""

from .client import (
    WORKER_ENV,
    BatchSummary,
    dask_client,
    local_cluster,
    one_line,
    require_dask,
    run_batch,
    scan_cost,
    worker_environment,
)
from .core import BatchConfig, TaskFailure, TaskResult, model_digest, run_scan, scan_task

__all__ = [
    "WORKER_ENV",
    "BatchConfig",
    "BatchSummary",
    "TaskFailure",
    "TaskResult",
    "dask_client",
    "local_cluster",
    "model_digest",
    "one_line",
    "require_dask",
    "run_batch",
    "run_scan",
    "scan_cost",
    "scan_task",
    "worker_environment",
]
