"""``semloc batch SCAN... --db DB``: the per-scan stages on Dask, one database writer."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import err_console, print_json, progress


def register(app: typer.Typer) -> None:
    app.command("batch")(batch)


def batch(
    scans: Annotated[list[Path], typer.Argument(help="Scan folders to add.")],
    db: Annotated[
        Path,
        typer.Option("--db", help="The database file (SQLite); created when absent."),
    ],
    segment: Annotated[
        str | None,
        typer.Option(
            "--segment",
            help="Segment every frame with this model (sim | sim:PARAMS.json | onnx:PATH | "
            "tflite:PATH, as `semloc segment --model`) and fuse the probabilities as they "
            "come; needs --fuse. Default: no segmentation.",
        ),
    ] = None,
    fuse: Annotated[
        bool,
        typer.Option(
            "--fuse",
            help="Fuse the per-frame probabilities (--segment's, else semantics/*.npz) into "
            "the cloud and describe the fused cloud. Off by default: describe the labelled "
            "cloud (or read place.json) as `db add` does.",
        ),
    ] = False,
    scheduler: Annotated[
        str,
        typer.Option(
            "--scheduler",
            help="'local' (a LocalCluster of --workers processes on this machine) or the "
            "address of a running `dask scheduler`, e.g. tcp://10.0.0.5:8786.",
        ),
    ] = "local",
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            min=1,
            help="Worker processes of the local cluster (one thread each); ignored with an "
            "address.",
        ),
    ] = 2,
    replace: Annotated[
        bool,
        typer.Option(
            "--replace",
            help="Recompute and replace scans already in the database with other content "
            "(off by default: such a scan is a failure and its row is kept). Scans with "
            "the same content are skipped either way.",
        ),
    ] = False,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the sim segmenter.")] = 0,
    no_clouds: Annotated[
        bool,
        typer.Option(
            "--no-clouds",
            help="Store the descriptors only, not each scan's labelled cloud (as `db add "
            "--no-clouds`). Off by default.",
        ),
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the summary as one JSON document.")
    ] = False,
) -> None:
    """Run each scan's stages as a Dask task and add the scans to DB as they finish.

    The client is the only writer: each finished scan is added in its own transaction;
    workers never open the database. Scans already in DB with the same content hash are
    skipped, so a killed run continues where it stopped when run again. A scan that
    fails is listed with its one-line error and the others go on; the exit status is 1
    when any failed. Needs pip install 'semloc[dask]'. See docs/batch.md.
    """
    from ..batch import BatchConfig, model_digest, require_dask, run_batch

    require_dask()
    digest = model_digest(segment) if segment is not None else ""
    config = BatchConfig(
        segment=segment, fuse=fuse, clouds=not no_clouds, seed=seed, model_digest=digest
    )
    with progress(len(scans), "batch", disable=json_out) as (bar, task):
        summary = run_batch(
            scans,
            db,
            config,
            scheduler=scheduler,
            workers=workers,
            replace=replace,
            on_event=lambda kind, scan: bar.advance(task),
        )
    doc = summary.to_json()
    if json_out:
        print_json(doc)
    else:
        rate = f", {doc['scans_per_minute']} scans/min" if doc["scans_per_minute"] else ""
        n = doc["workers"]
        on = f" on {n} worker{'s' * (n != 1)}" if n else ""
        print(
            f"{db}: added {doc['added']}, skipped {doc['skipped']} (already there), "
            f"failed {doc['failed']} of {doc['scans']} scans{on} in {doc['seconds']:.1f} s"
            f"{rate}; {doc['in_database']} in the database"
        )
    for f in doc["failures"]:
        # a known error names its file already: the scan is not said twice
        named = f["error"].startswith((f"{f['scan']}:", f"{f['scan']}/"))
        said = f["error"] if named else f"{f['scan']}: {f['error']}"
        err_console.print(f"failed: {said}", markup=False, soft_wrap=True)
    if doc["failed"]:
        raise typer.Exit(1)
