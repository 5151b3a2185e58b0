"""Poses in files: TUM RGB-D trajectories (``timestamp tx ty tz qx qy qz qw`` per line,
camera-to-world), whitespace matrix files, and the check that a matrix is a rigid pose."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..geometry import matrix_to_quat, quat_to_matrix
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


def read_tum_poses(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """A TUM trajectory as (4, 4) float64 camera-to-world matrices, in file order."""
    out = []
    for r in read_tum(path):
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(r[4:8])
        T[:3, 3] = r[1:4]
        out.append(T)
    return out


def check_pose(T: np.ndarray, path: Path, where: str = "", tol: float = 1e-3) -> np.ndarray:
    """Validate a 4x4 (or 3x4) camera-to-world matrix; FormatError naming the file."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    prefix = f"{where}: " if where else ""
    if T.shape != (4, 4):
        raise FormatError(f"{prefix}expected a 4x4 matrix, found shape {T.shape}", path)
    if not np.isfinite(T).all():
        raise FormatError(f"{prefix}non-finite value in pose", path)
    if np.abs(T[:3, 3]).max() > MAX_TRANSLATION:
        raise FormatError(
            f"{prefix}pose translation lies beyond {MAX_TRANSLATION:g} m "
            f"({', '.join(f'{v:.4g}' for v in T[:3, 3])})",
            path,
        )
    R = T[:3, :3]
    if np.abs(R).max() > 1 + tol:  # no rotation has such an entry (and R^T R may overflow)
        raise FormatError(
            f"{prefix}pose rotation is not a rotation matrix (entry "
            f"{float(R.flat[np.abs(R).argmax()]):.4g} beyond +-1)",
            path,
        )
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) <= 0:
        raise FormatError(
            f"{prefix}pose rotation is not a rotation matrix (|R^T R - I| = {err:.3g}, "
            f"det = {np.linalg.det(R):.3g})",
            path,
        )
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise FormatError(f"{prefix}last row of a pose must be 0 0 0 1", path)
    return T


def write_tum(
    path: Path, stamps: np.ndarray, poses: np.ndarray, writer: str = "semloc import"
) -> None:
    """Write (P, 4, 4) camera-to-world poses as TUM lines ``t tx ty tz qx qy qz qw``."""
    q = matrix_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    lines = [f"# timestamp tx ty tz qx qy qz qw (camera-to-world), written by {writer}"]
    for t, T, qq in zip(stamps, poses, q):
        vals = [*T[:3, 3], *qq]
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9g}" for v in vals))
    path.write_text("\n".join(lines) + "\n")


def read_matrix_text(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix file (ScanNet pose/intrinsic .txt); FormatError on junk."""
    if not path.is_file():
        raise FormatError("file not found", path)
    vals: list[float] = []
    for lineno, line in read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            row = [float(v) for v in s.split()]
        except ValueError:
            raise FormatError(f"line {lineno}: not a number in {s[:80]!r}", path) from None
        if len(vals) + len(row) > shape[0] * shape[1]:
            raise FormatError(
                f"line {lineno}: more than {shape[0] * shape[1]} numbers "
                f"({shape[0]}x{shape[1]} expected)",
                path,
            )
        vals += row
    if len(vals) != shape[0] * shape[1]:
        raise FormatError(
            f"expected {shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), found {len(vals)}",
            path,
        )
    return np.asarray(vals, dtype=np.float64).reshape(shape)
