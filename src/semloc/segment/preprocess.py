"""Model input and output geometry: fit an image to the model, resample its output.

* :func:`fit_image` makes the model's input from an image of any size. ``letterbox``
  (the default) scales the image to fit inside the input keeping its aspect ratio and
  centres it, padding the rest with ``pad`` (the normalisation mean, so the pad is 0
  after normalisation); ``stretch`` resizes to the input size and changes the aspect
  ratio. Both resize bilinearly. They return the image's region inside the input.
* :func:`resample` cuts that region out of the model's output (the padding carries no
  image) and samples it bilinearly at the requested output size, so the stored map
  covers exactly the image, at a resolution independent of the model's.

Pixel coordinates are continuous with pixel ``i`` covering ``[i, i + 1)``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, ShapeError

FITS = ("letterbox", "stretch")
Region = tuple[float, float, float, float]  # x0, y0, x1, y1


def fit_region(image_size: tuple[int, int], input_size: tuple[int, int], fit: str) -> Region:
    """Where an image of ``image_size = (W, H)`` lands in an input of ``(w, h)``.

    Returns (x0, y0, x1, y1) in input pixels; the region's size is integral.
    """
    W, H = image_size
    w, h = input_size
    if fit == "stretch":
        return 0.0, 0.0, float(w), float(h)
    if fit != "letterbox":
        raise ConfigError(f"unknown fit {fit!r} (known: {', '.join(FITS)})")
    s = min(w / W, h / H)
    rw, rh = max(1, min(w, round(W * s))), max(1, min(h, round(H * s)))
    x0, y0 = (w - rw) // 2, (h - rh) // 2
    return float(x0), float(y0), float(x0 + rw), float(y0 + rh)


def fit_image(
    rgb: np.ndarray, input_size: tuple[int, int], fit: str = "letterbox", pad: int = 0
) -> tuple[np.ndarray, Region]:
    """The model input made from an image.

    rgb: (H, W, 3) uint8; input_size: (w, h). Returns the input (h, w, 3) uint8 and the
    image's region (x0, y0, x1, y1) in it (see :func:`fit_region`).
    """
    from PIL import Image

    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ShapeError(f"rgb: expected (H, W, 3) uint8, found {rgb.shape} {rgb.dtype}")
    H, W = rgb.shape[:2]
    w, h = input_size
    x0, y0, x1, y1 = (int(v) for v in fit_region((W, H), (w, h), fit))
    rw, rh = x1 - x0, y1 - y0
    im = (
        rgb
        if (rw, rh) == (W, H)
        else np.asarray(Image.fromarray(rgb).resize((rw, rh), Image.BILINEAR))
    )
    if (rw, rh) == (w, h):
        return np.ascontiguousarray(im), (x0, y0, x1, y1)
    out = np.full((h, w, 3), pad, dtype=np.uint8)
    out[y0:y1, x0:x1] = im
    return out, (float(x0), float(y0), float(x1), float(y1))


def normalise(
    img: np.ndarray, mean=(0.0, 0.0, 0.0), std=(255.0, 255.0, 255.0), bgr: bool = False
) -> np.ndarray:
    """(h, w, 3) uint8 -> (h, w, 3) float32 ``(x - mean) / std`` per channel (values on the
    0..255 scale), channels reversed first when ``bgr``."""
    x = img[..., ::-1] if bgr else img
    mean = np.asarray(mean, dtype=np.float32)
    inv = np.float32(1.0) / np.asarray(std, dtype=np.float32)
    return (x.astype(np.float32) - mean) * inv


def _taps(
    lo: float, hi: float, n_src: int, n_out: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear taps: indices i0, i1 (n_out,) into 0..n_src-1 and the weight of i1."""
    step = (hi - lo) / n_out
    x = lo + (np.arange(n_out) + 0.5) * step - 0.5  # source coordinate of each centre
    x = np.clip(x, 0.0, n_src - 1.0)
    i0 = np.floor(x).astype(np.intp)
    i1 = np.minimum(i0 + 1, n_src - 1)
    return i0, i1, (x - i0).astype(np.float32)


def resample(
    scores: np.ndarray,
    region: Region,
    out_size: tuple[int, int],
    *,
    channels_first: bool = False,
    method: str = "auto",
) -> np.ndarray:
    """Cut ``region`` out of a score map and sample it at ``out_size``.

    scores: (h, w, C), or (C, h, w) with ``channels_first``; region: (x0, y0, x1, y1) in
    the map's pixels; out_size: (width, height). Returns (height, width, C) float32.
    ``method``: ``bilinear``, ``nearest`` (the map pixel under each output pixel's
    centre) or ``auto``: nearest when the region holds at least 2 map pixels per output
    pixel along both axes (the map is then much finer than the output, as a network's
    output upsampled inside the model is: DeepLab's 513 x 513), bilinear otherwise.
    Only the taps are read, so a large map costs little.
    """
    if method not in ("auto", "bilinear", "nearest"):
        raise ConfigError(f"unknown resampling method {method!r}")
    if scores.ndim != 3:
        raise ShapeError(f"scores: expected 3 dimensions, found shape {scores.shape}")
    h, w = (scores.shape[1], scores.shape[2]) if channels_first else scores.shape[:2]
    ow, oh = out_size
    x0, y0, x1, y1 = region
    if method == "auto":
        fine = (y1 - y0) >= 2 * oh and (x1 - x0) >= 2 * ow
        method = "nearest" if fine else "bilinear"
    if method == "nearest":
        rows = np.clip(np.floor(y0 + (np.arange(oh) + 0.5) * (y1 - y0) / oh), 0, h - 1)
        cols = np.clip(np.floor(x0 + (np.arange(ow) + 0.5) * (x1 - x0) / ow), 0, w - 1)
        R, C = rows.astype(np.intp)[:, None], cols.astype(np.intp)[None, :]
        out = scores[:, R, C] if channels_first else scores[R, C]
        if channels_first:
            out = np.moveaxis(out, 0, -1)
        return np.ascontiguousarray(out, dtype=np.float32)
    r0, r1, wr = _taps(y0, y1, h, oh)
    c0, c1, wc = _taps(x0, x1, w, ow)
    # gather the four taps of every output pixel (each a run of C values when channels
    # are last), then blend: reads 4 * oh * ow * C values whatever the map's size
    R0, R1, C0, C1 = r0[:, None], r1[:, None], c0[None, :], c1[None, :]
    if channels_first:
        t00, t01 = scores[:, R0, C0], scores[:, R0, C1]
        t10, t11 = scores[:, R1, C0], scores[:, R1, C1]
        wy, wx = wr[None, :, None], wc[None, None, :]
    else:
        t00, t01, t10, t11 = scores[R0, C0], scores[R0, C1], scores[R1, C0], scores[R1, C1]
        wy, wx = wr[:, None, None], wc[None, :, None]
    top = t00.astype(np.float32, copy=False)
    top = top + (t01 - top) * wx
    bot = t10.astype(np.float32, copy=False)
    bot = bot + (t11 - bot) * wx
    out = top + (bot - top) * wy
    if channels_first:
        out = np.moveaxis(out, 0, -1)
    return np.ascontiguousarray(out, dtype=np.float32)


#: the largest image side semloc reads or writes (docs/formats.md)
MAX_SIDE = 16384


def parse_size(text: str, what: str = "size") -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); ValueError with a message otherwise."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{what} must be WIDTHxHEIGHT, e.g. 640x480, found {text!r}") from None
    if w < 1 or h < 1:
        raise ConfigError(f"{what} must be positive, found {text!r}")
    if w > MAX_SIDE or h > MAX_SIDE:  # a probability map that large would not fit in memory
        raise ConfigError(f"{what} must be at most {MAX_SIDE}x{MAX_SIDE}, found {text!r}")
    return w, h
