"""``semloc loop SEQUENCE`` (loop closure along a trajectory) and ``semloc relocalise DB
SCAN`` (a scan or a short sequence against a database of a mapped building)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from ..errors import InputError
from .common import ThreadsOpt, err_console, print_json, progress

# the decision's default (semloc.matching.config.DEFAULT.accept.min_shared, which the loop
# closer's LOOP_MATCH keeps; a test keeps the two equal), here so that --help needs no
# import of the matching stages
MIN_SHARED = 0.3

JsonOpt = Annotated[
    bool, typer.Option("--json", help="Print one JSON document on stdout (off by default).")
]
ModelOpt = Annotated[
    str,
    typer.Option(
        "--model",
        help="Segmenter, as in `semloc segment`: sim (simulated, from the labels/ images), "
        "onnx:PATH or tflite:PATH.",
    ),
]


def register(app: typer.Typer) -> None:
    app.command("loop")(loop)
    app.command("relocalise")(relocalise)


def _floats(text: str, n: int, option: str, infinite: int = 0) -> list[float]:
    """``n`` comma-separated numbers >= 0, finite but for the first ``infinite`` (inf:
    no limit, e.g. ``--submap inf,inf,30`` cuts by frames alone)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{option} must be {n} comma-separated numbers, found {text!r}") from None
    finite = [math.isfinite(v) or k < infinite for k, v in enumerate(vals)]
    if len(vals) != n or any(not (v >= 0 and ok) for v, ok in zip(vals, finite)):
        raise InputError(f"{option} must be {n} comma-separated numbers >= 0, found {text!r}")
    return vals


def loop(
    sequence: Annotated[
        Path, typer.Argument(help="Sequence folder (semloc-sequence/1, docs/loop.md).")
    ],
    submap: Annotated[
        str,
        typer.Option(
            "--submap",
            help="DISTANCE,ROTATION,FRAMES: a submap closes after this many metres "
            "travelled or degrees turned or frames taken (default 3,270,30).",
        ),
    ] = "3,270,30",
    overlap: Annotated[
        float, typer.Option("--overlap", help="Share of a submap's frames the next one repeats.")
    ] = 0.33,
    exclude: Annotated[
        float,
        typer.Option(
            "--exclude-seconds",
            help="A submap is not matched with submaps ending less than this many seconds "
            "before it starts (its recent neighbours).",
        ),
    ] = 20.0,
    odometry: Annotated[
        str,
        typer.Option(
            "--odometry-noise",
            help="T0,T1,R0,R1: odometry step std, T0 m + T1 x step length, R0 deg + R1 x "
            "step length in m (default 0.005,0.05,0.5,2: a drift of a few tenths of a "
            "degree per metre, as the simulator's).",
        ),
    ] = "0.005,0.05,0.5,2",
    kernel: Annotated[
        str, typer.Option("--kernel", help="Robust kernel of loop edges: cauchy, huber, none.")
    ] = "cauchy",
    gate: Annotated[
        bool,
        typer.Option(
            "--gate/--no-gate",
            help="Refuse matches whose pose disagrees with the odometry by more than its "
            "drift allows over the path between them (5 deg + 0.6 deg/m, 0.5 m + 6%).",
        ),
    ] = True,
    min_shared: Annotated[
        float | None,
        typer.Option(
            "--min-shared",
            min=0.0,
            max=1.0,
            show_default=False,
            help="Refuse a loop whose two submaps, placed by its pose, share less than "
            f"this share of the smaller one's 0.2 m voxels (0: no test). Default: {MIN_SHARED}.",
        ),
    ] = None,
    model: ModelOpt = "sim",
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Seed of the simulated segmenter.")
    ] = 0,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Output folder (default: SEQUENCE/loop)."),
    ] = None,
    export_submaps: Annotated[
        bool,
        typer.Option(
            "--export-submaps",
            help="Also write every submap as a scan folder under OUT/submaps (fused.ply, "
            "place.json, its optimised pose as map_pose), for `semloc db add` and "
            "`semloc relocalise`.",
        ),
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Loop closure along a trajectory: cut into submaps, segment, fuse, describe, match
    each submap against the earlier ones, optimise the pose graph (GTSAM).

    Writes into OUT: trajectory.txt (optimised, TUM), odometry.txt, graph.g2o (odometry
    and loop edges with information matrices), loops.json (the --json document:
    {"loops": [{"from", "to", "frames", "pose", "inliers", "score", ...}], "ate_before",
    "ate_after", ...}) and report.html. Needs the loop extra (GTSAM and evo:
    pip install 'semloc[loop]').
    """
    from ..loop.closer import GateConfig, LoopConfig
    from ..loop.posegraph import KERNELS, GraphConfig, OdometryNoise
    from ..loop.recognise import LOOP_MATCH, RecogniseConfig
    from ..loop.run import run_sequence
    from ..loop.submaps import SubmapConfig

    dist, rot, frames = _floats(submap, 3, "--submap", infinite=2)
    t0, t1, r0, r1 = _floats(odometry, 4, "--odometry-noise")
    if not (t0 > 0 and r0 > 0):  # a standstill step would have zero variance
        raise InputError(f"--odometry-noise: T0 and R0 must be > 0, found {odometry!r}")
    if not 0 <= overlap < 1:
        raise InputError(f"--overlap must lie in [0, 1), found {overlap:g}")
    if not (exclude >= 0 and math.isfinite(exclude)):
        raise InputError(f"--exclude-seconds must be a finite number >= 0, found {exclude:g}")
    if kernel not in KERNELS:
        raise InputError(f"--kernel must be one of {', '.join(KERNELS)}, found {kernel!r}")
    if frames != int(frames) or frames < 1:
        raise InputError(f"--submap: FRAMES must be a whole number >= 1, found {frames:g}")
    sub = SubmapConfig(
        distance=dist, rotation=rot, max_frames=int(frames),
        min_frames=min(SubmapConfig().min_frames, int(frames)), overlap=overlap,
        exclude_seconds=exclude,
    )  # fmt: skip
    graph = GraphConfig(kernel=kernel, odometry=OdometryNoise(t0, t1, r0, r1))
    cfg = LoopConfig(
        submap=sub, graph=graph, gate=GateConfig(enabled=gate),
        recognise=RecogniseConfig() if min_shared is None else RecogniseConfig(
            match=LOOP_MATCH.updated({"accept": {"min_shared": min_shared}})
        ),
    )  # fmt: skip
    from ..io.atomic import check_writable

    check_writable(out if out is not None else sequence / "loop", folder=True)
    with progress(None, "loop") as (bar, task):
        doc = run_sequence(
            sequence,
            cfg,
            model=model,
            seed=seed,
            out=out,
            export_submaps=export_submaps,
            on_frame=lambda i, n: bar.update(task, completed=i, total=n),
        )
    if json_out:
        print_json(doc)
        return
    _print_summary(doc)


def _print_summary(doc: dict[str, Any]) -> None:
    ev = doc.get("evaluation") or {}
    lines = [
        f"{doc['sequence']}: {doc['frames']} frames, {doc['submaps']} submaps, "
        f"{len(doc['loops'])} loops ({sum(d['rejected'] for d in doc['loops'])} rejected "
        "by the graph)",
    ]
    if ev:
        lines.append(
            f"loop precision {ev.get('precision')}, revisits found {ev.get('revisits_found')} "
            f"of {ev.get('revisits')} (recall {ev.get('recall')})"
        )
    if doc.get("ate_before") is not None:
        lines.append(f"ATE {doc['ate_before']} m -> {doc['ate_after']} m; "
                     f"RPE {doc['rpe_before']} -> {doc['rpe_after']} m per m")  # fmt: skip
    for d in doc["loops"]:
        truth = {True: "true", False: "FALSE"}.get(d.get("true"), "")
        lines.append(
            f"  {d['from']} -> {d['to']}  frames {d['frames'][0]}-{d['frames'][1]}  "
            f"overlap {d['score']}  inliers {d['inliers']}  {truth}"
            + ("  rejected" if d["rejected"] else "")
        )
    lines.append(f"report: {doc['files']['report']}")
    print("\n".join(lines))


def relocalise(
    db: Annotated[Path, typer.Argument(help="Place database of the mapped building.")],
    scan: Annotated[
        Path,
        typer.Argument(help="A scan folder, or a short sequence folder (fused into one submap)."),
    ],
    model: ModelOpt = "sim",
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Seed of the simulated segmenter.")
    ] = 0,
    top_k: Annotated[int, typer.Option("--top-k", min=1, help="Candidates listed.")] = 5,
    threads: ThreadsOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Where in the mapped building is this? The default decision against the database
    (as `semloc db query`), with the pose of the query in the matched scan's frame and,
    when the database holds that scan's pose in the map (`db add` stores scan.json's
    "map_pose", which `semloc loop --export-submaps` writes), in the map's frame
    ("map_pose"). Only the database is read, never the folders it was built from.

    Prints the `db query --json` document with --json.
    """
    from ..loop.relocalise import relocalise_scan

    doc = relocalise_scan(db, scan, model=model, seed=seed, top_k=top_k, threads=threads)
    if json_out:
        print_json(doc)
        return
    from .db import print_query

    print_query(doc)
    if doc.get("map_pose") is not None:
        t = doc["map_pose"]
        err_console.print(f"position in the map: {t[0][3]:.3f} {t[1][3]:.3f} {t[2][3]:.3f}")
