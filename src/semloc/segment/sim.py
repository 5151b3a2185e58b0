"""The simulated segmenter (``--model sim``): a network's errors applied to ground truth.

It reads a rendered scan's ``labels/NNNNNN.png`` (sunrgbd37 ids, 0 = none),
``instances/NNNNNN.png`` (object instance ids, stable across the frames of a scan and
its rescans; 0 = wall/floor/ceiling/none) and ``rgb/NNNNNN.png``, and returns per-pixel
probabilities with the errors a real network makes (:func:`simulate` is the pure core):

* **Region confusions**, consistent over the frames of a scan: each object instance is,
  with probability ``region_rate``, confused with a similar class (:data:`SIMILAR`:
  chair/sofa, table/desk, cabinet/dresser/night_stand, shelves/bookshelf, picture/
  whiteboard/television, curtain/blinds, ...). A share ``w`` of the region's evidence
  (``region_weight`` range) goes to that class, so ``w > 0.5`` mislabels the object in
  most frames and fusion cannot repair it, while a smaller ``w`` only makes it
  unreliable. Drawn by hashing (seed, place, instance id) -- the same in every frame and,
  for all but a share ``region_rescan`` of the objects (drawn by (seed, scan name,
  instance id)), in every scan of the room: the paper observed that mislabellings are
  consistent, and a network repeats its mistake on an object that looks the same.
* **Boundary errors**, new every frame: the labels are read at positions displaced by a
  smooth random field (``boundary_shift`` of the image width) plus a jitter of half an
  output pixel, so regions bleed into their neighbours near edges.
* **Blob errors**, new every frame: low-frequency random blobs (``blob_rate`` of the
  pixels, on a grid of ``blob_cells`` cells across) where a similar or a common class
  takes over.
* **Poor light**: the darkness ``d`` in [0, 1] of each pixel comes from the RGB frame's
  own local luminance (``d = 1`` at ``dark_lum`` and below, 0 at ``bright_lum`` and
  above); it lowers the margin (``dark_margin``), adds blobs (``dark_blob``) and widens
  the boundary shifts (``dark_shift``).
* **Soft outputs**: the result is a softmax of logits ``margin`` (times a smooth
  per-frame confidence field) above smooth per-class noise of std ``noise``: a peaked,
  non-one-hot distribution whose maximum lies in 0.46-0.97 on 80% of the pixels.

The default parameters give a single-frame pixel accuracy of about 60% (50-70%) on
well-lit frames with typical indoor content, SegNet's level on SUN RGB-D; fusing frames
removes the per-frame errors but not the confident region confusions. Deterministic:
the same seed, scan name and frame index give the same map.

Work is done at the output resolution (160 x 120 for 640 x 480 frames by default):
labels and instances are sampled there, and the RGB frame contributes only its
block-mean luminance (Pillow's box filter).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ..errors import ConfigError, ShapeError
from ..labels import N_CLASSES, SUNRGBD37
from ..types import Frame
from .base import Segmenter, SegmentOptions, register_segmenter

#: similar classes of each sunrgbd37 class, the confusions a network makes most
SIMILAR_NAMES: dict[str, tuple[str, ...]] = {
    "wall": ("door", "whiteboard", "window"),
    "floor": ("floor_mat",),
    "cabinet": ("dresser", "night_stand", "counter"),
    "bed": ("sofa", "pillow"),
    "chair": ("sofa",),
    "sofa": ("chair", "bed"),
    "table": ("desk", "counter"),
    "door": ("wall", "cabinet"),
    "window": ("curtain", "blinds", "picture"),
    "bookshelf": ("shelves", "books"),
    "picture": ("whiteboard", "television", "mirror"),
    "counter": ("table", "cabinet"),
    "blinds": ("curtain", "window"),
    "desk": ("table",),
    "shelves": ("bookshelf", "cabinet"),
    "curtain": ("blinds", "shower_curtain"),
    "dresser": ("cabinet", "night_stand"),
    "pillow": ("sofa", "bed", "clothes"),
    "mirror": ("picture", "window"),
    "floor_mat": ("floor",),
    "clothes": ("towel", "bag"),
    "ceiling": ("wall",),
    "books": ("bookshelf", "paper"),
    "refridgerator": ("cabinet",),
    "television": ("picture", "whiteboard"),
    "paper": ("books",),
    "towel": ("clothes",),
    "shower_curtain": ("curtain",),
    "box": ("cabinet", "bag"),
    "whiteboard": ("picture", "wall"),
    "person": ("clothes",),
    "night_stand": ("dresser", "cabinet", "table"),
    "toilet": ("sink", "bathtub"),
    "sink": ("counter", "toilet"),
    "lamp": ("picture",),
    "bathtub": ("toilet", "sink"),
    "bag": ("box", "clothes"),
}
_K = 3
#: (38, 3) sunrgbd37 ids: SIMILAR[c, k] is the k-th similar class of id c (cycled)
SIMILAR = np.zeros((N_CLASSES + 1, _K), dtype=np.int64)
for _c, _name in enumerate(SUNRGBD37, start=1):
    _ids = [SUNRGBD37.index(s) + 1 for s in SIMILAR_NAMES[_name]]
    SIMILAR[_c] = [_ids[k % len(_ids)] for k in range(_K)]
#: classes a blob of "something else" most often takes (frequent in indoor scenes)
COMMON = np.array([SUNRGBD37.index(n) + 1 for n in ("wall", "floor", "cabinet", "chair",
                                                     "table", "picture", "box")])  # fmt: skip


@dataclass(frozen=True)
class SimSegConfig:
    """Parameters of the simulated segmenter (defaults calibrated to ~60% accuracy).

    seed: with the scan name and frame index, fixes every random draw.
    region_rate: probability that an object instance is confused with a similar class.
    region_rescan: share of the objects whose confusion is drawn anew in each scan of a
        room (its appearance changed); the others repeat the room's (a network makes the
        same mistake on an object that looks the same). 1: every scan draws its own.
    region_weight: (low, high) range of the share of a confused region's evidence that
        goes to the similar class (> 0.5: mislabelled in most frames).
    boundary_shift: std of the smooth per-frame displacement of the labels, as a
        fraction of the image width.
    blob_cells: cells of the blob field across the image width (blob size ~ 1/cells).
    blob_rate: fraction of the pixels in blobs in good light.
    margin: logit of the evidence over the other classes in good light.
    noise: std of the smooth per-class logit noise.
    confidence: relative spread of the smooth per-frame margin field.
    dark_lum, bright_lum: luminance (0..1) of full and of no degradation.
    dark_margin: fraction of the margin lost at full darkness.
    dark_blob: extra blob fraction at full darkness.
    dark_shift: extra relative boundary shift at full darkness.
    temperature: of the final softmax.
    """

    seed: int = 0
    region_rate: float = 0.35
    region_rescan: float = 0.3
    region_weight: tuple[float, float] = (0.3, 0.9)
    boundary_shift: float = 0.012
    blob_cells: int = 5
    blob_rate: float = 0.2
    margin: float = 6.0
    noise: float = 1.2
    confidence: float = 0.3
    dark_lum: float = 0.06
    bright_lum: float = 0.3
    dark_margin: float = 0.6
    dark_blob: float = 0.25
    dark_shift: float = 1.0
    temperature: float = 1.0

    def __post_init__(self) -> None:
        for f in ("boundary_shift", "margin", "noise", "confidence", "dark_lum", "bright_lum",
                  "dark_shift", "temperature", "region_rate", "region_rescan", "blob_rate",
                  "dark_margin", "dark_blob"):  # fmt: skip
            v = getattr(self, f)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{f} must be a finite number >= 0, found {v!r}")
        for f in ("region_rate", "region_rescan", "blob_rate", "dark_margin", "dark_blob"):
            v = getattr(self, f)
            if not 0 <= v <= 1:
                raise ConfigError(f"{f} must lie in [0, 1], found {v}")
        lo, hi = self.region_weight
        if not 0 <= lo <= hi <= 1:
            raise ConfigError(f"region_weight must be 0 <= low <= high <= 1, found {lo, hi}")
        if not 0 <= self.dark_lum < self.bright_lum <= 1:
            raise ConfigError("need 0 <= dark_lum < bright_lum <= 1")
        if self.blob_cells < 1 or self.temperature <= 0 or self.margin <= 0:
            raise ConfigError("blob_cells, temperature and margin must be positive")


def _mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    x = x.astype(np.uint64, copy=True)
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return x


def _uniform(key: int, ids: np.ndarray, k: int) -> np.ndarray:
    """Deterministic uniforms in [0, 1) of (key, id, k), vectorised over ``ids``."""
    h = _mix64(np.asarray(ids, dtype=np.uint64) + np.uint64((key * 0x9E3779B97F4A7C15 + k)
                                                            % 2**64))  # fmt: skip
    h = _mix64(h ^ np.uint64(k * 0x632BE59BD9B4E019 % 2**64))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


def scan_key(seed: int, scan: str) -> int:
    """The 64-bit key of (seed, scan name) that region confusions are drawn from."""
    return (zlib.crc32(scan.encode()) << 32 | (seed & 0xFFFFFFFF)) & (2**64 - 1)


def _lerp_taps(n_src: int, n_out: int):
    """Bilinear taps (i0, i1, weight of i1) with pixel centres aligned."""
    x = np.clip((np.arange(n_out) + 0.5) * (n_src / n_out) - 0.5, 0.0, n_src - 1.0)
    i0 = np.floor(x).astype(np.intp)
    return i0, np.minimum(i0 + 1, n_src - 1), (x - i0).astype(np.float32)


def _smooth(rng: np.random.Generator, cells: tuple[int, int], size: tuple[int, int], c: int):
    """(h, w, c) float32 smooth random field: N(0, 1) nodes interpolated bilinearly,
    separably (rows on the small grid first; no BLAS, whose threads cost more than they
    save on arrays this small)."""
    gh, gw = cells
    w, h = size
    g = rng.standard_normal((gh, gw, c), dtype=np.float32)
    r0, r1, wr = _lerp_taps(gh, h)
    rows = g[r0] + (g[r1] - g[r0]) * wr[:, None, None]  # (h, gw, c)
    c0, c1, wc = _lerp_taps(gw, w)
    left = np.take(rows, c0, axis=1)
    left += (np.take(rows, c1, axis=1) - left) * wc[None, :, None]
    return left


def luminance(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w) mean luminance in [0, 1] of each output pixel's image block.

    rgb: (H, W, 3) uint8; size: (w, h). Rec. 601 weights on the stored values.
    """
    from PIL import Image

    im = Image.fromarray(rgb).convert("L").resize(size, Image.BOX)
    return np.asarray(im, dtype=np.float32) / np.float32(255.0)


def simulate(
    labels: np.ndarray,
    instances: np.ndarray | None,
    rgb: np.ndarray | None,
    out_size: tuple[int, int],
    *,
    scan: str,
    frame: int,
    config: SimSegConfig | None = None,
    place: str | None = None,
) -> np.ndarray:
    """Simulated network output for one frame.

    labels: (H, W) sunrgbd37 ids (0 = none); instances: (H, W) instance ids (0 = none) or
    None (no region confusions); rgb: (H, W, 3) uint8 or None (good light everywhere);
    out_size: (w, h) of the result; scan, frame: with ``config.seed`` they seed the draws;
    place: the scan's place, when known: region confusions are then the room's (the same
    in every scan of it) but for a share ``region_rescan`` of the objects, drawn per scan.
    Returns (h, w, 37) float32 probabilities (rows sum to 1).
    """
    cfg = config or SimSegConfig()
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ShapeError(f"labels: expected (H, W), found shape {labels.shape}")
    H, W = labels.shape
    if instances is not None and instances.shape != labels.shape:
        raise ShapeError(f"instances: expected shape {labels.shape}, found {instances.shape}")
    if rgb is not None and rgb.shape[:2] != labels.shape:
        raise ShapeError(f"rgb: expected shape {(H, W, 3)}, found {rgb.shape}")
    ow, oh = out_size
    key = scan_key(cfg.seed, scan)
    rng = np.random.default_rng([cfg.seed & 0xFFFFFFFF, key >> 32, int(frame)])

    # darkness from the image's own luminance
    if rgb is None:
        dark = np.zeros((oh, ow), np.float32)
    else:
        lum = luminance(rgb, (ow, oh))
        dark = np.clip((cfg.bright_lum - lum) / (cfg.bright_lum - cfg.dark_lum), 0, 1)

    # labels read at displaced positions: boundary errors
    cells_y = max(2, round(cfg.blob_cells * H / W))
    disp = _smooth(rng, (cells_y + 1, cfg.blob_cells + 1), (ow, oh), 2)
    amp = np.float32(cfg.boundary_shift * W) * (1 + np.float32(cfg.dark_shift) * dark)
    jit = rng.uniform(-0.5, 0.5, (2, oh, ow)).astype(np.float32)
    ys = (np.arange(oh, dtype=np.float32)[:, None] + 0.5) * np.float32(H / oh)
    xs = (np.arange(ow, dtype=np.float32)[None, :] + 0.5) * np.float32(W / ow)
    ys = ys + disp[..., 0] * amp + jit[0] * np.float32(H / oh)
    xs = xs + disp[..., 1] * amp + jit[1] * np.float32(W / ow)
    r = np.clip(ys, 0, H - 1).astype(np.intp)
    c = np.clip(xs, 0, W - 1).astype(np.intp)
    lab = labels[r, c].astype(np.int64)
    lab[(lab < 0) | (lab > N_CLASSES)] = 0

    # margin: smooth per-frame confidence, lower in the dark
    conf = _smooth(rng, (cells_y, cfg.blob_cells), (ow, oh), 1)[..., 0]
    m = np.float32(cfg.margin) * (1 + np.float32(cfg.confidence) * np.tanh(conf))
    m *= 1 - np.float32(cfg.dark_margin) * dark
    z = _smooth(rng, (cells_y * 2, cfg.blob_cells * 2), (ow, oh), N_CLASSES)
    z *= np.float32(cfg.noise)
    known = lab > 0
    evid = np.where(known, m, 0).astype(np.float32)

    # region confusions, consistent per (seed, scan, instance)
    target = np.zeros_like(lab)
    share = np.zeros((oh, ow), np.float32)
    if instances is not None:
        inst = instances[r, c].astype(np.int64)
        obj = (inst > 0) & known
        if obj.any():
            ids = inst[obj]
            u1, u2, u3 = (_uniform(key, ids, k) for k in (1, 2, 3))
            if place is not None and cfg.region_rescan < 1:
                room = scan_key(cfg.seed, place)
                keep = _uniform(key, ids, 4) >= cfg.region_rescan  # looks as it did
                u1, u2, u3 = (np.where(keep, _uniform(room, ids, k), u)
                              for k, u in ((1, u1), (2, u2), (3, u3)))  # fmt: skip
            lo, hi = cfg.region_weight
            w = np.where(u1 < cfg.region_rate, lo + (hi - lo) * u2, 0.0)
            share[obj] = w
            target[obj] = SIMILAR[lab[obj], np.minimum((u3 * _K).astype(np.int64), _K - 1)]

    # blobs, new every frame
    bf = _smooth(rng, (cells_y, cfg.blob_cells), (ow, oh), 1)[..., 0]
    bf = (bf - bf.mean()) / max(float(bf.std()), 1e-6)
    rate = np.clip(cfg.blob_rate + cfg.dark_blob * dark, 1e-6, 1 - 1e-6)
    from scipy.special import ndtri

    blob = bf > ndtri(1 - rate)
    pick = rng.integers(0, 2 * _K, (cells_y, cfg.blob_cells))
    common = rng.integers(0, len(COMMON), (cells_y, cfg.blob_cells))
    gy = np.minimum((np.arange(oh) * cells_y) // oh, cells_y - 1)[:, None]
    gx = np.minimum((np.arange(ow) * cfg.blob_cells) // ow, cfg.blob_cells - 1)[None, :]
    pk, cm = pick[gy, gx], COMMON[common[gy, gx]]
    blob_cls = np.where(pk < _K, SIMILAR[lab, np.minimum(pk, _K - 1)], cm)
    blob &= blob_cls != lab

    # logits: evidence split between the label, its region confusion and a blob
    rows, cols = np.indices((oh, ow))
    true_ev = evid * (1 - share)
    true_ev = np.where(blob, true_ev * np.float32(0.4), true_ev)
    z[rows, cols, np.maximum(lab - 1, 0)] += true_ev
    conf_ev = evid * share
    z[rows, cols, np.maximum(target - 1, 0)] += np.where(target > 0, conf_ev, 0)
    blob_ev = np.where(blob, np.maximum(m, np.float32(cfg.margin) * 0.5), 0).astype(np.float32)
    z[rows, cols, np.maximum(blob_cls - 1, 0)] += blob_ev
    z /= np.float32(cfg.temperature)
    z -= z.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z


def config_from_json(doc: dict[str, Any], base: SimSegConfig | None = None) -> SimSegConfig:
    """A :class:`SimSegConfig` with the keys of ``doc`` replaced (ValueError on unknown keys)."""
    base = base or SimSegConfig()
    names = {f.name for f in fields(SimSegConfig)}
    unknown = sorted(set(doc) - names)
    if unknown:
        raise ConfigError(f"unknown sim parameter(s) {', '.join(unknown)}")
    doc = dict(doc)
    if "region_weight" in doc:
        doc["region_weight"] = tuple(doc["region_weight"])
    return replace(base, **doc)


@register_segmenter
class SimSegmenter(Segmenter):
    """``--model sim`` or ``--model sim:PARAMS.json`` (a JSON object of
    :class:`SimSegConfig` fields); ``--seed`` sets the seed."""

    name = "sim"
    needs = frozenset({"rgb", "labels", "instances"})

    def __init__(self, config: SimSegConfig) -> None:
        self.config = config

    @classmethod
    def create(cls, arg: str | None, options: SegmentOptions) -> Segmenter:
        from pathlib import Path

        from ..errors import FormatError
        from ..io.text import read_json

        cfg = SimSegConfig(seed=options.seed)
        if arg:
            path = Path(arg)
            if not path.exists():
                raise FormatError("sim parameter file not found", path)
            doc = read_json(path)
            try:
                if not isinstance(doc, dict):
                    raise ValueError("must hold a JSON object")
                cfg = config_from_json(doc, cfg)
            except (ValueError, TypeError, OverflowError) as exc:
                raise FormatError(str(exc), path) from None
        return cls(cfg)

    def segment(self, frame: Frame, out_size: tuple[int, int]) -> np.ndarray:
        if frame.labels is None:
            raise ShapeError(f"frame {frame.name}: the sim segmenter needs labels/")
        return simulate(
            frame.labels,
            frame.instances,
            frame.rgb,
            out_size,
            scan=frame.scan,
            frame=frame.index,
            config=self.config,
            place=frame.place,
        )

    def describe(self) -> dict[str, Any]:
        from dataclasses import asdict

        return {"backend": self.name, "params": asdict(self.config)}
