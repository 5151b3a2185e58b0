"""Nearest same-label neighbour within a fixed radius, by hashing points into cubes.

ICP asks one question thousands of times per query: for each of ~1,500 moved source
points, the nearest target point *of the same label* within the stage's radius. A
KD-tree answers it in about 1.6 us per point (docs/benchmarks.md). Here the target's
points are put into cubes of side ``6 radius``, keyed by (cube, label) in an
open-addressing hash table; the ball of that radius about a point meets at most 2
cubes along each axis, so one compiled pass over those (at most 8) is exact. The cube
holding the point is read first, and a further cube only when it lies closer than the
best partner found so far (most points have one within a centimetre or two, so most
queries read one cube). Within a cube, a label's points are sorted along the cube's
longest extent and kept with their bounding box: a box farther than the best partner
is skipped whole, and inside one the search walks out from the point's place on that
axis only as far as the best partner allows. The kernel needs numba (the optional
``semloc[fast]`` extra); without it the same answers come from a KD-tree.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .._optional import OptionalKernels
from ..errors import check_shape
from . import run_starts

# cube side / radius (docs/benchmarks.md, "The dense decision, sixth round"): the ball
# about a point meets at most 2 cubes per axis for any side >= 2; larger cubes mean
# fewer hash lookups and larger buckets, which the sorted walk and the boxes keep cheap
_CUBE = 6.0


_KERNELS = OptionalKernels.of_module("semloc.geometry._nearest_kernels")


def _kernels():
    """The compiled kernels, or None without numba."""
    return _KERNELS.get()


def compiled() -> bool:
    """Whether the compiled kernel is in use (numba imports, and no
    :func:`kdtree_only` block is open)."""
    return not _KERNELS.switched_off and _kernels() is not None


#: within the block, searches that would use the kernel take the KD-tree instead
#: (benchmarks time the two in one process)
kdtree_only = _KERNELS.off


class RadiusGrid:
    """Nearest neighbour of the same label within ``radius`` of each query point.

    points: (N, 3) float; labels: (N,) non-negative integer class ids, or None (any
    label: every point counts); radius: metres, > 0. :meth:`query` answers exactly as
    ``cKDTree.query(..., distance_upper_bound=radius)`` on the points of each label
    (ties between equally distant points go to the lower index).
    """

    def __init__(self, points: np.ndarray, labels: np.ndarray | None, radius: float) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float64)
        check_shape("points", pts, (None, 3))
        if not radius > 0:
            raise ValueError(f"radius must be > 0, found {radius!r}")
        self.radius = float(radius)
        self.n = len(pts)
        lab = (
            np.zeros(self.n, np.int64)
            if labels is None
            else np.asarray(labels).ravel().astype(np.int64)
        )
        check_shape("labels", lab, (self.n,))
        if self.n and lab.min() < 0:
            raise ValueError("labels must be >= 0")
        self.any_label = labels is None
        self.n_labels = int(lab.max()) + 1 if self.n else 1
        self.origin = (pts.min(axis=0) if self.n else np.zeros(3)) - 2 * self.radius
        self.inv_h = 1.0 / (_CUBE * self.radius)  # a ball meets at most 2 cubes per axis
        kernels = _kernels()
        self._tree = None
        if kernels is None:
            scale = 4.0 * self.radius + 1.0  # labels apart by more than any search
            self._scale = scale
            self._tree = cKDTree(np.column_stack([pts, lab * scale]))
            return
        lab = np.ascontiguousarray(lab)
        keys, top = kernels.cube_keys(pts, lab, self.origin, self.inv_h, self.n_labels)
        if self.n and top >= kernels.SIDE:
            raise ValueError(f"points span more than {kernels.SIDE} cubes of {radius} m")
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        starts = run_starts(keys)
        distinct = keys[starts]
        # within each (cube, label), the points along the cube's longest extent
        sp = pts[order]
        starts_all = np.append(starts, self.n).astype(np.int64)
        if self.n:
            low = np.minimum.reduceat(sp, starts)
            span = np.maximum.reduceat(sp, starts) - low
            box = np.ascontiguousarray(np.hstack([low, span]))  # (U, 6): corner, extent
            axis = span.argmax(axis=1).astype(np.int64)
            within, coord = kernels.sort_buckets(sp, starts_all, axis)
            order, sp = order[within], sp[within]
        else:
            axis = np.zeros(0, np.int64)
            box = np.zeros((0, 6))
            coord = np.zeros(0)
        self._order = order.astype(np.int64)
        self._pts = np.ascontiguousarray(sp)
        self._axis = axis
        self._box = box
        self._coord = coord
        self._starts = starts_all
        self._bits = max(4, int(np.ceil(np.log2(max(2 * len(distinct), 2)))))
        self._tk, self._tv = kernels.build_table(distinct, self._bits)

    def query(
        self, x: np.ndarray, labels: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """x: (K, 3) points; labels: (K,) their class ids (ignored for an any-label
        grid). Returns (distances (K,), indices (K,)): inf and N where no point of the
        label lies within the radius."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        check_shape("x", x, (None, 3))
        if self.any_label or labels is None:
            lab = np.zeros(len(x), np.int64)
        else:
            lab = np.asarray(labels).ravel().astype(np.int64)
            check_shape("labels", lab, (len(x),))
        if self._tree is not None:
            d, j = self._tree.query(
                np.column_stack([x, lab * self._scale]), distance_upper_bound=self.radius
            )
            return d, j
        # a label the grid holds no point of has no key (-1: no answer)
        lab = np.where((lab >= 0) & (lab < self.n_labels), lab, -1)
        query = _kernels().query
        r2 = np.nextafter(self.radius**2, np.inf)
        return query(
            x, lab, self.origin, self.inv_h, self.radius, np.int64(self.n_labels),
            self._tk, self._tv, self._bits, self._starts, self._pts, self._order,
            self._axis, self._coord, r2, self.n, self._box,
        )  # fmt: skip


__all__ = ["RadiusGrid", "compiled", "kdtree_only"]
