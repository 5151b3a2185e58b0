"""``semloc bench ...``: benchmarks. Commands attach to :data:`bench_app`."""

from __future__ import annotations

from pathlib import Path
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
    rich_markup_mode=None,  # help texts are plain: brackets such as semloc[dask] stay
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
        str | None,
        typer.Option(
            "--sizes",
            help="Database sizes (scans), comma-separated (default 10000,100000; with "
            "--dense 1000,10000).",
        ),
    ] = None,
    queries: Annotated[
        int | None,
        typer.Option(
            "--queries", min=1, help="Queries per size (revisits; default 200, --dense 20)."
        ),
    ] = None,
    reference_queries: Annotated[
        int,
        typer.Option(
            "--reference-queries",
            min=0,
            help="Queries also run through the row-by-row reference (slow: it reads every "
            "row per query).",
        ),
    ] = 1,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the synthetic places.")] = 0,
    dense: Annotated[
        bool,
        typer.Option(
            "--dense",
            help="Time the decision the labelled clouds make instead: simulated rooms "
            "with stored clouds, filled up to each size with descriptor-only scans, "
            "against the earlier path (clouds prepared again per query) in the same run. "
            "Off by default.",
        ),
    ] = False,
    rooms: Annotated[
        int, typer.Option("--rooms", min=2, help="With --dense: simulated rooms (3 scans each).")
    ] = 30,
    appearance: Annotated[
        bool,
        typer.Option(
            "--appearance/--no-appearance",
            help="Also time the appearance baseline's query (ORB bag of words, a synthetic "
            "inverted index) at the same sizes and print bytes per place per method.",
        ),
    ] = True,
    json_out: JsonDoc = False,
) -> None:
    """Database build time, bytes per place, index load (from the index cache:
    index_open_s) and query latency p50/p99.

    Builds databases of synthetic places in a temporary folder and times queries
    (default and paper preset) against a straightforward row-by-row reference; with
    --dense, the decision on labelled clouds against the earlier path.
    """
    if dense:
        from ..bench.dense import run_dense_bench

        doc = run_dense_bench(
            _sizes("1000,10000" if sizes is None else sizes),
            queries or 20,
            rooms,
            seed,
            report=lambda line: err_console.print(f"[dim]{line}[/dim]"),
        )
        print_json(doc) if json_out else print_dense_table(doc)
        return
    from ..bench.query import run_query_bench

    doc = run_query_bench(
        _sizes("10000,100000" if sizes is None else sizes),
        queries or 200,
        seed,
        reference_queries=reference_queries,
        report=lambda line: err_console.print(f"[dim]{line}[/dim]"),
        appearance=appearance,
    )
    if json_out:
        print_json(doc)
    else:
        print_query_table(doc)
        if "appearance" in doc:
            print_appearance_table(doc)


def print_appearance_table(doc: dict[str, Any]) -> None:
    """The appearance baseline's query times and bytes per place per method."""
    from rich.console import Console
    from rich.table import Table

    a = doc["appearance"]
    t = Table(title=f"appearance baseline query ({a['query_keyframes']} query keyframes, "
                    f"{a['keyframes_per_place']} per place, {a['vocabulary']} words)")  # fmt: skip
    t.add_column("")
    for r in a["results"]:
        t.add_column(f"{r['places']} places", justify="right")
    rows = (
        ("query p50 (ms)", "p50_ms", "{:.2f}"),
        ("query p99 (ms)", "p99_ms", "{:.2f}"),
        ("index bytes", "index_bytes", "{:,}"),
        ("reference (ms)", "reference_p50_ms", "{:.0f}"),
        ("speedup vs reference", "speedup_vs_reference", "{:.0f}x"),
    )
    for head, key, fmt in rows:
        t.add_row(head, *(fmt.format(r[key]) if key in r else "-" for r in a["results"]))
    b = Table(title="bytes per place")
    b.add_column("method")
    b.add_column("bytes", justify="right")
    for k, v in doc["bytes_per_place"].items():
        vals = v if isinstance(v, list) else [v]
        b.add_row(k, " / ".join(f"{x:,.0f}" for x in vals if x is not None))
    Console(highlight=False).print(t)
    Console(highlight=False).print(b)


def print_dense_table(doc: dict[str, Any]) -> None:
    """The dense decision's latency per size, this path against the earlier one."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title="bench query --dense (simulated rooms with stored clouds)")
    heads = ("scans", "clouds", "p50 ms (CPU)", "p90 ms", "first pass p50 ms (CPU)",
             "reference p50 ms (CPU)", "speed-up", "same decisions", "accepted right")  # fmt: skip
    for h in heads:
        table.add_column(h, justify="right")
    for r in doc["results"]:
        table.add_row(
            str(r["scans"]), str(r["clouds"]), f"{r['p50_ms']:.0f} ({r['p50_cpu_ms']:.0f})",
            f"{r['p90_ms']:.0f}", f"{r['first_p50_ms']:.0f} ({r['first_p50_cpu_ms']:.0f})",
            f"{r['reference_p50_ms']:.0f} ({r['reference_p50_cpu_ms']:.0f})",
            f"{r['speedup_vs_reference']:.2f}x",
            f"{r['same_decisions']}/{r['queries']}", f"{r['accepted_right']}/{r['queries']}",
        )  # fmt: skip
    Console().print(table)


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
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the simulated room.")] = 0,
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
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the synthetic scene.")] = 0,
    engine: Annotated[
        str,
        typer.Option("--engine", help="auto (numba when installed: semloc[fast]), numpy or numba."),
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
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the simulated room.")] = 0,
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
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the simulated room.")] = 0,
    partial: Annotated[
        int,
        typer.Option(
            "--partial",
            min=0,
            help="Also register this many pairs of partial views (each 58% of a simulated "
            "room, sharing a 16% strip; rooms seeded from --seed): how many get a "
            "hypothesis within 5 degrees and 30 cm, without and with the footprint-judged "
            "one. 0: none.",
        ),
    ] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Register two scans of a simulated room globally (no initial pose): ms per
    registration, the best hypothesis' pose error, and the speedup of the FFT
    correlation over direct correlation of the same maps (same scores, checked)."""
    from ..bench.register import run

    doc = run(repeats, seed, reference_yaws, partial)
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
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the simulated rooms.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """Render simulated rooms at 640x480: frames/s of the renderer (and with lighting,
    depth sensor and PNG encoding) against a per-pixel ray-box reference without culling."""
    from ..bench.render import run

    doc = run(frames, rooms=rooms, reference_pixels=reference_pixels, seed=seed)
    _print_doc(doc, json_out)


@bench_app.command("crf")
def crf(
    points: Annotated[
        int, typer.Option("--points", min=1000, help="Points in the simulated room cloud.")
    ] = 1_000_000,
    reference_points: Annotated[
        int,
        typer.Option(
            "--reference-points",
            min=0,
            help="Points of a random subset also run through the dense reference (its "
            "memory grows with the square).",
        ),
    ] = 2000,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the room and the noise.")] = 0,
    json_out: JsonDoc = False,
) -> None:
    """The k-NN CRF (fuse --regularise crf) on a simulated room with synthetic fused
    probabilities (10% of the points wrong): seconds, label accuracy before and after, and
    the speedup over a dense reference (full distance matrix, pair loop, dense mean field)
    on a subset, whose labels must agree."""
    from ..bench.crf import run

    if reference_points > 5000:
        raise InputError(f"--reference-points must be at most 5000, found {reference_points}")
    doc = run(points, reference_points, seed)
    _print_doc(doc, json_out)


@bench_app.command("labels")
def labels(
    data: Annotated[
        Path | None,
        typer.Option(
            "--data",
            help="Folder of rendered scans (semloc sim --render) to use, or to render into "
            "when empty; its fused outputs are rewritten (default: a temporary folder).",
        ),
    ] = None,
    rooms: Annotated[int, typer.Option("--rooms", min=2, help="Rooms rendered.")] = 4,
    scans: Annotated[int, typer.Option("--scans", min=2, help="Scans per room.")] = 2,
    frames: Annotated[int, typer.Option("--frames", min=1, help="Frames per scan.")] = 30,
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Seed of the rooms and segmenter.")
    ] = 7,
    downstream: Annotated[
        bool,
        typer.Option(
            "--downstream/--no-downstream",
            help="Also evaluate the default decision leave-one-out for each variant.",
        ),
    ] = True,
    variants: Annotated[
        str,
        typer.Option(
            "--variants", help="Comma-separated: fusion, crf, size_prior, crf+size_prior."
        ),
    ] = "fusion,crf,size_prior,crf+size_prior",
    real: Annotated[
        Path | None,
        typer.Option(
            "--real",
            help="Instead, a scan folder segmented by a real model (semantics/ present, no "
            "ground truth): cross-view agreement and label histogram of each variant (default: "
            "simulated scans with their ground truth).",
        ),
    ] = None,
    json_out: JsonDoc = False,
) -> None:
    """Fused-label mIoU on rendered scans (simulated segmenter) for fusion alone, with the
    CRF, with the size prior and with both: mIoU, seconds and the default decision's
    accuracy for each. With --real SCAN: the share of a frame's labels that agree with
    the fused ones, and the label histogram, for each."""
    from ..bench.labels import VARIANTS, run, run_real

    chosen = tuple(v.strip() for v in variants.split(",") if v.strip())
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown or not chosen:
        raise InputError(
            f"--variants: unknown {', '.join(unknown) or 'empty list'} "
            f"(known: {', '.join(VARIANTS)})"
        )
    report = lambda line: err_console.print(f"[dim]{line}[/dim]")  # noqa: E731
    if real is not None:
        from ..io.scan import read_scan_info

        read_scan_info(real)
        if not list((real / "semantics").glob("*.npz")):
            raise InputError(f"{real}: no semantics/*.npz (run semloc segment first)")
        _print_doc(run_real(real, variants=chosen, report=report), json_out)
        return
    if data is not None:  # before any progress line: a file, not a folder, is one error
        from ..io.atomic import check_writable

        check_writable(data, folder=True)
    doc = run(
        data,
        rooms=rooms,
        scans=scans,
        frames=frames,
        seed=seed,
        downstream=downstream,
        variants=chosen,
        report=report,
    )
    _print_doc(doc, json_out)


@bench_app.command("loop")
def loop(
    sequence: Annotated[
        str | None,
        typer.Option(
            "--sequence",
            help="A sequence folder to run on (default: render a short simulated trajectory, "
            "3 rooms with one twin pair and 2 revisits, into a temporary folder).",
        ),
    ] = None,
    stored: Annotated[
        int,
        typer.Option("--stored", min=0, help="Submaps in the store for the at-scale query."),
    ] = 10_000,
    queries: Annotated[int, typer.Option("--queries", min=1, help="At-scale queries timed.")] = 5,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the trajectory.")] = 0,
    workers: Annotated[
        int, typer.Option("--workers", min=1, help="Processes rendering the trajectory.")
    ] = 2,
    json_out: JsonDoc = False,
) -> None:
    """Loop closure on a simulated trajectory: loop precision and recall, ATE before and
    after, seconds per submap to fuse, ms per submap to query; then one submap added and
    queried against a store of --stored submaps, with the retrieval against a reference
    that rebuilds its index per query. Needs the loop extra (pip install 'semloc[loop]')."""
    from ..bench.loop import run

    doc = run(
        sequence,
        stored=stored,
        queries=queries,
        seed=seed,
        workers=workers,
        report=lambda line: err_console.print(f"[dim]{line}[/dim]"),
    )
    _print_doc(doc, json_out)


@bench_app.command("batch")
def batch(
    scans: Annotated[
        int, typer.Option("--scans", min=2, help="Point-sampled scans (describe only).")
    ] = 16,
    rendered: Annotated[
        int,
        typer.Option(
            "--rendered", min=0, help="Rendered scans (segment + fuse + describe; 0: skip)."
        ),
    ] = 12,
    frames: Annotated[int, typer.Option("--frames", min=1, help="Frames per rendered scan.")] = 12,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the simulated scans.")] = 0,
    trim_memory: Annotated[
        bool,
        typer.Option(
            "--trim-memory",
            help="Start the workers with Dask's MALLOC_TRIM_THRESHOLD_ (off by default, as "
            "`semloc batch` starts them), to measure what it costs.",
        ),
    ] = False,
    json_out: JsonDoc = False,
) -> None:
    """Scans per minute of `semloc batch` on 1 and 2 local Dask workers, describe only and
    segment (sim) + fuse + describe, against the same scans run one after the other
    without Dask; per-stage seconds per scan, each worker's CPU use, and the load
    average (pip install 'semloc[dask]')."""
    from ..batch.client import require_dask
    from ..bench.batch import run

    require_dask()
    doc = run(scans=scans, rendered=rendered, frames=frames, seed=seed, trim_memory=trim_memory)
    if json_out:
        print_json(doc)
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title="semloc batch: scans per minute")
    heads = ("workload", "serial", "1 worker", "2 workers", "2 vs 1", "CPU use, 2 workers",
             "bottleneck")  # fmt: skip
    for h in heads:
        t.add_column(h, justify="left" if h == "workload" else "right")
    for key in ("describe", "segment_fuse_describe"):
        if key not in doc:
            continue
        w = doc[key]
        use = " + ".join(f"{u['cpu']:.2f}" for u in w["workers"]["2"]["worker_utilisation"])
        t.add_row(
            key,
            f"{w['reference_serial']['scans_per_minute']:.1f}",
            f"{w['workers']['1']['scans_per_minute']:.1f}",
            f"{w['workers']['2']['scans_per_minute']:.1f}",
            f"{w['speedup_2_vs_1']:.2f}x",
            use,
            w["bottleneck_stage"],
        )
    Console().print(t)
    load = ", ".join(f"{x:.2f}" for x in doc["load_average_before"])
    err_console.print(f"load average before: {load} on {doc['cpu_count']} cores")


def _print_doc(doc: dict, json_out: bool) -> None:
    """A benchmark's document: JSON on stdout, or one ``key: value`` line per entry."""
    if json_out:
        print_json(doc)
        return
    for key, value in doc.items():
        print(f"{key}: {value}")
