"""Footprints: the floor-plan cells a cloud occupies, and the space two aligned clouds
share where both saw (pure).

A cloud's *footprint* is the set of cells of a horizontal grid (the plane of ``up``)
its points fall in, holes up to a few cells wide closed (furniture, sparse points).

Two views of one room that each saw part of it share only part of their space even
when they agree everywhere both saw; a look-alike room aligned on a few objects
disagrees *inside* the part both saw, where its walls, floor and furniture stand
elsewhere. The co-visible shared space judges the agreement there only. With ``A``
and ``B`` the voxel sets of the two clouds (one moved into the other's frame) and
``F_A``, ``F_B`` their footprints:

    A' = {a in A : cell(a) in F_B},   B' = {b in B : cell(b) in F_A}

    shared_seen = |A ∩ B| / max(min(|A'|, |B'|), min_seen * min(|A|, |B|))

(1 when the two agree on every voxel both could see; the floor ``min_seen`` keeps a
sliver of common floor plan from counting as full agreement). Two full views of one
room see the same floor plan, so ``A' = A``, ``B' = B`` and it equals the plain
shared fraction ``|A ∩ B| / min(|A|, |B|)``
(:func:`semloc.geometry.voxels.shared_fraction`).
"""

from __future__ import annotations

import numpy as np

from ..errors import check_shape
from . import plane_frame, transform, unique_values
from .voxels import voxel_keys


def footprint_mask(cells: np.ndarray, box: np.ndarray, close: int) -> np.ndarray:
    """(box[0], box[1]) bool: the cells (K, 2) a cloud's points fall in (all inside
    ``box`` (2,)), holes closed by ``close`` steps of dilation then erosion (4-connected;
    no closing when 0)."""
    from scipy import ndimage

    pad = close + 1  # room for the closing at the edges of the box
    mask = np.zeros((int(box[0]) + 2 * pad, int(box[1]) + 2 * pad), bool)
    if len(cells):
        mask[cells[:, 0] + pad, cells[:, 1] + pad] = True
    if close:
        mask = ndimage.binary_closing(mask, iterations=close)
    return mask[pad:-pad, pad:-pad]


def covisible_shared(
    source: np.ndarray,
    target: np.ndarray,
    pose: np.ndarray,
    voxel: float,
    up: np.ndarray | None = None,
    *,
    close: int = 3,
    min_seen: float = 0.1,
) -> float:
    """``shared_seen`` of the module doc: ``source`` (N, 3) points moved by ``pose``
    (4, 4) onto ``target`` (M, 3) points, voxels of side ``voxel`` metres in the
    target's frame, footprints on cells of the same side in the plane of ``up`` (3,;
    the target's, z when None) closed by ``close`` steps; in [0, 1], 0 when either
    cloud has no finite point."""
    check_shape("source", source, (None, 3))
    check_shape("target", target, (None, 3))
    check_shape("pose", pose, (4, 4))
    a = transform(np.asarray(pose, np.float64), np.asarray(source, np.float64))
    b = np.asarray(target, np.float64)
    a = a[np.isfinite(a).all(axis=1)]
    b = b[np.isfinite(b).all(axis=1)]
    if len(a) == 0 or len(b) == 0:
        return 0.0
    keys_a, keys_b = voxel_keys(a, voxel), voxel_keys(b, voxel)
    frame = plane_frame(up)
    cells_a = np.floor(a @ frame[:2].T / voxel).astype(np.int64)
    cells_b = np.floor(b @ frame[:2].T / voxel).astype(np.int64)
    lo = np.minimum(cells_a.min(axis=0), cells_b.min(axis=0))
    box = np.maximum(cells_a.max(axis=0), cells_b.max(axis=0)) - lo + 1
    cells_a -= lo
    cells_b -= lo
    foot_a = footprint_mask(cells_a, box, close)
    foot_b = footprint_mask(cells_b, box, close)
    seen_a = unique_values(keys_a[foot_b[cells_a[:, 0], cells_a[:, 1]]])
    seen_b = unique_values(keys_b[foot_a[cells_b[:, 0], cells_b[:, 1]]])
    all_a, all_b = unique_values(keys_a), unique_values(keys_b)
    common = np.intersect1d(all_a, all_b, assume_unique=True).size
    floor = min_seen * min(all_a.size, all_b.size)
    return min(1.0, common / max(min(seen_a.size, seen_b.size), floor, 1))
