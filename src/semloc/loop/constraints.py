"""Loop constraints: the relative pose of two submap anchors and its information matrix.

The information comes from the alignment itself. With the final pose ``T`` (query anchor
-> target anchor), each query point ``x = T p`` that has a same-label target point ``q``
within ``inlier_dist`` (normal ``n``) gives the point-to-plane residual ``r = n . (x -
q)`` and the Jacobian row ``J = [x × n, n]`` of a perturbation ``δ = [ω, v]`` applied on
the left, in the target's frame (as ICP solves it). Then

    Λ_δ = (independent / K) * JᵀJ / σ²,   σ² = max(mean r², sigma_min²)

over the K pairs: the Gauss-Newton information of the alignment, scaled as if it rested
on ``independent`` independent points (neighbouring ICP residuals are strongly
correlated; taken at face value, 3000 pairs would claim sub-millimetre accuracy that a
submap built from drifting odometry does not have). The pose graph's error is a
perturbation on the right of the measurement, ``T exp(ξ) = exp(δ) T``, so ``ξ =
Ad(T⁻¹) δ`` and ``Λ_ξ = Ad(T)ᵀ Λ_δ Ad(T)`` with ``Ad(T) = [[R, 0], [t^ R, R]]`` in
(rotation, translation) order. Finally a floor covariance (``floor_m``, ``floor_deg``
per axis) is added, ``Λ = (Λ_ξ⁻¹ + Σ_floor)⁻¹``: no alignment is trusted beyond the
accuracy a fused submap has, while a direction the alignment cannot observe (along a
corridor) keeps its near-zero information.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import check_shape
from ..geometry import transform


@dataclass(frozen=True)
class InformationConfig:
    """inlier_dist: a pair counts within this distance, metres (0.05, the ICP's);
    samples: query points used (3000); independent: independent points the alignment is
    worth (20); sigma_min: smallest residual std, metres (0.005); floor_m, floor_deg:
    std per axis added to every loop (0.02 m, 0.5 degrees: the accuracy of an accepted
    alignment on the simulated rescans is about 1-5 cm, under 2 degrees)."""

    inlier_dist: float = 0.05
    samples: int = 3000
    independent: float = 20.0
    sigma_min: float = 0.005
    floor_m: float = 0.02
    floor_deg: float = 0.5
    seed: int = 0


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of v (3,)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of the pose T (4, 4) in (rotation, translation) order:
    ``exp(Ad(T) ξ) = T exp(ξ) T⁻¹``."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = skew(t) @ R
    return A


def left_to_right(info_left: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Information of a left perturbation of T -> of a right one (module docstring)."""
    A = adjoint(T)
    return A.T @ info_left @ A


def alignment_jacobian(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(K, 6) rows ``[x × n, n]`` of the point-to-plane residual of points x (K, 3)
    against planes with normals n (K, 3), for a left perturbation [ω, v]."""
    check_shape("points", points, (None, 3))
    check_shape("normals", normals, (len(points), 3))
    return np.hstack([np.cross(points, normals), normals])


def alignment_information(
    source,
    target,
    pose: np.ndarray,
    config: InformationConfig | None = None,
) -> tuple[np.ndarray, int, float]:
    """Information (6, 6) of ``pose`` (source -> target, 4x4), for the pose-graph edge
    ``inv(X_target) @ X_source = pose`` (right perturbation, rotation first).

    source, target: :class:`semloc.matching.icp.LabelledCloud`. Returns the information,
    the number of inlier pairs K and the residual RMS (metres). With fewer than 6 pairs
    the information is the floor's alone, scaled down a thousandfold.
    """
    cfg = config or InformationConfig()
    pose = np.asarray(pose, dtype=np.float64)
    rng = np.random.default_rng(cfg.seed)
    n = len(source)
    pick = rng.choice(n, cfg.samples, replace=False) if n > cfg.samples else np.arange(n)
    x = transform(pose, source.points[pick])
    d, j = target.nearest(x, source.labels[pick], cfg.inlier_dist)
    ok = np.isfinite(d)
    floor = np.diag([np.radians(cfg.floor_deg) ** 2] * 3 + [cfg.floor_m**2] * 3)
    k = int(ok.sum())
    if k < 6:
        return np.linalg.inv(floor) * 1e-3, k, float("nan")
    x, q = x[ok], target.points[j[ok]]
    nrm = target.normals_at(j[ok])
    good = np.isfinite(nrm).all(axis=1)
    x, q, nrm = x[good], q[good], nrm[good]
    k = len(x)
    if k < 6:
        return np.linalg.inv(floor) * 1e-3, k, float("nan")
    r = np.einsum("ij,ij->i", nrm, x - q)
    rms = float(np.sqrt(np.mean(r**2)))
    sigma2 = max(rms, cfg.sigma_min) ** 2
    J = alignment_jacobian(x, nrm)
    info_left = (cfg.independent / k) * (J.T @ J) / sigma2
    info_right = left_to_right(info_left, pose)
    # (Λ⁻¹ + Σ_floor)⁻¹ = Λ (I + Σ_floor Λ)⁻¹, defined even for a singular Λ
    info = info_right @ np.linalg.inv(np.eye(6) + floor @ info_right)
    return 0.5 * (info + info.T), k, rms
