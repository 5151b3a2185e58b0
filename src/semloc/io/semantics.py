"""semantics/<frame>.npz: per-pixel class probabilities written by ``segment``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..labels import N_CLASSES


def read_probs(path: Path) -> np.ndarray:
    """semantics/<frame>.npz -> (H, W, 37) probabilities; FormatError naming the file."""
    try:
        with np.load(path) as npz:
            if "probs" not in npz.files:
                raise FormatError(
                    f"no array 'probs' (found: {', '.join(npz.files) or 'none'})", path
                )
            probs = npz["probs"]
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"not a readable .npz file ({type(exc).__name__})", path) from None
    if not isinstance(probs, np.ndarray):
        raise FormatError("'probs' is not an array", path)
    if probs.ndim != 3 or probs.shape[2] != N_CLASSES:
        raise FormatError(f"'probs' must have shape (H, W, {N_CLASSES}), found {probs.shape}", path)
    if probs.shape[0] == 0 or probs.shape[1] == 0:
        raise FormatError(f"'probs' is empty (shape {probs.shape})", path)
    if not np.issubdtype(probs.dtype, np.floating):
        raise FormatError(f"'probs' must be floating point, found {probs.dtype}", path)
    if not np.isfinite(probs).all():
        raise FormatError("'probs' holds NaN or infinite values", path)
    if (probs < 0).any():
        raise FormatError("'probs' holds negative values", path)
    return probs
