"""``semloc bench register``: global registration of a revisit, against direct correlation.

Two simulated scans of one room, each in its own frame (random yaw and translation), no
initial guess. The fast path is :func:`semloc.matching.register.register`: the source's
top-down maps turned through every yaw step and correlated with the target's over all
translations by FFT, and the share of the source on the target's footprint (V) the same
way. The reference computes the same scores the plain way, as a sum of the target's maps
(and footprint) shifted under every occupied source cell, for a few yaws (its time for
all yaws is extrapolated); both give the same scores, which the run checks.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..geometry import pose_error
from ..matching.register import (
    RegisterConfig,
    Source,
    _prepare,
    correlation_scores,
    register,
    seen_scores,
)
from .icp import revisit_pair


def direct_scores(g, yaw: float) -> np.ndarray:
    """S (H, W) for one yaw by direct circular correlation (the reference)."""
    Q = g.source.maps(yaw, g.shape)
    S = np.zeros(g.shape, np.float64)
    for ch in range(Q.shape[0]):
        rows, cols = np.nonzero(Q[ch])
        D = g.D[ch].astype(np.complex128)
        for r, c in zip(rows, cols):
            # S[k] += Re(conj(Q[n]) D[n + k]) for every shift k
            S += (np.conj(Q[ch, r, c]) * np.roll(D, (-r, -c), axis=(0, 1))).real
    return S


def direct_seen(g, yaw: float) -> np.ndarray:
    """V (H, W) for one yaw by direct circular correlation (the reference)."""
    import scipy.fft as sfft

    F = sfft.irfft2(g.FS, s=g.shape).astype(np.float64)
    small = g.source.occupied_map(yaw)
    V = np.zeros(g.shape, np.float64)
    for r, c in zip(*np.nonzero(small)):
        V += float(small[r, c]) * np.roll(F, (-r, -c), axis=(0, 1))
    return V


def run(repeats: int = 3, seed: int = 0, reference_yaws: int = 2) -> dict[str, Any]:
    """Time ``repeats`` registrations of one revisit pair, and the reference on
    ``reference_yaws`` yaws (extrapolated to all)."""
    (pa, la), (pb, lb), truth = revisit_pair(seed)
    config = RegisterConfig()
    register(pa[:50], la[:50], pb[:50], lb[:50])  # warm-up: imports
    times, errors = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        hyps = register(pa, la, pb, lb, config=config)
        times.append(time.perf_counter() - t0)
        # the decision refines every hypothesis: the closest one is what counts
        errs = [pose_error(h.pose, truth) for h in hyps] or [(math.inf, math.inf)]
        errors.append(min(errs, key=lambda e: (e[0] > 10.0 or e[1] > 0.5, e[1])))
    fast = float(np.median(times))
    g = _prepare(Source(pa, la, None, config), np.asarray(pb, float), np.asarray(lb, np.int64))
    n_yaws = len(np.arange(0.0, 360.0, config.yaw_step))  # as register() tries
    yaws = np.radians(np.arange(reference_yaws) * (360.0 / max(reference_yaws, 1)))
    t0 = time.perf_counter()
    ref = [direct_scores(g, float(y)) for y in yaws]
    ref_seen = [direct_seen(g, float(y)) for y in yaws] if config.seen_hypotheses else []
    ref_s = (time.perf_counter() - t0) / max(reference_yaws, 1) * n_yaws
    fft = correlation_scores(g, yaws)
    diff = max((float(np.abs(f - r).max()) for f, r in zip(fft, ref)), default=0.0)
    seen = seen_scores(g, yaws) if config.seen_hypotheses else []
    seen_diff = max((float(np.abs(f - r).max()) for f, r in zip(seen, ref_seen)), default=0.0)
    rot, tr = np.asarray(errors).max(axis=0)
    return {
        "points": [len(pa), len(pb)],
        "grid": list(g.shape),
        "yaws": n_yaws,
        "repeats": repeats,
        "ms_per_registration": round(1000 * fast, 2),
        "reference_ms": round(1000 * ref_s, 1),
        "reference_yaws_timed": reference_yaws,
        "speedup_vs_reference": round(ref_s / fast, 1),
        "max_score_difference": float(f"{diff:.3g}"),
        "max_seen_difference": float(f"{seen_diff:.3g}"),
        "hypotheses": config.hypotheses,
        "seen_hypotheses": config.seen_hypotheses,
        "closest_hypothesis_error": {"rotation_deg": round(float(rot), 3),
                                  "translation_m": round(float(tr), 4)},
    }  # fmt: skip
