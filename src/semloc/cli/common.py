"""Helpers shared by the CLI commands: JSON on stdout, messages and progress on stderr."""

from __future__ import annotations

import json
import sys
from typing import Annotated, Any

import typer
from rich.console import Console

err_console = Console(stderr=True, highlight=False)

#: ``--threads`` of the commands that decide a match on the clouds
ThreadsOpt = Annotated[
    int | None,
    typer.Option(
        "--threads",
        min=1,
        help="Threads that align the candidates' clouds at once (default: the cores, at "
        "most 4); any number gives the same answer.",
    ),
]


def print_json(doc: Any) -> None:
    """Print exactly one JSON document on stdout: standard JSON, so a number that is not
    finite (an unmeasured value) prints as null, never as NaN or Infinity."""
    from ..io.atomic import finite_json

    text = json.dumps(finite_json(doc), indent=1, default=_default, allow_nan=False)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def progress(total: int | None, description: str, *, disable: bool = False):
    """A rich progress bar on stderr; use as ``with progress(n, "...") as (bar, task):``."""
    from contextlib import contextmanager

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    @contextmanager
    def _cm():
        bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
            disable=disable or not err_console.is_terminal,
        )
        with bar:
            task = bar.add_task(description, total=total)
            yield bar, task

    return _cm()
