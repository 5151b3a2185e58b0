"""``semloc bench register``: global registration of a revisit, against direct correlation.

Two simulated scans of one room, each in its own frame (random yaw and translation), no
initial guess. The fast path is :func:`semloc.matching.register.register`: the source's
top-down maps turned through every yaw step and correlated with the target's over all
translations by FFT, and the share of the source on the target's footprint (V) the same
way. The reference computes the same scores the plain way, as a sum of the target's maps
(and footprint) shifted under every occupied source cell, for a few yaws (its time for
all yaws is extrapolated); both give the same scores, which the run checks.

With ``--partial N`` it also registers N pairs of partial views (:func:`partial_views`):
how many get a hypothesis within 5 degrees and 30 cm of the truth from the plain
correlation alone, and with the footprint-judged hypothesis added.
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
    prepare_registration,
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


_KINDS = ("bedroom", "office", "kitchen", "living_room")


def partial_views(seed: int, share: float = 0.58, density: float = 400.0):
    """Two views of one simulated room (kind by ``seed``), each keeping ``share`` of its
    width from opposite ends (0.58: they share a 16% strip), the second moved by a
    random yaw and shift: (source points (N, 3), labels (N,), target points (M, 3),
    labels (M,), the true pose (4, 4) source -> target)."""
    from ..geometry import rigid, so3_exp, transform
    from ..sim.scan import sample_surfaces
    from ..sim.scene import make_room

    rng = np.random.default_rng(seed)
    room = make_room(rng, _KINDS[seed % len(_KINDS)])
    s = sample_surfaces(room, rng, density)
    P, L = np.asarray(s.points, float), np.asarray(s.labels).astype(np.int64)
    a, b = P[:, 0] <= share * room.size[0], P[:, 0] >= (1 - share) * room.size[0]
    yaw = so3_exp(np.array([0.0, 0.0, math.radians(rng.uniform(-180, 180))]))
    truth = rigid(yaw, np.array([*rng.uniform(-3, 3, 2), 0.0]))
    return transform(np.linalg.inv(truth), P[b]), L[b], P[a], L[a], truth


def _near(hyps, truth: np.ndarray) -> bool:
    """Whether any of ``hyps`` lies within 5 degrees and 0.3 m of ``truth`` (4, 4)."""
    return any(r <= 5.0 and t <= 0.3 for r, t in (pose_error(h.pose, truth) for h in hyps))


def partial_recall(pairs: int, seed: int = 0) -> dict[str, Any]:
    """Of ``pairs`` partial-view pairs (seeds ``seed`` ...), how many have a hypothesis
    within 5 degrees and 0.3 m of the truth: the plain hypotheses alone, and with the
    footprint-judged ones."""
    plain = both = 0
    config = RegisterConfig()
    for k in range(pairs):
        src, sl, tgt, tl, truth = partial_views(seed + k)
        reg = prepare_registration(Source(src, sl, None, config), tgt, tl)
        if reg is None:
            continue

        p = _near(reg.hypotheses(), truth)
        plain += p
        both += p or _near(reg.seen_hypotheses(), truth)
    return {"pairs": pairs, "found_plain": plain, "found_with_seen": both}


def run(
    repeats: int = 3, seed: int = 0, reference_yaws: int = 2, partial: int = 0
) -> dict[str, Any]:
    """Time ``repeats`` registrations of one revisit pair, and the reference on
    ``reference_yaws`` yaws (extrapolated to all); ``partial``: also
    :func:`partial_recall` over that many pairs."""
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
        **({"partial": partial_recall(partial, seed)} if partial else {}),
    }  # fmt: skip
