"""Per-pixel class probabilities of any label set -> sunrgbd37 probabilities.

A model's output channels are the classes of its label set: either ``n`` channels
(channel ``k`` = class id ``k + 1``) or ``n + 1`` channels with channel 0 = unknown /
"other" (ADE20K networks, NYU40 networks with a void class). Each source class maps to
one sunrgbd37 class or to unknown (:attr:`semloc.labels.LabelSet.to_sunrgbd37`).
Probabilities of source classes mapping to the same target are summed; the mass of
unknown classes is spread evenly over the 37 (it carries no information; docs/formats.md).
Rows of the result sum to 1 when the input's rows do.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from . import N_CLASSES, LabelSet, get_label_set


def channel_offset(label_set: LabelSet, n_channels: int) -> int:
    """0 when the ``n_channels`` outputs are ids 1..n, 1 when channel 0 is unknown.

    Raises :class:`ShapeError` when ``n_channels`` is neither ``n`` nor ``n + 1``.
    """
    n = label_set.n_classes
    if n_channels == n:
        return 0
    if n_channels == n + 1:
        return 1
    raise ShapeError(
        f"{n_channels} output channels do not match label set {label_set.name} "
        f"({n} classes, or {n + 1} with channel 0 = unknown)"
    )


def mapping_matrix(label_set: str | LabelSet, n_channels: int) -> np.ndarray:
    """(n_channels, 37) float32 matrix ``M``: ``probs37 = probs @ M``.

    Row ``c`` is one-hot at the sunrgbd37 class of channel ``c``'s source class, or
    ``1/37`` everywhere for a channel with no counterpart (unknown).
    """
    ls = get_label_set(label_set) if isinstance(label_set, str) else label_set
    offset = channel_offset(ls, n_channels)
    ids = np.arange(n_channels) + (1 - offset)  # source class id of each channel
    target = ls.to_sunrgbd37[ids].astype(np.int64)  # 0 = unknown
    M = np.zeros((n_channels, N_CLASSES), dtype=np.float32)
    known = target > 0
    M[np.nonzero(known)[0], target[known] - 1] = 1.0
    M[~known] = np.float32(1.0 / N_CLASSES)
    return M


def to_sunrgbd37(probs: np.ndarray, label_set: str | LabelSet) -> np.ndarray:
    """Map class probabilities into sunrgbd37.

    probs: (..., C) probabilities over the channels of ``label_set`` (C = n or n + 1, see
    the module docstring). Returns (..., 37) float32.
    """
    probs = np.asarray(probs, dtype=np.float32)
    if probs.ndim < 1:
        raise ShapeError(f"probs: expected (..., C), found shape {probs.shape}")
    ls = get_label_set(label_set) if isinstance(label_set, str) else label_set
    if ls.name == "sunrgbd37" and probs.shape[-1] == N_CLASSES:
        return probs
    c = probs.shape[-1]
    M = mapping_matrix(ls, c)
    flat = probs.reshape(-1, c)
    out = np.empty((flat.shape[0], N_CLASSES), dtype=np.float32)
    # A product in blocks small enough (rows * c * 37 < 2^18) that OpenBLAS runs each on
    # one thread: its worker threads would otherwise spin after every call and compete
    # with the model runtime's threads for the same cores (a 151-class map of 160 x 120:
    # 2.6 ms, against 14 ms for index sums and 13 ms lost by the next inference).
    step = max(1, 200_000 // (c * N_CLASSES))
    for i in range(0, flat.shape[0], step):
        np.matmul(flat[i : i + step], M, out=out[i : i + step])
    return out.reshape(*probs.shape[:-1], N_CLASSES)
