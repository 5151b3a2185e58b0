"""``semloc bench loop``: loop closure on a simulated trajectory, and the cost of adding
and querying a submap when the store already holds many.

Two parts:

* **The sequence.** ``semloc loop`` on a simulated trajectory (rendered into a temporary
  folder with :mod:`semloc.sim.sequence`, or ``--sequence PATH``): loop precision and
  recall against sim.json, ATE before and after, seconds per submap to build (cloud,
  fusion, description: ``s_per_submap_fuse``) and milliseconds per submap to query and
  store it (``ms_per_submap_query``, alignment included).
* **A 30-frame submap** built from the sequence's first 30 frames (``frames_30_fuse_s``,
  wall and CPU seconds).
* **The store at scale.** One submap of that run is added and queried (retrieval,
  alignment of the candidates, the loop constraint) against a store holding ``--stored``
  submaps: synthetic places (:func:`semloc.bench.synth.synthetic_places`), whose clouds
  are those of the run's submaps, reused. ``ms_per_submap_query_at_scale`` is the
  median over ``--queries`` queries; ``ms_ranking_at_scale`` is the retrieval alone right
  after an add (wall and CPU), against a reference that rebuilds the retrieval index
  from all stored places for every query (a store without incremental statistics).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def small_sequence_config(seed: int = 0):
    """A short simulated trajectory: 3 rooms (one twin pair), 2 revisits."""
    from ..sim.sequence import SequenceConfig

    return SequenceConfig(rooms=3, twins=1, revisits=2, seed=seed)


def _scale(built: list, stored: int, queries: int, seed: int) -> dict[str, Any]:
    from dataclasses import replace

    from ..loop.recognise import RecogniseConfig, SubmapStore, recognise
    from ..matching.index import PlaceIndex
    from .synth import synthetic_places

    store = SubmapStore()
    clouds = [store.labelled_cloud(b.points, b.labels) for b in built]
    arrays = synthetic_places(stored, seed=seed, prefix="bench")
    t0 = time.perf_counter()
    store.add_many(
        (p.scan, p, clouds[i % len(clouds)], np.eye(4), p.place_id) for i, p in enumerate(arrays)
    )
    fill_s = time.perf_counter() - t0
    match = RecogniseConfig().match
    times, cpu_times, rank_times, ref_times, rank_cpu = [], [], [], [], []
    for k in range(queries):
        b = built[k % len(built)]
        q = replace(b.place, scan=f"{b.name}-q{k}", place=None)
        qc = clouds[k % len(clouds)]
        t0, c0 = time.perf_counter(), time.process_time()
        recognise(q, qc, store)
        store.add(q.scan, q, qc, b.anchor_pose)
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        store.index.scores(q, match)  # ranking alone, right after an add
        rank_times.append(time.perf_counter() - t0)
        rank_cpu.append(time.process_time() - c0)
        store.add(f"{q.scan}-again", q, qc, b.anchor_pose)
        t0 = time.perf_counter()
        PlaceIndex.from_places(store.places).scores(q, match)  # the reference
        ref_times.append(time.perf_counter() - t0)
    rank, ref = statistics.median(rank_times), statistics.median(ref_times)
    return {
        "stored": stored,
        "fill_s": round(fill_s, 2),
        "ms_per_submap_query_at_scale": round(1000 * statistics.median(times), 1),
        "ms_per_submap_query_at_scale_cpu": round(1000 * statistics.median(cpu_times), 1),
        "ms_ranking_at_scale": round(1000 * rank, 1),
        "ms_ranking_at_scale_cpu": round(1000 * statistics.median(rank_cpu), 1),
        "reference_ms_ranking": round(1000 * ref, 1),
        "speedup_vs_reference": round(ref / rank, 1) if rank > 0 else None,
    }


def run(
    sequence: str | Path | None = None,
    *,
    stored: int = 10_000,
    queries: int = 5,
    seed: int = 0,
    workers: int = 2,
    report=None,
) -> dict[str, Any]:
    """The benchmark document (module docstring)."""
    from ..loop.closer import LoopConfig
    from ..loop.run import run_sequence

    say = report or (lambda line: None)
    built: list = []
    with tempfile.TemporaryDirectory(prefix="semloc-bench-loop-") as tmp:
        if sequence is None:
            from ..sim.sequence import generate_sequence

            sequence = Path(tmp) / "sequence"
            t0 = time.perf_counter()
            generate_sequence(sequence, small_sequence_config(seed), workers=workers)
            say(f"rendered the trajectory in {time.perf_counter() - t0:.0f} s")
        doc = run_sequence(sequence, LoopConfig(), out=Path(tmp) / "out", on_submap=built.append)
        thirty = _thirty_frames(Path(sequence))
    ev = doc.get("evaluation") or {}
    out: dict[str, Any] = {
        "precision": ev.get("precision"),
        "recall": ev.get("recall"),
        "ate_before": doc["ate_before"],
        "ate_after": doc["ate_after"],
        "ms_per_submap_query": doc["timing"]["ms_per_submap_query"],
        "s_per_submap_fuse": doc["timing"]["s_per_submap_fuse"],
        "frames": doc["frames"],
        "submaps": doc["submaps"],
        "loops": len(doc["loops"]),
        "precision_pose": ev.get("precision_pose"),
        "revisits": ev.get("revisits"),
        "revisits_found": ev.get("revisits_found"),
        "rpe_before": doc["rpe_before"],
        "rpe_after": doc["rpe_after"],
        "segment_s": doc["timing"]["segment_s"],
        "s_per_submap_fuse_cpu": doc["timing"]["s_per_submap_fuse_cpu"],
        "ms_per_submap_query_cpu": doc["timing"]["ms_per_submap_query_cpu"],
    }
    out.update(thirty)
    if stored > 0 and built:
        say(f"store at scale: {stored} submaps")
        out.update(_scale(built, stored, queries, seed))
    return out


def _thirty_frames(path: Path) -> dict[str, Any]:
    """Build one submap from the sequence's first 30 frames (cloud, fusion, description;
    frames read and segmented beforehand): wall and CPU seconds, best of 2."""
    from ..loop.build import build_submap
    from ..loop.run import FrameReader
    from ..loop.sequence import read_sequence

    seq = read_sequence(path)
    reader = FrameReader(seq, "sim")
    frames = [reader.frame(i) for i in range(min(30, len(seq)))]
    best = None
    for _ in range(2):
        b = build_submap("bench", frames, seq.info.intrinsics or {}, up_world=seq.up)
        if best is None or b.seconds < best.seconds:
            best = b
    assert best is not None
    return {
        "frames_30_fuse_s": round(best.seconds, 3),
        "frames_30_fuse_cpu_s": round(best.cpu_seconds, 3),
        "frames_30_points": len(best.points),
    }
