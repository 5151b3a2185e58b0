"""``semloc bench icp``: pose refinement of a revisit, against a straightforward ICP.

Two simulated scans of one room (different coverage, pose and noise); ICP starts from the
true relative pose perturbed by a few degrees and decimetres, as the object-centre RANSAC
leaves it. The fast path is :func:`semloc.matching.icp.icp` (one 4-D KD-tree whose fourth
coordinate is the label, a fixed subset of source points, normals only where needed);
the reference does the same point-to-plane Gauss-Newton with every source point, one
KD-tree per label and every target normal computed up front.

``nearest``: the question ICP asks most, the nearest same-label target point within a
stage's radius for 1,500 moved source points, as ICP asks it
(:meth:`semloc.matching.icp.LabelledCloud.nearest`: with numba, the hash of cubes of
:mod:`semloc.geometry.nearest`), against the 4-D KD-tree on the same
points (best of 50 calls each, and whether every answer is the same).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..geometry import estimate_normals, pose_error, rigid, so3_exp, transform, voxel_indices
from ..geometry.nearest import compiled
from ..geometry.normals import numpy_only
from ..matching.icp import IcpConfig, LabelledCloud, _step, icp, numpy_step


def revisit_pair(seed: int = 0) -> tuple[tuple, tuple, np.ndarray]:
    """((points, labels) of scan a, (points, labels) of scan b, true pose a -> b)."""
    from ..sim import SimConfig, simulate

    cfg = SimConfig(rooms=1, scans=2, seed=seed, twins=0.0, once=0.0, kinds=("office",))
    a, b = list(simulate(cfg))[:2]
    truth = b.pose @ np.linalg.inv(a.pose)
    return (a.points, a.labels), (b.points, b.labels), truth


def reference_icp(src, src_lab, dst, dst_lab, init, config: IcpConfig) -> np.ndarray:
    """Point-to-plane ICP, the plain way: all source points, a tree per label."""
    from scipy.spatial import cKDTree

    ks, kd = voxel_indices(src, config.voxel), voxel_indices(dst, config.voxel)
    sp, sl = np.asarray(src, float)[ks], src_lab[ks]
    dp, dl = np.asarray(dst, float)[kd], dst_lab[kd]
    with numpy_only():
        normals = estimate_normals(dp, 12)
    trees = {int(v): (cKDTree(dp[dl == v]), np.flatnonzero(dl == v)) for v in np.unique(dl)}
    T = np.asarray(init, float).copy()
    up = np.array([0.0, 0.0, 1.0])
    for radius in config.radii:
        for _ in range(config.iterations):
            x = transform(T, sp)
            q = np.full_like(x, np.nan)
            n = np.full_like(x, np.nan)
            for v, (tree, idx) in trees.items():
                sel = np.flatnonzero(sl == v)
                if sel.size == 0:
                    continue
                d, j = tree.query(x[sel], distance_upper_bound=radius)
                ok = np.isfinite(d)
                q[sel[ok]] = dp[idx[j[ok]]]
                n[sel[ok]] = normals[idx[j[ok]]]
            ok = np.isfinite(q[:, 0])
            if ok.sum() < config.min_pairs:
                break
            with numpy_step():
                delta = _step(x[ok], q[ok], n[ok], config.huber, config.dof, up)
            T = rigid(so3_exp(delta[:3]), delta[3:]) @ T
            if np.linalg.norm(delta) < config.tol:
                break
    return T


def run(repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """Time ``repeats`` refinements (each from another perturbed start) both ways."""
    (pa, la), (pb, lb), truth = revisit_pair(seed)
    rng = np.random.default_rng(seed)
    starts = [
        rigid(so3_exp(np.array([0.0, 0.0, rng.uniform(-3, 3) * np.pi / 180])),
              rng.normal(0, 0.1, 3) * [1, 1, 0.2]) @ truth
        for _ in range(repeats)
    ]  # fmt: skip
    config = IcpConfig()
    LabelledCloud(pa[:10], la[:10])  # warm-up: imports
    fast_t, ref_t, fast_e, ref_e, start_e = [], [], [], [], []
    for init in starts:
        t0 = time.perf_counter()
        res = icp(LabelledCloud(pa, la, config.voxel), LabelledCloud(pb, lb, config.voxel), init)
        fast_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        T_ref = reference_icp(pa, la, pb, lb, init, config)
        ref_t.append(time.perf_counter() - t0)
        fast_e.append(pose_error(res.pose, truth))
        ref_e.append(pose_error(T_ref, truth))
        start_e.append(pose_error(init, truth))
    fast_e, ref_e, start_e = map(np.asarray, (fast_e, ref_e, start_e))
    f, r = float(np.median(fast_t)), float(np.median(ref_t))
    near = bench_nearest(LabelledCloud(pa, la, config.voxel),
                         LabelledCloud(pb, lb, config.voxel), starts[0], seed)  # fmt: skip
    return {
        "points": [len(pa), len(pb)],
        "repeats": repeats,
        "ms_per_refinement": round(1000 * f, 2),
        "reference_ms": round(1000 * r, 2),
        "speedup_vs_reference": round(r / f, 2),
        "start_error": {"rotation_deg_max": round(float(start_e[:, 0].max()), 3),
                        "translation_m_max": round(float(start_e[:, 1].max()), 4)},
        "error": {"rotation_deg_max": round(float(fast_e[:, 0].max()), 4),
                  "translation_m_max": round(float(fast_e[:, 1].max()), 4)},
        "reference_error": {"rotation_deg_max": round(float(ref_e[:, 0].max()), 4),
                            "translation_m_max": round(float(ref_e[:, 1].max()), 4)},
        "nearest": near,
    }  # fmt: skip


def _best_ms(f, calls: int) -> float:
    best = float("inf")
    for _ in range(calls):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def bench_nearest(
    source: LabelledCloud,
    target: LabelledCloud,
    pose: np.ndarray,
    seed: int = 0,
    radii: tuple[float, ...] = (0.4, 0.2, 0.1, 0.05),
    samples: int = 1500,
    calls: int = 50,
) -> dict[str, Any]:
    """Nearest same-label queries of ``samples`` source points moved by ``pose`` (4, 4),
    per radius: ICP's path against the 4-D KD-tree (module doc)."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(source), min(samples, len(source)), replace=False)
    x, lab = transform(pose, source.points[pick]), source.labels[pick]
    lifted = target._lift(x, lab)
    rows = []
    for radius in radii:
        d, j = target.nearest(x, lab, radius)  # builds what the path keeps
        kd_d, kd_j = target.tree.query(target._lift(x, lab), distance_upper_bound=radius)
        fast = _best_ms(lambda r=radius: target.nearest(x, lab, r), calls)
        ref = _best_ms(lambda r=radius: target.tree.query(lifted, distance_upper_bound=r), calls)
        same = np.array_equal(j, kd_j) and np.array_equal(np.isinf(d), np.isinf(kd_d))
        rows.append({
            "radius": radius,
            "found": round(float(np.isfinite(d).mean()), 3),
            "us_per_point": round(1000 * fast / len(x), 3),
            "kdtree_us_per_point": round(1000 * ref / len(x), 3),
            "speedup_vs_kdtree": round(ref / fast, 2),
            "same_answers": bool(same),
        })  # fmt: skip
    return {"engine": "numba" if compiled() else "kdtree", "points": len(x), "radii": rows}
