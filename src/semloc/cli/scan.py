"""``semloc check SCAN`` and ``semloc describe SCAN``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import err_console, print_json, progress


def register(app: typer.Typer) -> None:
    app.command("check")(check)
    app.command("describe")(describe)


def check(
    scans: Annotated[list[Path], typer.Argument(help="Scan folder(s) to validate.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print the problems as JSON.")] = False,
) -> None:
    """Validate scan folders (format semloc-scan/1) and list every problem found.

    Exit status 0 when every folder is valid, 1 otherwise.
    """
    from ..io.scan import check_scan

    report = {str(s): [str(p) for p in check_scan(s)] for s in scans}
    bad = sum(bool(v) for v in report.values())
    if json_out:
        print_json({"scans": report, "valid": bad == 0})
    else:
        for scan, problems in report.items():
            if problems:
                for p in problems:
                    print(p)
            else:
                err_console.print(f"{scan}: ok")
    if bad:
        raise typer.Exit(1)


def describe(
    scans: Annotated[list[Path], typer.Argument(help="Scan folder(s) with a labelled cloud.")],
    distance: Annotated[
        float | None,
        typer.Option(
            help="Cluster link distance in metres (default: 2.5 x median point "
            "spacing, clamped to 0.02-0.10)."
        ),
    ] = None,
    min_points: Annotated[
        int | None,
        typer.Option(
            help="Smallest object in points (default: points covering 0.01 m^2 "
            "at the cloud's spacing, at least 10)."
        ),
    ] = None,
    method: Annotated[
        str, typer.Option(help="Clustering: voxel (fast, default) or kdtree (exact pairs).")
    ] = "voxel",
    bosw_points: Annotated[
        str, typer.Option(help="BoSW counts points of 'objects' only, or 'all' labelled points.")
    ] = "objects",
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Cluster a labelled cloud into objects and write BoSW, BoSWP and the object graph
    to SCAN/place.json (reads fused.ply when present, else cloud.ply's 'label')."""
    from ..describe import DescribeConfig, describe_scan
    from ..errors import InputError
    from ..objects import ObjectConfig

    if method not in ("voxel", "kdtree"):
        raise InputError(f"--method must be voxel or kdtree, found {method!r}")
    if bosw_points not in ("objects", "all"):
        raise InputError(f"--bosw-points must be objects or all, found {bosw_points!r}")
    config = DescribeConfig(
        objects=ObjectConfig(distance=distance, min_points=min_points, method=method),
        bosw_points=bosw_points,
    )
    summary = []
    with progress(len(scans), "describe") as (bar, task):
        for s in scans:
            place = describe_scan(s, config)
            summary.append(
                {
                    "scan": place.scan,
                    "place_file": str(Path(s) / "place.json"),
                    "objects": len(place.objects),
                    "words": int((place.bosw > 0).sum()),
                    "pairs": int(place.boswp.sum()),
                    "params": place.params,
                }
            )
            bar.advance(task)
    if json_out:
        print_json(summary[0] if len(summary) == 1 else {"scans": summary})
    else:
        for s in summary:
            err_console.print(
                f"{s['scan']}: {s['objects']} objects, {s['words']} words, {s['pairs']} pairs "
                f"-> {s['place_file']}"
            )
