"""``semloc db add|query|info``: the place database (one SQLite file)."""

from __future__ import annotations

import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from .common import ThreadsOpt, err_console, print_json, progress

db_app = typer.Typer(
    name="db",
    help="The place database: add scans, query a scan against it, show what it holds.",
    no_args_is_help=True,
    rich_markup_mode=None,  # help texts are plain: brackets such as semloc[dask] stay
)


class Preset(StrEnum):
    default = "default"
    paper = "paper"
    graph = "graph"
    partial = "partial"


def register(app: typer.Typer) -> None:
    """Add ``semloc db`` to ``app``."""
    app.add_typer(db_app, name="db")


DbArg = Annotated[
    Path, typer.Argument(help="The database file (SQLite, format semloc-db/2; /1 is read only).")
]
JsonOpt = Annotated[
    bool, typer.Option("--json", help="Print one JSON document on stdout (off by default).")
]


@db_app.command("add")
def add(
    db: Annotated[
        Path, typer.Argument(help="The database file (SQLite); created on the first add.")
    ],
    scans: Annotated[list[Path], typer.Argument(help="Scan folder(s) to add.")],
    replace: Annotated[
        bool,
        typer.Option(
            "--replace",
            help="Replace scans already in the database (off by default: such a scan is "
            "an error and nothing is added).",
        ),
    ] = False,
    no_clouds: Annotated[
        bool,
        typer.Option(
            "--no-clouds",
            help="Store the descriptors only (under 1 KB per scan), not each scan's "
            "labelled cloud (about 20 KB at 4 cm); queries then decide by the object "
            "check alone. Off by default.",
        ),
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Describe scans (or read their place.json) and add them in one transaction, with
    each scan's labelled cloud reduced to 4 cm voxels (what the dense decision aligns):
    a query never reads the scan folders again."""
    from ..database import PlaceDatabase
    from ..database.rows import add_rows, scan_row
    from ..errors import DatabaseError, InputError
    from ..io.scan import read_scan_info

    # a bad database file fails before any scan is described (an empty file is a new
    # database: what a writer killed while creating one leaves)
    if db.exists() and not (db.is_file() and db.stat().st_size == 0):
        with PlaceDatabase.open(db) as database:
            if not replace:
                for s in scans:
                    name = read_scan_info(s).name
                    if name in database:
                        raise DatabaseError(
                            f"scan {name!r} already in the database (use --replace)", db
                        )
    seen: dict[str, Path] = {}
    for s in scans:  # before anything is described or created
        name = read_scan_info(s).name
        if name in seen:
            raise InputError(f"scan name {name!r} also used by {seen[name]}", s)
        seen[name] = s
    rows = []
    with progress(len(scans), "describe") as (bar, task):
        for s in scans:
            rows.append(scan_row(s, clouds=not no_clouds))
            bar.advance(task)
    n_clouds = sum(r.cloud is not None for r in rows)
    with PlaceDatabase.open(db, create=True) as database:
        added = add_rows(database, rows, replace=replace)
        total = len(database)
    doc = {"db": str(db), "added": added, "clouds": n_clouds, "scans": total}
    if json_out:
        print_json(doc)
    else:
        with_clouds = f" ({n_clouds} with clouds)" if not no_clouds else ""
        print(f"{db}: added {added} scan{'s' * (added != 1)}{with_clouds}, {total} in total")


@db_app.command("query")
def query(
    db: DbArg,
    scan: Annotated[Path, typer.Argument(help="The scan folder to recognise.")],
    top_k: Annotated[
        int, typer.Option("--top-k", min=1, help="Candidates to list, best first.")
    ] = 5,
    preset: Annotated[
        Preset,
        typer.Option(
            "--preset",
            help="Matching rule: 'default' (idf, sqrt tf, calibrated logistic ranking over "
            "BoSW/BoSWP/BoSWD, geometric verification of the 3 best places) or 'paper' "
            "(the paper's Eq. 3-6 and ratio test) or 'graph' (the default ranking's 10 best "
            "places re-ranked by object-graph matching, ratio test on the graph similarity) "
            "or 'partial' (the default, with the runner-up judged on co-visible overlap: for "
            "partial views).",
        ),
    ] = Preset.default,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="Match config JSON: any part of the config tree (docs/matching.md), over "
            '--preset\'s tree (or the one its "preset" key names); unknown keys are an '
            "error.",
        ),
    ] = None,
    exclude_self: Annotated[
        bool,
        typer.Option(
            "--exclude-self",
            help="Leave the query's own scan out of the database, as evaluate does "
            "(off by default).",
        ),
    ] = False,
    threads: ThreadsOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Which known place is this scan? Rank the database's scans, accept a place or say new.

    With the default rule, when the database holds the scans' labelled clouds (`db add`
    stores them) and the query has one, the clouds decide: each of the best places is
    aligned to the query (global registration, then ICP) and the one that overlaps it
    most, if it overlaps enough, is the match, with the ICP pose. Without them the
    object check decides. The database alone answers: the folders it was built from are
    never read.

    Prints a table of the best candidates and the verdict, or with --json the document
    {"format", "query", "match", "accepted", "ratio", "candidates": [...], "pose", ...,
    "config": the whole config tree that decided}.
    """
    from ..database import PlaceDatabase
    from ..matching import Matcher
    from ..matching.config import MatchConfig, get_preset
    from ..pipeline import CloudCache, load_or_describe

    cfg = get_preset(preset.value)
    if config is not None:
        from ..configs import load_json

        doc = load_json(config)
        if isinstance(doc, dict) and "preset" not in doc:
            cfg = cfg.updated(doc, str(config))
        else:
            cfg = MatchConfig.from_json(doc, str(config))
    with PlaceDatabase.open(db) as database:
        place = load_or_describe(scan)
        query_cloud = None
        if cfg.align.method != "none" and database.has_clouds():
            query_cloud = CloudCache().get(scan)
        doc = database.query(
            place,
            Matcher(cfg, threads=threads),
            top_k=top_k,
            exclude_self=exclude_self,
            query_cloud=query_cloud,
        )
    if json_out:
        print_json(doc)
    else:
        print_query(doc)


def print_query(doc: dict[str, Any]) -> None:
    """The candidates as a rich table on stdout, then the verdict line."""
    from rich.console import Console
    from rich.table import Table

    title = f"{doc['query']} against {doc['scans']} scans ({doc['preset'] or 'config'})"
    table = Table(title=title)
    numeric = ("z_sw", "z_swp", "L_sw", "L_swp", "L", "score")
    table.add_column("#", justify="right")
    table.add_column("scan", overflow="fold")
    table.add_column("place", overflow="fold")
    for col in numeric:
        table.add_column(col, justify="right")
    for k, c in enumerate(doc["candidates"], start=1):
        table.add_row(str(k), c["scan"], c["place"], *(f"{c[key]:.3f}" for key in numeric))
    import numpy as np

    console = Console(highlight=False)
    console.print(table)
    if not doc["candidates"]:
        console.print("new place: the database is empty")
        return
    best = doc["candidates"][0]
    v = doc.get("verification")
    checked = f", verified {v['inliers']} objects ({v['fraction']:.0%})" if v else ""
    numbers = f"score {best['score']:.3f}, margin {doc['margin']:.3f}{checked}"
    r = doc.get("refinement")
    if r:
        obj = r.get("object_overlap")
        share = f"{obj:.0%} of object points" if obj is not None else f"{r['overlap']:.0%}"
        rmse = r.get("rmse")
        cm = f"{100 * rmse:.1f} cm" if rmse is not None and np.isfinite(rmse) else "n/a (no pairs)"
        numbers += f"; ICP overlap {share}, rmse {cm}"
    if doc["accepted"]:
        console.print(f"match: {doc['match']} (scan {doc['match_scan']}); {numbers}")
        if doc.get("pose") is not None:
            T = np.asarray(doc["pose"])
            yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
            console.print(
                f"pose (query -> match): t = [{T[0, 3]:.3f}, {T[1, 3]:.3f}, {T[2, 3]:.3f}] m, "
                f"yaw {yaw:.1f} deg"
            )
    else:
        console.print(f"new place: best candidate {best['place']} not accepted; {numbers}")


@db_app.command("info")
def info(db: DbArg, json_out: JsonOpt = False) -> None:
    """What a database holds: format, scans, places, conditions, bytes (descriptors and
    clouds), scan names."""
    from ..database import PlaceDatabase

    with PlaceDatabase.open(db) as database:
        doc = database.info()
    if json_out:
        print_json(doc)
        return
    from rich.console import Console

    console = Console(highlight=False)
    per = doc["bytes_per_scan"]
    ro = " (read-only)" if doc["read_only"] else ""
    clouds = ""
    if doc["clouds"]:
        clouds = f"; {doc['clouds']} clouds, {doc['cloud_bytes_per_scan']:.0f} bytes each"
    console.print(
        f"{doc['db']}: {doc['format']}{ro}, created {doc['created']}\n"
        f"scans: {doc['scans']} of {doc['places']} places\n"
        f"bytes: {doc['bytes']}" + (f" ({per:.0f} per scan)" if per else "") + clouds
    )
    if doc["conditions"]:
        conds = ", ".join(f"{c or '(none)'}: {n}" for c, n in doc["conditions"].items())
        console.print(f"conditions: {conds}")
    scans = doc["names"]
    shown = ", ".join(scans[:20]) + (f", ... ({len(scans) - 20} more)" if len(scans) > 20 else "")
    if scans:
        console.print(f"scans: {shown}")
    if len(scans) > 20:
        err_console.print("(--json lists every scan)")


@db_app.command("check")
def check(db: DbArg, json_out: JsonOpt = False) -> None:
    """Check a database: SQLite's integrity check, every damaged row (by scan), every
    damaged cloud, and statistics that disagree with the rows. Exit 1 when any problem
    is found (one line each on stderr)."""
    from ..database import PlaceDatabase

    with PlaceDatabase.open(db) as database:
        problems = database.check()
        n = len(database)
    if json_out:
        print_json({"db": str(db), "scans": n, "problems": problems, "ok": not problems})
    elif not problems:
        print(f"{db}: ok ({n} scans)")
    for p in problems if not json_out else ():
        print(f"{db}: {p}", file=sys.stderr)  # one line each, never wrapped
    if problems:
        raise typer.Exit(1)
