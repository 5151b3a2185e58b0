"""Compiled kernels of the k-NN CRF (:mod:`semloc.regularise.crf`), when numba is present.

Every row of the CRF's graph has exactly ``k`` neighbours, so a mean-field message is a
gather ``Σ_t w[i, t] Q[nb[i, t]]`` rather than a general sparse product. The kernels
(:mod:`._compiled`) do that gather, the segment message, the softmax and the
label-change count of one iteration in one parallel pass over the rows (float32, into
buffers allocated once); the k-NN search by a grid of cubes (exact: the search widens
until the k-th distance is shorter than the way out of the cubes searched); the pair
weights and segment edges in one pass; the segments by a union-find; the unary and the
output row by row. They need numba (the optional ``semloc[fast]`` extra); without it
:mod:`.crf` takes its numpy/scipy path, which agrees with them up to float32 rounding
(every label the same on the 1M-point cloud of ``semloc bench crf``). This module only
says which path runs.

Pure: arrays in, arrays out (some kernels write into arrays they are given, as named).
"""

from __future__ import annotations

from types import ModuleType

from .._optional import OptionalKernels

_KERNELS = OptionalKernels.of_module("semloc.regularise._compiled")


def _kernels() -> ModuleType | None:
    """The compiled kernels (the module :mod:`._compiled`), or None without numba."""
    return _KERNELS.get()


def active() -> ModuleType | None:
    """The kernels to use: None without numba or inside :func:`numpy_only`."""
    return None if _KERNELS.switched_off else _kernels()


def compiled() -> bool:
    """Whether the CRF runs on the compiled kernels."""
    return active() is not None


#: within the block the CRF takes its numpy/scipy path even when numba is present
#: (benchmarks and tests compare the two in one process)
numpy_only = _KERNELS.off


__all__ = ["active", "compiled", "numpy_only"]
