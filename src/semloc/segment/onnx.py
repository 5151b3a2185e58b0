"""ONNX backend (``--model onnx:PATH``), extra ``semloc[onnx]``.

Runs with onnxruntime's CPU provider on ``--threads`` intra-op threads. The input may be
NCHW or NHWC (read from the model's shape, or ``layout`` in the sidecar) with fixed or
dynamic height and width; a dynamic input runs at ``--input-size``, the sidecar's
``input_size``, or the image's own size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DependencyError, FormatError
from .base import register_segmenter
from .model import ModelSegmenter

_DTYPES = {
    "tensor(float)": np.float32,
    "tensor(float16)": np.float16,
    "tensor(double)": np.float64,
    "tensor(uint8)": np.uint8,
    "tensor(int8)": np.int8,
}


def _ort():
    try:
        import onnxruntime
    except ImportError:
        raise DependencyError(
            "the onnx backend needs onnxruntime: pip install 'semloc[onnx]'"
        ) from None
    return onnxruntime


@register_segmenter
class ONNXSegmenter(ModelSegmenter):
    """An ``.onnx`` model with one image input; its first output is the class scores."""

    name = "onnx"
    extra = "onnx"
    default_layout = "nchw"

    @classmethod
    def read_metadata(cls, path: Path) -> dict[str, Any]:
        """Sidecar keys from the model's ``metadata_props``."""
        from .metadata import read_onnx_metadata

        return read_onnx_metadata(path)

    def _open(self, path: Path, threads: int) -> tuple[list[Any], Any]:
        ort = _ort()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:
            text = str(exc).strip().splitlines()
            first = text[0] if text else type(exc).__name__
            raise FormatError(f"not an ONNX model ({first[:200]})", path) from None
        inputs = sess.get_inputs()
        if len(inputs) != 1:
            raise FormatError(f"expected one image input, found {len(inputs)}", path)
        self._sess = sess
        self._input = inputs[0].name
        self._output = sess.get_outputs()[0].name
        dtype = _DTYPES.get(inputs[0].type)
        if dtype is None:
            raise FormatError(f"unsupported input type {inputs[0].type}", path)
        shape = [d if isinstance(d, int) else None for d in inputs[0].shape]
        return shape, np.dtype(dtype)

    def _run(self, x: np.ndarray) -> np.ndarray:
        try:
            (out,) = self._sess.run([self._output], {self._input: x})
        except Exception as exc:
            text = str(exc).strip().splitlines()
            why = text[0][:200] if text else type(exc).__name__
            raise FormatError(
                f"inference failed at input shape {list(x.shape)} ({why})",
                self.path,
            ) from None
        return np.asarray(out)
