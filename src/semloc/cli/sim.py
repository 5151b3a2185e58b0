"""``semloc sim``: write a simulated dataset of labelled room scans (scan folders)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..sim.config import DriftConfig, SequenceConfig, SimConfig

_D = SimConfig()  # the defaults shown in --help are the library's
_Q = SequenceConfig()


def sim(
    out: Annotated[Path, typer.Argument(help="Folder to write the scan folders into.")],
    rooms: Annotated[
        int | None,
        typer.Option(
            "--rooms",
            help=f"Number of rooms (places), twins included (default: {_D.rooms}, or "
            f"{_Q.rooms} with --trajectory).",
            show_default=False,
        ),
    ] = None,
    scans: Annotated[
        int, typer.Option("--scans", help="Scans per room (rooms scanned once get one).")
    ] = _D.scans,
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Random seed; same seed, same bytes.")
    ] = _D.seed,
    twins: Annotated[
        float,
        typer.Option(
            "--twins", help="Share of rooms in a twin pair (same furniture, arranged differently)."
        ),
    ] = _D.twins,
    once: Annotated[
        float, typer.Option("--once", help="Share of rooms scanned only once (new places).")
    ] = _D.once,
    density: Annotated[
        float,
        typer.Option(
            "--density", help="Surface points per square metre before the per-scan subsampling."
        ),
    ] = _D.density,
    render: Annotated[
        bool,
        typer.Option(
            "--render",
            help="Render each scan as RGB-D frames along a hand-held trajectory (rgb/, "
            "depth/, labels/, instances/, poses.txt, a cloud built from the depth).",
        ),
    ] = _D.render,
    frames: Annotated[
        int, typer.Option("--frames", help="Frames per rendered scan (with --render).")
    ] = _D.frames,
    conditions: Annotated[
        str,
        typer.Option(
            "--conditions",
            help="Lightings the rescans cycle through, comma-separated (with --render): "
            "daylight, dim, warm, directional.",
        ),
    ] = ",".join(_D.conditions),
    viewpoints: Annotated[
        str,
        typer.Option(
            "--viewpoints",
            help="Trajectories the rescans cycle through, comma-separated (with --render): "
            "side, door, loop.",
        ),
    ] = ",".join(_D.viewpoints),
    drift: Annotated[
        float,
        typer.Option(
            "--drift",
            help="SLAM-like drift of the recorded poses, metres (and radians of yaw) of "
            "random walk per frame (with --render).",
        ),
    ] = _D.drift,
    trajectory: Annotated[
        bool,
        typer.Option(
            "--trajectory",
            help="Render ONE long RGB-D sequence through rooms along a corridor, revisiting "
            "some under another lighting and the other way round, with drifting odometry "
            "(poses.txt), ground truth (groundtruth.txt), timestamps.txt and sim.json "
            "(docs/simulator.md, 'Trajectories through connected rooms').",
        ),
    ] = False,
    revisits: Annotated[
        int,
        typer.Option("--revisits", help="Rooms visited a second time (with --trajectory)."),
    ] = _Q.revisits,
    twin_pairs: Annotated[
        int,
        typer.Option(
            "--twin-pairs", help="Pairs of twin rooms along the corridor (with --trajectory)."
        ),
    ] = _Q.twins,
    fps: Annotated[
        float,
        typer.Option("--fps", help="Frames per second of walk (with --trajectory)."),
    ] = _Q.fps,
    speed: Annotated[
        float,
        typer.Option(
            "--speed",
            help="Walking speed, metres per second (with --trajectory); frames per metre "
            "= fps / speed.",
        ),
    ] = _Q.speed,
    drift_translation: Annotated[
        float,
        typer.Option(
            "--drift-translation",
            help="Odometry scale error of every step, a fraction (with --trajectory).",
        ),
    ] = _Q.drift.translation,
    drift_yaw: Annotated[
        float,
        typer.Option(
            "--drift-yaw",
            help="Odometry heading drift, degrees per metre travelled (with --trajectory).",
        ),
    ] = _Q.drift.yaw,
    partial: Annotated[
        str | None,
        typer.Option(
            "--partial",
            help="LO,HI: every scan keeps only the part of its room on one side of a "
            "vertical plane, a share of the floor area drawn per scan in [LO, HI] "
            "(e.g. 0.4,0.6); recorded in scan.json as sim.partial. Default: off.",
        ),
    ] = None,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            help="Scans (with --trajectory: chunks of frames) rendered at once in worker "
            "processes; the output is the same.",
        ),
    ] = 1,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON summary on stdout.")
    ] = False,
) -> None:
    """Simulate labelled indoor rooms, each rescanned several times, as scan folders.

    Writes OUT/<kind>-<NN>-<letter>/ per scan: scan.json (place <kind>-<NN>;
    condition "full" or "partial") and cloud.ply (x y z, colour, label as a
    sunrgbd37 id, instance, gt_label). OUT/sim.json lists places, twins and
    new places.

    With --render each scan is rendered instead: rgb/, depth/, labels/,
    instances/ (one PNG per frame), poses.txt and a cloud.ply back-projected
    from the depth; its condition is the lighting (see docs/simulator.md).
    """
    from ..errors import InputError
    from ..io.atomic import check_writable
    from ..sim.dataset import generate_dataset, manifest, plan_dataset
    from .common import err_console, print_json, progress

    check_writable(out, folder=True)
    if trajectory:
        _trajectory(
            out,
            rooms,
            seed,
            conditions,
            revisits,
            twin_pairs,
            fps,
            speed,
            drift_translation,
            drift_yaw,
            workers,
            json_out,
            {
                "--render": render != _D.render,
                "--scans": scans != _D.scans,
                "--twins": twins != _D.twins,
                "--once": once != _D.once,
                "--density": density != _D.density,
                "--frames": frames != _D.frames,
                "--viewpoints": viewpoints != ",".join(_D.viewpoints),
                "--drift": drift != _D.drift,
                "--partial": partial is not None,
            },
        )
        return
    given = [
        flag
        for flag, value, default in (
            ("--revisits", revisits, _Q.revisits),
            ("--twin-pairs", twin_pairs, _Q.twins),
            ("--fps", fps, _Q.fps),
            ("--speed", speed, _Q.speed),
            ("--drift-translation", drift_translation, _Q.drift.translation),
            ("--drift-yaw", drift_yaw, _Q.drift.yaw),
        )
        if value != default
    ]
    if given:
        raise InputError(f"{', '.join(given)} only apply with --trajectory")
    rooms = _D.rooms if rooms is None else rooms
    problems = []
    if rooms < 1:
        problems.append(f"--rooms must be at least 1, found {rooms}")
    if scans < 1:
        problems.append(f"--scans must be at least 1, found {scans}")
    if seed < 0:
        problems.append(f"--seed must be >= 0, found {seed}")
    for flag, value in (("--twins", twins), ("--once", once)):
        if not 0.0 <= value <= 1.0:
            problems.append(f"{flag} must be a fraction in [0, 1], found {value:g}")
    if not density >= 10 or density == float("inf"):
        problems.append(f"--density must be a number >= 10 (points per m²), found {density:g}")
    if frames < 1:
        problems.append(f"--frames must be at least 1, found {frames}")
    if workers < 1:
        problems.append(f"--workers must be at least 1, found {workers}")
    if not drift >= 0 or drift == float("inf"):
        problems.append(f"--drift must be a number >= 0, found {drift:g}")
    span = _parse_partial(partial, problems) if partial is not None else None
    lightings = tuple(c.strip() for c in conditions.split(",") if c.strip())
    views = tuple(v.strip() for v in viewpoints.split(",") if v.strip())
    if not render:
        given = [
            flag
            for flag, value, default in (
                ("--frames", frames, _D.frames),
                ("--conditions", lightings, _D.conditions),
                ("--viewpoints", views, _D.viewpoints),
                ("--drift", drift, _D.drift),
            )
            if value != default
        ]
        if given:
            problems.append(f"{', '.join(given)} only apply with --render")
    if problems:
        raise InputError("; ".join(problems))
    config = SimConfig(
        rooms=rooms,
        scans=scans,
        seed=seed,
        twins=twins,
        once=once,
        density=density,
        render=render,
        frames=frames,
        conditions=lightings,
        viewpoints=views,
        drift=drift,
        partial=span,
    ).validate()
    plans = plan_dataset(config)
    total = sum(len(p.scans) for p in plans)
    if render:
        from ..sim.rgbd import generate_rgbd_dataset

        with progress(total * frames, "rendering frames") as (bar, task):
            written = generate_rgbd_dataset(
                out,
                config,
                progress=lambda done, _total: bar.update(task, completed=done),
                workers=workers,
            )
    else:
        with progress(total, "simulating scans") as (bar, task):
            written = generate_dataset(
                out, config, progress=lambda done, _total: bar.update(task, completed=done)
            )
    doc = manifest(config, plans)
    if json_out:
        print_json(
            {
                "out": str(out),
                "scans": len(written),
                "rooms": doc["rooms"],
                "places": doc["places"],
                "twins": doc["twins"],
                "new_places": doc["new_places"],
                **({"frames": total * frames} if render else {}),
            }
        )
        return
    what = (
        f"rendered {len(written)} scans ({total * frames} frames)"
        if render
        else (f"wrote {len(written)} scans")
    )
    err_console.print(
        f"{what} of {doc['rooms']} rooms to {out} "
        f"({len(doc['twins'])} twin pairs, {len(doc['new_places'])} scanned once)"
    )


def _trajectory(
    out: Path,
    rooms: int | None,
    seed: int,
    conditions: str,
    revisits: int,
    twin_pairs: int,
    fps: float,
    speed: float,
    drift_translation: float,
    drift_yaw: float,
    workers: int,
    json_out: bool,
    other: dict[str, bool],
) -> None:
    """``semloc sim OUT --trajectory``: validate, render the sequence, report."""
    import time

    from ..errors import InputError
    from ..sim.sequence import generate_sequence
    from .common import err_console, print_json, progress

    wrong = [flag for flag, given in other.items() if given]
    if wrong:
        raise InputError(f"{', '.join(wrong)} cannot be used with --trajectory")
    problems = []
    for flag, value, lo in (
        ("--rooms", _Q.rooms if rooms is None else rooms, 1),
        ("--revisits", revisits, 0),
        ("--twin-pairs", twin_pairs, 0),
        ("--seed", seed, 0),
        ("--workers", workers, 1),
    ):
        if value < lo:
            problems.append(f"{flag} must be at least {lo}, found {value}")
    for flag, value in (("--fps", fps), ("--speed", speed)):
        if not 0 < value < float("inf"):
            problems.append(f"{flag} must be a positive number, found {value:g}")
    for flag, value in (("--drift-translation", drift_translation), ("--drift-yaw", drift_yaw)):
        if not 0 <= value < float("inf"):
            problems.append(f"{flag} must be a number >= 0, found {value:g}")
    if problems:
        raise InputError("; ".join(problems))
    lightings = tuple(c.strip() for c in conditions.split(",") if c.strip())
    config = SequenceConfig(
        rooms=_Q.rooms if rooms is None else rooms,
        twins=twin_pairs,
        revisits=revisits,
        seed=seed,
        fps=fps,
        speed=speed,
        conditions=lightings,
        drift=DriftConfig(translation=drift_translation, yaw=drift_yaw),
    ).validate()
    t0 = time.perf_counter()
    with progress(None, "rendering frames") as (bar, task):
        result = generate_sequence(
            out,
            config,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
            workers=workers,
        )
    seconds = time.perf_counter() - t0
    doc = result.sim
    summary = {
        "out": str(out),
        "frames": result.frames,
        "rooms": [r["id"] for r in doc["rooms"]],
        "twins": [[r["twin_of"], r["id"]] for r in doc["rooms"] if r["twin_of"]],
        "visits": len(doc["visits"]),
        "revisits": doc["revisits"],
        "odometry": doc["odometry"],
        "seconds": round(seconds, 1),
    }
    if json_out:
        print_json(summary)
        return
    od = doc["odometry"]
    err_console.print(
        f"rendered {result.frames} frames through {len(doc['rooms'])} rooms to {out} "
        f"({len(doc['visits'])} visits, {len(doc['revisits'])} revisits, "
        f"{len(summary['twins'])} twin pairs; path {od['path_length']:.1f} m, odometry ATE "
        f"{od['ate']:.2f} m) in {seconds:.0f} s"
    )


def _parse_partial(text: str, problems: list[str]) -> tuple[float, float] | None:
    """``"LO,HI"`` -> (lo, hi); a problem is appended (and None returned) when malformed."""
    parts = [p.strip() for p in text.split(",")]
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        problems.append(f"--partial must be LO,HI (two numbers, e.g. 0.4,0.6), found {text!r}")
        return None
    if not 0.0 < lo <= hi <= 1.0:
        problems.append(f"--partial must satisfy 0 < LO <= HI <= 1, found {text!r}")
        return None
    return lo, hi


def register(app: typer.Typer) -> None:
    """Add ``semloc sim`` to ``app``."""
    app.command("sim", help=sim.__doc__)(sim)
