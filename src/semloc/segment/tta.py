"""Test-time augmentation: average a segmenter's probabilities over flipped and rescaled
copies of each frame (``semloc segment --tta flip,scales=0.75,1.0``).

For every scale ``s`` in ``scales`` and, with ``flip``, for the frame and its mirror
image (left-right), the frame's images are resized by ``s`` (RGB bilinear; the label and
instance images the simulated segmenter reads, nearest) and mirrored, segmented at the
same output size, the output mirrored back, and the probability maps are averaged with
equal weights: ``P = (1 / |passes|) Σ_pass unflip(segment(flip(resize(frame, s))))``.
The map covers the whole image whatever the scale (``Segmenter.segment``'s contract), so
the passes line up pixel for pixel. A scale changes what the network sees only when its
input follows the image's size (a model with a dynamic input and no ``input_size``); a
model with a fixed input refits every scale to the same input, and scales are then only
a resampling.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import InputError
from ..types import Frame
from .base import Segmenter


@dataclass(frozen=True)
class TtaConfig:
    """flip: also segment the mirror image (False); scales: image scales (1.0,)."""

    flip: bool = False
    scales: tuple[float, ...] = (1.0,)

    def __post_init__(self) -> None:
        if not self.scales:
            raise InputError("--tta: scales must list at least one scale")
        for s in self.scales:
            if not isinstance(s, int | float) or isinstance(s, bool) or not 0.1 <= s <= 4.0:
                raise InputError(f"--tta: scales must lie in [0.1, 4], found {s!r}")

    @property
    def passes(self) -> list[tuple[float, bool]]:
        """(scale, mirrored) of every pass."""
        flips = (False, True) if self.flip else (False,)
        return [(s, f) for s in self.scales for f in flips]

    @property
    def active(self) -> bool:
        return self.flip or tuple(self.scales) != (1.0,)


def parse_tta(text: str | None) -> TtaConfig:
    """``"flip,scales=0.75,1.0"`` -> TtaConfig(flip=True, scales=(0.75, 1.0)).

    Items are comma-separated: ``flip``, ``scales=S`` (every number after ``scales=`` until
    the next word is a scale), or ``none``. One-line :class:`InputError` on anything else.
    """
    if text is None or text.strip() in ("", "none"):
        return TtaConfig()
    flip = False
    scales: list[float] = []
    in_scales = False
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        if item == "flip":
            flip, in_scales = True, False
        elif item.startswith("scales="):
            in_scales = True
            item = item[len("scales=") :]
            scales.append(_scale(item, text))
        elif in_scales:
            scales.append(_scale(item, text))
        else:
            raise InputError(
                f"--tta: unknown item {item!r} in {text!r} (expected flip and/or scales=S,S,...)"
            )
    return TtaConfig(flip=flip, scales=tuple(scales) if scales else (1.0,))


def _scale(item: str, text: str) -> float:
    try:
        return float(item)
    except ValueError:
        raise InputError(f"--tta: scale {item!r} in {text!r} is not a number") from None


def _resize(img: np.ndarray, size: tuple[int, int], nearest: bool) -> np.ndarray:
    from PIL import Image

    w, h = size
    if img.shape[1] == w and img.shape[0] == h:
        return img
    if nearest:
        rows = np.minimum(
            ((np.arange(h) + 0.5) * img.shape[0] / h).astype(np.int64), img.shape[0] - 1
        )
        cols = np.minimum(
            ((np.arange(w) + 0.5) * img.shape[1] / w).astype(np.int64), img.shape[1] - 1
        )
        return img[rows][:, cols]
    return np.asarray(Image.fromarray(img).resize((w, h), Image.BILINEAR))


def transform_frame(frame: Frame, scale: float, mirror: bool) -> Frame:
    """The frame's images resized by ``scale`` (at least 1 pixel) and, with ``mirror``,
    flipped left-right."""
    width, height = frame.size
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    out = {}
    for kind, nearest in (("rgb", False), ("labels", True), ("instances", True)):
        img = getattr(frame, kind)
        if img is None:
            out[kind] = None
            continue
        img = _resize(np.asarray(img), size, nearest)
        out[kind] = np.ascontiguousarray(img[:, ::-1]) if mirror else img
    return replace(frame, **out)


class TtaSegmenter(Segmenter):
    """A segmenter averaging ``base`` over the passes of ``config`` (module docstring)."""

    def __init__(self, base: Segmenter, config: TtaConfig) -> None:
        self.base = base
        self.config = config
        self.name = base.name  # type: ignore[misc]
        self.needs = base.needs  # type: ignore[misc]

    def segment(self, frame: Frame, out_size: tuple[int, int]) -> np.ndarray:
        total: np.ndarray | None = None
        passes = self.config.passes
        for scale, mirror in passes:
            f = frame if (scale == 1.0 and not mirror) else transform_frame(frame, scale, mirror)
            p = np.asarray(self.base.segment(f, out_size), np.float32)
            if mirror:
                p = p[:, ::-1]
            total = p.copy() if total is None else total + p
        assert total is not None
        total /= np.float32(len(passes))
        return total

    def describe(self) -> dict[str, Any]:
        doc = dict(self.base.describe())
        doc["tta"] = {"flip": self.config.flip, "scales": list(self.config.scales)}
        return doc


def with_tta(segmenter: Segmenter, config: TtaConfig) -> Segmenter:
    """``segmenter`` wrapped for test-time augmentation, or itself when ``config`` does
    nothing (one pass at scale 1, no flip)."""
    return TtaSegmenter(segmenter, config) if config.active else segmenter
