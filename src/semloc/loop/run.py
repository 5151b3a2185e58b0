"""``semloc loop SEQUENCE``: a sequence folder through the loop closer, the pose graph
and (with ground truth) the evaluation; files written into an output folder.

I/O lives here: frames are read, segmented (``--model``, as ``semloc segment``: ``sim``
reads labels/ and instances/) and handed to :class:`semloc.loop.LoopCloser` one by one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..types import Frame
from .closer import LoopCloser, LoopConfig
from .sequence import Sequence, read_sequence

#: files written into the output folder
OUTPUTS = {
    "trajectory": "trajectory.txt",
    "odometry": "odometry.txt",
    "g2o": "graph.g2o",
    "json": "loops.json",
    "report": "report.html",
}


class FrameReader:
    """Frames of a sequence with their class probabilities from a segmenter."""

    def __init__(self, seq: Sequence, model: str, seed: int = 0) -> None:
        from ..segment.base import SegmentOptions, create_segmenter

        self.seq = seq
        self.segmenter = create_segmenter(model, SegmentOptions(seed=seed))
        needs = self.segmenter.needs
        if "labels" in needs and seq.labels is None:
            raise InputError(f"--model {model} needs labels/ images", seq.path)
        self.segment_s = 0.0

    def frame(self, i: int) -> Frame:
        from ..io.images import read_depth
        from ..segment.run import default_output_size, load_frame

        seq = self.seq
        fr = load_frame(seq.path, seq.info.name, i, seq.rgb[i], self.segmenter.needs)
        t0 = time.perf_counter()
        probs = self.segmenter.segment(fr, default_output_size(fr.size))
        self.segment_s += time.perf_counter() - t0
        depth = read_depth(seq.depth[i], seq.info.depth_scale)
        return Frame(index=i, name=fr.name, scan=seq.info.name, stamp=float(seq.stamps[i]),
                     pose=seq.poses[i], rgb=fr.rgb, depth=depth, probs=probs)  # fmt: skip


def run_sequence(
    path: str | Path,
    config: LoopConfig | None = None,
    *,
    model: str = "sim",
    seed: int = 0,
    out: str | Path | None = None,
    export_submaps: bool = False,
    on_frame: Callable[[int, int], None] | None = None,
    on_submap: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    """Loop closure over a sequence; writes the outputs (:data:`OUTPUTS`) into ``out``
    (default SEQUENCE/loop) and returns the ``semloc loop --json`` document. With
    ``export_submaps`` every submap is also written as a scan folder under OUT/submaps
    (:func:`export_submap`); ``on_submap(built)`` sees every built submap."""
    from ..io.atomic import write_json
    from .posegraph import optimise, write_g2o, write_tum_trajectory

    t_start = time.perf_counter()
    seq = read_sequence(path)
    cfg = config or LoopConfig()
    out_dir = Path(out) if out is not None else seq.path / "loop"
    reader = FrameReader(seq, model, seed)
    exported: dict[str, Path] = {}
    voxels: dict[str, np.ndarray] = {}  # each submap's world voxels at its true pose

    def export(built) -> None:
        if seq.truth is not None and seq.sim is not None:  # only the evaluation reads them
            from .evaluate import world_voxels

            voxels[built.name] = world_voxels(built.points, seq.truth[built.first])
        if on_submap is not None:
            on_submap(built)
        if export_submaps:
            exported[built.name] = export_submap(out_dir / "submaps", built, seq)

    closer = LoopCloser(seq.info.intrinsics or {}, cfg, up=seq.up, name="submap", on_submap=export)
    for i in range(len(seq)):
        closer.add_frame(reader.frame(i))
        if on_frame is not None:
            on_frame(i + 1, len(seq))
    closer.finish()
    graph = closer.pose_graph(cfg.graph.odometry)
    t0 = time.perf_counter()
    result = optimise(graph, cfg.graph)
    optimise_s = time.perf_counter() - t0
    submaps = [r.submap for r in closer.records]
    index = {r.name: k for k, r in enumerate(closer.records)}
    pairs = [(index[c.query], index[c.target]) for c in closer.constraints]
    loops = []
    for c, rej in zip(closer.constraints, result.rejected, strict=True):
        d = c.to_json()
        d["rejected"] = bool(rej)
        loops.append(d)
    doc: dict[str, Any] = {
        "sequence": seq.info.name,
        "frames": len(seq),
        "submaps": len(submaps),
        "loops": loops,
        "gated": closer.gated,
        "ate_before": None,
        "ate_after": None,
        "rpe_before": None,
        "rpe_after": None,
        "model": model,
    }
    loop_true: list[bool | None] = [None] * len(pairs)
    pose_ok: list[bool] | None = None
    if seq.truth is not None:
        from .evaluate import loop_pose_errors, trajectory_errors

        errs = loop_pose_errors(closer.constraints, seq.truth)
        pose_ok = [e["ok"] for e in errs]
        for d, e in zip(loops, errs, strict=True):
            d["pose_error"] = e
    if seq.sim is not None:
        covisible = None
        if seq.truth is not None and all(r.name in voxels for r in closer.records):
            from .evaluate import covisibility_matrix

            covisible = covisibility_matrix([voxels[r.name] for r in closer.records])
        truth = _loop_truth(pairs, submaps, seq, cfg, covisible, pose_ok)
        loop_true = list(truth.pop("loop_true"))
        rooms = truth.pop("submap_rooms")
        cvs = truth.pop("loop_covisibility") or [None] * len(loops)
        for d, ok, cv in zip(loops, loop_true, cvs, strict=True):
            d["true"] = bool(ok)
            if cv is not None:
                d["covisibility"] = cv
        kept = [d["true"] for d in loops if not d["rejected"]]
        truth["precision_kept"] = round(sum(kept) / len(kept), 4) if kept else None
        doc["evaluation"] = truth
        doc["submap_rooms"] = rooms
    if seq.truth is not None:
        if loops:
            assert pose_ok is not None
            doc.setdefault("evaluation", {})["precision_pose"] = round(sum(pose_ok) / len(loops), 4)

        before = trajectory_errors(seq.poses, seq.truth, seq.stamps)
        after = trajectory_errors(result.poses, seq.truth, seq.stamps)
        doc["ate_before"], doc["ate_after"] = round(before["ate"], 4), round(after["ate"], 4)
        doc["rpe_before"], doc["rpe_after"] = _r(before["rpe"]), _r(after["rpe"])
    n = max(len(closer.records), 1)
    doc["timing"] = {
        "segment_s": round(reader.segment_s, 3),
        "s_per_submap_fuse": round(sum(r.build_s for r in closer.records) / n, 4),
        "ms_per_submap_query": round(1000 * sum(r.query_s for r in closer.records) / n, 2),
        "s_per_submap_fuse_cpu": round(sum(r.build_cpu_s for r in closer.records) / n, 4),
        "ms_per_submap_query_cpu": round(1000 * sum(r.query_cpu_s for r in closer.records) / n, 2),
        "optimise_s": round(optimise_s, 3),
        "total_s": None,
    }
    doc["submap_list"] = [
        {"name": r.name, "first": r.submap.first, "last": r.submap.last,
         "objects": r.objects, "group": r.group}
        for r in closer.records
    ]  # fmt: skip
    doc["config"] = _config_json(cfg)
    files = {k: str(out_dir / v) for k, v in OUTPUTS.items()}
    write_tum_trajectory(out_dir / OUTPUTS["trajectory"], seq.stamps, result.poses)
    write_tum_trajectory(out_dir / OUTPUTS["odometry"], seq.stamps, seq.poses)
    write_g2o(out_dir / OUTPUTS["g2o"], graph)
    _write_report(out_dir / OUTPUTS["report"], doc, seq, result, pairs, closer, loop_true)
    for rec in closer.records:  # the optimised anchor pose of each exported submap
        if rec.name in exported:
            _set_map_pose(exported[rec.name], result.poses[rec.submap.first])
    if export_submaps:
        files["submaps"] = str(out_dir / "submaps")
    doc["files"] = files
    doc["timing"]["total_s"] = round(time.perf_counter() - t_start, 2)
    write_json(out_dir / OUTPUTS["json"], doc)
    return doc


def export_submap(folder: Path, built, seq: Sequence) -> Path:
    """Write a built submap as a scan folder ``folder/NAME``: fused.ply (x y z red green
    blue label confidence, sunrgbd37, in the anchor frame), scan.json (``submap``: the
    sequence and frames; ``up`` in the anchor frame when known) and place.json."""
    from ..io.place import write_place
    from ..io.ply import write_ply
    from ..io.scan import ScanInfo, write_scan_info

    path = folder / built.name
    path.mkdir(parents=True, exist_ok=True)
    write_ply(
        path / "fused.ply",
        built.points.astype(np.float32),
        built.colors,
        {"label": built.labels.astype(np.uint8), "confidence": built.confidence},
    )
    extra: dict[str, Any] = {
        "submap": {"sequence": seq.info.name, "first": built.first, "last": built.last},
        "odometry_pose": np.round(built.anchor_pose, 9).tolist(),
    }
    if built.place.up is not None:
        extra["up"] = [float(v) for v in built.place.up]
    info = ScanInfo(path=path, name=built.name, place=built.name, label_set="sunrgbd37",
                    intrinsics=seq.info.intrinsics, extra=extra)  # fmt: skip
    write_scan_info(info)
    write_place(info.place_path, built.place)
    return path


def _set_map_pose(path: Path, pose: np.ndarray) -> None:
    """Record the optimised anchor pose (``map_pose``: anchor -> map) in scan.json."""
    from ..io.place import read_place, write_place
    from ..io.scan import read_scan_info, write_scan_info

    info = read_scan_info(path)
    place = read_place(info.place_path)
    info.extra["map_pose"] = np.round(np.asarray(pose, float), 9).tolist()
    write_scan_info(info)
    write_place(info.place_path, place)  # stays newer than scan.json


def _r(x: float) -> float | None:
    return round(float(x), 4) if np.isfinite(x) else None


def _loop_truth(pairs, submaps, seq: Sequence, cfg: LoopConfig, covisible, pose_ok):
    from .evaluate import loop_truth

    assert seq.sim is not None
    return loop_truth(pairs, submaps, seq.stamps, seq.sim, cfg.submap.exclude_seconds,
                      covisible=covisible, pose_ok=pose_ok)  # fmt: skip


def _config_json(cfg: LoopConfig) -> dict[str, Any]:
    from dataclasses import asdict

    d = asdict(cfg)
    d["recognise"]["match"] = cfg.recognise.match.to_json()
    return d


def _write_report(path: Path, doc, seq: Sequence, result, pairs, closer, loop_true) -> None:

    from ..evaluate.report import _html_table, _img, html_head
    from ..io.atomic import atomic_open

    frames = [(c.frames[0], c.frames[1]) for c in closer.constraints]
    before, after = seq.poses, result.poses
    if seq.truth is not None:
        from .evaluate import aligned

        before = aligned(seq.poses, seq.truth, seq.stamps)
        after = aligned(result.poses, seq.truth, seq.stamps)
    from .evaluate import topdown_png

    png = topdown_png(seq.truth, before, after, frames, loop_true, list(result.rejected))
    ev = doc.get("evaluation") or {}

    def fmt(x: Any) -> str:
        return "-" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))

    rows = [
        ["submaps", fmt(doc["submaps"])],
        ["loops accepted", fmt(len(doc["loops"]))],
        ["loops rejected by the graph", fmt(sum(d["rejected"] for d in doc["loops"]))],
        ["loop precision", fmt(ev.get("precision"))],
        ["revisits found (recall)",
         f"{ev.get('revisits_found', '-')} of {ev.get('revisits', '-')} ({fmt(ev.get('recall'))})"],
        ["ATE before / after (m)", f"{fmt(doc['ate_before'])} / {fmt(doc['ate_after'])}"],
        ["RPE before / after (m per m)", f"{fmt(doc['rpe_before'])} / {fmt(doc['rpe_after'])}"],
        ["fuse per submap (s)", fmt(doc["timing"]["s_per_submap_fuse"])],
        ["query per submap (ms)", fmt(doc["timing"]["ms_per_submap_query"])],
    ]  # fmt: skip
    loop_rows = [
        [d["from"], d["to"], f"{d['frames'][0]} - {d['frames'][1]}", fmt(d["score"]),
         fmt(d["inliers"]), {True: "true", False: "FALSE"}.get(d.get("true"), "-"),
         "rejected" if d["rejected"] else "kept"]
        for d in doc["loops"]
    ]  # fmt: skip
    title = f"semloc loop: {seq.info.name}"
    parts = [
        *html_head(title),
        f"<p>{doc['frames']} frames cut into {doc['submaps']} submaps; each submap is "
        "queried against the earlier ones (its recent neighbours in time left out). "
        "Accepted loops enter the pose graph with a robust kernel.</p>",
        _html_table(["", "value"], rows),
        "<h2>Trajectory (top-down)</h2>",
        _img(png, "trajectory before and after loop closure"),
        "<h2>Loops</h2>",
        _html_table(
            ["query", "match", "frames", "overlap", "inliers", "truth", "graph"], loop_rows
        ),
        "</body></html>",
    ]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(parts))
