"""Partial scans: keep only a share of a room's floor area (``semloc sim --partial LO,HI``).

A partial scan sees the part of the room on one side of a vertical plane: the points
``p`` (room frame) with ``p_x cos(a) + p_y sin(a) <= offset``. The angle ``a`` is drawn
uniformly, and the offset is solved so that the kept part of the floor rectangle
``[0, W] x [0, L]`` has exactly the drawn share of its area (the area of a rectangle cut
by a half-plane grows monotonically with the offset, so bisection finds it). Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FloorCut:
    """A half-plane cut of a room's floor: keep ``x cos(angle) + y sin(angle) <= offset``
    (room frame, metres); ``share`` is the kept share of the floor area (0..1)."""

    angle: float
    offset: float
    share: float

    def keep(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: which room-frame positions ``xy`` (N, 2) (or (..., 2)) are kept."""
        xy = np.asarray(xy)
        key = xy[..., 0] * math.cos(self.angle) + xy[..., 1] * math.sin(self.angle)
        return key <= self.offset

    def to_json(self) -> dict[str, float]:
        return {
            "share": round(self.share, 4),
            "angle": round(self.angle, 6),
            "offset": round(self.offset, 6),
        }


def _clip(poly: np.ndarray, n: np.ndarray, offset: float) -> np.ndarray:
    """The convex polygon ``poly`` (K, 2) cut to ``n . p <= offset`` (Sutherland-Hodgman
    with one edge). Returns (K', 2), possibly empty."""
    out = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        da, db = float(n @ a) - offset, float(n @ b) - offset
        if da <= 0:
            out.append(a)
        if (da < 0 < db) or (db < 0 < da):
            t = da / (da - db)
            out.append(a + t * (b - a))
    return np.array(out, dtype=np.float64).reshape(-1, 2)


def _area(poly: np.ndarray) -> float:
    """Area of the simple polygon ``poly`` (K, 2) by the shoelace formula."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def kept_share(size: np.ndarray, angle: float, offset: float) -> float:
    """Share of the floor rectangle ``[0, size[0]] x [0, size[1]]`` with
    ``x cos(angle) + y sin(angle) <= offset``."""
    w, ln = float(size[0]), float(size[1])
    rect = np.array([[0.0, 0.0], [w, 0.0], [w, ln], [0.0, ln]])
    n = np.array([math.cos(angle), math.sin(angle)])
    return _area(_clip(rect, n, offset)) / (w * ln)


def shared_floor(size: np.ndarray, a: FloorCut, b: FloorCut) -> float:
    """Share of the floor cut ``a`` keeps (of a room of ``size`` (2,) or (3,)) that cut
    ``b`` keeps too: how much of what one partial scan saw of the floor the other saw
    (1 for one cut; 0 for two halves on either side of one line; not symmetric when
    the two keep different areas)."""
    w, ln = float(size[0]), float(size[1])
    rect = np.array([[0.0, 0.0], [w, 0.0], [w, ln], [0.0, ln]])
    kept = _clip(rect, np.array([math.cos(a.angle), math.sin(a.angle)]), a.offset)
    area = _area(kept)
    if area <= 0:
        return 0.0
    both = _clip(kept, np.array([math.cos(b.angle), math.sin(b.angle)]), b.offset)
    return _area(both) / area


def floor_cut(size: np.ndarray, angle: float, share: float) -> FloorCut:
    """The cut at ``angle`` that keeps ``share`` (0..1) of the floor of a room of
    ``size`` (3,) or (2,): the offset by bisection (to 1e-9 of the share)."""
    w, ln = float(size[0]), float(size[1])
    n = np.array([math.cos(angle), math.sin(angle)])
    keys = np.array([[0.0, 0.0], [w, 0.0], [w, ln], [0.0, ln]]) @ n
    lo, hi = float(keys.min()), float(keys.max())
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if kept_share(size, angle, mid) < share:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    offset = 0.5 * (lo + hi)
    return FloorCut(angle=float(angle), offset=offset, share=kept_share(size, angle, offset))


def draw_floor_cut(
    rng: np.random.Generator, size: np.ndarray, span: tuple[float, float]
) -> FloorCut:
    """A cut keeping a share drawn uniformly in ``span`` (lo, hi), at a uniform angle."""
    share = float(rng.uniform(span[0], span[1]))
    angle = float(rng.uniform(0.0, 2 * math.pi))
    return floor_cut(size, angle, share)
