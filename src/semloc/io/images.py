"""Read frame images: colour, depth, and single-channel label / instance PNGs."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import FormatError

#: largest image accepted, in pixels (a 16k x 16k frame); larger headers are rejected
#: before decoding (Pillow would warn, then allocate)
MAX_PIXELS = 16384 * 16384


def open_image(path: str | Path, *, load: bool = True):
    """Open an image with Pillow (decoded when ``load``); FormatError naming the file
    when it is missing, not an image, truncated, or larger than :data:`MAX_PIXELS`.

    Pillow's ``DecompressionBombWarning`` is turned into that error, so a hostile header
    gives one line and no warning.
    """
    from PIL import Image

    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(path)
            w, h = im.size
            if w * h > MAX_PIXELS or w <= 0 or h <= 0:
                im.close()
                raise FormatError(f"image is {w}x{h} pixels (at most {MAX_PIXELS:,})", path)
            if load:
                im.load()
        return im
    except FormatError:
        raise
    except FileNotFoundError:
        raise FormatError("file not found", path) from None
    except (Image.DecompressionBombWarning, Image.DecompressionBombError):
        raise FormatError("image is too large to decode (decompression bomb)", path) from None
    except Exception as exc:
        raise FormatError(f"cannot decode image ({type(exc).__name__})", path) from None


def _open(path: Path):
    return open_image(path)


def read_rgb(path: str | Path) -> np.ndarray:
    """A colour image as (H, W, 3) uint8; FormatError naming the file."""
    path = Path(path)
    with _open(path) as im:
        return np.asarray(im if im.mode == "RGB" else im.convert("RGB"))


def read_index_image(path: str | Path) -> np.ndarray:
    """A single-channel 8- or 16-bit PNG of ids (labels, instances) as (H, W) integers."""
    path = Path(path)
    with _open(path) as im:
        arr = np.asarray(im)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise FormatError(
            f"expected a single-channel 8- or 16-bit image, found {arr.dtype} {arr.shape}", path
        )
    return arr


def read_depth(path: str | Path, scale: float) -> np.ndarray:
    """A 16-bit depth PNG as (H, W) float32 metres (``value / scale``, 0 = no depth)."""
    raw = read_index_image(path)
    if raw.dtype.kind == "i" and raw.size and raw.min() < 0:
        raise FormatError("depth image holds negative values", path)
    return raw.astype(np.float32) / np.float32(scale)


def read_depth_raw(path: str | Path) -> np.ndarray:
    """Decode a 16-bit depth PNG to (H, W) raw integer values; FormatError naming the file."""
    with open_image(path) as im:
        arr = np.asarray(im)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise FormatError(
            f"expected a single-channel 16-bit depth image, found {arr.dtype} {arr.shape}", path
        )
    return arr


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, decoding it fully so a corrupt file is caught."""
    with open_image(path) as im:
        return im.size
