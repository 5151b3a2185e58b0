"""``semloc bench describe``: describe a large labelled cloud, against a reference.

The reference is the straightforward implementation of the same stage: exact KD-tree
linking (all pairs within the distance), geometry computed object by object in a Python
loop, and BoSWP by a double loop over object pairs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..describe import DescribeConfig, describe_cloud
from ..labels import N_WORDS, labels_to_words
from ..objects import ObjectConfig, _components, resolve_params
from ..types import Objects


def bench_cloud(n_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A labelled cloud of about ``n_points`` points: a simulated room scanned densely.

    Returns points (N, 3) float64 and labels (N,) sunrgbd37 ids.
    """
    from ..sim.dataset import bench_room_cloud

    return bench_room_cloud(n_points, seed)


def reference_describe(points: np.ndarray, labels: np.ndarray) -> tuple[int, np.ndarray]:
    """The straightforward version: exact linking, per-object loops. Returns (M, boswp)."""
    words = labels_to_words(labels)
    distance, min_points, _ = resolve_params(points, ObjectConfig())
    objs_w, objs_c, objs_r = [], [], []
    for w in np.unique(words[words >= 0]):
        idx = np.flatnonzero(words == w)
        if len(idx) < min_points:
            continue
        comp = _components(points[idx], distance)
        for c in np.unique(comp):
            member = points[idx[comp == c]]
            if len(member) < min_points:
                continue
            mean = member.mean(axis=0)
            _, axes = np.linalg.eigh(np.cov((member - mean).T, bias=True))
            proj = (member - mean) @ axes
            lo, hi = proj.min(axis=0), proj.max(axis=0)
            objs_w.append(int(w))
            objs_c.append(mean + axes @ ((lo + hi) / 2))
            objs_r.append(float((hi - lo).max() / 2))
    boswp = np.zeros((N_WORDS, N_WORDS), dtype=np.int64)
    for a in range(len(objs_w)):
        for b in range(len(objs_w)):
            if a != b and np.linalg.norm(objs_c[b] - objs_c[a]) <= objs_r[a]:
                boswp[objs_w[a], objs_w[b]] += 1
    return len(objs_w), boswp


def run(n_points: int = 1_000_000, repeats: int = 3, seed: int = 0) -> dict[str, Any]:
    """Time ``describe_cloud`` (best of ``repeats``) and the reference once."""
    points, labels = bench_cloud(n_points, seed)
    describe_cloud(points[:1000], labels[:1000])  # warm imports
    times = []
    place = None
    for _ in range(repeats):
        t = time.perf_counter()
        place, _ = describe_cloud(points, labels, config=DescribeConfig())
        times.append(time.perf_counter() - t)
    t = time.perf_counter()
    ref_objects, ref_boswp = reference_describe(points, labels)
    ref_s = time.perf_counter() - t
    assert place is not None
    best = min(times)
    objects: Objects = place.objects
    return {
        "bench": "describe",
        "points": len(points),
        "objects": len(objects),
        "pairs": int(place.boswp.sum()),
        "seconds": round(best, 3),
        "seconds_all": [round(x, 3) for x in times],
        "points_per_s": round(len(points) / best),
        "reference_seconds": round(ref_s, 3),
        "reference_objects": ref_objects,
        "reference_pairs": int(ref_boswp.sum()),
        "speedup_vs_reference": round(ref_s / best, 2),
        "params": place.params,
    }
