"""``semloc bench query --dense``: the decision the labelled clouds make, timed per query.

A database of N scans: simulated rooms (point-sampled, each rescanned, with their
labelled clouds stored as ``db add`` stores them) filled up to N with synthetic
descriptor-only scans (no cloud: they take part in the ranking, never in the
alignment). Each query is a held-out rescan of a stored room. The same queries run
twice in the same process:

- **this path**: the database's prepared-cloud cache (each stored cloud decoded and
  prepared for ICP once per process, least recently used out, with what the global
  registration derives from it), ICP's nearest-neighbour search by hashed cubes
  (:mod:`semloc.geometry.nearest`, with numba), the candidates screened on the
  matcher's threads, and the full ICP resumed at the screen's last radius
  (``align.resume``);
- **the reference**: the earlier path, every candidate's cloud decoded and prepared
  again for each query (as it was read again from its scan folder), every
  nearest-neighbour search by the 4-D KD-tree, one candidate after the other, and the
  full ICP through all its stages.

Both decisions are compared query by query (``same_decisions``). Times are wall and
process CPU (``*_cpu_ms``: other jobs on the machine inflate the wall time); this path
runs the queries twice, ``p50_ms`` being the second pass (every candidate's cloud
prepared: the steady state of a long-running process) and ``first_p50_ms`` the first
(clouds prepared as the queries meet them).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from ..database import PlaceDatabase, prepared_cloud
from ..describe import describe_cloud
from ..geometry.nearest import kdtree_only
from ..matching.config import DEFAULT
from ..matching.matcher import Matcher
from ..sim.dataset import SimConfig, simulate
from .synth import synthetic_places

log = logging.getLogger(__name__)

# the reference makes the default decision (with the KD-tree, no cloud kept, one thread,
# every stage of the full ICP)
REFERENCE = DEFAULT.updated({"align": {"resume": False}})


def _sim_places(rooms: int, seed: int):
    """(places, clouds) of ``rooms`` simulated rooms, 3 scans each (point-sampled)."""
    places, clouds = [], []
    for s in simulate(SimConfig(rooms=rooms, scans=3, seed=seed, once=0.0)):
        p, _ = describe_cloud(s.points, s.labels, scan=s.name, place=s.place, up=[0, 0, 1])
        places.append(p)
        clouds.append((np.asarray(s.points, np.float64), np.asarray(s.labels, np.int64)))
    return places, clouds


def bench_dense_size(
    n: int,
    places: Sequence[Any],
    clouds: Sequence[tuple[np.ndarray, np.ndarray]],
    queries: Sequence[int],
    workdir: Path,
    seed: int,
    report: Callable[[str], None],
) -> dict[str, Any]:
    """One database size: build it, then time this path and the reference per query."""
    held = set(queries)
    stored = [i for i in range(len(places)) if i not in held]
    path = workdir / f"dense-{n}.db"
    t = time.perf_counter()
    with PlaceDatabase.open(path, create=True) as db:
        db.add(
            [places[i] for i in stored],
            clouds={places[i].scan: clouds[i] for i in stored},
        )
        if n > len(stored):
            db.add_arrays(synthetic_places(n - len(stored), seed=seed, prefix="filler"))
    build_s = time.perf_counter() - t
    report(f"{n} scans: built in {build_s:.1f} s; {len(queries)} queries, two paths")
    qclouds = {i: prepared_cloud(*clouds[i]) for i in queries}
    row: dict[str, Any] = {"scans": n, "clouds": len(stored), "queries": len(queries),
                           "build_s": round(build_s, 2)}  # fmt: skip
    decisions: dict[str, list] = {}
    runs = (("first_", DEFAULT, True), ("", DEFAULT, True), ("reference_", REFERENCE, False))
    engines = {"first_": nullcontext, "": nullcontext, "reference_": kdtree_only}
    with PlaceDatabase.open(path) as db:
        db.index()
        for label, config, keep_cache in runs:
            matcher = Matcher(config, threads=1 if label == "reference_" else None)
            times, cpu, out = [], [], []
            for i in queries:
                if not keep_cache:
                    db._clouds.clear()  # the earlier path prepared every cloud per query
                t, c = time.perf_counter(), time.process_time()
                with engines[label]():
                    m = db.match(places[i], matcher, query_cloud=qclouds[i])
                times.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
                out.append((m.accepted, m.scan))
            decisions[label] = out
            for key, values in (("ms", times), ("cpu_ms", cpu)):
                row[f"{label}p50_{key}"] = round(float(np.percentile(values, 50)) * 1e3, 1)
                row[f"{label}p90_{key}"] = round(float(np.percentile(values, 90)) * 1e3, 1)
            right = sum(ok and scan is not None and places[i].place_id in scan
                        for (ok, scan), i in zip(out, queries))  # fmt: skip
            row[f"{label}accepted_right"] = int(right)
    row["same_decisions"] = sum(a == b for a, b in zip(decisions[""], decisions["reference_"]))
    row["same_decisions_first"] = sum(
        a == b for a, b in zip(decisions["first_"], decisions["reference_"])
    )
    row["speedup_vs_reference"] = round(row["reference_p50_ms"] / max(row["p50_ms"], 1e-9), 2)
    return row


def run_dense_bench(
    sizes: Sequence[int] = (1000, 10_000),
    queries: int = 20,
    rooms: int = 30,
    seed: int = 0,
    *,
    workdir: str | os.PathLike[str] | None = None,
    report: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """``{"bench": "query-dense", "results": [row per size], ...}`` (see the module doc)."""
    report = report or log.info
    report(f"simulating {rooms} rooms x 3 scans")
    places, clouds = _sim_places(rooms, seed)
    rng = np.random.default_rng(seed)
    # one held-out rescan per room (its place keeps two stored scans), up to `queries`
    by_place: dict[str, list[int]] = {}
    for i, p in enumerate(places):
        by_place.setdefault(p.place_id, []).append(i)
    picks = [int(rng.choice(v)) for v in by_place.values() if len(v) > 1]
    picks = sorted(rng.permutation(picks)[:queries].tolist())
    results = []
    with tempfile.TemporaryDirectory(prefix="semloc-bench-", dir=workdir) as tmp:
        for n in sizes:
            results.append(bench_dense_size(int(n), places, clouds, picks, Path(tmp), seed, report))
    return {
        "bench": "query-dense",
        "seed": seed,
        "rooms": rooms,
        "cpus": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "results": results,
    }


__all__ = ["REFERENCE", "bench_dense_size", "run_dense_bench"]
