"""Per-descriptor likelihood (the paper's Eq. 4/5), joint likelihood (Eq. 6), ratio test.

Given the similarities ``z`` (M,) of a query to every place of the database, with mean
``mu`` and standard deviation ``sigma`` over those M places:

    L(z) = (z - sigma) / mu   if z >= mu + sigma      (Eq. 4)
    L(z) = 1                  otherwise               (Eq. 5)

and the joint likelihood of the two descriptors is ``L = L_sw * L_swp`` (Eq. 6). A
candidate whose similarity is not remarkable (below ``mu + sigma``) keeps likelihood 1.
"""

from __future__ import annotations

import numpy as np


def likelihood(z: np.ndarray, mu: float | None = None, sigma: float | None = None) -> np.ndarray:
    """Eq. 4/5. z: (M,) similarities; mu, sigma default to z's mean and (population) std.

    Returns (M,) float64 likelihoods >= 1 where ``z >= mu + sigma``, else exactly 1.
    When ``mu <= 0`` (no place is similar at all) every likelihood is 1.
    """
    z = np.asarray(z, dtype=np.float64)
    if z.size == 0:
        return np.ones(0)
    mu = float(z.mean()) if mu is None else float(mu)
    sigma = float(z.std()) if sigma is None else float(sigma)
    if mu <= 0:
        return np.ones_like(z)
    # branch-free: (z - sigma) / mu >= 1 exactly when z >= mu + sigma, up to rounding at
    # the boundary, which the check below settles (masked selects cost ~5x more at 1e5)
    hit = z >= mu + sigma
    x = (z - sigma) / mu
    out = np.maximum(x, 1.0)
    wrong = hit != (x >= 1.0)
    if wrong.any():
        out[wrong] = np.where(hit[wrong], x[wrong], 1.0)
    return out


def likelihood_at(z: float, mu: float | None, sigma: float | None) -> float:
    """Eq. 4/5 of one similarity ``z`` given the database's ``mu`` and ``sigma``: the
    number :func:`likelihood` gives that row, bit for bit (one subtraction and one
    division, as there). None (an empty database) or ``mu <= 0``: 1."""
    if mu is None or sigma is None or mu <= 0:
        return 1.0
    return (z - sigma) / mu if z >= mu + sigma else 1.0


def zscore(z: np.ndarray, mu: float | None = None, sigma: float | None = None) -> np.ndarray:
    """Standard score ``(z - mu) / sigma`` (0 everywhere when ``sigma == 0``). (M,) -> (M,)."""
    z = np.asarray(z, dtype=np.float64)
    if z.size == 0:
        return np.zeros(0)
    mu = float(z.mean()) if mu is None else float(mu)
    sigma = float(z.std()) if sigma is None else float(sigma)
    if sigma <= 0:
        return np.zeros_like(z)
    return (z - mu) / sigma


def joint_likelihood(l_sw: np.ndarray, l_swp: np.ndarray) -> np.ndarray:
    """Eq. 6: ``L = L_sw * L_swp`` elementwise. (M,), (M,) -> (M,)."""
    return np.asarray(l_sw, dtype=np.float64) * np.asarray(l_swp, dtype=np.float64)


def best_two_by_group(score: np.ndarray, groups: np.ndarray) -> tuple[int, int | None]:
    """Index of the best score, and of the best score in a *different* group.

    score: (M,) higher is better; groups: (M,) group id per entry (the place each scan
    belongs to). Several scans of one place must not fail each other's ratio test, so
    the runner-up is the best candidate of another place. Returns ``(best, second)``;
    ``second`` is None when every entry is in the best's group. Ties break by index.
    """
    score = np.asarray(score)
    if score.size == 0:
        raise ValueError("no candidates")
    groups = np.asarray(groups)
    best = int(np.argmax(score))  # O(M); argmax returns the first maximum: ties by index
    other = groups != groups[best]
    second = int(np.argmax(np.where(other, score, -np.inf)))
    if other[second]:
        return best, second
    # no other group, or its scores are all -inf: decide on the other group's rows alone
    rows = np.flatnonzero(other)
    return best, (int(rows[np.argmax(score[rows])]) if rows.size else None)


def ratio_test(best: float, second: float, max_ratio: float) -> tuple[bool, float]:
    """Nearest-neighbour ratio test on likelihoods (>= 1): accept iff ``second/best <= r``.

    Returns ``(accepted, ratio)``. A best likelihood of 1 (nothing remarkable) is never
    accepted; a missing runner-up counts as likelihood 1.
    """
    if best <= 1.0:
        return False, 1.0
    ratio = second / best
    return bool(ratio <= max_ratio), float(ratio)
