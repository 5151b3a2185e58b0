"""Procedural surface textures for the renderer: wood, fabric, paint, tiles, posters, books.

Pure (arrays in, arrays out). A texture is a function of the surface (its kind, its seed,
its base colour), the face and the position ``(s, t)`` on the face plane in metres, so
every view of a surface sees the same pattern and features found on it in one frame are
found again in another: what an appearance-based method needs.

Seeds: every surface's seed is a hash of the room's identity (its kind and the base colours
of its walls, floor and ceiling, which a rescan keeps) and the object's ``uid`` (or the
structure surface's number), so an object instance keeps its texture across the rescans
of its room, wherever it was moved, and two rooms' objects of the same uid differ. A twin
room holds the same furniture and walls (the same colours): it gets the same textures,
as a perceptually aliased place should.

Kinds (:data:`KINDS`):

``plain``    base colour x value noise (cells of a few centimetres)
``wood``     boards of random width with their own tint, warped grain lines, dark joints
``fabric``   a woven plaid (two stripe colours, a period of 3-9 cm) or heathered noise
``paint``    wall paint laid by a roller: vertical passes of slightly different brightness
             with lap marks and a fine stipple
``tiles``    square tiles (10-30 cm) with grout lines and a tint per tile
``poster``   a background gradient, a frame and six random discs and rectangles
``books``    book spines: bands of random width and saturated colour with title labels
``glass``    pale blue-grey with faint noise (windows)

:func:`texture_table` builds the per-surface tables once per room, :func:`albedo`
evaluates them per pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KINDS = ("plain", "wood", "fabric", "paint", "tiles", "poster", "books", "glass")
PLAIN, WOOD, FABRIC, PAINT, TILES, POSTER, BOOKS, GLASS = range(len(KINDS))

_WOOD = {"table", "desk", "cabinet", "bookshelf", "shelves", "door", "dresser", "night_stand",
         "counter", "bed"}  # fmt: skip
_FABRIC = {"chair", "sofa", "pillow", "curtain", "clothes", "towel", "bag", "person",
           "blinds", "shower_curtain", "floor_mat"}  # fmt: skip
_N_SHAPES = 6  # discs and rectangles per poster
_TWO_PI = np.float32(2 * math.pi)


@dataclass(frozen=True)
class TextureTable:
    """Per-surface texture parameters (S surfaces, numbered as in
    :mod:`~semloc.sim.render`).

    kind (S,) int8 index into :data:`KINDS`; seed (S,) uint32; color (S, 3) float32
    base albedo 0..1; scale (S,) float32 metres (board width, stripe period, roller
    width, tile size, spine width, noise cell); amp (S,) float32 strength of the
    pattern; extent (S, 2) float32 the face's size along ``s`` and ``t`` (posters and
    books, metres); face_gain (S * 6,) float32 brightness per face; aux (S,) float32
    a second random number per surface in [0, 1).
    """

    kind: np.ndarray
    seed: np.ndarray
    color: np.ndarray
    scale: np.ndarray
    amp: np.ndarray
    extent: np.ndarray
    face_gain: np.ndarray
    aux: np.ndarray


def hash_u32(*keys) -> np.ndarray:
    """Deterministic hash of integer arrays (broadcast together) to uint32: the keys
    times large primes, xor-ed, then one multiply-xorshift mix."""
    primes = (73856093, 19349663, 83492791, 2654435761, 2246822519)
    with np.errstate(over="ignore"):
        h = None
        for k, p in zip(keys, primes, strict=False):
            k = np.asarray(k)
            k = k.view(np.uint32) if k.dtype == np.int32 else k.astype(np.uint32)
            term = k * np.uint32(p)
            h = term ^ np.uint32(0x9E3779B9) if h is None else h ^ term
        h ^= h >> np.uint32(13)
        h *= np.uint32(0x5BD1E995)
        h ^= h >> np.uint32(15)
    return np.asarray(h, dtype=np.uint32)


def hash01(*keys) -> np.ndarray:
    """:func:`hash_u32` mapped to float32 in [0, 1)."""
    h = hash_u32(*keys) >> np.uint32(8)
    out = h.astype(np.float32)
    out *= np.float32(1.0 / (1 << 24))
    return out


def room_key(kind: str, colors: np.ndarray) -> int:
    """A room's identity for texture seeds: its kind and structure colours (kept by its
    rescans and its twin)."""
    data = kind.encode() + np.asarray(colors, np.uint8).tobytes()
    h = 2166136261
    for b in data:  # FNV-1a
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


def texture_table(
    kind: str,
    room_colors: np.ndarray,
    names: list[str],
    uids: np.ndarray,
    object_colors: np.ndarray,
    sizes: np.ndarray,
) -> TextureTable:
    """Texture parameters of a room's surfaces: floor, ceiling, 4 walls, then objects.

    kind: the room kind; room_colors (3, 3) uint8 wall, floor, ceiling; names (M,)
    sunrgbd37 class names; uids (M,) int; object_colors (M, 3) uint8; sizes (M, 3)
    float (width, depth, height). Each face's brightness (0.92..1.08) comes from the
    surface's seed, as the pattern does.
    """
    m = len(names)
    s = 6 + m
    key = np.uint32(room_key(kind, room_colors))
    seed = np.empty(s, np.uint32)
    seed[:6] = hash_u32(key, np.arange(6, dtype=np.uint32), np.uint32(1))
    seed[6:] = hash_u32(key, np.asarray(uids, np.uint32).reshape(m), np.uint32(2))
    h = hash01(seed, np.uint32(7))
    tk = np.full(s, PLAIN, np.int8)
    color = np.zeros((s, 3), np.float32)
    rc = np.asarray(room_colors, np.float32) / 255.0
    color[0], color[1], color[2:6] = rc[1], rc[2], rc[0]
    color[6:] = np.asarray(object_colors, np.float32).reshape(m, 3) / 255.0
    scale = np.full(s, 0.06, np.float32)
    amp = np.full(s, 0.08, np.float32)
    extent = np.ones((s, 2), np.float32)
    # floor: tiles in wet rooms, planks elsewhere; walls and ceiling: roller paint
    if kind in ("bathroom", "kitchen"):
        tk[0], scale[0], amp[0] = TILES, 0.15 + 0.15 * h[0], 0.12
    else:
        tk[0], scale[0], amp[0] = WOOD, 0.12 + 0.08 * h[0], 1.0
    tk[1:6] = PAINT
    scale[1:6], amp[1] = 0.23, 0.4
    amp[2:6] = 1.0
    sizes = np.asarray(sizes, np.float32).reshape(m, 3)
    for i, name in enumerate(names):
        k = 6 + i
        hk = float(h[k])
        extent[k] = (sizes[i, 0], sizes[i, 2])  # the front face: s along width, t height
        if name == "picture":
            tk[k] = POSTER
        elif name == "books":
            tk[k], scale[k] = BOOKS, 0.02 + 0.025 * hk
        elif name in _WOOD:
            tk[k], scale[k], amp[k] = WOOD, 0.1 + 0.2 * hk, 0.8
        elif name in _FABRIC:
            tk[k], scale[k], amp[k] = FABRIC, 0.03 + 0.06 * hk, 1.0
        elif name == "window":
            tk[k], scale[k], amp[k] = GLASS, 0.3, 0.05
            color[k] = (0.62, 0.72, 0.80)
        else:
            scale[k], amp[k] = 0.02 + 0.06 * hk, 0.12
    aux = hash01(seed, np.uint32(11))
    face_gain = 0.92 + 0.16 * hash01(seed[:, None], np.arange(6, dtype=np.uint32)[None], 3)
    face_gain = face_gain.reshape(-1).astype(np.float32)
    return TextureTable(tk, seed, color, scale, amp, extent, face_gain, aux)


# -- evaluation -------------------------------------------------------------------------


def albedo(
    table: TextureTable, sid: np.ndarray, face: np.ndarray, s: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Albedo (H, W, 3) float32 in 0..1 of surfaces ``sid`` (H, W) intp, faces ``face``
    (H, W) int8, at face-plane coordinates ``s``, ``t`` (H, W) float32 metres."""
    shape = sid.shape
    sid = sid.ravel()
    out = np.take(table.color, sid, axis=0)
    gain = np.take(table.face_gain, sid * 6 + face.ravel())
    kinds = np.take(table.kind, sid)
    present = np.bincount(kinds, minlength=len(KINDS))
    sf, tf = s.ravel(), t.ravel()
    ff = face.ravel()
    for k in np.flatnonzero(present):
        sel = slice(None) if present[k] == len(sid) else np.flatnonzero(kinds == k)
        out[sel] = _EVAL[int(k)](table, sid[sel], ff[sel], sf[sel], tf[sel], out[sel])
    out *= gain[:, None]
    np.clip(out, 0.0, 1.0, out=out)
    return out.reshape(*shape, 3)


def _noise(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Value of a hash per integer cell, in [-0.5, 0.5)."""
    v = hash01(ix.astype(np.int32), iy.astype(np.int32), seed)
    v -= np.float32(0.5)
    return v


def _cells(x: np.ndarray, cell) -> np.ndarray:
    return np.floor(x / cell).astype(np.int32)


def _plain(tab, ids, face, s, t, base):
    seed = tab.seed[ids] ^ face.astype(np.uint32)
    cell = tab.scale[ids]
    n = _noise(_cells(s, cell), _cells(t, cell), seed)
    n2 = _noise(_cells(s, cell * 3.1), _cells(t, cell * 3.1), seed + np.uint32(5))
    f = 1.0 + tab.amp[ids] * (n + 0.6 * n2)
    return base * f[:, None]


def _glass(tab, ids, face, s, t, base):
    n = _noise(_cells(s, 0.3), _cells(t, 0.3), tab.seed[ids])
    return base * (1.0 + 0.05 * n)[:, None]


def _wood(tab, ids, face, s, t, base):
    seed = tab.seed[ids]
    w = tab.scale[ids]
    # boards run along t; their index across s
    board = _cells(s, w)
    hb = hash01(board, seed)
    hb2 = hash01(board, seed, np.uint32(3))
    # joints along each board at a random offset, every 0.6-1.4 m
    length = np.float32(0.6) + np.float32(0.8) * hb2
    along = t / length + hb
    frac_s = s / w - board
    frac_t = along - np.floor(along)
    joint = (frac_s < 0.035) | (frac_t < 0.012 / length)
    tint = np.float32(0.82) + np.float32(0.36) * hash01(
        board, np.floor(along).astype(np.int32), seed
    )
    freq = np.float32(28.0) + np.float32(30.0) * hb
    warp = np.float32(0.012) * np.sin(_TWO_PI * (np.float32(1.7) * t + hb2))
    warp += np.float32(0.004) * np.sin(_TWO_PI * (np.float32(6.3) * t + hb))
    g = np.sin(_TWO_PI * freq * (s + warp) + np.float32(0.3) * t)
    g = np.float32(0.5) + np.float32(0.5) * g
    g = g * g * g
    amp = tab.amp[ids]
    f = tint * (np.float32(1.0) - np.float32(0.3) * amp * g)
    f = np.where(joint, f * np.float32(0.45), f)
    return base * f[:, None]


def _fabric(tab, ids, face, s, t, base):
    seed = tab.seed[ids] ^ face.astype(np.uint32)
    hs = tab.aux[ids]
    p = tab.scale[ids]
    fs = s / p + hs
    ft = t / p + hs * np.float32(1.7)
    fs -= np.floor(fs)
    ft -= np.floor(ft)
    plaid = hs > 0.35
    a = (fs < 0.28).astype(np.float32)
    b = (ft < 0.28).astype(np.float32)
    thin = ((fs > 0.6) & (fs < 0.66)) | ((ft > 0.6) & (ft < 0.66))
    # second colour: the base's channels rotated, darker
    alt = base[:, [2, 0, 1]] * np.float32(0.75)
    mix = np.where(plaid, np.float32(0.45) * (a + b), np.float32(0.0))[:, None]
    col = base * (1 - mix) + alt * mix
    col = np.where((plaid & thin)[:, None], col * np.float32(1.35), col)
    n = _noise(_cells(s, 0.008), _cells(t, 0.008), seed)
    n2 = _noise(_cells(s, 0.035), _cells(t, 0.035), seed + np.uint32(9))
    f = (
        np.float32(1.0)
        + np.float32(0.18) * n
        + np.where(plaid, np.float32(0.1), np.float32(0.35)) * n2
    )
    return col * f[:, None]


def _paint(tab, ids, face, s, t, base):
    seed = tab.seed[ids]
    w = tab.scale[ids]
    amp = tab.amp[ids]
    # roller passes are vertical bands; the band edge wanders a little
    hs = tab.aux[ids]
    x = s + np.float32(0.015) * np.sin(_TWO_PI * (np.float32(0.6) * t + hs))
    band = _cells(x, w)
    fx = x / w - band
    pas = hash01(band, seed) - np.float32(0.5)
    lap = (fx < 0.06).astype(np.float32)
    stipple = _noise(_cells(s, 0.012), _cells(t, 0.012), seed)
    blotch = _noise(_cells(s, 0.09), _cells(t, 0.07), seed + np.uint32(3))
    streak = np.sin(_TWO_PI * (np.float32(45.0) * s + np.float32(3.0) * pas))
    f = 1.0 + amp * (
        np.float32(0.09) * pas
        - np.float32(0.05) * lap
        + np.float32(0.07) * stipple
        + np.float32(0.06) * blotch
        + np.float32(0.015) * streak
    )
    return base * f[:, None]


def _tiles(tab, ids, face, s, t, base):
    seed = tab.seed[ids]
    size = tab.scale[ids]
    i, j = _cells(s, size), _cells(t, size)
    fs, ft = s / size - i, t / size - j
    g = np.float32(0.006) / size
    grout = (fs < g) | (ft < g)
    tint = np.float32(0.85) + np.float32(0.3) * hash01(i, j, seed)
    accent = hash01(i, j, seed, np.uint32(2)) < 0.12
    speck = _noise(_cells(s, 0.01), _cells(t, 0.01), seed)
    f = tint * (np.float32(1.0) + tab.amp[ids] * speck)
    col = base * f[:, None]
    col = np.where(accent[:, None], col[:, [1, 2, 0]] * np.float32(0.7), col)
    return np.where(grout[:, None], np.float32(0.55) * base.mean(axis=1, keepdims=True), col)


def _color(seed, k) -> np.ndarray:
    """(n, 3) float32: a saturated random colour per seed."""
    c = np.stack([hash01(seed, np.uint32(k), np.uint32(c)) for c in range(3)], axis=1)
    c -= c.min(axis=1, keepdims=True)
    c *= np.float32(0.75) / np.maximum(c.max(axis=1, keepdims=True), np.float32(1e-3))
    c += np.float32(0.1) + np.float32(0.15) * hash01(seed, np.uint32(k), np.uint32(9))[:, None]
    return c


def _poster(tab, ids, face, s, t, base):
    seed = tab.seed[ids]
    ext = tab.extent[ids]
    u = s / ext[:, 0]
    v = t / ext[:, 1]
    col = _color(seed, 0) * (1 - v[:, None]) + _color(seed, 1) * v[:, None]
    for j in range(_N_SHAPES):
        cx = hash01(seed, np.uint32(j), np.uint32(20))
        cy = hash01(seed, np.uint32(j), np.uint32(21))
        r = np.float32(0.06) + np.float32(0.22) * hash01(seed, np.uint32(j), np.uint32(22))
        disc = hash01(seed, np.uint32(j), np.uint32(23)) < 0.5
        du, dv = np.abs(u - cx), np.abs(v - cy)
        inside = np.where(disc, du * du + dv * dv < r * r, (du < r) & (dv < r * np.float32(0.7)))
        col = np.where(inside[:, None], _color(seed, j + 2), col)
    frame = (u < 0.04) | (u > 0.96) | (v < 0.04) | (v > 0.96)
    return np.where(frame[:, None], base * np.float32(0.35), col)


def _books(tab, ids, face, s, t, base):
    seed = tab.seed[ids]
    w = tab.scale[ids]
    # spines of irregular width: a band index warped by a per-band jitter
    band = _cells(s, w)
    frac = s / w - band
    spine = band * 2 + (frac > np.float32(0.35) + np.float32(0.3) * hash01(band, seed)).astype(
        np.int32
    )
    hsp = hash_u32(spine, seed)
    col = _color(hsp, 0) * np.float32(0.9)
    v = t / tab.extent[ids, 1]
    a = np.float32(0.15) + np.float32(0.5) * hash01(hsp, np.uint32(1))
    label = (v > a) & (v < a + np.float32(0.12))
    col = np.where(label[:, None], np.float32(0.9) - np.float32(0.5) * col, col)
    top = v > np.float32(0.88) + np.float32(0.08) * hash01(hsp, np.uint32(2))
    col = np.where(top[:, None], col * np.float32(0.5), col)
    edge = frac < 0.05
    return np.where(edge[:, None], col * np.float32(0.4), col)


_EVAL = {
    PLAIN: _plain,
    WOOD: _wood,
    FABRIC: _fabric,
    PAINT: _paint,
    TILES: _tiles,
    POSTER: _poster,
    BOOKS: _books,
    GLASS: _glass,
}
