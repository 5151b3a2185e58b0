"""Geometric verification of a candidate match from object centres (4-DoF RANSAC).

Two scans of one place hold most of the same objects in the same layout; two different
rooms of the same kind hold similar objects in another layout. Verification searches
for the rigid motion about gravity (rotation about z plus translation, 4 DoF) that
brings the most query objects onto candidate objects of the same word:

1. correspondences: every (query object, candidate object) pair of one word and of
   similar size (radii within ``size_ratio``);
2. hypotheses: two correspondences whose horizontal distances agree within ``tol``
   fix the yaw and the translation;
3. inliers: query objects that land within ``tol + tol_radius * r`` of a candidate
   object of their word (``r`` the smaller radius of the two); the final count pairs
   each object with at most one other (an assignment), so it never exceeds the smaller
   object count;
4. the best hypothesis is refined by least squares on its inliers.

The inlier fraction ``inliers / min(M_query, M_candidate)`` decides: a true revisit keeps
most objects, a look-alike room matches a few by chance. The pose maps query
coordinates into the candidate's: ``p_candidate = pose @ p_query``. Gravity is each
place's ``up`` (scan.json's, or the floor normal; z when unknown): both clouds are turned
so that up is z before the 4-DoF search. ``dof=6`` searches every rigid motion instead,
from triples of correspondences (Kabsch), for clouds with no usable gravity.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .._optional import OptionalKernels
from ..configs import check
from ..errors import check_shape
from ..geometry import kabsch, rigid, rotation_between
from ..types import Objects


@dataclass(frozen=True)
class VerifyConfig:
    """tol: inlier distance in metres; hypotheses: RANSAC draws (all pairs if fewer);
    min_span: smallest horizontal distance between the two objects of a hypothesis;
    size_ratio: two objects may correspond only when their radii differ by at most this
    factor (0: any sizes); tol_radius: the inlier distance grows by this share of the
    smaller radius (a partly scanned object's centre moves with the part seen);
    dof: 4 (rotation about gravity + translation, two correspondences per hypothesis)
    or 6 (any rigid motion, three correspondences per hypothesis)."""

    tol: float = 0.25
    hypotheses: int = 400
    min_span: float = 0.3
    size_ratio: float = 1.5
    tol_radius: float = 0.2
    dof: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.tol > 0, "verify.ransac.tol must be > 0")
        check(self.hypotheses >= 1, "verify.ransac.hypotheses must be >= 1")
        check(self.min_span >= 0 and self.size_ratio >= 0 and self.tol_radius >= 0,
              "verify.ransac min_span, size_ratio and tol_radius must be >= 0")  # fmt: skip
        check(self.dof in (4, 6), f"verify.ransac.dof={self.dof!r} not one of 4, 6")


@dataclass
class Verification:
    """inliers: query objects matched; fraction: inliers / min(M_query, M_candidate);
    pose: (4, 4) query -> candidate, None when no hypothesis was possible; pairs: (K, 2)
    matched (query, candidate) object indices; rmse: metres over the inliers."""

    inliers: int
    fraction: float
    pose: np.ndarray | None
    pairs: np.ndarray
    rmse: float


def _yaw_matrices(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    r = np.zeros((len(theta), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def fit_yaw(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation about z and translation with ``q ~ R p + t``.

    p, q: (K, 3) corresponding points, K >= 1. Returns R (3, 3) and t (3,).
    """
    mp, mq = p.sum(axis=0) / len(p), q.sum(axis=0) / len(q)  # the mean, less overhead
    a, b = p[:, :2] - mp[:2], q[:, :2] - mq[:2]
    theta = np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())
    r = _yaw_matrices(np.array([theta]))[0]
    return r, mq - r @ mp


def _inliers(
    x: np.ndarray, cand: np.ndarray, same: np.ndarray, tol: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x: (H, M, 3) moved query centres; cand: (N, 3); same: (M, N) may correspond;
    tol: (M, N) inlier distances. Returns (H, M) inlier mask and (H, M) index of the
    nearest admissible candidate, distances measured in units of ``tol``."""
    d = np.stack([_scaled_distances(xh, cand, same, tol) for xh in x])
    return d.min(axis=2) < 1.0, d.argmin(axis=2)


def verify(
    query: Objects,
    candidate: Objects,
    config: VerifyConfig | None = None,
    *,
    up_query: np.ndarray | None = None,
    up_candidate: np.ndarray | None = None,
) -> Verification:
    """Verify that ``candidate`` shows the place ``query`` shows (see module doc).

    up_query, up_candidate: (3,) the direction opposite to gravity in each cloud (None:
    z). With ``config.dof == 4`` both are first turned onto z, so the 4-DoF search works
    for clouds that are not gravity-aligned; the pose returned is in the original frames.
    """
    config = config or VerifyConfig()
    qc = np.asarray(query.centers, dtype=np.float64)
    cc = np.asarray(candidate.centers, dtype=np.float64)
    check_shape("query.centers", qc, (len(query), 3))
    check_shape("candidate.centers", cc, (len(candidate), 3))
    z = np.array([0.0, 0.0, 1.0])
    if config.dof == 6:
        v = _verify(query, candidate, qc, cc, config)
        return v
    aq = rotation_between(z if up_query is None else up_query, z)
    ac = rotation_between(z if up_candidate is None else up_candidate, z)
    v = _verify(query, candidate, qc @ aq.T, cc @ ac.T, config)
    if v.pose is not None:
        v.pose = rigid(ac.T, np.zeros(3)) @ v.pose @ rigid(aq, np.zeros(3))
    return v


def _hypotheses_6dof(corr, qc, cc, config, rng):
    """Rigid motions (H, 3, 3), (H, 3) from random triples of correspondences whose
    three pairwise distances agree within ``tol`` (and span at least ``min_span``)."""
    k = len(corr)
    n = config.hypotheses * 4
    tri = rng.integers(0, k, (n, 3))
    (i, j) = corr[tri, 0], corr[tri, 1]  # (n, 3) each
    distinct = (
        (i[:, 0] != i[:, 1]) & (i[:, 0] != i[:, 2]) & (i[:, 1] != i[:, 2])
        & (j[:, 0] != j[:, 1]) & (j[:, 0] != j[:, 2]) & (j[:, 1] != j[:, 2])
    )  # fmt: skip
    p, q = qc[i], cc[j]  # (n, 3, 3)
    ok = distinct.copy()
    for a, b in ((0, 1), (0, 2), (1, 2)):
        lp = np.linalg.norm(p[:, a] - p[:, b], axis=1)
        lq = np.linalg.norm(q[:, a] - q[:, b], axis=1)
        ok &= (np.abs(lp - lq) < config.tol) & (lp >= config.min_span)
    p, q = p[ok][: config.hypotheses], q[ok][: config.hypotheses]
    if len(p) == 0:
        return np.empty((0, 3, 3)), np.empty((0, 3)), np.empty(0, np.int64)
    mp, mq = p.mean(axis=1), q.mean(axis=1)
    H = np.einsum("hki,hkj->hij", p - mp[:, None], q - mq[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("hji,hkj->hik", Vt, U)))
    D = np.zeros((len(p), 3, 3))
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, np.where(d == 0, 1.0, d)
    r = np.einsum("hji,hjk,hlk->hil", Vt, D, U)  # V D U^T
    t = mq - np.einsum("hij,hj->hi", r, mp)
    return r, t, np.flatnonzero(ok)[: config.hypotheses]


def _verify(
    query: Objects, candidate: Objects, qc: np.ndarray, cc: np.ndarray, config: VerifyConfig
) -> Verification:
    m, n = len(query), len(candidate)
    none = Verification(0, 0.0, None, np.empty((0, 2), np.int64), float("nan"))
    if m < 2 or n < 2:
        return none
    same = np.asarray(query.words)[:, None] == np.asarray(candidate.words)[None, :]
    if config.size_ratio > 0:
        rq = np.maximum(np.asarray(query.radii, dtype=np.float64), 1e-3)[:, None]
        rc = np.maximum(np.asarray(candidate.radii, dtype=np.float64), 1e-3)[None, :]
        same &= np.abs(np.log(rq / rc)) <= np.log(config.size_ratio)
    rmin = np.minimum(
        np.asarray(query.radii, dtype=np.float64)[:, None],
        np.asarray(candidate.radii, dtype=np.float64)[None, :],
    )
    tol = config.tol + config.tol_radius * rmin  # (M, N): a cut object's centre moves
    corr = np.argwhere(same)
    k = len(corr)
    if k < (3 if config.dof == 6 else 2):
        return none
    if config.dof == 6:
        r, t, _ = _hypotheses_6dof(corr, qc, cc, config, np.random.default_rng(config.seed))
        if len(r) == 0:
            return none
        return _score(r, t, corr, qc, cc, same, tol, config, m, n, none)
    a, b = _pair_draws(k, config.hypotheses, config.seed)
    kernels = _KERNELS.get()
    if kernels is not None and not _KERNELS.switched_off:
        qi, cj = np.ascontiguousarray(corr[:, 0]), np.ascontiguousarray(corr[:, 1])
        found, r1, t1 = kernels.ransac_yaw(
            np.ascontiguousarray(qc, np.float64), np.ascontiguousarray(cc, np.float64),
            qi, cj, a, b, same, tol, tol[qi, cj], float(config.min_span), float(config.tol),
        )  # fmt: skip
        return _result(r1, t1, qc, cc, same, tol, m, n) if found else none
    (i1, j1), (i2, j2) = corr[a].T, corr[b].T
    vq = (qc[i2] - qc[i1])[:, :2]
    vc = (cc[j2] - cc[j1])[:, :2]
    # the horizontal lengths (the numbers of np.linalg.norm(axis=1), without its overhead)
    lq = np.sqrt(vq[:, 0] * vq[:, 0] + vq[:, 1] * vq[:, 1])
    lc = np.sqrt(vc[:, 0] * vc[:, 0] + vc[:, 1] * vc[:, 1])
    ok = (i1 != i2) & (j1 != j2) & (lq >= config.min_span) & (np.abs(lq - lc) < config.tol)
    if not ok.any():
        return none
    i1, j1, i2, j2, vq, vc = i1[ok], j1[ok], i2[ok], j2[ok], vq[ok], vc[ok]
    theta = np.arctan2(vc[:, 1], vc[:, 0]) - np.arctan2(vq[:, 1], vq[:, 0])
    r = _yaw_matrices(theta)
    t = (cc[j1] + cc[j2]) / 2 - np.einsum("hij,hj->hi", r, (qc[i1] + qc[i2]) / 2)
    return _score(r, t, corr, qc, cc, same, tol, config, m, n, none)


@functools.lru_cache(maxsize=256)
def _pair_draws(k: int, hypotheses: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The correspondence pairs (a, b) a 4-DoF search of ``k`` correspondences tries:
    every pair when there are at most ``hypotheses`` of them, else ``hypotheses`` random
    ones drawn with ``seed``. They depend on nothing else, so they are drawn once per
    (k, hypotheses, seed) and kept (read-only)."""
    if k * (k - 1) // 2 <= hypotheses:
        a, b = np.triu_indices(k, 1)
    else:
        rng = np.random.default_rng(seed)
        a = rng.integers(0, k, hypotheses)
        b = rng.integers(0, k, hypotheses)
    a.flags.writeable = False
    b.flags.writeable = False
    return a, b


def _score(r, t, corr, qc, cc, same, tol, config, m, n, none) -> Verification:
    """Best of the hypotheses (r (H, 3, 3), t (H, 3)) by inlier count, refined by least
    squares on its inliers (about gravity for 4 DoF, Kabsch for 6), one-to-one pairs."""
    fit = _fit_rigid if config.dof == 6 else fit_yaw
    least = 3 if config.dof == 6 else 2
    # score every hypothesis on the admissible pairs only: (H, K) scaled distances, a
    # query object is an inlier when any of its pairs is within its tolerance
    qi, cj = corr[:, 0], corr[:, 1]
    h = int(_inlier_counts(r, t, qc, cc, qi, cj, tol[qi, cj]).argmax())
    inl, nearest = _inliers((qc @ r[h].T + t[h])[None], cc, same, tol)
    mask, near = inl[0], nearest[0]
    for _ in range(2):  # refine on the inliers, then re-collect them
        if mask.sum() < least:
            break
        rr, tt = fit(qc[mask], cc[near[mask]])
        x1 = (qc @ rr.T + tt)[None]
        new_mask, new_near = _inliers(x1, cc, same, tol)
        if new_mask[0].sum() < mask.sum():
            break
        mask, near, r[h], t[h] = new_mask[0], new_near[0], rr, tt
    return _result(r[h], t[h], qc, cc, same, tol, m, n)


def _result(r, t, qc, cc, same, tol, m, n) -> Verification:
    """The verification of the pose r (3, 3), t (3,): its one-to-one pairs and their
    RMSE."""
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = r, t
    pairs = _one_to_one(qc @ r.T + t, cc, same, tol)
    count = len(pairs)
    rmse = 0.0
    if count:
        moved = qc[pairs[:, 0]] @ r.T + t
        rmse = float(np.sqrt(((moved - cc[pairs[:, 1]]) ** 2).sum(axis=1).mean()))
    return Verification(count, count / min(m, n), pose, pairs, rmse)


_KERNELS = OptionalKernels.of_module("semloc.matching._verify_kernels")

#: within the block, hypotheses are counted and distances taken by numpy (tests compare
#: the two paths)
numpy_counts = _KERNELS.off


def _inlier_counts(r, t, qc, cc, qi, cj, tol) -> np.ndarray:
    """(H,) query objects with an admissible pair within tolerance under each
    hypothesis (r (H, 3, 3), t (H, 3)); pairs qi (K,) sorted, cj (K,), tol (K,)."""
    kernels = _KERNELS.get()
    if kernels is not None and not _KERNELS.switched_off:
        return kernels.inlier_counts(
            np.ascontiguousarray(r), np.ascontiguousarray(t), np.ascontiguousarray(qc),
            np.ascontiguousarray(cc), np.ascontiguousarray(qi), np.ascontiguousarray(cj),
            np.ascontiguousarray(tol, np.float64),
        )  # fmt: skip
    if len(qi) == 0:
        return np.zeros(len(r), np.int64)
    moved = np.einsum("hij,kj->hki", r, qc[qi]) + t[:, None, :]
    hit = np.linalg.norm(moved - cc[cj][None], axis=-1) < tol[None]
    starts = np.flatnonzero(np.r_[True, qi[1:] != qi[:-1]])  # sorted by qi
    return np.maximum.reduceat(hit, starts, axis=1).sum(axis=1)


def _scaled_distances(x: np.ndarray, cand: np.ndarray, same: np.ndarray,
                      tol: np.ndarray) -> np.ndarray:  # fmt: skip
    """(M, N) distances of moved query centres x (M, 3) to candidate centres cand (N, 3)
    in units of ``tol`` (M, N), inf where ``same`` (M, N) is False: compiled with numba,
    else the vectorised norm (the same numbers)."""
    kernels = _KERNELS.get()
    if kernels is not None and not _KERNELS.switched_off:
        return kernels.scaled_distances(
            np.ascontiguousarray(x, np.float64), np.ascontiguousarray(cand, np.float64),
            np.ascontiguousarray(same, np.bool_), np.ascontiguousarray(tol, np.float64),
        )  # fmt: skip
    d = np.linalg.norm(x[:, None, :] - cand[None, :, :], axis=-1) / tol
    d[~same] = np.inf
    return d


def _fit_rigid(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion (6 DoF) with ``q ~ R p + t``: R (3, 3), t (3,)."""
    T = kabsch(p, q)
    return T[:3, :3], T[:3, 3]


def _one_to_one(moved: np.ndarray, cand: np.ndarray, same: np.ndarray, tol: np.ndarray):
    """(K, 2) inlier pairs, each object used at most once: the assignment of moved query
    objects to admissible candidates within tolerance that minimises the summed scaled
    distance (several chairs of the query cannot all claim one chair of the candidate)."""
    from scipy.optimize import linear_sum_assignment

    d = _scaled_distances(moved, cand, same, tol)  # inf where not admissible
    cost = np.where(d < 1.0, d, 1e6)
    qi, cj = linear_sum_assignment(cost)
    keep = cost[qi, cj] < 1.0
    return np.column_stack([qi[keep], cj[keep]]).astype(np.int64)
