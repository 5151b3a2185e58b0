"""Scan Context of a registered cloud: the geometry-only baseline.

The cloud is seen from above, about its centroid: a polar grid of ``rings`` rings (out
to ``max_radius`` metres) by ``sectors`` sectors, each cell holding the maximum height
of its points above the cloud's floor (its 1st height percentile; 0 for an empty cell).
Heights are along the scan's up direction (scan.json ``up``, else z). The ring key, each
ring's share of occupied cells, does not change with a rotation about gravity: it picks
candidates. Two descriptors are compared over every column shift (a rotation by a whole
number of sectors): ``d = min over shifts of the mean, over the columns occupied in both,
of 1 - cos(column_a, column_b)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import check_shape


@dataclass(frozen=True)
class ScanContextConfig:
    """rings x sectors over max_radius metres (defaults: Scan Context's 20 x 60, its
    80 m scaled to a room); candidates: places kept by ring key before the column-shift
    distance; max_distance: accept the nearest place only within this distance;
    ratio: and only if it is at most this share of the second place's distance."""

    rings: int = 20
    sectors: int = 60
    max_radius: float = 8.0
    candidates: int = 10
    max_distance: float = 0.25
    ratio: float = 0.9

    def to_json(self) -> dict[str, Any]:
        return {"method": "geometry (scan context)", **asdict(self)}


def _up_frame(up: np.ndarray | None) -> np.ndarray:
    """(3, 3) rotation whose third row is ``up`` (rows: the new x, y, z axes)."""
    z = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, np.float64)
    z = z / np.linalg.norm(z)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - z * (a @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def scan_context(
    points: np.ndarray, up: np.ndarray | None = None, config: ScanContextConfig | None = None
) -> np.ndarray:
    """Scan Context (rings, sectors) float32 of ``points`` (N, 3) about their centroid."""
    config = config or ScanContextConfig()
    check_shape("points", points, (None, 3))
    p = np.asarray(points, np.float64) @ _up_frame(up).T
    out = np.zeros((config.rings, config.sectors), np.float32)
    if len(p) == 0:
        return out
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    h = p[:, 2] - np.percentile(p[:, 2], 1)
    r = np.hypot(xy[:, 0], xy[:, 1])
    theta = np.arctan2(xy[:, 1], xy[:, 0]) % (2 * np.pi)
    ring = np.minimum((r / config.max_radius * config.rings).astype(np.int64), config.rings)
    sector = np.minimum((theta / (2 * np.pi) * config.sectors).astype(np.int64),
                        config.sectors - 1)  # fmt: skip
    keep = ring < config.rings
    flat = ring[keep] * config.sectors + sector[keep]
    np.maximum.at(out.reshape(-1), flat, np.maximum(h[keep], 0).astype(np.float32))
    return out


def ring_key(sc: np.ndarray) -> np.ndarray:
    """(rings,) float32 share of each ring's occupied cells (rotation invariant)."""
    return (sc > 0).mean(axis=1).astype(np.float32)


def distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """(distance in 0..1, best column shift of ``b``) of two Scan Contexts (rings,
    sectors): ``b`` rolled by the shift best matches ``a``."""
    na = np.linalg.norm(a, axis=0)
    best, best_shift = 1.0, 0
    for k in range(a.shape[1]):
        bb = np.roll(b, k, axis=1)
        nb = np.linalg.norm(bb, axis=0)
        both = (na > 0) & (nb > 0)
        if not both.any():
            continue
        cos = (a[:, both] * bb[:, both]).sum(axis=0) / (na[both] * nb[both])
        d = float(np.mean(1.0 - cos))
        if d < best:
            best, best_shift = d, k
    return best, best_shift


def rank(
    query: np.ndarray, database: list[np.ndarray], config: ScanContextConfig | None = None
) -> np.ndarray:
    """Distances (n,) float64 of ``query`` to each database descriptor: the ``candidates``
    nearest by ring key get their column-shift distance, the others 1 (plus their ring-key
    distance, to keep an order)."""
    config = config or ScanContextConfig()
    n = len(database)
    if n == 0:
        return np.zeros(0)
    qk = ring_key(query)
    keys = np.stack([ring_key(d) for d in database])
    kd = np.linalg.norm(keys - qk, axis=1)
    out = 1.0 + kd
    for i in np.argsort(kd, kind="stable")[: config.candidates]:
        out[i] = distance(query, database[i])[0]
    return out
