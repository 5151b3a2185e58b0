"""The segmenter plug-in base, its registry, and model specs.

A segmenter turns one frame into per-pixel class probabilities over sunrgbd37. Subclass
:class:`Segmenter`, set ``name`` (and ``needs`` when it reads more than the RGB image),
implement :meth:`Segmenter.create` and :meth:`Segmenter.segment`, and decorate the class
with :func:`register_segmenter`; ``semloc segment SCAN --model NAME[:ARG]`` then finds it
without any change to the CLI. Built-in backends: ``sim`` (:mod:`.sim`), ``onnx``
(:mod:`.onnx`), ``tflite`` (:mod:`.tflite`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from ..types import Frame


@dataclass(frozen=True)
class SegmentOptions:
    """Options shared by every backend (the CLI's flags); None = the backend's default.

    labels: the model's label set (overrides the sidecar); input_size: (width, height)
    fed to the model; fit: ``letterbox`` or ``stretch``; scores: ``softmax``, ``paper``
    or ``probs`` (see :func:`semloc.fusion.scores_to_probs`); temperature: of the
    softmax; threads: runtime threads; seed: of the simulated segmenter.
    """

    labels: str | None = None
    input_size: tuple[int, int] | None = None
    fit: str | None = None
    scores: str | None = None
    temperature: float | None = None
    threads: int = 2
    seed: int = 0


class Segmenter:
    """Base of every segmenter backend."""

    name: ClassVar[str] = ""
    #: images of a frame the segmenter reads: any of "rgb", "labels", "instances"
    needs: ClassVar[frozenset[str]] = frozenset({"rgb"})

    @classmethod
    def create(cls, arg: str | None, options: SegmentOptions) -> Segmenter:
        """A ready segmenter from the part of the spec after ``NAME:`` (None if absent)."""
        raise NotImplementedError

    def segment(self, frame: Frame, out_size: tuple[int, int]) -> np.ndarray:
        """Class probabilities of ``frame`` at ``out_size = (width, height)``.

        Returns (height, width, 37) float32, rows summing to 1, sunrgbd37 order, covering
        the whole image (the map's pixel (r, c) is the image region around
        ``((c + 0.5) * W / width, (r + 0.5) * H / height)``).
        """
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """JSON-able facts about the segmenter for the CLI summary."""
        return {"backend": self.name}


_REGISTRY: dict[str, type[Segmenter]] = {}


def register_segmenter(cls: type[Segmenter]) -> type[Segmenter]:
    """Class decorator: make ``cls`` available under ``cls.name`` in model specs."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    _REGISTRY[cls.name] = cls
    return cls


def _load_builtin() -> None:
    from . import onnx, sim, tflite  # noqa: F401  (they register themselves)


def segmenter_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def parse_model_spec(spec: str) -> tuple[str, str | None]:
    """``"onnx:PATH"`` -> ``("onnx", "PATH")``; ``"sim"`` -> ``("sim", None)``.

    Raises :class:`InputError` for an unknown backend name.
    """
    name, sep, arg = spec.partition(":")
    _load_builtin()
    if name not in _REGISTRY:
        known = ", ".join(f"{n}:PATH" if n != "sim" else n for n in sorted(_REGISTRY))
        raise InputError(f"unknown model {spec!r} (known: {known})")
    return name, (arg if sep else None)


def create_segmenter(spec: str, options: SegmentOptions | None = None) -> Segmenter:
    """The segmenter a model spec names (``sim``, ``onnx:PATH``, ``tflite:PATH``, ...)."""
    name, arg = parse_model_spec(spec)
    return _REGISTRY[name].create(arg, options or SegmentOptions())
