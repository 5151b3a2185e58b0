"""``semloc batch``: the per-scan stages (segment, fuse, describe) as Dask tasks.

:mod:`~semloc.batch.core` is the task (a scan folder in, its database row out, nothing
written); :mod:`~semloc.batch.client` the client loop that submits the tasks, adds each
finished scan to the database in its own transaction, skips what is already there and
collects failures. Dask (``pip install 'semloc[dask]'``) is imported only when a batch
runs.
"""

from .client import BatchSummary, dask_client, one_line, require_dask, run_batch
from .core import BatchConfig, TaskFailure, TaskResult, model_digest, run_scan, scan_task

__all__ = [
    "BatchConfig",
    "BatchSummary",
    "TaskFailure",
    "TaskResult",
    "dask_client",
    "model_digest",
    "one_line",
    "require_dask",
    "run_batch",
    "run_scan",
    "scan_task",
]
