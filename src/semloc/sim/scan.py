"""Scanning a simulated room: labelled points on its surfaces, with a real scan's flaws.

:func:`sample_surfaces` draws points uniformly on the room's walls, floor, ceiling and the
visible faces of its object boxes. :func:`render_scan` turns that into one scan: a
lower density, partial coverage, gaussian noise, whole objects and single points given
wrong labels, and an unknown rigid pose. :func:`draw_scan_params` draws those variations
at random; :func:`scan_room` does both in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..labels import N_CLASSES, SUNRGBD37
from .catalog import CONFUSIONS, label_of
from .config import SimConfig
from .scene import Room, rot_z

WALL, FLOOR, CEILING = (SUNRGBD37.index(n) + 1 for n in ("wall", "floor", "ceiling"))
_OPEN_FRONT = {label_of("bookshelf"), label_of("shelves")}

# (38, K) table of confusable labels per label (padded with 0) and their counts.
_CONF_N = np.zeros(N_CLASSES + 1, dtype=np.int64)
_CONF = np.zeros((N_CLASSES + 1, max(len(v) for v in CONFUSIONS.values())), dtype=np.uint8)
for _name, _alts in CONFUSIONS.items():
    _CONF_N[label_of(_name)] = len(_alts)
    _CONF[label_of(_name), : len(_alts)] = [label_of(a) for a in _alts]


class ScanArrays(NamedTuple):
    """One scan's points: points (N, 3) float32, colors (N, 3) uint8, labels (N,) uint8
    (sunrgbd37 ids as observed, 0 unknown), instance (N,) int32 (object uid, 0 for
    wall/floor/ceiling), gt_labels (N,) uint8 (true class of each point)."""

    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    instance: np.ndarray
    gt_labels: np.ndarray


@dataclass(frozen=True)
class ScanParams:
    """The random choices that make one scan of a room differ from another.

    ``density``: points per m² actually sampled. ``coverage``: share of the points kept;
    ``cut``: ``"none"``, ``"half"`` (a half-space, normal at angle ``cut_angle``) or
    ``"wedge"`` (a view wedge from ``cut_origin`` (2,), starting at ``cut_angle``) or
    ``"floor"`` (keep ``x cos(cut_angle) + y sin(cut_angle) <= cut_offset``, room frame:
    a share of the floor area, :mod:`semloc.sim.partial`).
    ``noise``: gaussian point noise std, metres. ``mislabels``: object uid -> the wrong
    sunrgbd37 id all its points get. ``label_noise`` / ``unknown_rate``: share of points
    given a random or confusable label / label 0. ``brightness``: colour gain.
    ``pose``: (4, 4) float64, room frame -> scan frame (``p_scan = pose @ p_room``).
    """

    density: float
    coverage: float = 1.0
    cut: str = "none"
    cut_angle: float = 0.0
    cut_origin: tuple[float, float] = (0.0, 0.0)
    cut_offset: float = 0.0
    noise: float = 0.0
    mislabels: dict[int, int] = field(default_factory=dict)
    label_noise: float = 0.0
    unknown_rate: float = 0.0
    brightness: float = 1.0
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))


def random_pose(rng: np.random.Generator, config: SimConfig | None = None) -> np.ndarray:
    """(4, 4) float64 rigid pose: rotation about z by a uniform angle, uniform translation
    in ``[-translation, translation]`` (x, y) and ``[-translation_z, translation_z]`` (z)."""
    config = config or SimConfig()
    angle = float(rng.uniform(0.0, 2 * math.pi)) if config.rotate else 0.0
    t = rng.uniform(-1.0, 1.0, 3) * np.array(
        [config.translation, config.translation, config.translation_z]
    )
    pose = np.eye(4)
    pose[:3, :3] = rot_z(angle)
    pose[:3, 3] = t
    return pose


def draw_scan_params(
    rng: np.random.Generator,
    room: Room,
    config: SimConfig | None = None,
) -> ScanParams:
    """Draw one scan's variations from ``config``'s ranges (see :class:`ScanParams`)."""
    config = config or SimConfig()
    density = config.density * float(rng.uniform(*config.density_range))
    coverage = float(rng.uniform(*config.coverage_range))
    cut = "none" if coverage >= 0.999 else ("half" if rng.random() < 0.5 else "wedge")
    angle = float(rng.uniform(0.0, 2 * math.pi))
    origin = room.size[:2] * (0.5 + rng.uniform(-0.25, 0.25, 2))
    noise = float(rng.uniform(*config.noise_range))
    lo, hi = config.mislabel_range
    cands = [o for o in room.objects if _CONF_N[o.label] > 0]
    k = min(int(rng.integers(lo, hi + 1)), len(cands))
    mislabels: dict[int, int] = {}
    if k:
        for i in sorted(rng.choice(len(cands), size=k, replace=False)):
            o = cands[int(i)]
            mislabels[o.uid] = int(_CONF[o.label, int(rng.integers(_CONF_N[o.label]))])
    brightness = float(rng.uniform(0.85, 1.15))
    return ScanParams(
        density=density,
        coverage=coverage,
        cut=cut,
        cut_angle=angle,
        cut_origin=(float(origin[0]), float(origin[1])),
        noise=noise,
        mislabels=mislabels,
        label_noise=config.label_noise,
        unknown_rate=config.unknown_rate,
        brightness=brightness,
        pose=random_pose(rng, config),
    )


def _faces(room: Room) -> tuple[np.ndarray, ...]:
    """Every sampled rectangle: origin, edge1, edge2 (F, 3), label, instance (F,), color
    (F, 3)."""
    w, ln, h = (float(v) for v in room.size)
    z = np.zeros(3)
    ex, ey, ez = np.array([w, 0, 0.0]), np.array([0, ln, 0.0]), np.array([0, 0, h])
    s_org = np.array([z, [0, 0, h], z, [0, ln, 0], z, [w, 0, 0]], dtype=np.float64)
    s_e1 = np.array([ex, ex, ex, ex, ey, ey])
    s_e2 = np.array([ey, ey, ez, ez, ez, ez])
    s_lab = np.array([FLOOR, CEILING, WALL, WALL, WALL, WALL])
    s_col = room.colors[[1, 2, 0, 0, 0, 0]].astype(np.float64)
    if not room.objects:
        return s_org, s_e1, s_e2, s_lab, np.zeros(6, np.int64), s_col
    half = room.sizes / 2  # (M, 3)
    a, b, c = half[:, 0], half[:, 1], half[:, 2]
    zero = np.zeros_like(a)
    # faces +x, -x, +y, -y, +z, -z in the local frame: (M, 6, 3)
    org = np.stack(
        [
            np.stack([a, -b, -c], 1),
            np.stack([-a, -b, -c], 1),
            np.stack([-a, b, -c], 1),
            np.stack([-a, -b, -c], 1),
            np.stack([-a, -b, c], 1),
            np.stack([-a, -b, -c], 1),
        ],
        1,
    )
    ux, uy, uz = (
        np.stack([2 * a, zero, zero], 1),
        np.stack([zero, 2 * b, zero], 1),
        np.stack([zero, zero, 2 * c], 1),
    )
    e1 = np.stack([uy, uy, ux, ux, ux, ux], 1)
    e2 = np.stack([uz, uz, uz, uz, uy, uy], 1)
    keep = np.ones((len(room.objects), 6), dtype=bool)
    for m, o in enumerate(room.objects):
        hanging = o.mount in ("wall", "over")
        keep[m, 5] = hanging  # bottoms are hidden, except of things on walls
        keep[m, 3] = not (hanging or o.wall >= 0)  # backs against a wall are hidden
        keep[m, 2] = o.label not in _OPEN_FRONT
    yaws = room.yaws
    cos, sin = np.cos(yaws), np.sin(yaws)
    rot = np.zeros((len(yaws), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = cos, -sin, sin, cos
    rot[:, 2, 2] = 1.0
    centers = room.centers
    org_w = np.einsum("mij,mfj->mfi", rot, org) + centers[:, None, :]
    e1_w = np.einsum("mij,mfj->mfi", rot, e1)
    e2_w = np.einsum("mij,mfj->mfi", rot, e2)
    lab = np.repeat(room.labels, 6).reshape(-1, 6)
    inst = np.repeat(room.uids, 6).reshape(-1, 6)
    col = np.repeat(np.array([o.color for o in room.objects], np.float64), 6, axis=0)
    k = keep.ravel()
    return (
        np.vstack([s_org, org_w.reshape(-1, 3)[k]]),
        np.vstack([s_e1, e1_w.reshape(-1, 3)[k]]),
        np.vstack([s_e2, e2_w.reshape(-1, 3)[k]]),
        np.concatenate([s_lab, lab.ravel()[k]]),
        np.concatenate([np.zeros(6, np.int64), inst.ravel()[k]]),
        np.vstack([s_col, col[k]]),
    )


def sample_surfaces(
    room: Room, rng: np.random.Generator, density: float, *, occlude_floor: bool = True
) -> ScanArrays:
    """Points drawn uniformly on the room's surfaces, in the room frame, without flaws.

    ``density``: expected points per m². Walls, floor and ceiling (labels wall=1,
    floor=2, ceiling=22, instance 0) and every visible face of every object box (its
    label, instance = its uid) are sampled; bottoms of standing objects, backs against a
    wall and the open fronts of bookshelves/shelves are not. ``occlude_floor`` drops
    floor points under objects standing on it. Returns :class:`ScanArrays` with
    ``labels == gt_labels``; points are float32.
    """
    org, e1, e2, lab, inst, col = _faces(room)
    area = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    counts = rng.poisson(area * density)
    n = int(counts.sum())
    uv = rng.random((n, 2), dtype=np.float32)
    pts = np.repeat(org.astype(np.float32), counts, axis=0)
    pts += uv[:, :1] * np.repeat(e1.astype(np.float32), counts, axis=0)
    pts += uv[:, 1:] * np.repeat(e2.astype(np.float32), counts, axis=0)
    colors = np.repeat(col.astype(np.int16), counts, axis=0)
    colors += rng.integers(-8, 9, (n, 3), dtype=np.int16)
    labels = np.repeat(lab.astype(np.uint8), counts)
    instance = np.repeat(inst.astype(np.int32), counts)
    if occlude_floor and room.objects:
        # the floor is face 0: its points come first
        keep = np.ones(n, dtype=bool)
        keep[: counts[0]] = ~_under_objects(pts[: counts[0], :2], room)
        pts, colors, labels, instance = pts[keep], colors[keep], labels[keep], instance[keep]
    colors = np.clip(colors, 0, 255).astype(np.uint8)
    return ScanArrays(pts, colors, labels, instance, labels.copy())


def _under_objects(xy: np.ndarray, room: Room, cell: float = 0.02) -> np.ndarray:
    """(N,) bool: which floor points xy (N, 2) lie under an object standing on the floor.

    Footprints are rasterised on a ``cell`` grid (so edges are exact to ``cell / 2``).
    """
    shape = np.ceil(room.size[:2] / cell).astype(int) + 1
    grid = np.zeros(shape, dtype=bool)
    for o in room.objects:
        lo, hi = o.aabb
        if lo[2] > 0.02 or o.mount in ("wall", "over"):
            continue  # not standing on the floor
        i0, j0 = np.maximum((lo[:2] / cell).astype(int), 0)
        i1, j1 = np.minimum((hi[:2] / cell).astype(int) + 1, shape - 1)
        gx = (np.arange(i0, i1 + 1) + 0.5) * cell - o.center[0]
        gy = (np.arange(j0, j1 + 1) + 0.5) * cell - o.center[1]
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        lx = gx[:, None] * c + gy[None, :] * s
        ly = -gx[:, None] * s + gy[None, :] * c
        grid[i0 : i1 + 1, j0 : j1 + 1] |= (np.abs(lx) < o.size[0] / 2) & (
            np.abs(ly) < o.size[1] / 2
        )
    ij = np.clip((xy / cell).astype(np.int64), 0, shape - 1)
    return grid[ij[:, 0], ij[:, 1]]


def _cut(points: np.ndarray, params: ScanParams) -> np.ndarray:
    """(N,) bool: the points a scan with ``params.coverage`` keeps."""
    n = len(points)
    if params.cut == "none" or n == 0:
        return np.ones(n, dtype=bool)
    if params.cut == "floor":
        key = points[:, 0] * math.cos(params.cut_angle) + points[:, 1] * math.sin(params.cut_angle)
        return key <= params.cut_offset
    if params.cut == "half":
        key = points[:, 0] * math.cos(params.cut_angle) + points[:, 1] * math.sin(params.cut_angle)
    else:
        d = points[:, :2] - np.asarray(params.cut_origin)
        key = np.mod(np.arctan2(d[:, 1], d[:, 0]) - params.cut_angle, 2 * math.pi)
    k = min(n - 1, max(0, round(params.coverage * n) - 1))
    return key <= np.partition(key, k)[k]


def render_scan(
    room: Room, params: ScanParams, rng: np.random.Generator, *, occlude_floor: bool = True
) -> ScanArrays:
    """One scan of ``room`` with the variations in ``params``, in the scan frame.

    Sample at ``params.density``, keep the ``params.coverage`` share of points inside the
    cut, add gaussian noise, relabel all points of each object in ``params.mislabels``,
    give ``unknown_rate`` of the points label 0 and ``label_noise`` of them a confusable
    (half of them, when the class has confusions) or random label, scale colours by
    ``brightness`` and map the points by ``params.pose``. Points come grouped by surface
    (walls, floor, ceiling, then object by object), as a registered cloud's order carries
    no meaning anyway.
    Returns :class:`ScanArrays` (points float32 in the scan frame).
    """
    raw = sample_surfaces(room, rng, params.density, occlude_floor=occlude_floor)
    keep = _cut(raw.points, params)
    pts, colors, gt, instance = (
        raw.points[keep],
        raw.colors[keep],
        raw.gt_labels[keep],
        raw.instance[keep],
    )
    n = len(pts)
    if params.noise > 0:
        pts = pts + params.noise * rng.standard_normal(pts.shape, dtype=np.float32)
    labels = gt.copy()
    for uid, wrong in params.mislabels.items():
        labels[instance == uid] = wrong
    u = rng.random(n)
    unknown = u < params.unknown_rate
    noisy = ~unknown & (u < params.unknown_rate + params.label_noise)
    if noisy.any():
        cur = labels[noisy].astype(np.int64)
        random_label = rng.integers(1, N_CLASSES + 1, len(cur))
        n_alt = _CONF_N[cur]
        pick = np.floor(rng.random(len(cur)) * np.maximum(n_alt, 1)).astype(np.int64)
        confusable = _CONF[cur, pick]
        use_conf = (n_alt > 0) & (rng.random(len(cur)) < 0.5)
        labels[noisy] = np.where(use_conf, confusable, random_label).astype(np.uint8)
    labels[unknown] = 0
    if params.brightness != 1.0:
        colors = np.clip(np.round(colors * params.brightness), 0, 255).astype(np.uint8)
    pose = np.asarray(params.pose, dtype=np.float64)
    pts = pts @ pose[:3, :3].T.astype(np.float32) + pose[:3, 3].astype(np.float32)
    return ScanArrays(pts.astype(np.float32, copy=False), colors, labels, instance, gt)


def scan_room(
    room: Room,
    rng: np.random.Generator,
    config: SimConfig | None = None,
    params: ScanParams | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scan ``room``: draw the variations (unless ``params`` is given) and render them.

    Returns points (N, 3) float32 in the scan frame, colors (N, 3) uint8, labels (N,)
    uint8 (observed sunrgbd37 ids, 0 unknown), instance (N,) int32 (object uid, 0 for
    wall/floor/ceiling). Use :func:`draw_scan_params` + :func:`render_scan` to also get
    the pose and the true labels.
    """
    config = config or SimConfig()
    if params is None:
        params = draw_scan_params(rng, room, config)
    out = render_scan(room, params, rng, occlude_floor=config.occlude_floor)
    return out.points, out.colors, out.labels, out.instance
