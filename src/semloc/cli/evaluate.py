"""``semloc evaluate DATASET``: leave-one-out accuracy table (the paper's Table I)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from .common import err_console, print_json, progress


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
    app.command("compare")(compare_cmd)
    app.command("calibrate")(calibrate_cmd)


def print_tables(summary: dict[str, Any]) -> None:
    """Table I, by case and by condition, as rich tables on stdout."""
    from rich.console import Console
    from rich.table import Table

    from ..evaluate.report import TABLE_HEAD, cell_rows, condition_rows, report_tables, table_rows

    console = Console()
    t = Table(title=f"Leave-one-out over {summary['queries']} scans")
    for h in TABLE_HEAD:
        t.add_column(h, justify="left" if h == "method" else "right")
    for r in table_rows(summary):
        t.add_row(*r)
    console.print(t)
    tables = [(condition_rows(summary, k), f"Accuracy {t[0].lower()}{t[1:]}")
              for k, t in report_tables(summary)]  # fmt: skip
    head, rows = cell_rows(summary)
    if rows:
        tables.append(((head, rows), f"Correct by {head[0]}"))
    for (head, rows), title in tables:
        t = Table(title=title)
        for h in head:
            t.add_column(h, justify="left" if h in ("method", head[0]) else "right")
        for r in rows:
            t.add_row(*r)
        console.print(t)


def leave_one_out(
    scans: list[Path],
    config: Path | None = None,
    workers: int = 1,
    baselines: str | None = None,
    scheduler: str | None = None,
) -> tuple[list, Any, dict[str, Any]]:
    """Describe (or read) every scan and run the leave-one-out evaluation, with progress
    bars; ``config`` (a match config JSON) replaces the default decision; the queries
    run in ``workers`` processes (on Dask when ``scheduler``: ``local`` or an address);
    ``baselines`` (``"appearance,geometry,oracle"``) adds
    their rows (:mod:`semloc.baselines`), their per-scan work and queries on the same
    Dask cluster as the semantic methods' queries when ``scheduler``. Returns (places,
    evaluation, summary)."""
    from contextlib import nullcontext

    from ..baselines.evaluate import check_inputs, parse_baselines

    names = parse_baselines(baselines)
    check_inputs(names, scans)
    if scheduler is None:
        cluster = nullcontext(None)
    else:
        from ..batch.client import dask_client

        cluster = dask_client(scheduler, workers)
    with cluster as client:
        return _leave_one_out(scans, config, workers, names, client)


def _leave_one_out(scans, config, workers: int, names: list[str], client):
    from ..evaluate.protocol import METHODS, evaluate_places, summarise
    from ..evaluate.run import cloud_source, load_places, scan_facets, truth_poses
    from ..matching.config import load_config

    methods = dict(METHODS)
    if config is not None:
        methods["default"] = load_config(str(config))
    with progress(len(scans), "describe") as (bar, task):
        places = load_places(scans, lambda i: bar.advance(task))
    with progress(len(scans), "queries") as (bar, task):
        ev = evaluate_places(
            places,
            methods,
            on_query=lambda i: bar.advance(task),
            clouds=cloud_source(scans),
            truth_poses=truth_poses(scans),
            facets=scan_facets(scans),
            workers=workers,
            client=client,
        )
    summary = summarise(ev)
    _add_baselines(summary, ev, names, scans, workers, client)
    return places, ev, summary


def _add_baselines(
    summary, ev, names: list[str], scans: list[Path], workers: int, client=None
) -> None:
    from ..baselines.evaluate import add_to_summary, run_baselines
    from ..evaluate.report import add_cells

    outcomes = dict(ev.outcomes)
    if names:
        with progress(None, "baselines") as (bar, task):
            results = run_baselines(
                names,
                scans,
                workers=workers,
                on_step=lambda what, done, n: bar.update(
                    task, completed=done, total=n, description=what
                ),
                client=client,
            )
        add_to_summary(summary, results)
        outcomes.update({k: r.outcomes for k, r in results.items()})
    add_cells(summary, outcomes)


def evaluate(
    dataset: Annotated[Path, typer.Argument(help="Folder whose scan folders are evaluated.")],
    out: Annotated[
        Path | None,
        typer.Option(
            help="Write evaluation.json, pr_curve.png and report.html here (default: "
            "nothing written)."
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            help="Match config JSON (from `semloc calibrate --out`) for 'default' "
            "(default: the built-in default tree)."
        ),
    ] = None,
    workers: Annotated[
        int, typer.Option(min=1, help="Queries run at once (processes; 1: in this one).")
    ] = 2,
    baselines: Annotated[
        str,
        typer.Option(
            help="Also run these baselines, comma-separated: appearance (ORB bag of words "
            "on the rgb keyframes; pip install 'semloc[appearance]'), geometry (Scan Context "
            "of the cloud), oracle (the default decision on the ground-truth labels). "
            "Default: none."
        ),
    ] = "",
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Run the queries, and the baselines' per-scan work, as Dask tasks (pip "
            "install 'semloc[dask]'): 'local' (a "
            "LocalCluster of --workers processes) or the address of a running `dask "
            "scheduler` whose workers see the scan folders at the same paths. Default: "
            "the queries run in this machine's own process pool (--workers).",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Leave-one-out: every scan is a query against all the others.

    Reports correct / incorrect / accuracy for bosw, boswp and joint (the paper's rule)
    and default (the decision `db query` makes), by condition and by case (revisit / new
    place), recall@1/@3, and the false acceptance of new places.
    """
    from ..evaluate.run import dataset_scans, write_outputs

    if config is not None:  # a bad config fails before any scan is read
        from ..matching.config import load_config

        load_config(str(config))
    if scheduler is not None:  # without Dask: one line before any scan is read
        from ..batch.client import require_dask

        require_dask()
    scans = dataset_scans(dataset)
    if out is not None:  # before the queries, not after them
        from ..io.atomic import check_writable

        check_writable(out, folder=True)
    places, ev, summary = leave_one_out(scans, config, workers, baselines, scheduler)
    if "default" in ev.outcomes:  # why each wrong query of the default decision failed
        from ..evaluate.misses import classify_misses, shortlist_of

        summary["misses"] = classify_misses(
            ev.outcomes["default"], shortlist_of(ev.configs["default"])
        )
    if out is not None:
        summary["files"] = write_outputs(ev, summary, out, places, scans)
    if json_out:
        print_json(summary)
    else:
        print_tables(summary)
        if "misses" in summary:
            counts = summary["misses"]["counts"]
            err_console.print("default misses: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
        if out is not None:
            err_console.print(f"report: {summary['files']['report']}")


def compare_cmd(
    dataset: Annotated[Path, typer.Argument(help="Folder whose scan folders are evaluated.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print the rows as JSON.")] = False,
) -> None:
    """Measure matching variants (weighting x tf x fusion) by leave-one-out on DATASET.

    For each variant: recall@1, accuracy at its configured thresholds, and the thresholds
    that would maximise accuracy on DATASET (calibrate on one dataset, test on another).
    """
    from rich.console import Console
    from rich.table import Table

    from ..evaluate.compare import compare
    from ..evaluate.run import dataset_scans, load_places

    scans = dataset_scans(dataset)
    with progress(len(scans), "describe") as (bar, task):
        places = load_places(scans, lambda i: bar.advance(task))
    rows = compare(places)
    if json_out:
        print_json({"queries": len(places), "variants": rows})
        return
    t = Table(title=f"Matching variants, leave-one-out over {len(places)} scans")
    for h in ("variant", "recall@1", "accuracy", "best accuracy", "best thresholds"):
        t.add_column(h, justify="left" if h in ("variant", "best thresholds") else "right")
    for r in rows:
        cal = dict(r["calibrated"])
        best = cal.pop("accuracy", None)
        t.add_row(
            r["variant"],
            f"{100 * r['recall@1']:.1f}%" if r["recall@1"] is not None else "-",
            f"{100 * r['accuracy_at_config']:.1f}%",
            "-" if best is None else f"{100 * best:.1f}%",
            ", ".join(f"{k}={v}" for k, v in cal.items()),
        )
    Console().print(t)


def calibrate_cmd(
    dataset: Annotated[Path, typer.Argument(help="Calibration dataset (scan folders).")],
    max_false_accept: Annotated[
        float, typer.Option(help="Largest share of new places the thresholds may accept.")
    ] = 0.01,
    verify_top: Annotated[
        int, typer.Option(help="Places verified geometrically per query (0: no verification).")
    ] = 3,
    verify_tol: Annotated[
        float, typer.Option(help="Inlier distance of the verification, metres.")
    ] = 0.1,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Write the calibrated match config to this JSON file (default: nothing written)."
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Fit the default decision on DATASET: logistic weights of the candidate features and
    the acceptance thresholds (most accurate with at most --max-false-accept of the new
    places accepted). This is how the defaults in semloc.matching.config were made."""
    from ..errors import InputError
    from ..evaluate.calibration import calibrate_places
    from ..evaluate.run import dataset_scans, load_places
    from ..io.atomic import check_writable, write_json
    from ..matching.config import DEFAULT

    if not 0.0 <= max_false_accept <= 1.0:
        raise InputError(f"--max-false-accept must lie in [0, 1], found {max_false_accept:g}")
    if not (verify_tol > 0 and math.isfinite(verify_tol)):
        raise InputError(f"--verify-tol must be a finite number > 0, found {verify_tol:g}")
    if verify_top < 0:
        raise InputError(f"--verify-top must be >= 0, found {verify_top}")
    scans = dataset_scans(dataset)
    if out is not None:
        check_writable(out)
    with progress(len(scans), "describe") as (bar, task):
        places = load_places(scans, lambda i: bar.advance(task))
    with progress(len(scans), "calibrate") as (bar, task):
        cfg, report = calibrate_places(
            places,
            DEFAULT.updated({"verify": {"top": verify_top, "ransac": {"tol": verify_tol}}}),
            max_false_accept=max_false_accept,
            on_query=lambda i: bar.advance(task),
        )
    report["config"] = cfg.to_json()
    if out is not None:
        write_json(out, cfg.to_json())
    if json_out:
        print_json(report)
    else:
        for k, v in report.items():
            if k != "config":
                print(f"{k}: {v}")
        print(f"config: {cfg.to_json()}")
