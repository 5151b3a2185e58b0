"""Small rigid-geometry helpers shared by the stages (numpy and scipy, no I/O; surface
normals and the nearest-neighbour search compiled with numba when it is installed).

Poses are (4, 4) float64 homogeneous matrices; ``p_b = T @ p_a`` maps frame a into b.
Rotations go through :class:`scipy.spatial.transform.Rotation`.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import check_shape
from .normals import estimate_normals as estimate_normals


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) pose from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """points: (N, 3) -> (N, 3) ``T @ p`` in the points' dtype."""
    R, t = T[:3, :3].astype(points.dtype), T[:3, 3].astype(points.dtype)
    return points @ R.T + t


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation (3, 3) in radians, in [0, pi]."""
    return float(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).magnitude())


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of ``T_est`` against
    ``T_true``, both (4, 4): the angle and length of ``inv(T_true) @ T_est``."""
    D = np.linalg.inv(T_true) @ T_est
    return float(np.degrees(rotation_angle(D[:3, :3]))), float(np.linalg.norm(D[:3, 3]))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in ``qx qy qz qw`` order
    (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    shape = q.shape[:-1]
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*shape, 3, 3)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) in ``qx qy qz qw`` order, ``qw >= 0``, from rotation
    matrices (..., 3, 3); the inverse of :func:`quat_to_matrix`."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q[q[:, 3] < 0] *= -1
    return q.reshape(*shape, 4)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the axis-angle vector ``w`` (3,)."""
    return Rotation.from_rotvec(np.asarray(w, dtype=np.float64)).as_matrix()


def kabsch(p: np.ndarray, q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid motion (4, 4) with ``q ~ R p + t`` (6 DoF, no reflection).

    p, q: (K, 3) corresponding points, K >= 3 not collinear for a unique answer;
    w: (K,) optional non-negative weights.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    check_shape("p", p, (None, 3))
    check_shape("q", q, (len(p), 3))
    w = np.ones(len(p)) if w is None else np.asarray(w, dtype=np.float64)
    sw = w.sum()
    mp, mq = (w[:, None] * p).sum(0) / sw, (w[:, None] * q).sum(0) / sw
    with warnings.catch_warnings():  # degenerate sets (collinear points) are allowed
        warnings.simplefilter("ignore", UserWarning)
        rot, _ = Rotation.align_vectors(q - mq, p - mp, weights=w)
    R = rot.as_matrix()
    return rigid(R, mq - R @ mp)


def plane_frame(up: np.ndarray | None) -> np.ndarray:
    """(3, 3) rotation whose rows are two horizontal axes and ``up`` (z when None)."""
    u = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, u)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2, u])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` (3,) onto ``b`` (3,)."""
    if np.array_equal(a, b):  # one up shared by both sides, the usual case: no turn
        return np.eye(3)
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = float(np.linalg.norm(v)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])  # half turn about any axis normal to a
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        return so3_exp(np.pi * axis / np.linalg.norm(axis))
    return so3_exp(v / s * np.arctan2(s, c))


def unique_values(a: np.ndarray) -> np.ndarray:
    """The distinct values (U,) of ``a`` (N,; integers, or floats without NaN), sorted:
    ``np.unique(a)``, by a sort and a comparison of neighbours (numpy 2.4's ``np.unique``
    hashes first, then sorts: 20-35x slower on the 10^4-10^5 int64 keys of the
    alignment, docs/benchmarks.md)."""
    s = np.sort(np.asarray(a).ravel())
    return s[run_starts(s)]


def run_starts(s: np.ndarray) -> np.ndarray:
    """Indices (U,) where each run of equal values of the sorted ``s`` (N,) begins
    (``np.unique(s, return_index=True)[1]`` for sorted ``s``, without its sort)."""
    keep = np.empty(len(s), bool)
    keep[:1] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return np.flatnonzero(keep)


def voxel_indices(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (K,) of one point per occupied voxel of side ``voxel`` (the first in
    input order), sorted ascending. points: (N, 3)."""
    if len(points) == 0:
        return np.empty(0, np.int64)
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)
