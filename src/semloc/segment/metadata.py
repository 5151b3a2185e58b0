"""What a model file says about itself: TFLite metadata and ONNX metadata properties.

Both readers are pure Python (no runtime needed) and return a sidecar-like dict with the
keys they found (``mean``, ``std``, ``input_size``, ``channel_order``, ``labels``,
``label_set`` and, from ONNX, any sidecar key), or an empty dict. A malformed file gives
:class:`~semloc.errors.FormatError` naming it.

TFLite. A ``.tflite`` file is a FlatBuffer (identifier ``TFL3``) whose ``Model`` table
lists ``metadata`` entries (name, buffer index). The entry named ``TFLITE_METADATA``
points at a buffer holding a second FlatBuffer, the TFLite Support ``ModelMetadata``
(identifier ``M001``): per subgraph, per input tensor, its content (image properties:
colour space, default size) and process units (``NormalizationOptions``: per-channel
``mean`` and ``std``, applied as ``(x - mean) / std``); per output tensor, associated
files, of which a ``TENSOR_AXIS_LABELS`` file names the output channels. Associated
files are packed in a zip archive appended to the model.

ONNX. ``ModelProto.metadata_props`` (field 14, key/value strings) is read from the
protobuf wire format. Recognised keys: ``semloc`` (a whole sidecar as JSON), the sidecar
keys themselves (``label_set``, ``mean``, ``std``, ``scale``, ``offset``,
``input_size``, ``channel_order``, ``outputs``, ``layout``, ``fit``; values as JSON or
comma-separated numbers), and ``labels`` / ``names`` (a JSON list, a Python-style
``{0: 'wall', ...}`` dict, or names separated by newlines or commas).

Labels become a ``label_set`` when they match one of semloc's label sets by name
(:func:`label_set_for_names`).
"""

from __future__ import annotations

import ast
import json
import math
import struct
import zipfile
from pathlib import Path
from typing import Any

from ..errors import FormatError
from ..io.text import json_depth_problem, parse_json

# --------------------------------------------------------------------------- FlatBuffers


class _Fb:
    """Bounds-checked reads of a FlatBuffer held in ``data`` (little-endian)."""

    def __init__(self, data: bytes, path: Path, what: str) -> None:
        self.d = data
        self.path = path
        self.what = what

    def _bad(self, why: str) -> FormatError:
        return FormatError(f"malformed {self.what} ({why})", self.path)

    def u8(self, pos: int) -> int:
        if not 0 <= pos < len(self.d):
            raise self._bad(f"offset {pos} outside the buffer")
        return self.d[pos]

    def u16(self, pos: int) -> int:
        return self._unpack("<H", pos)

    def u32(self, pos: int) -> int:
        return self._unpack("<I", pos)

    def i32(self, pos: int) -> int:
        return self._unpack("<i", pos)

    def u64(self, pos: int) -> int:
        return self._unpack("<Q", pos)

    def _unpack(self, fmt: str, pos: int) -> int:
        n = struct.calcsize(fmt)
        if not 0 <= pos <= len(self.d) - n:
            raise self._bad(f"offset {pos} outside the buffer")
        return struct.unpack_from(fmt, self.d, pos)[0]

    def root(self) -> int:
        return self.u32(0)

    def field(self, table: int, index: int) -> int | None:
        """Absolute position of field ``index`` of the table at ``table``, or None."""
        vt = table - self.i32(table)
        vt_size = self.u16(vt)
        if vt_size < 4 or vt_size % 2:
            raise self._bad(f"vtable size {vt_size}")
        slot = 4 + 2 * index
        if slot + 2 > vt_size:
            return None
        off = self.u16(vt + slot)
        return table + off if off else None

    def ref(self, pos: int) -> int:
        return pos + self.u32(pos)

    def table(self, table: int, index: int) -> int | None:
        p = self.field(table, index)
        return None if p is None else self.ref(p)

    def vector(self, table: int, index: int) -> tuple[int, int] | None:
        """(position of the first element, length) of a vector field, or None."""
        p = self.field(table, index)
        if p is None:
            return None
        v = self.ref(p)
        n = self.u32(v)
        if n > len(self.d):
            raise self._bad(f"vector of {n} elements")
        return v + 4, n

    def tables(self, table: int, index: int) -> list[int]:
        vec = self.vector(table, index)
        if vec is None:
            return []
        start, n = vec
        return [self.ref(start + 4 * i) for i in range(n)]

    def string(self, table: int, index: int) -> str | None:
        vec = self.vector(table, index)
        if vec is None:
            return None
        start, n = vec
        if start + n > len(self.d):
            raise self._bad("string past the end")
        try:
            return self.d[start : start + n].decode("utf-8")
        except UnicodeDecodeError:
            raise self._bad("string is not UTF-8") from None

    def floats(self, table: int, index: int) -> list[float] | None:
        vec = self.vector(table, index)
        if vec is None:
            return None
        start, n = vec
        if start + 4 * n > len(self.d):
            raise self._bad("float vector past the end")
        return list(struct.unpack_from(f"<{n}f", self.d, start))

    def bytes_(self, table: int, index: int) -> bytes | None:
        vec = self.vector(table, index)
        if vec is None:
            return None
        start, n = vec
        if start + n > len(self.d):
            raise self._bad("byte vector past the end")
        return self.d[start : start + n]

    def scalar(self, table: int, index: int, fmt: str, default: int = 0) -> int:
        p = self.field(table, index)
        if p is None:
            return default
        return self._unpack(fmt, p)


# TFLite schema (tensorflow/lite/schema/schema.fbs): Model fields
_MODEL_BUFFERS, _MODEL_METADATA = 4, 6
# Buffer: data [ubyte], offset ulong, size ulong (data kept outside the FlatBuffer)
_BUF_DATA, _BUF_OFFSET, _BUF_SIZE = 0, 1, 2
# Metadata: name string, buffer uint
# TFLite Support metadata_schema.fbs
_MM_SUBGRAPHS = 3  # ModelMetadata.subgraph_metadata
_SG_INPUTS, _SG_OUTPUTS = 2, 3  # SubGraphMetadata input/output_tensor_metadata
_TM_CONTENT, _TM_PROCESS_UNITS, _TM_FILES = 3, 4, 6  # TensorMetadata
_IMAGE_PROPERTIES = 2  # ContentProperties union member
_NORMALIZATION = 1  # ProcessUnitOptions union member
_AXIS_LABELS = 2  # AssociatedFileType.TENSOR_AXIS_LABELS


def read_tflite_metadata(path: Path) -> dict[str, Any]:
    """Normalisation, input size, colour space and output labels from a ``.tflite``
    file's TFLite Support metadata; ``{}`` when it has none."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read ({exc.strerror})", path) from None
    if len(data) < 8 or data[4:8] != b"TFL3":
        return {}  # not a TFLite FlatBuffer: the runtime will say so
    fb = _Fb(data, path, "TFLite model")
    model = fb.root()
    blob = None
    for entry in fb.tables(model, _MODEL_METADATA):
        if fb.string(entry, 0) != "TFLITE_METADATA":
            continue
        index = fb.scalar(entry, 1, "<I")
        buffers = fb.tables(model, _MODEL_BUFFERS)
        if index >= len(buffers):
            raise fb._bad(f"metadata buffer {index} of {len(buffers)}")
        buf = buffers[index]
        blob = fb.bytes_(buf, _BUF_DATA)
        if not blob:
            off, size = fb.scalar(buf, _BUF_OFFSET, "<Q"), fb.scalar(buf, _BUF_SIZE, "<Q")
            if off and size and off + size <= len(data):
                blob = data[off : off + size]
        break
    if not blob:
        return {}
    return _parse_model_metadata(blob, path, data)


def _parse_model_metadata(blob: bytes, path: Path, model_bytes: bytes) -> dict[str, Any]:
    fb = _Fb(blob, path, "TFLite metadata")
    if len(blob) >= 8 and blob[4:8] not in (b"M001", b"\0\0\0\0"):
        raise fb._bad(f"identifier {blob[4:8]!r}, expected b'M001'")
    root = fb.root()
    subgraphs = fb.tables(root, _MM_SUBGRAPHS)
    out: dict[str, Any] = {}
    if not subgraphs:
        return out
    sg = subgraphs[0]
    inputs = fb.tables(sg, _SG_INPUTS)
    if inputs:
        tm = inputs[0]
        for pu in fb.tables(tm, _TM_PROCESS_UNITS):
            if fb.scalar(pu, 0, "<B") != _NORMALIZATION:
                continue
            opts = fb.table(pu, 1)
            if opts is None:
                continue
            mean, std = fb.floats(opts, 0), fb.floats(opts, 1)
            if mean:
                out["mean"] = _per_channel(mean, "mean", path)
            if std:
                out["std"] = _per_channel(std, "std", path)
            break
        content = fb.table(tm, _TM_CONTENT)
        if content is not None and fb.scalar(content, 0, "<B") == _IMAGE_PROPERTIES:
            props = fb.table(content, 1)
            if props is not None:
                space = fb.scalar(props, 0, "<b")
                if space == 1:
                    out["channel_order"] = "rgb"
                size = fb.table(props, 1)
                if size is not None:
                    w, h = fb.scalar(size, 0, "<I"), fb.scalar(size, 1, "<I")
                    if w > 0 and h > 0:
                        out["input_size"] = [w, h]
    outputs = fb.tables(sg, _SG_OUTPUTS)
    if outputs:
        for af in fb.tables(outputs[0], _TM_FILES):
            if fb.scalar(af, 2, "<b") != _AXIS_LABELS:
                continue
            name = fb.string(af, 0)
            if name:
                labels = _packed_file(model_bytes, name, path)
                if labels is not None:
                    out["labels"] = _split_names(labels)
            break
    return out


def _per_channel(v: list[float], key: str, path: Path) -> list[float]:
    if len(v) == 1:
        v = v * 3
    if len(v) != 3:
        raise FormatError(f"metadata {key} has {len(v)} values, expected 1 or 3", path)
    return [float(x) for x in v]


def _packed_file(model_bytes: bytes, name: str, path: Path) -> str | None:
    """A file packed in the zip archive appended to a TFLite model, as text."""
    import io

    try:
        with zipfile.ZipFile(io.BytesIO(model_bytes)) as zf:
            return zf.read(name).decode("utf-8")
    except (zipfile.BadZipFile, KeyError, OSError, EOFError, UnicodeDecodeError, ValueError):
        return None  # a truncated member raises EOFError from inside zipfile


# ------------------------------------------------------------------------------- ONNX


def _varint(data: bytes, pos: int, path: Path) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise FormatError("malformed ONNX model (truncated varint)", path)
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, pos


def _fields(data: bytes, path: Path):
    """(field number, wire type, value) of each top-level protobuf field; the value of a
    length-delimited field is its bytes, of a varint its int; others are skipped."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos, path)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos, path)
            yield number, wire, value
        elif wire == 1:
            pos += 8
        elif wire == 2:
            n, pos = _varint(data, pos, path)
            if pos + n > len(data):
                raise FormatError("malformed ONNX model (field past the end)", path)
            yield number, wire, data[pos : pos + n]
            pos += n
        elif wire == 5:
            pos += 4
        else:
            raise FormatError(f"malformed ONNX model (wire type {wire})", path)
    if pos > len(data):
        raise FormatError("malformed ONNX model (truncated field)", path)


_ONNX_METADATA_PROPS = 14
_SIDECAR_KEYS = (
    "label_set", "channel_order", "layout", "outputs", "fit", "scores",
    "mean", "std", "scale", "offset", "input_size", "temperature",
)  # fmt: skip


def read_onnx_metadata_props(path: Path) -> dict[str, str]:
    """``ModelProto.metadata_props`` of an ONNX file as a dict."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read ({exc.strerror})", path) from None
    props: dict[str, str] = {}
    for number, wire, value in _fields(data, path):
        if number != _ONNX_METADATA_PROPS or wire != 2:
            continue
        key = val = ""
        for n, w, v in _fields(value, path):
            if w == 2 and n in (1, 2):
                try:
                    text = v.decode("utf-8")
                except UnicodeDecodeError:
                    raise FormatError("malformed ONNX model (metadata not UTF-8)", path) from None
                if n == 1:
                    key = text
                else:
                    val = text
        if key:
            props[key] = val
    return props


def read_onnx_metadata(path: Path) -> dict[str, Any]:
    """Sidecar keys from an ONNX model's metadata properties; ``{}`` when none apply."""
    props = read_onnx_metadata_props(path)
    out: dict[str, Any] = {}
    if "semloc" in props:
        try:
            doc = parse_json(props["semloc"])  # nesting limit, huge integers: one line
        except FormatError as exc:
            raise FormatError(f"metadata 'semloc': {exc.message}", path) from None
        if not isinstance(doc, dict):
            raise FormatError("metadata 'semloc' must hold a JSON object", path)
        out.update({k: v for k, v in doc.items() if k in _SIDECAR_KEYS})
    for key in _SIDECAR_KEYS:
        if key in props and key not in out:
            out[key] = _value(props[key])
    for key in ("labels", "names"):
        if key in props and "labels" not in out:
            out["labels"] = _names(props[key], path)
    return out


def _value(text: str) -> Any:
    s = text.strip()
    try:
        return parse_json(s)
    except FormatError:
        pass
    parts = [p for p in s.replace(";", ",").replace("x", ",").split(",") if p.strip()]
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        return s
    if all(math.isfinite(n) and n == int(n) for n in nums) and "." not in s:
        return [int(n) for n in nums] if len(nums) > 1 else int(nums[0])
    return nums if len(nums) > 1 else nums[0]


def _names(text: str, path: Path) -> list[str]:
    s = text.strip()
    if json_depth_problem(s):  # neither parser may recurse into a deep nesting
        raise FormatError("metadata labels: nested too deeply", path)
    for parse in (json.loads, ast.literal_eval):
        try:
            v = parse(s)
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            continue
        if isinstance(v, dict):
            try:
                items = sorted((int(k), str(n)) for k, n in v.items())
            except (TypeError, ValueError):
                raise FormatError("metadata labels: keys must be class indices", path) from None
            return [n for _, n in items]
        if isinstance(v, list | tuple):
            return [str(n) for n in v]
    return _split_names(s)


def _split_names(text: str) -> list[str]:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if len(lines) <= 1 and "," in text:
        lines = [p.strip() for p in text.split(",") if p.strip()]
    # "index<TAB>name" label files: keep the name
    out = []
    for ln in lines:
        parts = ln.split(None, 1)
        out.append(parts[1] if len(parts) == 2 and parts[0].isdigit() else ln)
    return out


# ---------------------------------------------------------------------- labels -> set


def _norm(name: str) -> str:
    first = name.split(";")[0].split(",")[0]
    return first.strip().lower().replace(" ", "_").replace("-", "_")


UNKNOWN_NAMES = {"background", "other", "others", "unknown", "unlabeled", "unlabelled", "void"}


def label_set_for_names(names: list[str], *, min_share: float = 0.9) -> str | None:
    """The semloc label set whose classes these output-channel names are: n names for
    its n classes, or n + 1 with the first an unknown/background class; at least
    ``min_share`` of the names equal (first synonym, case and spaces ignored)."""
    from ..labels import LABEL_SETS

    got = [_norm(n) for n in names]
    for key, ls in LABEL_SETS.items():
        want = [_norm(n) for n in ls.names]
        cand = got
        if len(cand) == len(want) + 1 and (cand[0] in UNKNOWN_NAMES or cand[0] not in want):
            cand = cand[1:]
        if len(cand) != len(want) or not want:
            continue
        same = sum(a == b for a, b in zip(cand, want))
        if same >= min_share * len(want):
            return key
    return None
