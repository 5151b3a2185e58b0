"""``semloc bench crf``: the k-NN CRF on a densely simulated room, against a dense reference.

The cloud is :func:`semloc.bench.describe.bench_cloud` (a simulated room sampled to the
requested size). Its fused probabilities are synthetic: every point was seen by 10
frames, each giving its class 0.6 and the rest evenly, and 10% of the points, drawn at
random, were given a wrong class. Colours come from the class with
a little noise. The CRF runs on the whole cloud (timed, with its stages), and on a
random subset of ``reference_points`` both the CRF and a straightforward reference run:
neighbours from the full distance matrix, a Python loop over the pairs for the kernels,
segments by a union-find over the pairs, the mean field as a dense (n, n) matrix
product over all 37 classes for every iteration. The two must give the same labels (the
CRF as configured, which may stop early, and the CRF run for every iteration, whose
probabilities are compared too); the speedup is measured on that subset. With numba
the CRF runs on its compiled kernels; the whole cloud is then also run on the
numpy/scipy path (the CRF without numba), and the two are compared.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from ..regularise import kernels
from ..regularise.crf import (
    COMPILED_MIN_POINTS,
    CrfConfig,
    crf_regularise,
    estimate_normals,
    from_per_observation,
    per_observation_log,
)

C = 37


def bench_inputs(n_points: int, seed: int = 0):
    """(points (N, 3), probs (N, 37) float32, counts (N,), colors (N, 3) uint8, truth (N,)
    0-based classes) of the module docstring."""
    from .describe import bench_cloud

    points, labels = bench_cloud(n_points, seed)
    rng = np.random.default_rng(seed)
    truth = np.clip(labels.astype(np.int64) - 1, 0, C - 1)
    n = len(points)
    given = truth.copy()
    wrong = rng.random(n) < 0.1
    given[wrong] = (truth[wrong] + 1 + rng.integers(0, C - 1, wrong.sum())) % C
    per = np.full((n, C), 0.4 / (C - 1), np.float32)
    per[np.arange(n), given] = 0.6
    counts = np.full(n, 10, np.int32)
    probs = from_per_observation(np.log(per), counts)
    palette = rng.integers(30, 226, (C, 3))
    colors = np.clip(palette[truth] + rng.normal(0, 6, (n, 3)), 0, 255).astype(np.uint8)
    return points, probs, counts, colors, truth


def reference_crf(points, probs, counts, colors, config: CrfConfig) -> np.ndarray:
    """The same CRF done directly (module docstring): (n, 37) probabilities."""
    n = len(points)
    p = np.asarray(points, np.float32).astype(np.float64)  # the CRF's float32 coordinates
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
    np.fill_diagonal(d2, np.inf)
    nb = np.argsort(d2, axis=1, kind="stable")[:, : config.k]
    spacing = float(np.median(np.sqrt(d2[np.arange(n), nb[:, 0]])))
    normals = estimate_normals(p, config.normal_cell * spacing)
    theta_p = config.position_scale * spacing
    W = np.zeros((n, n))
    col = colors.astype(np.float64)
    for i in range(n):
        for j in nb[i]:
            dp2 = d2[i, j]
            dc2 = float(((col[i] - col[j]) ** 2).sum())
            cos = min(1.0, abs(float(normals[i] @ normals[j])))
            dn2 = 2.0 * (1.0 - cos)
            app = np.exp(-dp2 / (2 * theta_p**2) - dc2 / (2 * config.theta_color**2))
            smooth = np.exp(-dp2 / (2 * theta_p**2) - dn2 / (2 * config.theta_normal**2))
            W[i, j] += (config.w_app * app + config.w_smooth * smooth) / config.k
    if config.w_segment > 0:
        W += config.w_segment * reference_segments(d2, nb, normals, col, spacing, config)
    u = per_observation_log(probs, counts).astype(np.float64) * config.unary_weight
    q = np.exp(u - u.max(axis=1, keepdims=True))
    q /= q.sum(axis=1, keepdims=True)
    logits = u
    for _ in range(config.iterations):
        logits = u + W @ (q * (counts > 0)[:, None])
        q = np.exp(logits - logits.max(axis=1, keepdims=True))
        q /= q.sum(axis=1, keepdims=True)
    return from_per_observation(logits.astype(np.float32), counts)


def reference_segments(d2, nb, normals, col, spacing, config: CrfConfig) -> np.ndarray:
    """The segment term's weights done directly: union-find over the k-NN pairs that
    pass the segment tests, then ``1 / (|S| - 1)`` between every two points of a segment
    of at least ``segment_min_points``. d2: (n, n) squared distances; nb: (n, k); normals,
    col: (n, 3). Returns (n, n) float64."""
    n = len(nb)
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in nb[i]:
            near = np.sqrt(d2[i, j]) <= config.segment_distance * spacing
            flat = abs(float(normals[i] @ normals[j])) >= config.segment_normal
            same = float(np.sqrt(((col[i] - col[j]) ** 2).sum())) <= config.segment_color
            if near and flat and same:
                parent[root(i)] = root(j)
    roots = np.array([root(i) for i in range(n)])
    S = np.zeros((n, n))
    for r in np.unique(roots):
        members = np.flatnonzero(roots == r)
        if len(members) >= config.segment_min_points:
            S[np.ix_(members, members)] = 1.0 / (len(members) - 1)
    np.fill_diagonal(S, 0.0)
    return S


def run(
    n_points: int = 1_000_000,
    reference_points: int = 2000,
    seed: int = 0,
    config: CrfConfig | None = None,
    fallback: bool = True,
) -> dict[str, Any]:
    """The benchmark document: seconds for the whole cloud (and per stage, after a
    warm-up on 20,000 points that loads the compiled kernels), label accuracy before and
    after, the agreement with the numpy/scipy path on the whole cloud (``fallback``,
    when the compiled kernels are in use) and the speedup over the reference on
    ``reference_points`` points."""
    cfg = config or CrfConfig()
    points, probs, counts, colors, truth = bench_inputs(n_points, seed)
    # once per process: import numba and load (or, the first time, compile) the kernels
    t = time.perf_counter()
    warm = bench_inputs(2 * COMPILED_MIN_POINTS, seed + 2)
    crf_regularise(warm[0], warm[1], warm[2], warm[3], None, cfg)
    warmup = time.perf_counter() - t
    stages: dict[str, list[float]] = {}
    t = time.perf_counter()
    cpu = time.process_time()
    out, facts = crf_regularise(points, probs, counts, colors, None, cfg, stages)
    seconds = time.perf_counter() - t
    cpu_s = time.process_time() - cpu
    doc: dict[str, Any] = {
        "points": len(points),
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu_s, 3),
        "points_per_second": round(len(points) / seconds),
        "compiled_kernels": kernels.compiled(),
        "warmup_seconds": round(warmup, 3),
        "stage_seconds": {k: round(v[0], 3) for k, v in stages.items()},
        "stage_cpu_seconds": {k: round(v[1], 3) for k, v in stages.items()},
        "active_classes": facts.get("active_classes"),
        "iterations": facts.get("iterations"),
        "segments": facts.get("segments"),
        "accuracy_before": round(float((probs.argmax(1) == truth).mean()), 4),
        "accuracy_after": round(float((out.argmax(1) == truth).mean()), 4),
    }
    if fallback and kernels.compiled():
        # the same CRF on the numpy/scipy path (what runs without numba)
        t = time.perf_counter()
        cpu = time.process_time()
        with kernels.numpy_only():
            slow, _ = crf_regularise(points, probs, counts, colors, None, cfg)
        doc.update(
            {
                "fallback_seconds": round(time.perf_counter() - t, 3),
                "fallback_cpu_seconds": round(time.process_time() - cpu, 3),
                "labels_agree_with_fallback": round(
                    float((slow.argmax(1) == out.argmax(1)).mean()), 6
                ),
                "max_probability_difference_fallback": float(f"{np.abs(slow - out).max():.2g}"),
            }
        )
        del slow
    if reference_points:
        rng = np.random.default_rng(seed + 1)
        m = min(reference_points, len(points))
        sub = np.sort(rng.choice(len(points), m, replace=False))
        args = (points[sub], probs[sub], counts[sub], colors[sub])
        t = time.perf_counter()
        mine, facts_sub = crf_regularise(*args, None, cfg)
        t_mine = time.perf_counter() - t
        t = time.perf_counter()
        ref = reference_crf(*args, cfg)
        t_ref = time.perf_counter() - t
        # the reference runs every iteration: so does this comparison of probabilities
        same, _ = crf_regularise(*args, None, replace(cfg, tolerance=None))
        doc.update(
            {
                "reference_points": m,
                "reference_seconds": round(t_ref, 3),
                "crf_seconds_same_points": round(t_mine, 4),
                "speedup_vs_reference": round(t_ref / t_mine, 1),
                "labels_agree_with_reference": round(
                    float((mine.argmax(1) == ref.argmax(1)).mean()), 4
                ),
                "labels_agree_with_reference_all_iterations": round(
                    float((same.argmax(1) == ref.argmax(1)).mean()), 4
                ),
                "max_probability_difference_all_iterations": round(
                    float(np.abs(same - ref).max()), 4
                ),
                "reference_iterations_run": facts_sub.get("iterations"),
            }
        )
    return doc
