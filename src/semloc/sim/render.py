"""Render a simulated room as a pinhole camera sees it: depth, labels, instances, albedo.

Pure (arrays in, arrays out). The room (:class:`~semloc.sim.scene.Room`) is the inside
of an axis-aligned box (walls, floor, ceiling) holding object boxes, each with its yaw;
doors, windows and pictures are the thin boxes the scene places on the walls.

Rays are intersected with boxes by the slab method, vectorised over pixels: every pixel's
ray is ``(dx[u], dy[v], 1)`` in the optical frame (x right, y down, z forward), so its
parameter ``t`` along the ray *is* the depth. Each object is tested only on the pixels
of its projected 2-D bounding rectangle (the rectangle of its 8 projected corners), which
is what makes it fast; the room's inside is one exit-distance computation per pixel.
Ties (coplanar faces, e.g. books flush with a bookshelf's front) go to the object drawn
later; open-front shelves are drawn before everything else so what stands in them wins.

Surfaces are numbered: 0 floor, 1 ceiling, 2..5 walls 0..3 (see
:mod:`~semloc.sim.scene`), ``6 + m`` object ``m`` of ``room.objects``. Each gets a
procedural texture from its class (wood grain stripes, tiles, fabric noise, picture
blocks, ...), a per-object base colour (``SceneObject.color``) and a per-face brightness,
so the images carry appearance that a view from elsewhere sees again.

:func:`render` is the fast path, :func:`render_reference` the straightforward one (a
Python loop over pixels and all boxes, no culling) used by ``semloc bench render``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import textures
from .catalog import label_of
from .scene import Room
from .textures import TextureTable

N_STRUCTURE = 6  # floor, ceiling, walls 0..3
WALL, FLOOR, CEILING = label_of("wall"), label_of("floor"), label_of("ceiling")
_OPEN_FRONT = frozenset({label_of("bookshelf"), label_of("shelves")})
_TIE = 1e-4  # metres: a later surface within this of the z-buffer wins


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image size and intrinsics (pixels, OpenCV convention: integer
    coordinates at pixel centres). Defaults: an Asus Xtion at 640x480."""

    width: int = 640
    height: int = 480
    fx: float = 570.3
    fy: float = 570.3
    cx: float = 319.5
    cy: float = 239.5

    def intrinsics(self) -> dict[str, float]:
        """The ``scan.json`` intrinsics dict."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }

    def ray_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """dx (W,) float32 and dy (H,) float32: pixel ``(u, v)``'s ray is
        ``(dx[u], dy[v], 1)`` in the optical frame."""
        dx = ((np.arange(self.width) - self.cx) / self.fx).astype(np.float32)
        dy = ((np.arange(self.height) - self.cy) / self.fy).astype(np.float32)
        return dx, dy


# -- surfaces and their appearance ------------------------------------------------------

_WOOD = {"table", "desk", "cabinet", "bookshelf", "shelves", "door", "dresser", "night_stand",
         "counter", "bed"}  # fmt: skip
_FABRIC = {"chair", "sofa", "pillow", "curtain", "clothes", "towel", "bag", "person",
           "blinds", "shower_curtain", "floor_mat"}  # fmt: skip
_BLOCKS = {"picture", "books", "box", "paper", "whiteboard", "television"}
# emissive kinds: 1 window (daylight through it), 2 lamp, 3 screen
_EMISSIVE = {"window": 1, "lamp": 2, "television": 3}


@dataclass
class Geometry:
    """A room prepared for rendering (room frame, metres).

    ``room_size`` (3,); objects: ``centers`` (M, 3), ``half`` (M, 3) half sizes,
    ``rot`` (M, 3, 3) local-to-room rotations, ``order`` (M,) drawing order. Per
    surface (S = 6 + M): ``labels`` (S,) uint8 sunrgbd37 ids, ``instances`` (S,) uint16
    (object uid, 0 for walls/floor/ceiling), ``colors`` (S, 3) float32 albedo in 0..1,
    texture amplitudes ``wood``/``check``/``noise``/``blocks`` (S,) float32 with scales
    ``wood_freq`` (1/m), ``check_size``, ``noise_cell`` (m), ``emissive`` (S,) int8 (0
    none, 1 window, 2 lamp, 3 screen), ``normals`` (S, 6, 3) float32 room-frame normal of
    each face (face ``2a + s``: local axis ``a``, ``s = 0`` the +a side, 1 the -a side;
    walls/floor/ceiling use face 0), flattened to (S * 6, 3) as ``normals[6 * s + f]``;
    ``face_gain`` (S * 6,) float32 a brightness factor per face (0.92..1.08).
    """

    room_size: np.ndarray
    centers: np.ndarray
    half: np.ndarray
    rot: np.ndarray
    order: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    colors: np.ndarray
    wood: np.ndarray
    wood_freq: np.ndarray
    check: np.ndarray
    check_size: np.ndarray
    noise: np.ndarray
    noise_cell: np.ndarray
    blocks: np.ndarray
    emissive: np.ndarray
    normals: np.ndarray
    face_gain: np.ndarray
    kind: str = ""
    names: list[str] = field(default_factory=list)
    tex: TextureTable | None = None  # procedural textures (sim.textures); None: the flat ones

    @property
    def n_objects(self) -> int:
        return len(self.centers)

    def corners(self, m: int) -> np.ndarray:
        """(8, 3) float64 corners of object ``m`` in the room frame."""
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        return (signs * self.half[m]) @ self.rot[m].T + self.centers[m]


def geometry(room: Room) -> Geometry:
    """Prepare ``room`` for :func:`render`: box arrays and per-surface appearance tables."""
    objs = room.objects
    m = len(objs)
    s = N_STRUCTURE + m
    centers = room.centers.reshape(m, 3)
    half = room.sizes.reshape(m, 3) / 2
    c, sn = np.cos(room.yaws), np.sin(room.yaws)
    rot = np.zeros((m, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -sn, sn, c, 1.0
    front = [i for i, o in enumerate(objs) if o.label in _OPEN_FRONT]
    order = np.array(front + [i for i in range(m) if i not in set(front)], dtype=np.int64)

    labels = np.zeros(s, np.uint8)
    labels[:N_STRUCTURE] = [FLOOR, CEILING, WALL, WALL, WALL, WALL]
    instances = np.zeros(s, np.uint16)
    colors = np.zeros((s, 3), np.float32)
    colors[0] = room.colors[1] / 255.0
    colors[1] = room.colors[2] / 255.0
    colors[2:6] = room.colors[0] / 255.0
    wood, wood_freq = np.zeros(s, np.float32), np.ones(s, np.float32)
    check, check_size = np.zeros(s, np.float32), np.ones(s, np.float32)
    noise, noise_cell = np.zeros(s, np.float32), np.ones(s, np.float32)
    blocks = np.zeros(s, np.float32)
    emissive = np.zeros(s, np.int8)
    # the floor: tiles in wet rooms, planks elsewhere; walls: faint plaster noise
    if room.kind in ("bathroom", "kitchen"):
        check[0], check_size[0] = 0.18, 0.30
    else:
        wood[0], wood_freq[0] = 0.10, 1.0 / 0.15
    noise[0], noise_cell[0] = 0.08, 0.05
    noise[2:6], noise_cell[2:6] = 0.05, 0.08
    noise[1], noise_cell[1] = 0.02, 0.5
    names = []
    for i, o in enumerate(objs):
        k = N_STRUCTURE + i
        name = o.name
        names.append(name)
        labels[k] = o.label
        instances[k] = o.uid
        colors[k] = np.asarray(o.color, np.float32) / 255.0
        h = _hash01(np.uint32(o.uid), np.uint32(o.label), np.uint32(17))
        if name in _WOOD:
            wood[k], wood_freq[k] = 0.12 + 0.1 * h, 8.0 + 10.0 * h
            noise[k], noise_cell[k] = 0.05, 0.04
        elif name in _FABRIC:
            noise[k], noise_cell[k] = 0.22, 0.015 + 0.02 * h
            if h > 0.6:  # some fabrics are checked
                check[k], check_size[k] = 0.18, 0.05 + 0.08 * h
        elif name in _BLOCKS:
            blocks[k] = 1.0 if name in ("picture", "books", "box") else 0.3
            noise_cell[k] = 0.05 + 0.12 * h  # block size
        else:
            noise[k], noise_cell[k] = 0.06, 0.1
        emissive[k] = _EMISSIVE.get(name, 0)
        if name == "window":  # glass: pale blue-grey, a little variation
            colors[k] = np.array([0.62, 0.72, 0.80], np.float32)
            noise[k], noise_cell[k] = 0.05, 0.3
    normals = np.zeros((s, 6, 3), np.float32)
    normals[0, 0] = (0, 0, 1)
    normals[1, 0] = (0, 0, -1)
    normals[2, 0] = (0, 1, 0)
    normals[3, 0] = (-1, 0, 0)
    normals[4, 0] = (0, -1, 0)
    normals[5, 0] = (1, 0, 0)
    for a in range(3):
        normals[N_STRUCTURE:, 2 * a] = rot[:, :, a]
        normals[N_STRUCTURE:, 2 * a + 1] = -rot[:, :, a]
    face_gain = 0.92 + 0.16 * _hash01(np.arange(s * 6), 3)
    return Geometry(
        room_size=np.asarray(room.size, np.float64),
        centers=centers,
        half=half,
        rot=rot,
        order=order,
        labels=labels,
        instances=instances,
        colors=colors,
        wood=wood,
        wood_freq=wood_freq,
        check=check,
        check_size=check_size,
        noise=noise,
        noise_cell=noise_cell,
        blocks=blocks,
        emissive=emissive,
        normals=normals.reshape(-1, 3),
        face_gain=face_gain.astype(np.float32),
        kind=room.kind,
        names=names,
        tex=textures.texture_table(
            room.kind,
            room.colors,
            names,
            room.uids,
            [o.color for o in objs],
            room.sizes,
        ),
    )


# -- rendering --------------------------------------------------------------------------


class Render(NamedTuple):
    """One rendered frame (H, W = image size).

    depth (H, W) float32 metres along the optical axis (true, noise-free; every pixel
    hits a surface inside the room); surface (H, W) int16 surface index (see module
    docs); face (H, W) int8; labels (H, W) uint8 sunrgbd37 ids; instances (H, W) uint16
    object uids (0 walls, floor, ceiling); points (H, W, 3) float32 room-frame hit
    points; normals (H, W, 3) float32 room-frame unit normals (facing the camera);
    albedo (H, W, 3) float32 in 0..1 (textured base colour); emissive (H, W) int8;
    incidence (H, W) float32 cosine of the angle between the ray and the normal (1: seen
    head-on, 0: grazing).
    """

    depth: np.ndarray
    surface: np.ndarray
    face: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    emissive: np.ndarray
    incidence: np.ndarray


def _camera_parts(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pose = np.asarray(pose, dtype=np.float64)
    return pose[:3, :3], pose[:3, 3]


_EDGES = np.array(
    [(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit], dtype=np.intp
)  # the 12 edges of a box whose corners are numbered by their sign bits


def _rect(corners_cam: np.ndarray, cam: Camera, near: float) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (v0, v1, u0, u1), end-exclusive, holding the projection of a box
    (its 8 corners in the optical frame, (8, 3)); the box is clipped at ``z = near``."""
    z = corners_cam[:, 2]
    if z.max() <= near:
        return None
    pts = corners_cam[z > near]
    if len(pts) < 8:  # straddles the near plane: add where the edges cross it
        a, b = corners_cam[_EDGES[:, 0]], corners_cam[_EDGES[:, 1]]
        za, zb = a[:, 2], b[:, 2]
        cross = (za > near) != (zb > near)
        w = (near - za[cross]) / (zb[cross] - za[cross])
        clip = a[cross] + w[:, None] * (b[cross] - a[cross])
        clip[:, 2] = near
        pts = np.vstack([pts, clip])
    u = cam.fx * pts[:, 0] / pts[:, 2] + cam.cx
    v = cam.fy * pts[:, 1] / pts[:, 2] + cam.cy
    u0, u1 = max(0, math.floor(u.min())), min(cam.width, math.ceil(u.max()) + 1)
    v0, v1 = max(0, math.floor(v.min())), min(cam.height, math.ceil(v.max()) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def render(
    geom: Geometry,
    pose: np.ndarray,
    cam: Camera | None = None,
    *,
    near: float = 0.02,
    cull: bool = True,
) -> Render:
    """Render ``geom`` from camera-to-room ``pose`` (4, 4) float64 (optical frame).

    ``cull=False`` tests every object on every pixel (same result, slower). The camera
    must be inside the room. Returns :class:`Render`.
    """
    cam = cam or Camera()
    R, C = _camera_parts(pose)
    dx, dy = cam.ray_xy()
    H, W = cam.height, cam.width
    # -- the room's inside: the ray leaves the room box at the nearest exit ------------
    Rf = [[float(v) for v in row] for row in R]
    Cf = [float(v) for v in C]
    size = [float(v) for v in geom.room_size]
    # ray directions in the room frame, one (H, W) array per axis
    dirs = [(Rf[i][0] * dx)[None, :] + (Rf[i][1] * dy)[:, None] + Rf[i][2] for i in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        # camera inside the room: exit through the far side of each slab (> 0; inf if
        # the ray runs parallel to it)
        t0, t1, t2 = (
            np.where(dirs[i] > 0, np.float32(size[i] - Cf[i]), np.float32(Cf[i])) / np.abs(dirs[i])
            for i in range(3)
        )
    depth = np.minimum(np.minimum(t0, t1), t2)
    is0 = t0 == depth
    is2 = (t2 == depth) & ~is0
    is1 = ~(is0 | is2)
    pos = (is0 & (dirs[0] > 0)) | (is1 & (dirs[1] > 0)) | (is2 & (dirs[2] > 0))
    # [axis, positive]: axis 0: - wall 3, + wall 1; axis 1: - wall 0, + wall 2; axis 2:
    # - floor, + ceiling
    lut = np.array([5, 3, 2, 4, 0, 1], dtype=np.int16)
    key = is1.view(np.uint8) * np.uint8(2) + is2.view(np.uint8) * np.uint8(4) + pos.view(np.uint8)
    surface = lut[key]
    face = np.zeros((H, W), np.int8)
    # room-frame hit points; texture coordinates of the structure lie in their planes
    points = np.empty((H, W, 3), np.float32)
    for i in range(3):
        np.multiply(depth, dirs[i], out=points[..., i])
        points[..., i] += Cf[i]
    s_tex = np.where(is0, points[..., 1], points[..., 0])
    t_tex = np.where(is2, points[..., 1], points[..., 2])
    # -- objects ------------------------------------------------------------------------
    # scratch buffers, reused for every object's rectangle (no allocation per object)
    scratch = np.empty((8, H * W), np.float32)
    hit_buf = np.empty(H * W, dtype=bool)
    tmp_buf = np.empty(H * W, dtype=bool)
    for m in geom.order:
        Ro = geom.rot[m]
        if cull:
            rect = _rect((geom.corners(m) - C) @ R, cam, near)
            if rect is None:
                continue
        else:
            rect = (0, H, 0, W)
        v0, v1, u0, u1 = rect
        shape = (v1 - v0, u1 - u0)
        n = shape[0] * shape[1]
        inv = [scratch[i, :n].reshape(shape) for i in range(3)]
        lo, hi, ta, tb, tc = (scratch[k, :n].reshape(shape) for k in range(3, 8))
        M = (Ro.T @ R).tolist()  # optical -> object local
        o = (Ro.T @ (C - geom.centers[m])).tolist()
        h = geom.half[m].tolist()
        sdx, sdy = dx[u0:u1], dy[v0:v1]
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                q = inv[i]
                np.add((M[i][0] * sdx)[None, :], (M[i][1] * sdy + M[i][2])[:, None], out=q)
                np.divide(1.0, q, out=q)  # 1 / ray direction along local axis i
                np.multiply(q, -h[i] - o[i], out=ta)  # ray parameter at the two planes
                np.multiply(q, h[i] - o[i], out=tb)
                if i == 0:
                    np.minimum(ta, tb, out=lo)
                    np.maximum(ta, tb, out=hi)
                else:
                    np.maximum(ta, tb, out=tc)
                    np.minimum(ta, tb, out=ta)
                    np.maximum(lo, ta, out=lo)
                    np.minimum(hi, tc, out=hi)
        zsub = depth[v0:v1, u0:u1]
        hit = hit_buf[:n].reshape(shape)
        tmp = tmp_buf[:n].reshape(shape)
        np.less_equal(lo, hi, out=hit)
        np.greater(lo, near, out=tmp)
        hit &= tmp
        np.less(lo, zsub + _TIE, out=tmp)
        hit &= tmp
        idx = np.flatnonzero(hit)
        if len(idx) == 0:
            continue
        tn = lo.ravel()[idx]
        qs = [inv[i].ravel()[idx] for i in range(3)]
        # which slab the ray entered last: that face was hit
        ls = [np.minimum(qs[i] * (-h[i] - o[i]), qs[i] * (h[i] - o[i])) for i in range(3)]
        ax = np.where((ls[0] >= ls[1]) & (ls[0] >= ls[2]), 0, np.where(ls[1] >= ls[2], 1, 2))
        p = [o[i] + h[i] + tn / qs[i] for i in range(3)]  # local, 0..size
        qax = np.where(ax == 0, qs[0], np.where(ax == 1, qs[1], qs[2]))
        zsub[hit] = tn
        surface[v0:v1, u0:u1][hit] = N_STRUCTURE + m
        face[v0:v1, u0:u1][hit] = 2 * ax + (qax > 0)
        s_tex[v0:v1, u0:u1][hit] = np.where(ax == 0, p[1], p[0])
        t_tex[v0:v1, u0:u1][hit] = np.where(ax == 2, p[1], p[2])
    for i in range(3):  # hit points from the final depth
        np.multiply(depth, dirs[i], out=points[..., i])
        points[..., i] += Cf[i]
    # -- per-pixel attributes -----------------------------------------------------------
    sid = surface.astype(np.intp)
    sf = sid * 6 + face
    normals = np.take(geom.normals, sf, axis=0)
    albedo = texture(geom, sid, face, s_tex, t_tex)
    ndotd = normals[..., 0] * dirs[0]
    ndotd += normals[..., 1] * dirs[1]
    ndotd += normals[..., 2] * dirs[2]
    inv_len = 1.0 / np.sqrt(dx[None, :] ** 2 + dy[:, None] ** 2 + 1.0)
    incidence = np.abs(ndotd) * inv_len
    return Render(
        depth=depth,
        surface=surface,
        face=face,
        labels=geom.labels[sid],
        instances=geom.instances[sid],
        points=points,
        normals=normals,
        albedo=albedo,
        emissive=geom.emissive[sid],
        incidence=incidence,
    )


def texture(
    geom: Geometry, sid: np.ndarray, face: np.ndarray, s: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Albedo (H, W, 3) float32 in 0..1 of surfaces ``sid`` (H, W) intp at face-plane
    coordinates ``s``, ``t`` (H, W) float32 metres: base colour x (1 + wood grain +
    checker + value noise) x per-face brightness; pictures, books and boxes get colour
    blocks instead. With ``geom.tex``: :func:`semloc.sim.textures.albedo`."""
    if geom.tex is not None:
        return textures.albedo(geom.tex, sid, face, s, t)
    f = np.take(geom.face_gain, sid * 6 + face)
    wood = np.take(geom.wood, sid)
    if wood.any():
        phase = t + np.float32(0.06) * s
        phase *= np.take(geom.wood_freq, sid)
        phase *= np.float32(2 * math.pi)
        np.sin(phase, out=phase)
        phase *= wood
        phase += np.float32(1.0)
        f *= phase
    chk = np.take(geom.check, sid)
    if chk.any():
        cs = np.take(geom.check_size, sid)
        parity = (np.floor(s / cs) + np.floor(t / cs)).astype(np.int32) & 1
        chk *= parity.astype(np.float32) - np.float32(0.5)
        chk += np.float32(1.0)
        f *= chk
    cell = np.take(geom.noise_cell, sid)
    ix = s / cell
    np.floor(ix, out=ix)
    ix = ix.astype(np.int32)
    iy = t / cell
    np.floor(iy, out=iy)
    iy = iy.astype(np.int32)
    sid32 = sid.astype(np.int32)
    noise = _hash01(ix, iy, sid32)
    noise -= np.float32(0.5)
    noise *= np.take(geom.noise, sid)
    noise += np.float32(1.0)
    f *= noise
    albedo = np.take(geom.colors, sid, axis=0)
    albedo *= f[..., None]
    blk = np.take(geom.blocks, sid)
    sel = blk > 0
    if sel.any():
        ids, bx, by = sid32[sel], ix[sel], iy[sel]
        mix = np.stack([_hash01(bx, by, ids, np.int32(c)) for c in range(3)], axis=1)
        k = blk[sel][:, None]
        base = albedo[sel]
        albedo[sel] = base * (1 - k) + k * (0.15 + 1.4 * mix) * base.mean(axis=1, keepdims=True)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    return albedo


def _hash01(*keys) -> np.ndarray:
    """Deterministic hash of int32/uint32 arrays (broadcast together) to float32 in
    [0, 1)."""
    primes = (73856093, 19349663, 83492791, 2654435761)
    with np.errstate(over="ignore"):
        h = None
        for k, p in zip(keys, primes, strict=False):
            k = np.asarray(k)
            k = k.view(np.uint32) if k.dtype == np.int32 else k.astype(np.uint32)
            term = k * np.uint32(p)
            if h is None:
                h = term ^ np.uint32(0x9E3779B9)
            else:
                h ^= term
        h ^= h >> np.uint32(13)
        h *= np.uint32(0x5BD1E995)
        h ^= h >> np.uint32(15)
        h >>= np.uint32(8)
    out = h.astype(np.float32)
    out *= np.float32(1.0 / (1 << 24))
    return out


# -- the straightforward reference --------------------------------------------------------


def render_reference(
    geom: Geometry,
    pose: np.ndarray,
    pixels: np.ndarray,
    cam: Camera | None = None,
    *,
    near: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (P,) float64 and surface index (P,) int64 at ``pixels`` (P, 2) int ``(u, v)``.

    One pixel at a time, every box tested with the slab method in plain Python (no
    culling, no vectorisation): the reference :func:`render` is timed and checked
    against.
    """
    cam = cam or Camera()
    R, C = _camera_parts(pose)
    size = [float(v) for v in geom.room_size]
    boxes = []
    for m in geom.order:
        Ro = geom.rot[m]
        boxes.append(
            (int(m), (Ro.T @ R).tolist(), (Ro.T @ (C - geom.centers[m])).tolist(),
             geom.half[m].tolist())
        )  # fmt: skip
    Rl, Cl = R.tolist(), C.tolist()
    out_d = np.empty(len(pixels))
    out_s = np.empty(len(pixels), np.int64)
    lut = {(0, True): 3, (0, False): 5, (1, True): 4, (1, False): 2, (2, True): 1,
           (2, False): 0}  # fmt: skip
    for k, (u, v) in enumerate(pixels):
        ray = ((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0)
        best, best_s = math.inf, -1
        for i in range(3):
            d = Rl[i][0] * ray[0] + Rl[i][1] * ray[1] + Rl[i][2]
            if d == 0:
                continue
            t = (size[i] - Cl[i]) / d if d > 0 else -Cl[i] / d
            if 0 < t < best:
                best, best_s = t, lut[(i, d > 0)]
        for m, M, o, h in boxes:
            tn, tf = -math.inf, math.inf
            for i in range(3):
                d = M[i][0] * ray[0] + M[i][1] * ray[1] + M[i][2]
                if d == 0:
                    if abs(o[i]) > h[i]:
                        tn = math.inf
                        break
                    continue
                a, b = (-h[i] - o[i]) / d, (h[i] - o[i]) / d
                if a > b:
                    a, b = b, a
                tn, tf = max(tn, a), min(tf, b)
            if tn <= tf and tn > near and tn < best + _TIE:
                best, best_s = tn, N_STRUCTURE + m
        out_d[k], out_s[k] = best, best_s
    return out_d, out_s
