"""The compiled kernel of :mod:`semloc.matching.register` (imported only when numba is
installed, ``semloc[fast]``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def raster_cells(
    cells, labels, n0, n1, phases, wall_weight, object_weight, wall, floor, ceiling
):  # pragma: no cover
    """(2, n0, n1) complex64 maps of (cell (K, 2), label (K,)) rows, duplicates allowed:
    what ``_rasterise(*_unique_cells(cells, labels), ...)`` gives, bit for bit. Each
    cell's labels are gathered in a 64-bit mask (labels modulo 64, as the distinct
    rows are keyed), then its class phases are added in ascending label order, as
    ``np.add.at`` adds the sorted distinct rows."""
    mask = np.zeros((n0, n1), np.uint64)
    one = np.uint64(1)
    for k in range(cells.shape[0]):
        r = cells[k, 0]
        c = cells[k, 1]
        if r < 0 or r >= n0 or c < 0 or c >= n1:
            continue
        mask[r, c] |= one << np.uint64(labels[k] % 64)
    structure = (one << np.uint64(wall)) | (one << np.uint64(floor))
    structure |= (one << np.uint64(ceiling)) | one  # label 0: unlabelled
    objects = ~structure
    wall_bit = one << np.uint64(wall)
    out = np.zeros((2, n0, n1), np.complex64)
    for r in range(n0):
        for c in range(n1):
            m = mask[r, c]
            if m == 0:
                continue
            re = np.float32(wall_weight) if m & wall_bit else np.float32(0.0)
            im = np.float32(object_weight) if m & objects else np.float32(0.0)
            out[0, r, c] = np.complex64(complex(re, im))
            acc = np.complex64(0.0)
            obj = m & objects
            b = 0
            while obj != 0:
                if obj & one:
                    acc = acc + phases[b]
                obj = obj >> one
                b += 1
            out[1, r, c] = acc
    return out
