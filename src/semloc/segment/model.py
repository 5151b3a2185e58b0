"""What every neural-network backend shares: the model sidecar, pre- and postprocessing.

A backend (:mod:`.onnx`, :mod:`.tflite`, a future torch one) subclasses
:class:`ModelSegmenter` and implements :meth:`ModelSegmenter._open` (load the file,
report the input shape and dtype) and :meth:`ModelSegmenter._run` (one forward pass).
Everything else — the sidecar, fitting the image, normalising, finding the class axis,
cutting out the padding, resampling, score conversion and label mapping — is here.

The sidecar is a JSON file next to the model named ``PATH.json`` (``model.tflite.json``):

```json
{"label_set": "ade20k150", "input_size": [513, 513], "channel_order": "rgb",
 "mean": [127.5, 127.5, 127.5], "std": [127.5, 127.5, 127.5],
 "outputs": "logits", "fit": "letterbox"}
```

Every key is optional (:class:`ModelConfig` has the defaults); ``scale`` and ``offset``
(``x * scale + offset``) may replace ``mean``/``std``. Command-line flags override it.

Where the configuration comes from, first found wins (``describe()["config_source"]``):

1. the sidecar next to the model (``PATH.json``);
2. a sidecar shipped with semloc for a known public model, found by the SHA-256 of the
   model file (``semloc/segment/sidecars/*.json``, key ``sha256``);
3. the model's own metadata (:mod:`.metadata`: TFLite Support metadata, ONNX
   ``metadata_props``): normalisation, input size, colour order, and the output labels,
   matched by name to a label set;
4. the defaults, with one warning per model when nothing said how to normalise the
   input (the default is ``x / 255``).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, FormatError, LabelSetError, ShapeError
from ..fusion import scores_to_probs
from ..labels import get_label_set
from ..labels.mapping import channel_offset, to_sunrgbd37
from ..types import Frame
from .base import Segmenter, SegmentOptions
from .preprocess import FITS, fit_image, normalise, resample

log = logging.getLogger(__name__)

OUTPUTS = ("logits", "probabilities")
#: sidecars shipped for known public models, each naming its model files' SHA-256
SIDECAR_DIR = Path(__file__).parent / "sidecars"
NORMALISATION_KEYS = ("mean", "std", "scale", "offset")
_WARNED: set[str] = set()


@dataclass(frozen=True)
class ModelConfig:
    """How to feed a model and read its output (the sidecar's keys).

    label_set: classes of the output channels (``sunrgbd37``, ``nyu40``, ``scannet20``,
        ``ade20k150``); n channels are ids 1..n, n + 1 channels have channel 0 = unknown.
    input_size: (width, height) fed to the model, or None: the model's own fixed size,
        else the image's size.
    channel_order: ``rgb`` or ``bgr``.
    mean, std: per-channel normalisation ``(x - mean) / std`` of 0..255 values
        (default: x / 255). Ignored for a model whose input is uint8.
    layout: ``nhwc`` or ``nchw``, or None to read it from the model's input shape.
    outputs: ``logits`` (scores) or ``probabilities``.
    fit: ``letterbox`` (keep the aspect ratio, pad) or ``stretch``.
    scores: conversion to probabilities, None = ``softmax`` for logits, ``probs`` for
        probabilities; ``paper`` is the paper's min-shift rule.
    temperature: of the softmax.
    """

    label_set: str = "sunrgbd37"
    input_size: tuple[int, int] | None = None
    channel_order: str = "rgb"
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (255.0, 255.0, 255.0)
    layout: str | None = None
    outputs: str = "logits"
    fit: str = "letterbox"
    scores: str | None = None
    temperature: float = 1.0

    @property
    def score_method(self) -> str:
        if self.scores is not None:
            return self.scores
        return "softmax" if self.outputs == "logits" else "probs"

    def with_options(self, options: SegmentOptions) -> ModelConfig:
        """This config with the command-line flags that were given applied over it."""
        over: dict[str, Any] = {}
        if options.labels is not None:
            over["label_set"] = options.labels
        if options.input_size is not None:
            over["input_size"] = tuple(options.input_size)
        if options.fit is not None:
            over["fit"] = options.fit
        if options.scores is not None:
            over["scores"] = options.scores
        if options.temperature is not None:
            over["temperature"] = options.temperature
        return replace(self, **over)


def _triple(doc: dict, key: str, path: Path) -> tuple[float, float, float]:
    v = doc[key]
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v, v, v]
    if (
        not isinstance(v, list)
        or len(v) != 3
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    ):
        raise FormatError(f"{key!r} must be a number or a list of 3 numbers, found {v!r}", path)
    return float(v[0]), float(v[1]), float(v[2])


def _sidecar_schema():
    """Types and ranges of the sidecar's keys (:mod:`semloc.io.schema`)."""
    from ..io import schema as S

    def triple(el):
        return S.Either((el, S.NumArray((3,), el)))

    offset = S.Num(-1e6, 1e6)
    scale = S.Num(-1e6, 1e6, min_abs=1e-6)
    name = S.Str(max_len=100)
    return S.Obj(
        optional={
            "label_set": name,
            "channel_order": name,
            "layout": name,
            "outputs": name,
            "fit": name,
            "scores": name,
            "input_size": S.NumArray((2,), S.Num(1, 16384, integer=True)),
            "mean": triple(offset),
            "std": triple(scale),
            "offset": triple(offset),
            "scale": triple(scale),
            "temperature": S.Num(0, 1e6, lo_open=True),
            "sha256": S.Either((S.Str(max_len=128), S.Arr(S.Str(max_len=128), max_len=64))),
            "format": S.Anything(),
            "about": S.Anything(),
        },
        extra=None,
    )


def _sidecar_doc(path: Path) -> dict[str, Any]:
    """A sidecar's JSON object, checked against its schema (strict UTF-8, nesting limit)."""
    from ..io import schema
    from ..io.text import read_json

    doc = read_json(path)
    if not isinstance(doc, dict):
        raise FormatError("must hold a JSON object", path)
    schema.check(doc, _sidecar_schema(), path)
    return doc


def read_sidecar(path: Path) -> ModelConfig:
    """Parse a model sidecar; :class:`FormatError` naming the file and the key."""
    return config_from_doc(_sidecar_doc(path), path)


def config_from_doc(doc: dict[str, Any], path: Path) -> ModelConfig:
    """A :class:`ModelConfig` from a sidecar document (``path`` names it in errors)."""
    known = {f.name for f in fields(ModelConfig)} | {
        "scale",
        "offset",
        "format",
        "about",
        "sha256",
    }
    unknown = sorted(set(doc) - known)
    if unknown:
        raise FormatError(f"unknown key(s) {', '.join(unknown)}", path)
    kw: dict[str, Any] = {}
    for key in ("label_set", "channel_order", "layout", "outputs", "fit", "scores"):
        if key in doc:
            if not isinstance(doc[key], str):
                raise FormatError(f"{key!r} must be a string, found {doc[key]!r}", path)
            kw[key] = doc[key]
    if "input_size" in doc:
        v = doc["input_size"]
        if not (
            isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and x > 0 for x in v)
        ):
            raise FormatError(f"'input_size' must be [width, height], found {v!r}", path)
        kw["input_size"] = (v[0], v[1])
    if "mean" in doc or "std" in doc:
        if "scale" in doc or "offset" in doc:
            raise FormatError("give either mean/std or scale/offset, not both", path)
        if "mean" in doc:
            kw["mean"] = _triple(doc, "mean", path)
        if "std" in doc:
            kw["std"] = _triple(doc, "std", path)
    elif "scale" in doc or "offset" in doc:
        scale = _triple(doc, "scale", path) if "scale" in doc else (1.0, 1.0, 1.0)
        offset = _triple(doc, "offset", path) if "offset" in doc else (0.0, 0.0, 0.0)
        if any(s == 0 for s in scale):
            raise FormatError("'scale' must not be 0", path)
        kw["std"] = tuple(1.0 / s for s in scale)
        kw["mean"] = tuple(-o / s for o, s in zip(offset, scale))
    if "temperature" in doc:
        kw["temperature"] = doc["temperature"]
    try:
        cfg = ModelConfig(**kw)
        check_config(cfg)
    except (ValueError, LabelSetError) as exc:
        raise FormatError(str(exc), path) from None
    return cfg


def check_config(cfg: ModelConfig) -> None:
    """ValueError (or LabelSetError) naming the first bad field of a config."""
    get_label_set(cfg.label_set)
    if cfg.channel_order not in ("rgb", "bgr"):
        raise ConfigError(f"channel_order must be 'rgb' or 'bgr', found {cfg.channel_order!r}")
    if cfg.layout not in (None, "nhwc", "nchw"):
        raise ConfigError(f"layout must be 'nhwc' or 'nchw', found {cfg.layout!r}")
    if cfg.outputs not in OUTPUTS:
        raise ConfigError(f"outputs must be one of {', '.join(OUTPUTS)}, found {cfg.outputs!r}")
    if cfg.fit not in FITS:
        raise ConfigError(f"fit must be one of {', '.join(FITS)}, found {cfg.fit!r}")
    if cfg.scores not in (None, "softmax", "paper", "probs"):
        raise ConfigError(f"scores must be softmax, paper or probs, found {cfg.scores!r}")
    if any(s == 0 for s in cfg.std):
        raise ConfigError("std must not be 0")
    t = cfg.temperature
    if not isinstance(t, int | float) or isinstance(t, bool) or not t > 0:
        raise ConfigError(f"temperature must be a positive number, found {t!r}")


class ModelSegmenter(Segmenter):
    """A neural network in a file. Subclasses implement :meth:`_open` and :meth:`_run`.

    Per frame: fit the image into the input (:func:`.preprocess.fit_image`), normalise,
    run, cut the image's region out of the output and resample it to the output size
    (:func:`.preprocess.resample`, on the scores), convert scores to probabilities over
    the model's classes (:func:`semloc.fusion.scores_to_probs`), map them into sunrgbd37
    (:func:`semloc.labels.mapping.to_sunrgbd37`).
    """

    #: default input layout when the model's shape does not tell
    default_layout: ClassVar[str] = "nhwc"
    #: the pip extra that installs the runtime
    extra: ClassVar[str] = ""

    def __init__(self, path: Path, config: ModelConfig, threads: int = 2) -> None:
        self.path = Path(path)
        self.config = config
        self.threads = threads
        if not self.path.is_file():
            raise FormatError("model file not found", self.path)
        shape, self.input_dtype = self._open(self.path, threads)
        if len(shape) != 4:
            raise FormatError(
                f"model input must be 4-D (batch, ...), found shape {list(shape)}", self.path
            )
        layout = config.layout
        if layout is None:
            if shape[3] == 3:
                layout = "nhwc"
            elif shape[1] == 3:
                layout = "nchw"
            else:
                layout = self.default_layout
        self.layout = layout
        hw = (shape[1], shape[2]) if layout == "nhwc" else (shape[2], shape[3])
        fixed = None if any(not isinstance(d, int) or d <= 0 for d in hw) else (hw[1], hw[0])
        want = config.input_size
        if want is not None and fixed is not None and tuple(want) != fixed:
            fixed = self._resize_input(want, layout)
            if fixed is None:
                raise FormatError(
                    f"model input is fixed at {hw[1]}x{hw[0]}, cannot run at "
                    f"{want[0]}x{want[1]} (drop --input-size or the sidecar's input_size)",
                    self.path,
                )
        self.fixed_size = fixed
        self.label_set = get_label_set(config.label_set)
        self.pad = int(np.clip(np.rint(np.mean(config.mean)), 0, 255))

    # -- backend hooks ------------------------------------------------------------------
    def _open(self, path: Path, threads: int) -> tuple[list[Any], Any]:
        """Load the model; return its input shape (None/str for dynamic dims) and dtype."""
        raise NotImplementedError

    def _resize_input(self, size: tuple[int, int], layout: str) -> tuple[int, int] | None:
        """Make a fixed-size input ``size = (w, h)`` if the runtime can; None if not."""
        return None

    def _run(self, x: np.ndarray) -> np.ndarray:
        """One forward pass: x (1, h, w, 3) or (1, 3, h, w) -> the first output, batch
        dimension included. The result may be a view valid until the next call."""
        raise NotImplementedError

    # -- the shared pipeline --------------------------------------------------------------
    def input_size_for(self, image_size: tuple[int, int]) -> tuple[int, int]:
        if self.fixed_size is not None:
            return self.fixed_size
        return tuple(self.config.input_size or image_size)  # type: ignore[return-value]

    def _class_axis(self, out: np.ndarray) -> tuple[int, int]:
        """(axis of the classes in the batch-free output, channel offset)."""
        n = self.label_set.n_classes
        if out.ndim != 3:
            raise FormatError(
                f"model output must be (1, H, W, C) or (1, C, H, W), found shape {[1, *out.shape]}",
                self.path,
            )
        first_ok = out.shape[0] in (n, n + 1)
        last_ok = out.shape[2] in (n, n + 1)
        if last_ok and (not first_ok or self.layout == "nhwc"):
            axis = 2
        elif first_ok:
            axis = 0
        else:
            raise FormatError(
                f"model output shape {[1, *out.shape]} does not match label set "
                f"{self.label_set.name}: expected {n} or {n + 1} class channels "
                "(set label_set in the sidecar or --labels)",
                self.path,
            )
        try:
            offset = channel_offset(self.label_set, out.shape[axis])
        except ShapeError as exc:  # pragma: no cover - excluded above
            raise FormatError(str(exc), self.path) from None
        return axis, offset

    def segment(self, frame: Frame, out_size: tuple[int, int]) -> np.ndarray:
        """(height, width, 37) float32 sunrgbd37 probabilities at ``out_size``."""
        rgb = frame.rgb
        assert rgb is not None
        in_size = self.input_size_for(frame.size)
        cfg = self.config
        img, region = fit_image(rgb, in_size, cfg.fit, self.pad)
        if np.issubdtype(np.dtype(self.input_dtype), np.floating):
            x = normalise(img, cfg.mean, cfg.std, cfg.channel_order == "bgr")
            x = x.astype(self.input_dtype, copy=False)
        else:
            x = img[..., ::-1] if cfg.channel_order == "bgr" else img
            x = x.astype(self.input_dtype, copy=False)
        x = x[None] if self.layout == "nhwc" else np.transpose(x, (2, 0, 1))[None]
        out = self._run(np.ascontiguousarray(x))
        out = out[0] if out.ndim == 4 and out.shape[0] == 1 else out
        axis, _ = self._class_axis(out)
        first = axis == 0
        h, w = (out.shape[1], out.shape[2]) if first else (out.shape[0], out.shape[1])
        sx, sy = w / in_size[0], h / in_size[1]
        reg = (region[0] * sx, region[1] * sy, region[2] * sx, region[3] * sy)
        scores = resample(out, reg, out_size, channels_first=first)
        probs = scores_to_probs(scores, cfg.score_method, cfg.temperature)
        return to_sunrgbd37(probs, self.label_set)

    def describe(self) -> dict[str, Any]:
        cfg = self.config
        return {
            "backend": self.name,
            "model_file": str(self.path),
            "label_set": cfg.label_set,
            "input_size": list(self.fixed_size) if self.fixed_size else cfg.input_size,
            "fit": cfg.fit,
            "scores": cfg.score_method,
            "threads": self.threads,
            "config_source": getattr(self, "config_source", "defaults"),
        }

    @classmethod
    def create(cls, arg: str | None, options: SegmentOptions) -> Segmenter:
        from ..errors import InputError

        if not arg:
            raise InputError(f"--model {cls.name}:PATH needs the model file's path")
        path = Path(arg)
        if not path.is_file():
            raise FormatError("model file not found", path)
        cfg, source, normalised, meta_error = resolve_config(path, cls.read_metadata)
        cfg = cfg.with_options(options)
        try:
            check_config(cfg)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        seg = cls(path, cfg, options.threads)
        seg.config_source = source
        if meta_error:
            log.warning("%s: model metadata ignored: %s", path, meta_error)
        floating = np.issubdtype(np.dtype(seg.input_dtype), np.floating)
        if not normalised and floating and str(path.resolve()) not in _WARNED:
            _WARNED.add(str(path.resolve()))
            log.warning(
                "%s: no sidecar, shipped sidecar or model metadata says how to normalise "
                "the input; assuming (x - %s) / %s of 0..255 %s values (write %s to say)",
                path,
                _fmt3(cfg.mean),
                _fmt3(cfg.std),
                cfg.channel_order.upper(),
                path.name + ".json",
            )
        return seg

    @classmethod
    def read_metadata(cls, path: Path) -> dict[str, Any]:
        """Sidecar keys the model file itself carries (backends override)."""
        return {}


def _fmt3(v: tuple[float, float, float]) -> str:
    vals = [f"{x:g}" for x in v]
    return vals[0] if len(set(vals)) == 1 else "(" + ", ".join(vals) + ")"


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise FormatError(f"cannot read ({exc.strerror})", path) from None
    return h.hexdigest()


def packaged_sidecars() -> dict[str, Path]:
    """SHA-256 -> shipped sidecar file, for every sidecar in :data:`SIDECAR_DIR`."""
    out: dict[str, Path] = {}
    for f in sorted(SIDECAR_DIR.glob("*.json")):
        doc = _sidecar_doc(f)
        hashes = doc.get("sha256", [])
        for h in [hashes] if isinstance(hashes, str) else hashes:
            out[str(h).lower()] = f
    return out


def find_packaged_sidecar(model: Path) -> Path | None:
    """The shipped sidecar for this model file (by its SHA-256), or None."""
    table = packaged_sidecars()
    if not table:
        return None
    return table.get(file_sha256(model))


def resolve_config(path: Path, read_metadata) -> tuple[ModelConfig, str, bool, str | None]:
    """(config, where it came from, whether anything said how to normalise, why the
    metadata could not be read or None) for the model file ``path``: its sidecar, a
    shipped sidecar by hash, its metadata, or defaults. Unreadable metadata is left for
    the caller to report once the runtime has accepted the file.

    read_metadata: ``path -> dict`` of sidecar keys from the model file (may hold
    ``labels``, matched to a label set by name).
    """
    from .metadata import label_set_for_names

    sidecar = path.with_name(path.name + ".json")
    if sidecar.is_file():
        doc = _sidecar_doc(sidecar)
        return config_from_doc(doc, sidecar), f"sidecar {sidecar}", _normalised(doc), None
    shipped = find_packaged_sidecar(path)
    if shipped is not None:
        doc = _sidecar_doc(shipped)
        return config_from_doc(doc, shipped), f"shipped {shipped.name}", _normalised(doc), None
    try:
        meta = dict(read_metadata(path))
    except FormatError as exc:
        return ModelConfig(), "defaults", False, str(exc)
    if meta:
        labels = meta.pop("labels", None)
        if labels and "label_set" not in meta:
            found = label_set_for_names(list(labels))
            if found is not None:
                meta["label_set"] = found
            else:
                log.warning(
                    "%s: the model's %d output labels match no known label set (first: %s); "
                    "give label_set in %s or --labels",
                    path,
                    len(labels),
                    ", ".join(map(str, labels[:3])),
                    path.name + ".json",
                )
        if meta:
            try:
                cfg = config_from_doc(meta, path)
            except FormatError as exc:
                return ModelConfig(), "defaults", False, str(exc)
            return cfg, "metadata", _normalised(meta), None
    log.info("%s: no sidecar %s, no shipped sidecar, no metadata: defaults", path, sidecar)
    return ModelConfig(), "defaults", False, None


def _normalised(doc: dict[str, Any]) -> bool:
    return any(k in doc for k in NORMALISATION_KEYS)
