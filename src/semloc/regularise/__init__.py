"""Regularisation of fused labels: a CRF over the cloud (:mod:`.crf`) and a prior on the
size of objects (:mod:`.size`). Both are pure array-in/array-out cores; :func:`regularise`
chains them as ``semloc fuse --regularise crf --size-prior`` does."""

from __future__ import annotations

from .crf import CrfConfig, crf_regularise
from .size import SIZE_PRIORS, SizePriorConfig, size_prior_weighting

__all__ = [
    "SIZE_PRIORS",
    "CrfConfig",
    "SizePriorConfig",
    "crf_regularise",
    "size_prior_weighting",
]
