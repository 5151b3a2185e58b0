"""TUM RGB-D trajectories: ``timestamp tx ty tz qx qy qz qw`` per line, camera-to-world."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .text import read_lines

#: translations beyond this many metres are not a room's camera path: rejected
MAX_TRANSLATION = 1e6


def read_tum(path: str | os.PathLike[str], *, unit_tol: float = 1e-2) -> np.ndarray:
    """Read a TUM trajectory.

    Returns (P, 8) float64 rows ``t tx ty tz qx qy qz qw``. Lines starting with ``#`` and
    blank lines are skipped. Raises :class:`FormatError` naming the file and line for a
    line without 8 numbers, a non-finite value, a translation beyond
    :data:`MAX_TRANSLATION` metres, or a quaternion whose norm differs from 1 by more
    than ``unit_tol`` (the pose would not be rigid); also for a file that is not UTF-8.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError("file not found", path)
    rows = []
    for lineno, line in read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 8:
            raise FormatError(f"line {lineno}: expected 8 numbers, found {len(parts)}", path)
        try:
            row = [float(p) for p in parts]
        except ValueError:
            raise FormatError(f"line {lineno}: not a number in {s!r}", path) from None
        if not np.isfinite(row).all():
            names = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
            bad = next(n for n, v in zip(names, row) if not np.isfinite(v))
            raise FormatError(f"line {lineno}: non-finite value in {bad}", path)
        far = [n for n, v in zip(("tx", "ty", "tz"), row[1:4]) if abs(v) > MAX_TRANSLATION]
        if far:
            raise FormatError(
                f"line {lineno}: {far[0]} = {row[1 + ('tx', 'ty', 'tz').index(far[0])]:.4g} "
                f"lies beyond {MAX_TRANSLATION:g} m",
                path,
            )
        q = np.asarray(row[4:8])
        qn = float(np.sqrt(np.sum((q / 2.0) ** 2)) * 2.0) if np.abs(q).max() < 1e150 else np.inf
        if abs(qn - 1.0) > unit_tol:
            raise FormatError(f"line {lineno}: quaternion norm is {qn:.4f}, expected 1", path)
        rows.append(row)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 8)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from unit quaternions ``(..., 4)`` in ``qx qy qz qw`` order."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def read_tum_poses(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """A TUM trajectory as (4, 4) float64 camera-to-world matrices, in file order."""
    out = []
    for r in read_tum(path):
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(r[4:8])
        T[:3, 3] = r[1:4]
        out.append(T)
    return out
