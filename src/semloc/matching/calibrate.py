"""The calibrated decision: a logistic model of "this candidate is the query's place".

For each candidate the model sees, per descriptor d, the cosine similarity ``z_d`` and
its standard score over the database ``(z_d - mu_d) / sigma_d`` (:data:`FEATURES`). Its
logit ``s = w . f + b`` ranks the candidates and ``P = 1 / (1 + exp(-s))`` is the
calibrated probability that the candidate is the same place. The query is accepted when
``P_best >= min_prob`` and ``s_best - s_second >= min_margin``, ``second`` being the best
candidate of another place.

:func:`fit` learns ``w, b`` by L2-regularised logistic regression (Newton's method) on
leave-one-out pairs of a calibration dataset (every same-place pair and the hardest
other-place candidates of each query); :func:`choose_thresholds` then picks
``min_prob`` / ``min_margin`` for the best accuracy on that dataset. Calibrate on one
dataset, report on another (``semloc calibrate`` / ``semloc evaluate``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

DESCRIPTOR_ORDER = ("bosw", "boswp", "boswd")
FEATURES = tuple(f"z_{d}" for d in DESCRIPTOR_ORDER) + tuple(f"s_{d}" for d in DESCRIPTOR_ORDER)


def candidate_features(z: dict[str, np.ndarray], zs: dict[str, np.ndarray]) -> np.ndarray:
    """(M, 6) features of M candidates: cosine and standard score per descriptor."""
    return np.column_stack([z[d] for d in DESCRIPTOR_ORDER] + [zs[d] for d in DESCRIPTOR_ORDER])


def logit(features: np.ndarray, weights: Sequence[float], bias: float) -> np.ndarray:
    """(M,) logits ``features @ weights + bias``."""
    return np.asarray(features) @ np.asarray(weights, dtype=np.float64) + float(bias)


def logit_of(
    z: dict[str, np.ndarray], zs: dict[str, np.ndarray], weights: Sequence[float], bias: float
) -> np.ndarray:
    """``logit(candidate_features(z, zs), weights, bias)`` without stacking the (M, 6)
    feature matrix (one fused multiply-add per feature over the M candidates)."""
    cols = [z[d] for d in DESCRIPTOR_ORDER] + [zs[d] for d in DESCRIPTOR_ORDER]
    out = np.full(len(cols[0]), float(bias))
    for w, c in zip(weights, cols):
        out += float(w) * c
    return out


def logit_folded(
    z: dict[str, np.ndarray],
    stats: dict[str, tuple[float | None, float | None]],
    weights: Sequence[float],
    bias: float,
) -> np.ndarray:
    """``logit_of(z, zs, weights, bias)`` without the standard scores: per descriptor
    ``w z + w' (z - mu) / sigma = (w + w' / sigma) z - (w' / sigma) mu``, one
    multiply-add over the M candidates, the constants summed once (equal to ``logit_of``
    up to rounding). Where ``(w' / sigma) mu`` is large (a sigma tiny against mu: a
    column of one value has a computed sigma of about 1e-17), the descriptor is centred
    on mu first, ``w mu + (w + w' / sigma) (z - mu)``, so that no large constants cancel.
    stats: per descriptor (mu, sigma); a standard score is 0 where sigma <= 0, as
    :func:`~semloc.matching.likelihood.zscore` has it."""
    n = len(DESCRIPTOR_ORDER)
    m = len(z[DESCRIPTOR_ORDER[0]])
    const, terms = float(bias), []
    for d, wz, ws in zip(DESCRIPTOR_ORDER, weights[:n], weights[n:]):
        mu, sigma = stats[d]
        if m == 0 or mu is None:
            continue
        a = float(ws) / sigma if sigma is not None and sigma > 0 else 0.0
        coef = float(wz) + a
        centred = abs(a * mu) > _FOLD_LIMIT
        const += float(wz) * mu if centred else -a * mu
        terms.append((d, mu if centred else 0.0, coef))
    out = np.full(m, const)
    tmp = np.empty(m)
    for d, shift, coef in terms:
        if shift:
            np.subtract(z[d], shift, out=tmp)
            tmp *= coef
        else:
            np.multiply(z[d], coef, out=tmp)
        out += tmp
    return out


# a folded constant up to this size loses at most ~1e-13 to rounding; above it the
# descriptor is centred first
_FOLD_LIMIT = 1e3


def sigmoid(x: np.ndarray | float) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def fit(
    x: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50
) -> tuple[np.ndarray, float]:
    """L2-regularised logistic regression by Newton's method (the bias is not penalised).

    x: (K, F) features; y: (K,) 0/1 labels. Returns weights (F,) and bias.
    Positive and negative examples are weighted to count equally in total.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or len(x) != len(y) or not (0 < y.mean() < 1):
        raise ValueError("fit needs (K, F) features and both classes among the labels")
    xb = np.column_stack([x, np.ones(len(x))])
    pos = y.mean()
    sw = np.where(y > 0, 0.5 / pos, 0.5 / (1 - pos))
    beta = np.zeros(xb.shape[1])
    reg = np.full(xb.shape[1], l2 * len(x))
    reg[-1] = 0.0
    for _ in range(iterations):
        p = sigmoid(xb @ beta)
        grad = xb.T @ (sw * (p - y)) + reg * beta
        hess = (xb * (sw * p * (1 - p))[:, None]).T @ xb + np.diag(reg)
        step = np.linalg.solve(hess + 1e-9 * np.eye(len(beta)), grad)
        beta -= step
        if np.abs(step).max() < 1e-10:
            break
    return beta[:-1], float(beta[-1])


def training_pairs(
    features: Sequence[np.ndarray],
    same_place: Sequence[np.ndarray],
    hard_negatives: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-query candidate features into a training set.

    features[q]: (M_q, F); same_place[q]: (M_q,) bool. Keeps every positive and the
    ``hard_negatives`` negatives of each query with the highest summed standard score.
    """
    xs, ys = [], []
    for f, same in zip(features, same_place):
        neg = np.flatnonzero(~same)
        hard = neg[np.argsort(-f[neg, 3:].sum(axis=1))[:hard_negatives]]
        keep = np.concatenate([np.flatnonzero(same), hard])
        xs.append(f[keep])
        ys.append(same[keep])
    return np.concatenate(xs), np.concatenate(ys).astype(np.float64)


PROB_GRID = np.round(np.arange(0.05, 0.996, 0.05), 3)
MARGIN_GRID = np.round(np.arange(0.0, 6.01, 0.25), 2)


def choose_thresholds(
    best_logit: np.ndarray,
    margin: np.ndarray,
    top_right: np.ndarray,
    revisit: np.ndarray,
    max_false_accept: float = 1.0,
) -> dict[str, Any]:
    """``min_prob`` / ``min_margin`` maximising accuracy over the queries.

    best_logit, margin: (Q,) the best candidate's logit and its lead over the runner-up
    place; top_right: (Q,) whether the best candidate is the query's place; revisit:
    (Q,) whether the query's place is in the database. Only thresholds accepting at most
    ``max_false_accept`` of the new places qualify (none may: then only "accuracy" is
    returned). Ties prefer the stricter rule.
    """
    best: dict[str, Any] = {"accuracy": -1.0}
    prob = sigmoid(best_logit)
    for pmin in PROB_GRID:
        for mmin in MARGIN_GRID:
            accept = (prob >= pmin) & (margin >= mmin)
            right = np.where(revisit, accept & top_right, ~accept)
            acc = float(right.mean())
            fa_new = float(accept[~revisit].mean()) if (~revisit).any() else 0.0
            if acc >= best["accuracy"] and fa_new <= max_false_accept:
                best = {
                    "accuracy": acc,
                    "min_prob": float(pmin),
                    "min_margin": float(mmin),
                    "false_accept_new": fa_new,
                }
    return best
