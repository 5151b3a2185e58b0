"""Bayesian multi-view fusion of per-pixel class probabilities into a registered cloud.

For every frame (camera-to-world pose ``T_cw``, probability map ``(h, w, C)``, optional
depth image) each point is projected into the image by the paper's Eq. 7 (pixel =
K · T_wc · p_world), culled to the view frustum, tested for visibility, and its class
distribution is multiplied by the distribution of the pixel it falls on, then renormalised.

Choices beyond the paper (each a :class:`FusionConfig` field):

* **Log space with a floor.** The update is ``log_post[i] += log(max(p_pixel, floor))``.
  Working in logs cannot underflow however many frames are fused, and the floor removes
  the zero-lock: the paper's min-shift conversion gives the weakest class exactly 0, which
  in probability space would pin that class at 0 for ever; with the floor one frame can
  count at most ``-log(floor)`` nats against a class (9.2 nats for the default 1e-4), so
  later frames can still raise it.
* **Renormalisation by a max shift.** A log posterior is only defined up to a constant
  per point, so shifting a point's row so that its largest value is 0 (``log_post -=
  max``) *is* a renormalisation; it keeps the numbers bounded without an ``exp`` per
  frame. It is done every ``shift_every`` observations of the point (16): between shifts
  a row drifts down by at most ``shift_every * -log(floor)`` (147 nats by default), far
  inside float32's exact range, and the per-frame reduction is saved. The exact
  log-sum-exp normalisation is applied once, when the probabilities are returned.
* **Visibility by a z-buffer of the cloud itself.** In-view points are written into a
  per-pixel nearest-depth buffer (``np.minimum.at``); the buffer is then min-filtered over
  a ``splat`` x ``splat`` window, which is exactly splatting every point to a square of
  that size. A point is visible iff ``z <= zbuffer[pixel] * (1 + rel_tol)``. The splat
  size is ``config.splat`` or, when that is None, derived per frame from the cloud's
  density: the median pixel footprint ``fx * spacing / z`` of the in-view points, rounded
  up to an odd size, clamped to ``1..max_splat``; ``spacing`` is ``config.spacing`` or
  estimated once from the cloud (see :func:`estimate_spacing`). A sparse cloud thus does
  not "see through" itself between its points.
* **Depth images.** When a frame carries a depth image (metres, 0 = no reading) the
  z-buffer is replaced by the depth test: visible iff ``depth > 0`` and
  ``|z - depth| <= depth_tol * depth``. The depth pixel of a point is found with the depth
  camera's own intrinsics when the fuser has them (``depth_K``; scan.json
  ``depth_intrinsics``): the point's continuous colour pixel (u, v) is taken back to the
  normalised ray ``((u - cx) / fx, (v - cy) / fy)`` and projected with ``depth_K``
  (depth and colour share the pose); a point projecting outside the depth image has no
  reading and is not visible. Without ``depth_K`` the colour pixel is scaled to the depth
  image (below).
* **Other resolutions.** Pixel coordinates follow OpenCV (integer u, v at pixel centres,
  so ``cx = (width - 1) / 2`` is the image centre). A probability map or depth image of
  size ``(h, w)`` other than ``(height, width)`` is sampled at the scaled pixel, nearest:
  the image pixel ``(col, row) = (round(u), round(v))`` reads map column
  ``floor((col + 0.5) * w / width)`` and row ``floor((row + 0.5) * h / height)``.
* **Per-frame confidence weighting** (off by default). With ``confidence_temperature``
  ``T``, a frame's log-likelihoods are multiplied by ``w = exp(-(1 - c) / T)`` before
  they are added, ``c`` being the frame's mean confidence (the mean over its map's pixels
  of the largest class probability): ``log_post[i] += w * log(max(p_pixel, floor))``. A
  frame the network is unsure of (dim light, motion blur) then counts less; ``T = 0.1``
  gives a frame of mean confidence 0.9 the weight 0.37 and one of 0.6 the weight 0.02.
  None (the default) weights every frame 1, the plain Bayesian update.
* **Bad frames.** A frame without a pose (None) or with a non-finite pose is skipped with a
  logged warning.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, ShapeError, check_shape

log = logging.getLogger(__name__)

SCORE_METHODS = ("paper", "softmax", "probs")
ENGINES = ("auto", "numpy", "numba")
_KERNEL: list = []  # the compiled update, once built (empty: not tried yet)


def _update_kernel(engine: str):
    """The compiled per-frame update for ``engine``, or None for the numpy path.

    "auto" uses numba when it imports; "numba" raises ImportError without it. The kernel
    does, for each visible point ``p = idx[i]`` reading pixel row ``flat[i]``:
    ``log_post[p] += lut[rows[flat[i]]]``, ``counts[p] += 1`` and the max shift every
    ``shift_every`` observations -- the numpy path's gather, add, shift and scatter in one
    pass, in the same float32 arithmetic (bit-identical results). Returned with a second
    kernel that permutes rows in place (see :meth:`Fuser.result`).
    """
    if engine == "numpy":
        return None
    if not _KERNEL:
        try:
            import numba
        except ImportError:
            if engine == "numba":
                raise ImportError(
                    "FusionConfig(engine='numba') needs numba: pip install 'semloc[fast]'"
                ) from None
            return None

        @numba.njit(nogil=True, cache=True)
        def update(log_post, counts, idx, flat, rows, lut, shift_every):  # pragma: no cover
            n_classes = log_post.shape[1]
            for i in range(idx.shape[0]):
                p = idx[i]
                f = flat[i]
                for c in range(n_classes):
                    log_post[p, c] += lut[rows[f, c]]
                n = counts[p] + 1
                counts[p] = n
                if n % shift_every == 0:
                    m = log_post[p, 0]
                    for c in range(1, n_classes):
                        m = max(m, log_post[p, c])
                    for c in range(n_classes):
                        log_post[p, c] -= m

        @numba.njit(nogil=True, cache=True)
        def unpermute_rows(a, perm):  # pragma: no cover
            """In place: row i of ``a`` moves to row perm[i] (cycle by cycle, one row of
            scratch), so that ``a`` ends in the original point order."""
            n = a.shape[0]
            inv = np.empty(n, np.int64)
            for i in range(n):
                inv[perm[i]] = i
            done = np.zeros(n, np.bool_)
            tmp = np.empty(a.shape[1], a.dtype)
            for s in range(n):
                if done[s]:
                    continue
                tmp[:] = a[s]
                j = s
                while True:
                    done[j] = True
                    k = inv[j]  # the stored row that belongs at j
                    if k == s:
                        a[j] = tmp
                        break
                    a[j] = a[k]
                    j = k

        # compile now (or load the cache), not inside the first frame
        update(
            np.zeros((1, 1), np.float32), np.zeros(1, np.int32), np.zeros(1, np.int64),
            np.zeros(1, np.int64), np.zeros((1, 1), np.uint16), np.zeros(65536, np.float32), 16,
        )  # fmt: skip
        unpermute_rows(np.zeros((1, 1), np.float32), np.zeros(1, np.int64))
        _KERNEL.append((update, unpermute_rows))
    return _KERNEL[0]


@dataclass(frozen=True)
class FusionConfig:
    """Settings of the fusion stage.

    near: points closer than this in front of the camera (metres) are culled (0.1).
    floor: smallest pixel probability used in the update (1e-4); removes the zero-lock.
    rel_tol: z-buffer tolerance relative to the nearest depth (0.02).
    splat: z-buffer splat size in pixels (odd; an even size acts as the next odd one),
        or None to derive it from density (None).
    max_splat: largest derived splat size (7).
    spacing: the cloud's point spacing in metres for the derived splat, or None to
        estimate it from the cloud (None).
    depth_tol: depth-image tolerance relative to the measured depth (0.05).
    shift_every: a point's log posterior is shifted to max 0 every this many
        observations of it (16); see the module docstring.
    block: side in metres of the cubes culled against each frame's frustum before any
        point is projected (0.5; 0 projects every point).
    confidence_temperature: T of the per-frame confidence weighting (module docstring), or
        None to weight every frame 1 (None).
    engine: "numpy", "numba" (the optional ``semloc[fast]`` extra: the gather, update and
        scatter of the visible points' log posteriors as one compiled loop, for float16
        probability maps; results are identical) or "auto" (numba when it is installed).
    """

    near: float = 0.1
    floor: float = 1e-4
    rel_tol: float = 0.02
    splat: int | None = None
    max_splat: int = 7
    spacing: float | None = None
    depth_tol: float = 0.05
    shift_every: int = 16
    block: float = 0.5
    engine: str = "auto"
    confidence_temperature: float | None = None

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ConfigError(f"engine must be one of {', '.join(ENGINES)}, found {self.engine!r}")
        if not 0 < self.floor < 1:
            raise ConfigError(f"floor must lie in (0, 1), found {self.floor}")
        if self.splat is not None and self.splat < 1:
            raise ConfigError(f"splat must be >= 1, found {self.splat}")
        if self.shift_every < 1:
            raise ConfigError(f"shift_every must be >= 1, found {self.shift_every}")
        if self.max_splat < 1:
            raise ConfigError(f"max_splat must be >= 1, found {self.max_splat}")
        t = self.confidence_temperature
        if t is not None and not 0 < t < float("inf"):
            raise ConfigError(f"confidence_temperature must be positive, found {t}")


def _intrinsics(K) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) from a 4-sequence or a 3x3 matrix."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 3):
        return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    if K.shape == (4,):
        return tuple(float(k) for k in K)  # type: ignore[return-value]
    raise ShapeError(f"K: expected (fx, fy, cx, cy) or a 3x3 matrix, found shape {K.shape}")


def _camera(T_cw: np.ndarray, dtype) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_cw, dtype=np.float64)
    check_shape("T_cw", T, (4, 4))
    return T[:3, :3].astype(dtype), T[:3, 3].astype(dtype)


def project(
    points: np.ndarray,
    T_cw: np.ndarray,
    K,
    width: int,
    height: int,
    *,
    near: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Project world points into a camera (Eq. 7: pixel = K · T_wc · p_world).

    points: (N, 3) world coordinates; T_cw: (4, 4) camera-to-world pose; K: (fx, fy, cx,
    cy) or a 3x3 matrix; width, height: image size in pixels.
    Returns u (N,), v (N,) pixel coordinates (OpenCV: integers at pixel centres; NaN for
    points not in front of the camera), z (N,) depth along the optical axis, and in_view
    (N,) bool: ``z > near`` and the pixel ``(round(u), round(v))`` inside the image.
    """
    points = np.asarray(points)
    check_shape("points", points, (None, 3))
    dtype = np.float32 if points.dtype == np.float32 else np.float64
    R, t = _camera(T_cw, dtype)
    fx, fy, cx, cy = _intrinsics(K)
    pc = (points.astype(dtype, copy=False) - t) @ R  # = R^T (p - t): world -> camera
    z = pc[:, 2]
    front = z > near
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(front, fx * pc[:, 0] / z + cx, np.nan)
        v = np.where(front, fy * pc[:, 1] / z + cy, np.nan)
    in_view = front & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    return u, v, z, in_view


def _in_view(points32, T_cw, fx, fy, cx, cy, width, height, near, with_uv=False):
    """Indices, integer pixel columns/rows and depths of the in-view points only (and,
    with ``with_uv``, their continuous pixel coordinates u, v as two more arrays).

    Same test as :func:`project` without a division per point: the pixel column is
    ``floor(u + 0.5) = floor(a / z)`` with ``a = fx * x + (cx + 0.5) * z``, so the point is
    inside the image iff ``0 <= a < width * z`` (and likewise for rows).
    """
    R, t = _camera(T_cw, np.float32)
    o = t @ R
    z = points32 @ R[:, 2]
    z -= o[2]
    x = points32 @ R[:, 0]
    x -= o[0]
    y = points32 @ R[:, 1]
    y -= o[1]
    a = x * np.float32(fx)
    a += np.float32(cx + 0.5) * z
    b = y * np.float32(fy)
    b += np.float32(cy + 0.5) * z
    ok = z > np.float32(near)
    ok &= a >= 0
    ok &= b >= 0
    ok &= a < np.float32(width) * z
    ok &= b < np.float32(height) * z
    idx = np.flatnonzero(ok)
    z = z[idx]
    au = a[idx] / z  # = u + 0.5
    av = b[idx] / z
    col = np.floor(au).astype(np.int32)
    row = np.floor(av).astype(np.int32)
    np.clip(col, 0, width - 1, out=col)  # rounding at the far edge
    np.clip(row, 0, height - 1, out=row)
    if with_uv:
        return idx, col, row, z, au - np.float32(0.5), av - np.float32(0.5)
    return idx, col, row, z


def depth_pixels(
    u: np.ndarray, v: np.ndarray, K, K_depth, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Where points seen at colour pixels (u, v) fall in a depth image of its own camera.

    u, v: (M,) continuous colour pixel coordinates (OpenCV, integers at pixel centres);
    K, K_depth: (fx, fy, cx, cy) or 3x3 of the colour and the depth camera (same pose);
    width, height: the depth image's size. The ray ``((u - cx) / fx, (v - cy) / fy, 1)``
    is projected with K_depth and rounded to the nearest pixel.
    Returns flat (M,) int64 indices into the (height, width) image (0 where outside) and
    inside (M,) bool.
    """
    fx, fy, cx, cy = _intrinsics(K)
    dfx, dfy, dcx, dcy = _intrinsics(K_depth)
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    col = np.floor((u - cx) * (dfx / fx) + dcx + 0.5)
    row = np.floor((v - cy) * (dfy / fy) + dcy + 0.5)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    flat = np.where(inside, row * width + col, 0).astype(np.int64)
    return flat, inside


class _Blocks:
    """The points grouped into cubes of ``size`` metres, so that a frame projects only the
    points of cubes that can be in view (frustum culling of whole cubes).

    A cube is skipped when all 8 corners of its points' bounding box lie outside one
    plane of the view frustum (the planes are linear in camera coordinates, so this never
    skips a cube holding an in-view point).
    """

    def __init__(self, points32: np.ndarray, size: float) -> None:
        keys = np.floor(points32 / np.float32(size)).astype(np.int64)
        keys -= keys.min(axis=0)
        dims = keys.max(axis=0) + 1
        flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        self.order = np.argsort(flat, kind="stable")
        sf = flat[self.order]
        self.starts = np.flatnonzero(np.r_[True, sf[1:] != sf[:-1]])
        self.sizes = np.diff(np.r_[self.starts, len(sf)])
        p = points32[self.order]
        lo = np.minimum.reduceat(p, self.starts, axis=0)
        hi = np.maximum.reduceat(p, self.starts, axis=0)
        pick = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, 8).T
        self.corners = np.where(pick[None, :, :] == 1, hi[:, None, :], lo[:, None, :])

    def store_in_order(self) -> np.ndarray:
        """Switch to points stored in cube order: returns the permutation (stored row i =
        input point perm[i]) and from now on hands out indices into the stored order."""
        perm = self.order
        self.order = None
        return perm

    def candidates(self, R, o, fx, fy, cx, cy, width, height, near) -> np.ndarray | None:
        """Indices of the points of cubes that may be in view (None: every cube may)."""
        c = self.corners @ R - o  # (B, 8, 3) camera coordinates
        x, y, z = c[..., 0], c[..., 1], c[..., 2]
        a = fx * x + (cx + 0.5) * z
        b = fy * y + (cy + 0.5) * z
        out = (z <= near).all(1) | (a < 0).all(1) | (b < 0).all(1)
        out |= (a >= width * z).all(1) | (b >= height * z).all(1)
        if not out.any():
            return None
        keep = np.flatnonzero(~out)
        n = self.sizes[keep]
        first = np.repeat(self.starts[keep] - np.r_[0, np.cumsum(n)[:-1]], n)
        rows = first + np.arange(n.sum())
        return rows if self.order is None else np.sort(self.order[rows])


def _min_filter(img: np.ndarray, size: int) -> np.ndarray:
    """Min over a centred ``size`` x ``size`` window (odd size), clipped at the borders."""
    r = size // 2
    out = img.copy()
    for axis in (0, 1):
        src = out.copy()
        n = src.shape[axis]
        for d in range(1, r + 1):
            if d >= n:
                break
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[axis], hi[axis] = slice(0, n - d), slice(d, n)
            np.minimum(out[tuple(lo)], src[tuple(hi)], out=out[tuple(lo)])
            np.minimum(out[tuple(hi)], src[tuple(lo)], out=out[tuple(hi)])
    return out


_LOG_LUT: dict[float, np.ndarray] = {}


def _log_lut(floor: float) -> np.ndarray:
    """log(max(p, floor)) for every float16 bit pattern, (65536,) float32."""
    lut = _LOG_LUT.get(floor)
    if lut is None:
        vals = np.arange(65536, dtype=np.uint32).astype(np.uint16).view(np.float16)
        with np.errstate(invalid="ignore"):
            v = np.nan_to_num(vals.astype(np.float32), nan=floor, posinf=1.0, neginf=floor)
        lut = np.log(np.maximum(v, np.float32(floor))).astype(np.float32)
        _LOG_LUT[floor] = lut
    return lut


def _log_likelihood(probs: np.ndarray, flat: np.ndarray, floor: float) -> np.ndarray:
    """log(max(probs[pixel], floor)) for the given flat pixel indices: (M, C) float32.

    A float16 map is gathered as raw rows and converted by a 65536-entry lookup table
    (conversion, floor and log in one gather, much faster than numpy's float16 casts).
    """
    h, w, c = probs.shape
    if probs.dtype == np.float16 and probs.flags.c_contiguous:
        rows = probs.reshape(h * w, c).view(np.uint16)
        raw = np.take(rows, flat, axis=0)
        return np.take(_log_lut(float(floor)), raw)
    lik = np.take(probs.reshape(h * w, c), flat, axis=0).astype(np.float32)
    np.maximum(lik, np.float32(floor), out=lik)
    np.log(lik, out=lik)
    return lik


def sample_index(col, row, width, height, w, h):
    """Flat indices into an (h, w) map at the scaled pixel of each (col, row), nearest."""
    if (w, h) == (width, height):
        return row.astype(np.int64) * w + col
    c = np.minimum(((2 * col.astype(np.int64) + 1) * w) // (2 * width), w - 1)
    r = np.minimum(((2 * row.astype(np.int64) + 1) * h) // (2 * height), h - 1)
    return r * w + c


def splat_size(z: np.ndarray, fx: float, spacing: float, max_splat: int) -> int:
    """Odd splat size covering the median pixel footprint ``fx * spacing / z``.

    z: (M,) depths of the in-view points. Returns 1 for an empty frame.
    """
    if len(z) == 0 or spacing <= 0:
        return 1
    fp = fx * spacing / float(np.median(z))
    s = max(1, int(np.ceil(fp - 1e-6)))
    if s % 2 == 0:
        s += 1
    cap = max_splat - (1 - max_splat % 2)  # largest odd size <= max_splat
    return int(min(s, cap))


def estimate_spacing(points: np.ndarray, *, sample: int = 20_000, seed: int = 0) -> float:
    """Typical distance between neighbouring points (metres): the median nearest-neighbour
    distance, estimated as ``describe`` does (:func:`semloc.objects.median_spacing`).

    points: (N, 3). Exact when ``N <= sample``.
    """
    from .objects import median_spacing

    return median_spacing(np.asarray(points, dtype=np.float64), sample, seed)


def visible_mask(
    col: np.ndarray,
    row: np.ndarray,
    z: np.ndarray,
    width: int,
    height: int,
    *,
    splat: int = 1,
    rel_tol: float = 0.02,
    depth: np.ndarray | None = None,
    depth_tol: float = 0.05,
    depth_index: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Which in-view points are visible.

    col, row: (M,) integer pixels inside a (height, width) image; z: (M,) depths.
    Without ``depth``: a z-buffer of these points splatted to ``splat`` x ``splat`` pixels;
    visible iff ``z <= zbuffer * (1 + rel_tol)``. With ``depth`` ((h, w) metres, any
    resolution): visible iff ``depth > 0`` and ``|z - depth| <= depth_tol * depth``, the
    depth read at ``depth_index`` ((flat (M,), inside (M,)) from :func:`depth_pixels`;
    outside = no reading) or, without it, at the scaled pixel (nearest).
    Returns (M,) bool.
    """
    if depth is not None:
        depth = np.asarray(depth)
        h, w = depth.shape
        if depth_index is None:
            d = depth.reshape(-1)[sample_index(col, row, width, height, w, h)]
        else:
            flat, inside = depth_index
            d = np.where(inside, depth.reshape(-1)[flat], 0)
        return (d > 0) & (np.abs(z - d) <= depth_tol * d)
    lin = row.astype(np.int64) * width + col
    zbuf = np.full(width * height, np.inf, dtype=np.float32)
    np.minimum.at(zbuf, lin, z.astype(np.float32, copy=False))
    if splat > 1:
        zbuf = _min_filter(zbuf.reshape(height, width), splat).reshape(-1)
    return z <= zbuf[lin] * np.float32(1.0 + rel_tol)


def frame_weight(probs: np.ndarray, temperature: float | None) -> float:
    """The fusion weight ``exp(-(1 - c) / temperature)`` of a frame whose (h, w, C) map
    has mean confidence ``c`` (mean of the per-pixel maximum); 1.0 when temperature is
    None."""
    if temperature is None:
        return 1.0
    p = np.asarray(probs)
    c = float(p.max(axis=-1).astype(np.float32).mean()) if p.size else 1.0
    return float(np.exp(-(1.0 - min(c, 1.0)) / temperature))


def scores_to_probs(
    scores: np.ndarray, method: str = "paper", temperature: float = 1.0
) -> np.ndarray:
    """Per-pixel class probabilities from model scores.

    scores: (..., C). ``paper``: subtract the per-pixel minimum and normalise (the weakest
    class gets exactly 0 — the zero-lock that the fusion floor removes); ``softmax``:
    ``exp(s / temperature)`` normalised; ``probs``: already probabilities (non-negative),
    only renormalised. A pixel whose shifted scores sum to 0 becomes uniform.
    Returns (..., C) float32.
    """
    s = np.asarray(scores, dtype=np.float32)
    if s.ndim < 1 or s.shape[-1] < 1:
        raise ShapeError(f"scores: expected (..., C), found shape {s.shape}")
    if method == "softmax":
        if not temperature > 0:
            raise ConfigError(f"temperature must be positive, found {temperature}")
        e = np.exp((s - s.max(axis=-1, keepdims=True)) / np.float32(temperature))
        return e / e.sum(axis=-1, keepdims=True)
    if method == "paper":
        p = s - s.min(axis=-1, keepdims=True)
    elif method == "probs":
        if (s < 0).any():
            raise ValueError("probs: negative probabilities")
        p = s.copy()
    else:
        raise ValueError(f"unknown method {method!r} (known: {', '.join(SCORE_METHODS)})")
    total = p.sum(axis=-1, keepdims=True)
    c = s.shape[-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(total > 0, p / total, np.float32(1.0 / c))
    return out.astype(np.float32, copy=False)


class Fuser:
    """Incremental fusion: ``add_frame`` per frame, then :meth:`result`.

    points: (N, 3) world coordinates; K: (fx, fy, cx, cy) or 3x3; width, height: the image
    size the intrinsics refer to; n_classes: C. depth_K: (fx, fy, cx, cy) or 3x3 of the
    depth images when they have their own camera (same pose), else None: the colour pixel
    is scaled to the depth image.
    State: ``log_post`` (N, C) float32 log posterior up to a per-row constant (all zeros =
    uniform), ``counts`` (N,) int32 observations per point (with the numba engine both
    are kept in block order until :meth:`result`, which returns them in input order).
    """

    def __init__(
        self,
        points: np.ndarray,
        K,
        width: int,
        height: int,
        n_classes: int,
        config: FusionConfig | None = None,
        *,
        depth_K=None,
    ) -> None:
        points = np.asarray(points)
        check_shape("points", points, (None, 3))
        self.config = config or FusionConfig()
        self.depth_K = None if depth_K is None else _intrinsics(depth_K)
        self.points = np.ascontiguousarray(points, dtype=np.float32)
        self.fx, self.fy, self.cx, self.cy = _intrinsics(K)
        self.width, self.height = int(width), int(height)
        self.n_classes = int(n_classes)
        self.log_post = np.zeros((len(points), self.n_classes), dtype=np.float32)
        self.counts = np.zeros(len(points), dtype=np.int32)
        self.frames_used = 0
        self.frames_skipped = 0
        self._spacing = self.config.spacing
        self._blocks = _Blocks(self.points, self.config.block) if self.config.block else None
        kernels = _update_kernel(self.config.engine)
        self._kernel, self._unpermute = kernels if kernels is not None else (None, None)
        #: with the compiled update, points and their state are stored in block order (the
        #: points of a cube contiguous, so a frame's visible rows are read nearly in
        #: sequence): stored row i is input point ``_perm[i]``; result() restores the order
        self._perm: np.ndarray | None = None
        if self._kernel is not None and self._blocks is not None and len(self.points) > 1:
            self._perm = self._blocks.store_in_order()
            self._input_points = self.points
            self.points = np.ascontiguousarray(self.points[self._perm])

    @property
    def engine(self) -> str:
        """The engine in use for the update: "numba" or "numpy"."""
        return "numpy" if self._kernel is None else "numba"

    @property
    def spacing(self) -> float:
        if self._spacing is None:
            pts = self.points if self._perm is None else self._input_points
            self._spacing = estimate_spacing(pts)  # on the input order: the same sample
        return self._spacing

    def add_frame(
        self, T_cw: np.ndarray | None, probs: np.ndarray, depth: np.ndarray | None = None
    ) -> bool:
        """Fuse one frame; returns False (and logs a warning) if its pose is missing or
        non-finite. probs: (h, w, C) any float dtype; depth: (h', w') metres or None."""
        if T_cw is None or not np.isfinite(np.asarray(T_cw, dtype=np.float64)).all():
            log.warning("frame %d: no finite pose, skipped", self.frames_used + self.frames_skipped)
            self.frames_skipped += 1
            return False
        probs = np.asarray(probs)
        if probs.ndim != 3 or probs.shape[2] != self.n_classes or 0 in probs.shape:
            raise ShapeError(
                f"probs: expected (h, w, {self.n_classes}) with h, w >= 1, found {probs.shape}"
            )
        cfg = self.config
        view = (self.fx, self.fy, self.cx, self.cy, self.width, self.height, cfg.near)
        cand = None
        if self._blocks is not None:
            R, t = _camera(T_cw, np.float32)
            cand = self._blocks.candidates(R, t @ R, *view)
        with_uv = depth is not None and self.depth_K is not None
        pts = self.points if cand is None else self.points[cand]
        got = _in_view(pts, T_cw, *view, with_uv=with_uv)
        idx, col, row, z = got[:4]
        if cand is not None:
            idx = cand[idx]
        depth_index = None
        if depth is None:
            splat = cfg.splat or splat_size(z, self.fx, self.spacing, cfg.max_splat)
        else:
            splat = 1
            if with_uv:
                dh, dw = np.shape(depth)
                K = (self.fx, self.fy, self.cx, self.cy)
                depth_index = depth_pixels(got[4], got[5], K, self.depth_K, dw, dh)
        vis = visible_mask(
            col,
            row,
            z,
            self.width,
            self.height,
            splat=splat,
            rel_tol=cfg.rel_tol,
            depth=depth,
            depth_tol=cfg.depth_tol,
            depth_index=depth_index,
        )
        idx, col, row = idx[vis], col[vis], row[vis]
        h, w, _ = probs.shape
        flat = sample_index(col, row, self.width, self.height, w, h)
        weight = frame_weight(probs, cfg.confidence_temperature)
        kernel = self._kernel if probs.dtype == np.float16 else None
        if kernel is not None:
            rows = np.ascontiguousarray(probs).reshape(h * w, -1).view(np.uint16)
            lut = _log_lut(float(cfg.floor))
            if weight != 1.0:
                lut = lut * np.float32(weight)
            kernel(self.log_post, self.counts, idx, flat, rows, lut, cfg.shift_every)
            self.frames_used += 1
            return True
        lik = _log_likelihood(probs, flat, cfg.floor)
        if weight != 1.0:
            lik *= np.float32(weight)
        sub = np.take(self.log_post, idx, axis=0)
        sub += lik
        cnt = self.counts[idx] + 1
        self.counts[idx] = cnt
        due = np.flatnonzero(cnt % cfg.shift_every == 0)
        if len(due):
            sub[due] -= sub[due].max(axis=1, keepdims=True)
        self.log_post[idx] = sub
        self.frames_used += 1
        return True

    def result(self, *, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """(probs (N, C) float32, counts (N,) int32). Normalises ``log_post`` in place
        (log-sum-exp) and hands it out as the probabilities: the fuser is spent after."""
        lp = self.log_post
        for s in range(0, len(lp), chunk):
            blk = lp[s : s + chunk]
            blk -= blk.max(axis=1, keepdims=True)
            np.exp(blk, out=blk)
            blk /= blk.sum(axis=1, keepdims=True)
        counts = self.counts
        if self._perm is not None:
            self._unpermute(lp, self._perm)
            counts = np.empty_like(self.counts)
            counts[self._perm] = self.counts
            self.points, self._perm = self._input_points, None
            self.counts = counts
        return lp, counts


def fuse_frames(
    points: np.ndarray,
    frames: Iterable[tuple[np.ndarray | None, np.ndarray, np.ndarray | None]],
    K,
    width: int,
    height: int,
    config: FusionConfig | None = None,
    *,
    n_classes: int | None = None,
    depth_K=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse frames into the cloud; every point starts uniform.

    points: (N, 3); frames: iterable of ``(T_cw (4, 4) or None, probs (h, w, C),
    depth (h', w') metres or None)``; K: (fx, fy, cx, cy) or 3x3; width, height: image size
    of the intrinsics; depth_K: the depth camera's (fx, fy, cx, cy) when it has its own
    (see :class:`Fuser`). ``n_classes`` defaults to the first frame's C (37 with no frames).
    Returns probs (N, C) float32 (rows sum to 1) and counts (N,) int32 (observations).
    """
    fuser: Fuser | None = None
    for T_cw, probs, depth in frames:
        if fuser is None:
            c = n_classes or np.shape(probs)[-1]
            fuser = Fuser(points, K, width, height, c, config, depth_K=depth_K)
        fuser.add_frame(T_cw, probs, depth)
    if fuser is None:
        fuser = Fuser(points, K, width, height, n_classes or 37, config, depth_K=depth_K)
    return fuser.result()


def labels_from_probs(probs: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label ids (argmax + 1; 0 where never observed) and confidence (max probability; 0
    where never observed). probs: (N, C); counts: (N,). Returns (N,) uint8/int32 ids and
    (N,) float32."""
    lab = probs.argmax(axis=1).astype(np.int32) + 1
    conf = probs.max(axis=1).astype(np.float32)
    seen = counts > 0
    lab[~seen] = 0
    conf[~seen] = 0.0
    return lab, conf
