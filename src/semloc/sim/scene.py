"""Procedural rooms: objects as boxes placed plausibly in an axis-aligned room (pure, no I/O).

The room frame has its origin at a floor corner, x along the room's width ``size[0]``,
y along its length ``size[1]``, z up; the floor is z = 0, the ceiling z = ``size[2]``.
Walls are numbered 0..3: 0 is y = 0, 1 is x = W, 2 is y = L, 3 is x = 0. An object is a
box with centre, size (width, depth, height) and yaw about z; its front faces local +y.
Something that stands against or hangs on wall ``k`` has yaw ``k * pi / 2`` (its back
to the wall, front into the room).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from .catalog import ADDABLE, CATALOG, MOVABLE, REMOVABLE, ItemSpec, get_kind, label_of, name_of
from .config import SimConfig

log = logging.getLogger(__name__)

DOOR_KEEPOUT = 0.8  # metres in front of a door that stay free
_HALF_PI = math.pi / 2
_FLOOR_MAT = label_of("floor_mat")
_DRAPES = frozenset(label_of(n) for n in ("curtain", "blinds", "shower_curtain"))
# bottom heights for things hung on a wall when what they belong on or over is missing
_WALL_FALLBACK = {
    "television": (1.0, 1.4),
    "blinds": (0.8, 1.0),
    "curtain": (0.0, 0.3),
    "shower_curtain": (0.05, 0.4),
}


@dataclass
class SceneObject:
    """One object: a box in the room frame.

    ``center``: (3,) float64 box centre; ``size``: (3,) float64 (width, depth, height);
    ``yaw``: rotation about z, radians; ``label``: sunrgbd37 id (1..37); ``uid``: id
    unique in its room (>= 1, kept across rescans and twins); ``color``: (3,) uint8 base
    colour. ``mount``, ``anchors``, ``inside`` record how it was placed (see
    :mod:`semloc.sim.catalog`; ``"grid"`` for desks laid out in rows), ``parent`` the uid
    of the object it stands on, near or over (0: none), ``wall`` the wall it hangs on or
    stands against (-1: none).
    """

    uid: int
    label: int
    center: np.ndarray
    size: np.ndarray
    yaw: float
    color: np.ndarray = field(default_factory=lambda: np.full(3, 128, np.uint8))
    mount: str = "floor"
    anchors: tuple[str, ...] = ()
    inside: tuple[str, ...] = ()
    parent: int = 0
    wall: int = -1

    @property
    def name(self) -> str:
        """The sunrgbd37 class name."""
        return name_of(self.label)

    @property
    def half_extent(self) -> np.ndarray:
        """(3,) half size of the axis-aligned bounding box of the rotated box."""
        return _aabb_half(self.size, self.yaw)

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) axis-aligned bounds in the room frame."""
        h = self.half_extent
        return self.center - h, self.center + h

    def corners(self) -> np.ndarray:
        """(8, 3) float64 corners of the (rotated) box in the room frame."""
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        local = signs * (self.size / 2)
        return local @ rot_z(self.yaw).T + self.center


@dataclass
class Room:
    """A room: its kind, size (3,) float64 (x, y, z extents, metres) and objects.

    ``colors``: (3, 3) uint8 base colours of wall, floor, ceiling.
    """

    kind: str
    size: np.ndarray
    objects: list[SceneObject]
    colors: np.ndarray = field(
        default_factory=lambda: np.array(
            [[200, 200, 195], [140, 110, 80], [235, 235, 235]], np.uint8
        )
    )

    @property
    def labels(self) -> np.ndarray:
        """(M,) int64 sunrgbd37 ids of the objects."""
        return np.array([o.label for o in self.objects], dtype=np.int64)

    @property
    def uids(self) -> np.ndarray:
        """(M,) int64 object uids."""
        return np.array([o.uid for o in self.objects], dtype=np.int64)

    @property
    def centers(self) -> np.ndarray:
        """(M, 3) float64 object centres."""
        return np.array([o.center for o in self.objects], dtype=np.float64).reshape(-1, 3)

    @property
    def sizes(self) -> np.ndarray:
        """(M, 3) float64 object sizes (width, depth, height)."""
        return np.array([o.size for o in self.objects], dtype=np.float64).reshape(-1, 3)

    @property
    def yaws(self) -> np.ndarray:
        """(M,) float64 object yaws, radians."""
        return np.array([o.yaw for o in self.objects], dtype=np.float64)

    def object(self, uid: int) -> SceneObject:
        """The object with ``uid``; ``KeyError`` if none."""
        for o in self.objects:
            if o.uid == uid:
                return o
        raise KeyError(uid)

    def copy(self) -> Room:
        """A deep copy (objects and arrays copied)."""
        return Room(
            self.kind, self.size.copy(), [_copy(o) for o in self.objects], self.colors.copy()
        )


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation matrix about z by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _copy(o: SceneObject) -> SceneObject:
    return replace(o, center=o.center.copy(), size=o.size.copy(), color=o.color.copy())


def _aabb_half(size: np.ndarray, yaw: float) -> np.ndarray:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    hx, hy, hz = size[0] / 2, size[1] / 2, size[2] / 2
    return np.array([c * hx + s * hy, s * hx + c * hy, hz])


def _wall_frame(k: int, room: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Wall ``k``: start point (2,), tangent (2,), inward normal (2,), length."""
    w, ln = float(room[0]), float(room[1])
    if k == 0:
        return np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), w
    if k == 1:
        return np.array([w, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), ln
    if k == 2:
        return np.array([w, ln]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), w
    return np.array([0.0, ln]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), ln


# -- colours ----------------------------------------------------------------------------


def _class_color(label: int) -> np.ndarray:
    """A fixed, distinct-ish base colour per class: (3,) float64 in 0..255."""
    hue = (label * 0.618034) % 1.0
    sat = 0.35 + 0.3 * ((label * 7) % 5) / 4
    val = 0.45 + 0.4 * ((label * 3) % 4) / 3
    i = int(hue * 6) % 6
    f = hue * 6 - int(hue * 6)
    p, q, t = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    rgb = [(val, t, p), (q, val, p), (p, val, t), (p, q, val), (t, p, val), (val, p, q)][i]
    return np.array(rgb) * 255.0


def _object_color(rng: np.random.Generator, label: int) -> np.ndarray:
    c = _class_color(label) * rng.uniform(0.8, 1.2) + rng.normal(0.0, 12.0, 3)
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def _structure_colors(rng: np.random.Generator) -> np.ndarray:
    wall = np.array([205.0, 200.0, 190.0]) + rng.normal(0, 15, 3)
    floor = np.array([140.0, 110.0, 80.0]) * rng.uniform(0.6, 1.3) + rng.normal(0, 10, 3)
    ceiling = np.array([235.0, 235.0, 232.0]) + rng.normal(0, 5, 3)
    return np.clip(np.round([wall, floor, ceiling]), 0, 255).astype(np.uint8)


# -- placement --------------------------------------------------------------------------

Proposal = tuple[np.ndarray, float, int, int]  # centre (3,), yaw, parent uid, wall


class _Layout:
    """Objects placed so far with their (possibly enlarged) bounding boxes for overlap tests."""

    def __init__(
        self,
        room: np.ndarray,
        config: SimConfig,
        rng: np.random.Generator,
        objects: Iterable[SceneObject] = (),
    ) -> None:
        self.room = np.asarray(room, dtype=np.float64)
        self.config = config
        self.rng = rng
        self.objects: list[SceneObject] = []
        self._lo = np.empty((0, 3))
        self._hi = np.empty((0, 3))
        self._labels = np.empty(0, dtype=np.int64)
        self._flat = np.empty(0, dtype=bool)
        self._soft = np.empty(0, dtype=bool)
        self._hung = np.empty(0, dtype=bool)
        self._children: dict[tuple[int, int], int] = {}
        for o in objects:
            self.add(o)

    # bounding boxes, with the free space in front of doors added to the door's box
    def _box(self, o: SceneObject) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = o.aabb
        if o.name == "door" and o.wall >= 0:
            n = _wall_frame(o.wall, self.room)[2]
            ext = np.array([n[0], n[1], 0.0]) * DOOR_KEEPOUT
            lo, hi = np.minimum(lo, lo + ext), np.maximum(hi, hi + ext)
        return lo, hi

    def add(self, o: SceneObject) -> None:
        lo, hi = self._box(o)
        self.objects.append(o)
        self._lo = np.vstack([self._lo, lo])
        self._hi = np.vstack([self._hi, hi])
        self._labels = np.append(self._labels, o.label)
        self._flat = np.append(self._flat, o.label == _FLOOR_MAT)
        self._soft = np.append(self._soft, o.label in _DRAPES)
        self._hung = np.append(self._hung, o.mount in ("wall", "over"))
        key = (o.parent, o.label)
        self._children[key] = self._children.get(key, 0) + 1

    def remove(self, uid: int) -> None:
        keep = [i for i, o in enumerate(self.objects) if o.uid != uid]
        for o in self.objects:
            if o.uid == uid:
                self._children[(o.parent, o.label)] -= 1
        self.objects = [self.objects[i] for i in keep]
        self._lo, self._hi, self._labels = self._lo[keep], self._hi[keep], self._labels[keep]
        self._flat, self._soft, self._hung = self._flat[keep], self._soft[keep], self._hung[keep]

    def inside(self, o: SceneObject) -> bool:
        lo, hi = o.aabb
        return bool((lo >= -1e-9).all() and (hi <= self.room + 1e-9).all())

    def overlap(self, o: SceneObject, ignore: int = 0) -> float:
        """Largest overlap with a placed object, as a share of the smaller box's volume."""
        if not self.objects:
            return 0.0
        lo, hi = self._box(o)
        pad = np.where(self._labels == o.label, self.config.clearance, 0.0)[:, None]
        pad = pad * np.array([1.0, 1.0, 0.0])
        inter = np.clip(np.minimum(hi + pad, self._hi) - np.maximum(lo - pad, self._lo), 0, None)
        vol = inter.prod(axis=1)
        # rugs lie under furniture: they only compete with each other
        vol[self._flat != (o.label == _FLOOR_MAT)] = 0.0
        # curtains hang in front of whatever stands below them; they only avoid wall things
        if o.label in _DRAPES:
            vol[~self._hung | (self._soft & (self._labels != o.label))] = 0.0
        elif o.mount not in ("wall", "over"):
            vol[self._soft] = 0.0
        if ignore:
            vol[[i for i, p in enumerate(self.objects) if p.uid == ignore]] = 0.0
        # flat things (rugs, paper) get a minimum thickness so they still count
        own = float(np.prod(np.maximum(hi - lo, 0.05)))
        other = np.prod(np.maximum(self._hi - self._lo, 0.05), axis=1)
        return float((vol / np.minimum(own, other)).max())

    def of_class(self, names: Iterable[str]) -> list[SceneObject]:
        labels = {label_of(n) for n in names}
        return [o for o in self.objects if o.label in labels]

    def children(self, uid: int, label: int) -> int:
        """How many objects of class ``label`` stand on, near or over object ``uid``."""
        return self._children.get((uid, label), 0)

    def place(
        self,
        o: SceneObject,
        proposers: list[tuple[Callable[[], Proposal | None], int]],
    ) -> SceneObject:
        """Try each proposer ``tries`` times; take the first fit, else the least overlap."""
        best: tuple[float, SceneObject] | None = None
        tol = self.config.overlap_tolerance
        for propose, tries in proposers:
            for _ in range(tries):
                p = propose()
                if p is None:
                    break
                center, yaw, parent, wall = p
                cand = replace(o, center=center, yaw=float(yaw), parent=parent, wall=wall)
                if not self.inside(cand):
                    continue
                ov = self.overlap(cand, ignore=parent if cand.mount in ("on", "over") else 0)
                if ov <= tol:
                    self.add(cand)
                    return cand
                if best is None or ov < best[0]:
                    best = (ov, cand)
        if best is None:  # nothing fitted inside: clamp a floor spot into the room
            cand = replace(o, yaw=0.0, parent=0, wall=-1)
            h = cand.half_extent
            cand.center = np.clip(self.room / 2, h, self.room - h)
            cand.center[2] = h[2]
            best = (self.overlap(cand), cand)
        log.debug("no free spot for %s (overlap %.2f)", o.name, best[0])
        self.add(best[1])
        return best[1]

    # -- proposers ----------------------------------------------------------------------

    def _yaw_free(self, name: str) -> float:
        if name in ("person", "box", "bag", "clothes", "books", "paper"):
            return float(self.rng.uniform(0, 2 * math.pi))
        return float(self.rng.integers(4) * _HALF_PI + self.rng.normal(0, 0.05))

    def floor(self, o: SceneObject) -> Callable[[], Proposal]:
        def propose() -> Proposal:
            yaw = self._yaw_free(o.name)
            h = _aabb_half(o.size, yaw)
            lo, hi = h[:2], self.room[:2] - h[:2]
            xy = self.rng.uniform(lo, np.maximum(lo, hi))
            return np.array([xy[0], xy[1], h[2]]), yaw, 0, -1

        return propose

    def _wall_spot(self, width: float) -> tuple[int, float]:
        lengths = np.array([self.room[0], self.room[1], self.room[0], self.room[1]])
        k = int(self.rng.choice(4, p=lengths / lengths.sum()))
        s = self.rng.uniform(width / 2, max(width / 2, lengths[k] - width / 2))
        return k, float(s)

    def against_wall(
        self,
        o: SceneObject,
        bottom: Callable[[], float] | None = None,
        gap: tuple[float, float] = (0.01, 0.05),
    ) -> Callable[[], Proposal]:
        def propose() -> Proposal:
            k, s = self._wall_spot(float(o.size[0]))
            start, t, n, _ = _wall_frame(k, self.room)
            z0 = 0.0 if bottom is None else bottom()
            xy = start + t * s + n * (o.size[1] / 2 + self.rng.uniform(*gap))
            return np.array([xy[0], xy[1], z0 + o.size[2] / 2]), k * _HALF_PI, 0, k

        return propose

    def wall(self, o: SceneObject, spec: ItemSpec | None) -> Callable[[], Proposal]:
        if spec is not None and spec.mount == "wall":
            lo, hi = spec.elevation
        else:  # something that normally stands on or covers another object
            lo, hi = _WALL_FALLBACK.get(o.name, (1.2, 1.6))
        top = float(self.room[2]) - 0.02

        def bottom() -> float:
            if o.name == "door":
                return 0.0
            return min(float(self.rng.uniform(lo, hi)), max(0.0, top - float(o.size[2])))

        return self.against_wall(o, bottom, gap=(0.002, 0.01))

    def near(self, o: SceneObject) -> Callable[[], Proposal | None]:
        anchors = self.of_class(o.anchors)
        if not anchors:
            return lambda: None

        def propose() -> Proposal:
            counts = np.array([self.children(a.uid, o.label) for a in anchors], dtype=float)
            weights = np.exp(-1.5 * (counts - counts.min()))
            a = anchors[int(self.rng.choice(len(anchors), p=weights / weights.sum()))]
            return self._near_spot(o, a)

        return propose

    def _near_spot(self, o: SceneObject, a: SceneObject) -> Proposal:
        rng = self.rng
        ah = a.size / 2
        # (side normal in the anchor's frame, faces anchor?, gap range, along-side rule)
        if a.name == "bed":
            sides, facing, gap, along = [(1, 0), (-1, 0)], False, (0.02, 0.10), "head"
        elif a.name == "sofa":
            sides, facing, gap, along = [(0, 1)], False, (0.30, 0.60), "centre"
        elif o.name == "bag":
            sides, facing, gap, along = [(0, 1), (1, 0), (-1, 0)], None, (0.05, 0.30), "any"
        elif a.name == "desk":
            sides, facing, gap, along = [(0, 1)], True, (-0.02, 0.12), "any"
        else:
            sides, facing, gap, along = (
                [(0, 1), (0, -1), (1, 0), (-1, 0)],
                True,
                (-0.02, 0.12),
                "any",
            )
        side_len = np.array([ah[0] if sy else ah[1] for sx, sy in sides])
        sx, sy = sides[int(rng.choice(len(sides), p=side_len / side_len.sum()))]
        n_loc = np.array([sx, sy], dtype=float)
        t_loc = np.array([-sy, sx], dtype=float)
        a_n = ah[0] if sx else ah[1]
        a_t = ah[1] if sx else ah[0]
        phi = math.atan2(sy, sx) + a.yaw  # world angle of the side normal
        if facing is None:
            yaw = float(rng.uniform(0, 2 * math.pi))
            ext_n, ext_t = _aabb_half(o.size, yaw - a.yaw)[[int(bool(sy)), int(not sy)]]
        elif facing:
            yaw = phi + _HALF_PI + rng.normal(0, 0.15)  # its front (+y) towards the anchor
            ext_n, ext_t = o.size[1] / 2, o.size[0] / 2
        else:
            yaw = a.yaw + rng.normal(0, 0.03)  # parallel to the anchor
            ext_n, ext_t = (o.size[0] / 2, o.size[1] / 2) if sx else (o.size[1] / 2, o.size[0] / 2)
        free = max(0.0, a_t - ext_t)
        if along == "head":  # the end of the bed at its back (-y, the wall)
            u = -free * sx
        elif along == "centre":
            u = rng.uniform(-0.15, 0.15) * free
        else:
            u = rng.uniform(-free, free)
        d = a_n + ext_n + rng.uniform(*gap)
        c, s = math.cos(a.yaw), math.sin(a.yaw)
        r2 = np.array([[c, -s], [s, c]])
        xy = a.center[:2] + r2 @ (n_loc * d + t_loc * u)
        return np.array([xy[0], xy[1], o.size[2] / 2]), float(yaw), a.uid, -1

    def on(self, o: SceneObject, strict: bool = True) -> Callable[[], Proposal | None]:
        """Spots on (or in) an anchor; ``strict=False`` drops the preferred region."""
        anchors = self.of_class(o.anchors)
        if not anchors:
            return lambda: None
        rng = self.rng

        def propose() -> Proposal:
            a = anchors[int(rng.integers(len(anchors)))]
            ah = a.size / 2
            if o.name in ("books", "paper", "box", "clothes", "bag"):
                dyaw = float(rng.uniform(-0.5, 0.5)) + rng.integers(2) * _HALF_PI
            else:
                dyaw = float(rng.normal(0, 0.05))
            oh = _aabb_half(o.size, dyaw)[:2]
            free = np.maximum(ah[:2] - oh, 0.0)
            u = rng.uniform(-free, free)
            if strict and o.name in ("pillow", "television"):  # at the back (bed head)
                u[1] = -free[1] + rng.uniform(0, 0.1) * free[1]
            if a.name in o.inside:  # on a shelf inside, flush with the open front
                u[1] = free[1]
                z0 = a.center[2] - ah[2] + 0.03
                z1 = a.center[2] + ah[2] - 0.03 - o.size[2]
                z = rng.uniform(z0, max(z0, z1)) + o.size[2] / 2
            else:
                z = a.center[2] + ah[2] + o.size[2] / 2
            c, s = math.cos(a.yaw), math.sin(a.yaw)
            xy = a.center[:2] + np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
            return np.array([xy[0], xy[1], z]), a.yaw + dyaw, a.uid, -1

        return propose

    def over(self, o: SceneObject) -> Callable[[], Proposal | None]:
        anchors = self.of_class(o.anchors)
        if not anchors:
            return lambda: None
        rng = self.rng
        top_max = float(self.room[2]) - 0.02

        def propose() -> Proposal:
            counts = np.array([self.children(a.uid, o.label) for a in anchors], dtype=float)
            weights = np.exp(-2.0 * (counts - counts.min()))
            a = anchors[int(rng.choice(len(anchors), p=weights / weights.sum()))]
            ah = a.size / 2
            if a.name == "window":
                if o.name == "curtain":
                    u = rng.uniform(-1.0, 1.0) * ah[0] * 0.6
                    top = a.center[2] + ah[2] + rng.uniform(0.05, 0.30)
                    gap = rng.uniform(0.02, 0.08)
                else:
                    u = rng.uniform(-0.05, 0.05)
                    top = a.center[2] + ah[2] + rng.uniform(0.02, 0.10)
                    gap = rng.uniform(0.005, 0.03)
            else:  # along the front of the anchor (a shower curtain at a bathtub)
                u = rng.uniform(-1.0, 1.0) * max(0.0, ah[0] - o.size[0] / 2)
                top = a.center[2] + ah[2] + o.size[2] - rng.uniform(0.0, 0.2)
                gap = rng.uniform(0.0, 0.05)
            top = min(top, top_max)
            z = max(o.size[2] / 2, top - o.size[2] / 2)
            c, s = math.cos(a.yaw), math.sin(a.yaw)
            loc = np.array([u, ah[1] + gap + o.size[1] / 2])
            xy = a.center[:2] + np.array([c * loc[0] - s * loc[1], s * loc[0] + c * loc[1]])
            return np.array([xy[0], xy[1], z]), a.yaw, a.uid, a.wall

        return propose

    def proposers(
        self,
        o: SceneObject,
        spec: ItemSpec | None,
        wall_prob: float = 0.0,
    ) -> list[tuple[Callable[[], Proposal | None], int]]:
        n = self.config.placement_tries
        if o.mount == "wall":
            return [(self.wall(o, spec), n)]
        if o.mount == "near":
            return [(self.near(o), n), (self.floor(o), n)]
        if o.mount == "on":  # on the floor only when no anchor exists
            if not self.of_class(o.anchors):
                return [(self.floor(o), n)]
            return [(self.on(o), n), (self.on(o, strict=False), n)]
        if o.mount == "over":
            return [(self.over(o), n), (self.wall(o, spec), n)]
        if o.mount == "grid":
            return [(self.floor(o), n)]
        if wall_prob > 0 and self.rng.random() < wall_prob:
            return [(self.against_wall(o), n), (self.floor(o), n)]
        return [(self.floor(o), n)]

    def grid(self, objs: list[SceneObject]) -> list[SceneObject]:
        """Lay ``objs`` (desks) out in rows facing a whiteboard (or a random wall)."""
        rng = self.rng
        boards = self.of_class(["whiteboard"])
        k = boards[0].wall if boards and boards[0].wall >= 0 else int(rng.integers(4))
        start, t, n, length = _wall_frame(k, self.room)
        depth = float(self.room[1] if k in (0, 2) else self.room[0])
        wmax = max(float(o.size[0]) for o in objs)
        dmax = max(float(o.size[1]) for o in objs)
        front, back, side = rng.uniform(1.2, 1.8), 1.0, rng.uniform(0.3, 0.6)
        pitch_c = wmax + rng.uniform(0.3, 0.8)
        pitch_r = dmax + rng.uniform(1.0, 1.4)
        placed: list[SceneObject] = []
        for _ in range(4):
            cols = int((length - 2 * side - wmax) // pitch_c) + 1
            rows = int((depth - front - back - dmax) // pitch_r) + 1
            if cols * rows >= len(objs) or pitch_c <= wmax + 0.15:
                break
            pitch_c = max(wmax + 0.15, pitch_c * 0.85)
            pitch_r = max(dmax + 0.9, pitch_r * 0.9)
        cols = max(1, cols)
        rows = max(1, rows)
        use_cols = int(rng.integers(min(cols, math.ceil(len(objs) / rows)), cols + 1))
        use_cols = max(1, use_cols)
        cells = [(r, c) for r in range(rows) for c in range(use_cols)]
        if len(cells) > len(objs):  # leave random seats of the last row empty
            last = cells[(len(objs) // use_cols) * use_cols :]
            keep = cells[: (len(objs) // use_cols) * use_cols]
            extra = len(objs) - len(keep)
            pick = sorted(rng.choice(len(last), size=extra, replace=False)) if extra else []
            cells = keep + [last[i] for i in pick]
        span = (use_cols - 1) * pitch_c
        offset = (length - span) / 2
        for i, o in enumerate(objs):
            if i < len(cells):
                r, c = cells[i]
                jitter = rng.normal(0, 0.03, 2)
                s_along = offset + c * pitch_c + jitter[0]
                s_in = front + dmax / 2 + r * pitch_r + jitter[1]
                xy = start + t * s_along + n * s_in
                yaw = k * _HALF_PI + rng.normal(0, 0.03)
                cell = (np.array([xy[0], xy[1], o.size[2] / 2]), float(yaw), 0, -1)
                first: list[tuple[Callable[[], Proposal | None], int]] = [
                    (lambda cell=cell: cell, 1)
                ]
            else:
                first = []
            placed.append(self.place(o, [*first, (self.floor(o), self.config.placement_tries)]))
        return placed


def _new_object(rng: np.random.Generator, spec, layout, uid: int) -> SceneObject:
    """A fresh object of ``spec`` (size, colour drawn), not yet placed."""
    return SceneObject(
        uid=uid,
        label=spec.label,
        center=np.zeros(3),
        size=_sample_size(rng, spec),
        yaw=0.0,
        color=_object_color(rng, spec.label),
        mount=_mount_for(spec, layout),
        anchors=spec.anchors,
        inside=spec.inside,
    )


def _sample_size(rng: np.random.Generator, spec: ItemSpec) -> np.ndarray:
    lo = np.array([r[0] for r in spec.sizes])
    hi = np.array([r[1] for r in spec.sizes])
    return rng.uniform(lo, hi)


def _count(rng: np.random.Generator, spec: ItemSpec, layout: _Layout) -> int:
    lo, hi = spec.count
    if spec.per_anchor is not None:
        n_anchor = len(layout.of_class(spec.anchors))
        n = round(n_anchor * float(rng.uniform(*spec.per_anchor)))
        return int(min(max(n, lo), hi))
    return int(rng.integers(lo, hi + 1))


def _mount_for(spec: ItemSpec, layout: _Layout) -> str:
    """How an object of ``spec`` is placed in ``layout``: a television with nothing to
    stand on hangs on a wall, desks in a grid are ``"grid"``."""
    if spec.grid:
        return "grid"
    if spec.mount == "on" and spec.name == "television" and not layout.of_class(spec.anchors):
        return "wall"
    return spec.mount


def make_room(rng: np.random.Generator, kind: str, config: SimConfig | None = None) -> Room:
    """A new room of ``kind`` (see :data:`semloc.sim.catalog.CATALOG`).

    Room size, object counts and sizes are drawn uniformly from the catalog's ranges;
    objects are placed in catalog order (anchors first) inside the room, without
    overlapping more than ``config.overlap_tolerance``.
    """
    config = config or SimConfig()
    spec_kind = get_kind(kind)
    size = rng.uniform([r[0] for r in spec_kind.size], [r[1] for r in spec_kind.size])
    layout = _Layout(size, config, rng)
    uid = 0
    for spec in spec_kind.items:
        n = _count(rng, spec, layout)
        objs = []
        for _ in range(n):
            uid += 1
            objs.append(_new_object(rng, spec, layout, uid))
        if spec.grid and objs:
            layout.grid(objs)
            continue
        for o in objs:
            layout.place(o, layout.proposers(o, spec, spec.wall_prob))
    return Room(kind, size, layout.objects, _structure_colors(rng))


def _spec_for(kind: str, o: SceneObject) -> ItemSpec | None:
    for spec in CATALOG[kind].items:
        if spec.label == o.label:  # one spec per class and kind
            return spec
    return None


def make_twin(rng: np.random.Generator, room: Room, config: SimConfig | None = None) -> Room:
    """The same furniture (same objects, sizes and colours) arranged differently.

    Returns a new room of the same kind and size whose objects are ``room``'s (same uids,
    labels, sizes) placed afresh: a perceptually aliased place.
    """
    config = config or SimConfig()
    layout = _Layout(room.size, config, rng)
    blank = [
        replace(_copy(o), center=np.zeros(3), yaw=0.0, parent=0, wall=-1) for o in room.objects
    ]
    grid = [o for o in blank if o.mount == "grid"]
    done_grid = False
    for o in blank:
        if o.mount == "grid":
            if not done_grid:
                layout.grid(grid)
                done_grid = True
            continue
        spec = _spec_for(room.kind, o)
        wall_prob = spec.wall_prob if spec is not None else 0.0
        layout.place(o, layout.proposers(o, spec, wall_prob))
    by_uid = {o.uid: o for o in layout.objects}
    return Room(
        room.kind, room.size.copy(), [by_uid[o.uid] for o in room.objects], room.colors.copy()
    )


@dataclass
class RoomChanges:
    """What changed between a room and its rescanned version: object uids."""

    moved: list[int] = field(default_factory=list)
    added: list[int] = field(default_factory=list)
    removed: list[int] = field(default_factory=list)


def perturb_room(
    rng: np.random.Generator,
    room: Room,
    config: SimConfig | None = None,
) -> tuple[Room, RoomChanges]:
    """The room as found at a later visit: a few objects removed, moved and added.

    Up to ``config.removed_max`` objects of :data:`~semloc.sim.catalog.REMOVABLE` classes
    (that nothing rests on) disappear, up to ``moved_max`` floor objects of
    :data:`~semloc.sim.catalog.MOVABLE` classes move to a free spot, up to ``added_max``
    new objects of :data:`~semloc.sim.catalog.ADDABLE` classes appear (new uids).
    ``room`` is not modified.
    """
    config = config or SimConfig()
    room = room.copy()
    changes = RoomChanges()
    layout = _Layout(room.size, config, rng, room.objects)
    parents = {o.parent for o in room.objects}

    def pick(cands: list[SceneObject], k: int) -> list[SceneObject]:
        k = min(k, len(cands))
        if k == 0:
            return []
        return [cands[i] for i in sorted(rng.choice(len(cands), size=k, replace=False))]

    n_remove = int(rng.integers(0, config.removed_max + 1))
    cands = [o for o in layout.objects if o.name in REMOVABLE and o.uid not in parents]
    for o in pick(cands, n_remove):
        layout.remove(o.uid)
        changes.removed.append(o.uid)
    n_move = int(rng.integers(0, config.moved_max + 1))
    cands = [
        o
        for o in layout.objects
        if o.name in MOVABLE and o.uid not in parents and o.mount in ("floor", "near")
    ]
    for o in pick(cands, n_move):
        layout.remove(o.uid)
        moved = replace(o, mount="floor" if o.mount == "near" else o.mount)
        new = layout.place(moved, [(layout.floor(moved), config.placement_tries)])
        new.mount = o.mount
        changes.moved.append(o.uid)
    n_add = int(rng.integers(0, config.added_max + 1))
    specs = [s for s in CATALOG[room.kind].items if s.name in ADDABLE and not s.grid]
    uid = max((o.uid for o in room.objects), default=0)
    for _ in range(n_add if specs else 0):
        spec = specs[int(rng.integers(len(specs)))]
        uid += 1
        o = _new_object(rng, spec, layout, uid)
        layout.place(o, layout.proposers(o, spec, spec.wall_prob))
        changes.added.append(uid)
    by_uid = {o.uid: o for o in layout.objects}
    order = [o.uid for o in room.objects if o.uid in by_uid] + changes.added
    return Room(room.kind, room.size, [by_uid[u] for u in order], room.colors), changes
