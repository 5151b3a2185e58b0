"""``semloc bench ...``: benchmarks. Commands attach to :data:`bench_app`."""

from __future__ import annotations

from typing import Annotated, Any

import typer

from ..errors import InputError
from .common import err_console, print_json

JsonDoc = Annotated[
    bool, typer.Option("--json", help="Print one JSON document on stdout (off by default).")
]

bench_app = typer.Typer(
    name="bench",
    help="Benchmarks on synthetic data: timings and sizes, as a table or --json.",
    no_args_is_help=True,
)


def register(app: typer.Typer) -> None:
    """Add ``semloc bench`` to ``app``."""
    app.add_typer(bench_app, name="bench")


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(s.replace("_", "")) for s in text.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--sizes must be comma-separated integers, found {text!r}") from None
    if not sizes or any(s < 1 for s in sizes):
        raise InputError(f"--sizes must be positive integers, found {text!r}")
    return sizes


@bench_app.command("query")
def query(
    sizes: Annotated[
        str, typer.Option("--sizes", help="Database sizes (places), comma-separated.")
    ] = "10000,100000",
    queries: Annotated[
        int, typer.Option("--queries", min=1, help="Queries per size (revisits of rooms).")
    ] = 200,
    reference_queries: Annotated[
        int,
        typer.Option(
            "--reference-queries",
            min=0,
            help="Queries also run through the row-by-row reference (slow: it reads every "
            "row per query).",
        ),
    ] = 1,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the synthetic places.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Database build time, bytes per place, index load and query latency p50/p99.

    Builds databases of synthetic places in a temporary folder and times queries
    (default and paper preset) against a straightforward row-by-row reference.
    """
    from ..bench.query import run_query_bench

    doc = run_query_bench(
        _sizes(sizes),
        queries,
        seed,
        reference_queries=reference_queries,
        report=lambda line: err_console.print(f"[dim]{line}[/dim]"),
    )
    if json_out:
        print_json(doc)
    else:
        print_query_table(doc)


def print_query_table(doc: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    cols = [
        ("places", "places", "{}"),
        ("build (s)", "build_s", "{:.2f}"),
        ("bytes per place on disk", "bytes_per_place", "{:.0f}"),
        ("index load (s)", "index_load_s", "{:.3f}"),
        ("query p50 (ms), default", "p50_ms", "{:.2f}"),
        ("query p99 (ms), default", "p99_ms", "{:.2f}"),
        ("query p50 (ms), default ranking only", "p50_ms_ranking", "{:.2f}"),
        ("query p99 (ms), default ranking only", "p99_ms_ranking", "{:.2f}"),
        ("query p50 (ms), paper", "p50_ms_paper", "{:.2f}"),
        ("query p99 (ms), paper", "p99_ms_paper", "{:.2f}"),
        ("query p50 (ms), graph", "p50_ms_graph", "{:.2f}"),
        ("query p99 (ms), graph", "p99_ms_graph", "{:.2f}"),
        ("top-1 accuracy, default", "top1_accuracy", "{:.3f}"),
        ("top-1 accuracy, paper", "top1_accuracy_paper", "{:.3f}"),
        ("top-1 accuracy, graph", "top1_accuracy_graph", "{:.3f}"),
        ("reference p50 (ms)", "reference_p50_ms", "{:.1f}"),
        ("speedup vs reference", "speedup_vs_reference", "{:.0f}x"),
    ]
    table = Table(title="bench query (synthetic places)")
    table.add_column("")
    for row in doc["results"]:
        table.add_column(f"{row['places']} places", justify="right")
    for head, key, fmt in cols[1:]:
        table.add_row(head, *(fmt.format(r[key]) if key in r else "-" for r in doc["results"]))
    Console(highlight=False).print(table)


@bench_app.command("describe")
def describe(
    points: Annotated[
        int, typer.Option("--points", min=1000, help="Points in the labelled cloud.")
    ] = 1_000_000,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed runs (best kept).")] = 3,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated room.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Describe a densely simulated room (objects, BoSW, BoSWP, BoSWD) against a
    straightforward reference (exact KD-tree linking, per-object loops)."""
    from ..bench.describe import run

    result = run(points, repeats=repeats, seed=seed)
    if json_out:
        print_json(result)
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"describe: {result['points']:,} labelled points")
    for h in ("", "seconds", "objects", "pairs"):
        t.add_column(h, justify="left" if not h else "right")
    t.add_row("semloc", f"{result['seconds']:.3f}", str(result["objects"]), str(result["pairs"]))
    t.add_row(
        "reference",
        f"{result['reference_seconds']:.3f}",
        str(result["reference_objects"]),
        str(result["reference_pairs"]),
    )
    Console().print(t)
    err_console.print(f"speedup_vs_reference: {result['speedup_vs_reference']}x")


@bench_app.command("fusion")
def fusion(
    points: Annotated[
        int, typer.Option("--points", min=1000, help="Points in the synthetic room cloud.")
    ] = 1_000_000,
    frames: Annotated[
        int, typer.Option("--frames", min=1, help="640x480 37-class frames fused.")
    ] = 10,
    reference_frames: Annotated[
        int,
        typer.Option("--reference-frames", min=0, help="Frames also run through the reference."),
    ] = 3,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the synthetic scene.")] = 0,
    engine: Annotated[
        str,
        typer.Option(
            "--engine", help="auto (numba when installed: semloc[fast]), numpy or numba."
        ),
    ] = "auto",
    json_out: JsonDoc = False,
) -> None:
    """Fuse frames into a synthetic room cloud: frames/s, peak memory, and the speedup over
    a straightforward numpy reference (float64 full-array multiply, 1-pixel z-buffer); with
    the numba engine, also the numpy engine's time in the same run."""
    from ..bench.fusion import run
    from ..fusion import ENGINES

    if engine not in ENGINES:
        raise typer.BadParameter(f"must be one of {', '.join(ENGINES)}", param_hint="--engine")
    doc = run(points, frames, reference_frames=reference_frames, seed=seed, engine=engine)
    _print_doc(doc, json_out)


@bench_app.command("icp")
def icp(
    repeats: Annotated[
        int, typer.Option("--repeats", min=1, help="Refinements, each from another start.")
    ] = 5,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated room.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Refine the pose of a simulated revisit by ICP from a start a few degrees and
    decimetres off: ms per refinement (both clouds prepared, then ICP), the pose error,
    and the speedup over a straightforward ICP (every point, a tree per label)."""
    from ..bench.icp import run

    doc = run(repeats, seed)
    _print_doc(doc, json_out)


@bench_app.command("register")
def register_cmd(
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Registrations timed.")] = 3,
    reference_yaws: Annotated[
        int,
        typer.Option(
            "--reference-yaws",
            min=1,
            help="Yaws also scored by the direct reference (its time is extrapolated).",
        ),
    ] = 2,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated room.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Register two scans of a simulated room globally (no initial pose): ms per
    registration, the best hypothesis' pose error, and the speedup of the FFT
    correlation over direct correlation of the same maps (same scores, checked)."""
    from ..bench.register import run

    doc = run(repeats, seed, reference_yaws)
    _print_doc(doc, json_out)


@bench_app.command("render")
def render(
    frames: Annotated[
        int, typer.Option("--frames", min=1, help="640x480 frames rendered (over the rooms).")
    ] = 60,
    rooms: Annotated[
        int, typer.Option("--rooms", min=1, help="Simulated rooms the frames are spread over.")
    ] = 3,
    reference_pixels: Annotated[
        int,
        typer.Option(
            "--reference-pixels",
            min=0,
            help="Pixels per frame also run through the per-pixel reference (extrapolated).",
        ),
    ] = 400,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated rooms.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Render simulated rooms at 640x480: frames/s of the renderer (and with lighting,
    depth sensor and PNG encoding) against a per-pixel ray-box reference without culling."""
    from ..bench.render import run

    doc = run(frames, rooms=rooms, reference_pixels=reference_pixels, seed=seed)
    _print_doc(doc, json_out)


def _print_doc(doc: dict, json_out: bool) -> None:
    """A benchmark's document: JSON on stdout, or one ``key: value`` line per entry."""
    if json_out:
        print_json(doc)
        return
    for key, value in doc.items():
        print(f"{key}: {value}")
