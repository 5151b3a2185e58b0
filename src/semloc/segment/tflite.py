"""TensorFlow Lite backend (``--model tflite:PATH``), extra ``semloc[tflite]``.

Runs with LiteRT (PyPI ``ai-edge-litert``), XNNPACK on CPU with ``--threads`` threads.
The output is read through the interpreter's tensor buffer without a copy. A model with a
fixed input is resized to ``--input-size`` when the model allows it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DependencyError, FormatError
from .base import register_segmenter
from .model import ModelSegmenter


def _interpreter_class():
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise DependencyError(
            "the tflite backend needs LiteRT: pip install 'semloc[tflite]' (PyPI ai-edge-litert)"
        ) from None
    return Interpreter


@register_segmenter
class TFLiteSegmenter(ModelSegmenter):
    """A ``.tflite`` model; input NHWC float32 (or uint8/int8, quantised), one output."""

    name = "tflite"
    extra = "tflite"
    default_layout = "nhwc"

    @classmethod
    def read_metadata(cls, path: Path) -> dict[str, Any]:
        """TFLite Support metadata (normalisation, input size, labels)."""
        from .metadata import read_tflite_metadata

        return read_tflite_metadata(path)

    def _open(self, path: Path, threads: int) -> tuple[list[Any], Any]:
        Interpreter = _interpreter_class()
        try:
            interp = Interpreter(model_path=str(path), num_threads=threads)
            interp.allocate_tensors()
        except Exception as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise FormatError(f"not a TFLite model ({first})", path) from None
        self._interp = interp
        inp = interp.get_input_details()
        outs = interp.get_output_details()
        if len(inp) != 1 or not outs:
            raise FormatError(
                f"expected one image input and an output, found {len(inp)} inputs", path
            )
        self._in = inp[0]
        self._out = outs[0]
        shape = [int(d) for d in self._in["shape"]]
        sig = [int(d) for d in self._in.get("shape_signature", self._in["shape"])]
        shape = [None if s < 0 else d for d, s in zip(shape, sig)]
        return shape, np.dtype(self._in["dtype"])

    def _resize_input(self, size: tuple[int, int], layout: str) -> tuple[int, int] | None:
        w, h = size
        shape = [1, h, w, 3] if layout == "nhwc" else [1, 3, h, w]
        try:
            self._interp.resize_tensor_input(self._in["index"], shape, strict=False)
            self._interp.allocate_tensors()
        except Exception:
            return None
        self._in = self._interp.get_input_details()[0]
        self._out = self._interp.get_output_details()[0]
        return w, h

    def _run(self, x: np.ndarray) -> np.ndarray:
        interp = self._interp
        if tuple(self._in["shape"]) != x.shape:
            try:
                interp.resize_tensor_input(self._in["index"], list(x.shape), strict=False)
                interp.allocate_tensors()
            except Exception as exc:
                raise FormatError(
                    f"cannot run at input shape {list(x.shape)} ({exc})", self.path
                ) from None
            self._in = interp.get_input_details()[0]
            self._out = interp.get_output_details()[0]
        interp.set_tensor(self._in["index"], x)
        interp.invoke()
        out = interp.tensor(self._out["index"])()
        oscale, ozero = self._out.get("quantization", (0.0, 0))
        if oscale and not np.issubdtype(out.dtype, np.floating):
            return (out.astype(np.float32) - ozero) * np.float32(oscale)
        return out
