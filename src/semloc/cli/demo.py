"""``semloc demo``: the whole pipeline on a small simulated dataset, then the tables.

By default the rooms are rendered as RGB-D scans under four lightings and three
viewpoints, segmented by the simulated segmenter, fused, described and evaluated
leave-one-out; ``--no-render`` runs the quick point-sampled variant (no segmentation or
fusion: the clouds carry their labels).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from .common import err_console, print_json, progress

DEMO_ROOMS = 8
DEMO_SCANS = 3
DEMO_FRAMES = 30
DEMO_SEED = 7
POINT_ROOMS = 16  # the point-sampled variant is cheap: more rooms


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    out: Annotated[Path, typer.Option(help="Folder for the dataset and the report.")] = Path(
        "demo-out"
    ),
    rooms: Annotated[
        int | None,
        typer.Option(
            help=f"Simulated rooms (default {DEMO_ROOMS}; {POINT_ROOMS} with --no-render)."
        ),
    ] = None,
    scans: Annotated[int, typer.Option(help="Scans per room (rooms scanned once aside).")] = (
        DEMO_SCANS
    ),
    frames: Annotated[int, typer.Option(help="RGB-D frames per rendered scan.")] = DEMO_FRAMES,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulation.")] = DEMO_SEED,
    render: Annotated[
        bool,
        typer.Option(
            "--render/--no-render",
            help="Render RGB-D frames and run segment (sim) and fuse on them (default), or "
            "simulate labelled clouds directly.",
        ),
    ] = True,
    workers: Annotated[
        int, typer.Option(min=1, help="Scans, then queries, processed at once (processes).")
    ] = 2,
    loop: Annotated[
        bool,
        typer.Option(
            "--loop",
            help="Loop closure instead: render a short simulated trajectory (3 rooms, one "
            "twin pair, 2 revisits) into OUT/sequence and run `semloc loop` on it "
            "(OUT/loop/report.html). Needs the loop extra.",
        ),
    ] = False,
    baselines: Annotated[
        str,
        typer.Option(
            help="Baselines evaluated beside the methods (see `semloc evaluate --help`); "
            "auto: geometry and oracle, and appearance when OpenCV is installed "
            "(pip install 'semloc[appearance]'); '' for none."
        ),
    ] = "auto",
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Run the whole pipeline on a simulated dataset and print the accuracy tables.

    Rendered (default): sim --render -> segment --model sim -> fuse -> describe ->
    evaluate, with Table I by lighting, viewpoint and twins, the pose accuracy of the
    accepted matches and the segmentation gain (single-frame vs fused mIoU). Writes
    OUT/dataset and OUT/report.html.
    """
    from ..baselines.evaluate import parse_baselines
    from ..io.atomic import check_writable

    # bad options and an unwritable --out fail before the minutes of work, not after
    check_writable(out, folder=True)
    if baselines != "auto":
        parse_baselines(baselines)
    if loop:
        _loop_demo(out, seed, workers, json_out)
        return
    from ..evaluate.run import write_outputs
    from ..io.scan import find_scans
    from ..sim.dataset import SimConfig, generate_dataset
    from .evaluate import leave_one_out, print_tables

    t0 = time.perf_counter()
    data = out / "dataset"
    n_rooms = rooms if rooms is not None else (DEMO_ROOMS if render else POINT_ROOMS)
    config = SimConfig(rooms=n_rooms, scans=scans, seed=seed, render=render, frames=frames)
    extra_images: list[tuple[str, bytes]] = []
    segmentation: dict[str, Any] | None = None
    if render:
        from ..sim.rgbd import generate_rgbd_dataset

        total = None
        with progress(total, "render") as (bar, task):
            generate_rgbd_dataset(
                data,
                config,
                progress=lambda done, n: bar.update(task, completed=done, total=n),
                workers=workers,
            )
        scan_dirs = find_scans(data)
        segmentation, extra_images = _segment_and_fuse(scan_dirs, seed, workers)
        command = (
            f"semloc sim {data} --render --rooms {n_rooms} --scans {scans} --frames {frames} "
            f"--seed {seed}, then `semloc segment SCAN --model sim` and `semloc fuse SCAN` "
            "per scan"
        )
    else:
        with progress(None, "simulate") as (bar, task):
            generate_dataset(data, config, progress=lambda *a: bar.advance(task))
        scan_dirs = find_scans(data)
        command = f"semloc sim {data} --rooms {n_rooms} --scans {scans} --seed {seed}"
    if baselines == "auto":
        baselines = _auto_baselines(render)
    places, ev, summary = leave_one_out(scan_dirs, workers=workers, baselines=baselines)
    if segmentation is not None:
        summary["segmentation"] = segmentation
    notes = [
        f"Simulated with `{command}`; reproduce the tables with "
        f"`semloc evaluate {data} --out {out}`."
    ]
    if segmentation is not None:
        notes.append(_segmentation_line(segmentation))
    summary["files"] = write_outputs(
        ev,
        summary,
        out,
        places,
        scan_dirs,
        html_title="semloc demo",
        notes=notes,
        extra_images=extra_images,
    )
    summary["dataset"] = str(data)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    if json_out:
        print_json(summary)
    else:
        print_tables(summary)
        if segmentation is not None:
            err_console.print(_segmentation_line(segmentation))
        err_console.print(f"report: {summary['files']['report']}  ({summary['seconds']} s)")


def _loop_demo(out: Path, seed: int, workers: int, json_out: bool) -> None:
    """sim --trajectory (short) -> semloc loop, with the loop report."""
    from ..bench.loop import small_sequence_config
    from ..loop.run import run_sequence
    from ..sim.sequence import generate_sequence
    from .loop import _print_summary

    t0 = time.perf_counter()
    seq = out / "sequence"
    if not (seq / "scan.json").is_file():
        with progress(None, "render trajectory") as (bar, task):
            generate_sequence(
                seq,
                small_sequence_config(seed),
                progress=lambda done, n: bar.update(task, completed=done, total=n),
                workers=workers,
            )
    with progress(None, "loop") as (bar, task):
        doc = run_sequence(
            seq, out=out / "loop", on_frame=lambda i, n: bar.update(task, completed=i, total=n)
        )
    doc["seconds"] = round(time.perf_counter() - t0, 2)
    if json_out:
        print_json(doc)
    else:
        _print_summary(doc)
        err_console.print(f"({doc['seconds']} s)")


def _auto_baselines(render: bool) -> str:
    """geometry and oracle; appearance too on rendered scans when OpenCV imports."""
    names = ["geometry", "oracle"]
    if render:
        try:
            import cv2  # noqa: F401

            names.insert(0, "appearance")
        except ImportError:
            err_console.print(
                "appearance baseline skipped: pip install 'semloc[appearance]' to run it"
            )
    return ",".join(names)


def _segmentation_line(s: dict[str, Any]) -> str:
    return (
        f"segmentation (37 classes, {s['pixels']:,} pixels): single-frame mIoU "
        f"{100 * s['single_frame_miou']:.1f}% (pixel accuracy "
        f"{100 * s['single_frame_accuracy']:.1f}%), fused mIoU {100 * s['fused_miou']:.1f}% "
        f"({100 * s['fused_accuracy']:.1f}%)"
    )


def _segment_and_fuse(scan_dirs, seed: int, workers: int):
    """segment (sim) + fuse + describe every scan; the segmentation summary and the
    report's frame strip and confusion matrix."""
    from ..evaluate.endtoend import process_scans, segmentation_summary
    from ..evaluate.report import confusion_png, frames_png

    with progress(len(scan_dirs), "segment + fuse") as (bar, task):
        results = process_scans(
            scan_dirs, "sim", seed, workers=workers, on_scan=lambda k: bar.advance(task)
        )
    cm_single = sum(r["cm_single"] for r in results)
    cm_fused = sum(r["cm_fused"] for r in results)
    seg = segmentation_summary(cm_single, cm_fused)
    seg["frames_per_s_segment"] = round(
        sum(r["segment"].get("frames", 0) for r in results)
        / max(sum(r["segment"].get("seconds", 0.0) for r in results), 1e-9),
        1,
    )
    images = [
        ("Rendered frames, the simulated segmentation and the ground truth",
         frames_png(scan_dirs)),
        ("Confusion of the fused labels (rows: truth, share of the row)",
         confusion_png(cm_fused)),
    ]  # fmt: skip
    return seg, images
