"""One long RGB-D trajectory through connected rooms (``semloc sim OUT --trajectory``).

The building (:func:`plan_building`): a straight corridor along world x (``x`` in
``[0, length]``, ``y`` in ``[0, corridor_width]``, z up), with rooms on both sides,
alternately north (``y > corridor_width``) and south (``y < 0``). Every room is a room of
:mod:`semloc.sim.scene` (its own frame: origin at a floor corner), turned by a multiple of
90 degrees and moved so that the wall with its door lies on the corridor's wall, the door
opening into the corridor. Rooms ``1, 2`` (0-based) of each twin pair are twins: the same
furniture (kinds, sizes, colours) arranged differently, with different ids.

The walk (:func:`plan_walk`): start at the corridor's west end, go east and visit every
room once, in corridor order; then walk back west and revisit ``revisits`` of them in
reverse order, under another lighting and going round the other way, after a few objects
moved (:func:`~semloc.sim.scene.perturb_room`). A visit walks from the corridor through
the door 0.8 m into the room, then once round a rectangle inset from the walls
(``ccw`` or ``cw``), looking 55 degrees inwards of the direction of travel (across the
room), and back out. The camera is hand-held (height, bob, pitch, wobble and jitter as in
:mod:`~semloc.sim.trajectory`); positions step around furniture, views blocked closer
than 0.9 m turn away. Frames are taken every ``1 / fps`` seconds of a walk at ``speed``
m/s that slows down to turn at ``turn_rate`` at most.

The renderer draws the inside of one box: a frame is rendered in the box (room or
corridor) the camera stands in, so a doorway is where the path passes from one box to the
next (the door itself is drawn closed on both sides). Instance ids are unique in the
sequence: ``1000 * (room index + 1) + uid`` in a room, the door's index + 1 in the
corridor (0 = walls, floor, ceiling).

Odometry (:func:`odometry`): the true motion integrated frame by frame with a heading
error and a scale error, as wheel odometry or visual odometry would drift: per step of
length ``d`` metres the heading error grows by ``b d + N(0, (yaw/2)^2 d)`` with a bias
``b = +-yaw`` (degrees per metre, the sign drawn once), and the step is scaled by ``1 +-
translation`` (sign drawn once) plus noise of std ``translation / 2 * d`` per axis. The
errors therefore grow along the path; gravity stays exact. ``poses.txt`` holds the
odometry, ``groundtruth.txt`` the truth, ``sim.json`` the ground truth for loop
evaluation (docs/formats.md, "Trajectory sequences").

Deterministic: everything draws from ``default_rng([seed, 12, ...])``; ``workers`` only
splits the rendering of fixed chunks of frames.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError
from ..geometry import kabsch
from ..io.atomic import atomic_open, write_json
from ..io.poses import write_tum
from ..io.scan import ScanInfo, write_scan_info
from ..types import Frame
from .catalog import label_of
from .config import INSTANCE_BASE, DriftConfig, SequenceConfig
from .lighting import make_lighting, shade, tone_lut
from .render import Camera, geometry, render
from .rgbd import FRAME_DIRS, _save_frame
from .scene import Room, SceneObject, _wall_frame, make_room, make_twin, perturb_room
from .sensor import DepthModel, NoiseBank, sense_depth
from .trajectory import MIN_VIEW, _view_depth, look

SEQUENCE_FORMAT = "semloc-sequence/1"
SIM_SEQUENCE_FORMAT = "semloc-sim-sequence/1"
DOOR_DEPTH = 0.8  # metres into the room the walk goes straight from the door
DOORWAY = 0.4  # frames within this of a door's wall plane are in no room
LOOK_IN = math.radians(55)  # view turned this far inwards of the direction of travel
BOX_MARGIN = 0.12  # the camera keeps this far from a box's walls (clear of the door boxes)
GRID_CELL = 0.1  # metres: the grid the walk inside a room is planned on
WALL_GAP = 0.45  # metres the walk keeps from the walls inside a room
CHUNK = 48  # frames rendered by one job (fixed: the noise of a chunk draws from its index)
_DOOR = label_of("door")


# -- the building ----------------------------------------------------------------------


@dataclass
class PlacedRoom:
    """A room of the building: ``id`` (``<kind>-<NN>``), ``kind``, ``twin_of`` (an id or
    None), ``room`` as generated (its own frame), ``pose`` (4, 4) room-to-world, ``door``
    (2,) the door's centre on the corridor wall (world xy), ``inward`` (2,) the world
    direction from the corridor into the room, ``index``."""

    id: str
    kind: str
    twin_of: str | None
    room: Room
    pose: np.ndarray
    door: np.ndarray
    inward: np.ndarray
    index: int


@dataclass
class Building:
    """The corridor (a :class:`Room` in the world frame, holding the doors) and rooms."""

    corridor: Room
    rooms: list[PlacedRoom]


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _door_of(room: Room) -> SceneObject:
    """The room's door on a wall (the first); every catalog kind has one."""
    for o in room.objects:
        if o.name == "door" and o.wall >= 0:
            return o
    raise InputError(f"a {room.kind} without a door on a wall cannot join the corridor")


def plan_building(config: SequenceConfig) -> Building:
    """The rooms and the corridor of ``config`` (module docs). Deterministic."""
    config = config.validate()
    order = np.random.default_rng([config.seed, 12, 0]).permutation(len(config.kinds))
    twin_second = {3 * k + 2 for k in range(config.twins)}
    rooms: list[PlacedRoom] = []
    cursor = [1.0, 1.0]  # next free x on the north and south side
    w_c = float(config.corridor_width)
    bases: list[Room] = []
    for i in range(config.rooms):
        rng = np.random.default_rng([config.seed, 12, 1, i])
        if i in twin_second:
            kind = rooms[-1].kind
            room = make_twin(rng, bases[-1], config.scene)
            twin_of: str | None = rooms[-1].id
        else:
            kind = config.kinds[int(order[i % len(order)])]
            room = make_room(rng, kind, config.scene)
            twin_of = None
        bases.append(room)
        door = _door_of(room)
        _, _, n, _ = _wall_frame(door.wall, room.size)
        side = i % 2  # 0 north, 1 south
        inward = np.array([0.0, 1.0]) if side == 0 else np.array([0.0, -1.0])
        phi = math.atan2(inward[1], inward[0]) - math.atan2(n[1], n[0])
        phi = round(phi / (math.pi / 2)) * (math.pi / 2)
        R = _rz(phi)
        # the door's centre on its wall, room frame (the door's back touches the wall)
        back = door.center[:2] - n * (door.size[1] / 2)
        corners = np.array([[0, 0], [room.size[0], 0], [room.size[0], room.size[1]],
                            [0, room.size[1]]], dtype=float)  # fmt: skip
        rel = (corners - back) @ R[:2, :2].T
        x_door = cursor[side] - rel[:, 0].min()
        cursor[side] = x_door + rel[:, 0].max() + 0.3
        y_wall = w_c if side == 0 else 0.0
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:2, 3] = np.array([x_door, y_wall]) - R[:2, :2] @ back
        rooms.append(
            PlacedRoom(
                id=f"{kind}-{i + 1:02d}",
                kind=kind,
                twin_of=twin_of,
                room=room,
                pose=pose,
                door=np.array([x_door, y_wall]),
                inward=inward,
                index=i,
            )
        )
    length = max(cursor) + 1.0
    height = 2.6
    doors = []
    for k, r in enumerate(rooms):
        size = np.array([0.9, 0.05, 2.05])
        wall = 2 if r.inward[1] > 0 else 0
        y = w_c - size[1] / 2 if wall == 2 else size[1] / 2
        doors.append(
            SceneObject(
                uid=k + 1,
                label=_DOOR,
                center=np.array([r.door[0], y, size[2] / 2]),
                size=size,
                yaw=wall * math.pi / 2,
                color=np.array([150, 110, 75], np.uint8),
                mount="wall",
                wall=wall,
            )
        )
    corridor = Room(
        "corridor",
        np.array([length, w_c, height]),
        doors,
        np.array([[210, 205, 195], [120, 120, 125], [235, 235, 235]], np.uint8),
    )
    return Building(corridor, rooms)


# -- the walk --------------------------------------------------------------------------


@dataclass
class Visit:
    """One visit of a room: the room's index, the room as found (after rescan changes),
    the lighting, the direction round the room (``ccw``/``cw``), what changed (uids),
    and its frames ``first``..``last`` (inclusive) once the walk is sampled."""

    room: int
    state: Room
    lighting: str
    direction: str
    changes: dict[str, list[int]]
    first: int = -1
    last: int = -1


@dataclass
class Walk:
    """The sampled walk: true poses (F, 4, 4) camera-to-world, timestamps (F,) seconds,
    per frame the box it is rendered in (-1 corridor, else a visit index) and its room
    index (-1: corridor or doorway), and the visits."""

    poses: np.ndarray
    stamps: np.ndarray
    box: np.ndarray
    room: np.ndarray
    visits: list[Visit]


def _plan_visits(config: SequenceConfig, building: Building) -> list[Visit]:
    rng = np.random.default_rng([config.seed, 12, 2])
    n = len(building.rooms)
    pool = list(range(n))
    chosen: list[int] = []
    if config.revisits and config.twins:  # a twin is revisited: its pair must not match
        chosen.append(int(rng.choice([1, 2])))
    rest = [i for i in pool if i not in chosen]
    k = config.revisits - len(chosen)
    if k > 0:
        chosen += [int(i) for i in rng.choice(rest, size=k, replace=False)]
    offsets = rng.integers(len(config.conditions), size=n)
    firsts = ["ccw" if rng.random() < 0.5 else "cw" for _ in range(n)]
    visits = []
    for i, pr in enumerate(building.rooms):
        visits.append(
            Visit(i, pr.room, config.conditions[int(offsets[i]) % len(config.conditions)],
                  firsts[i], {"moved": [], "added": [], "removed": []})
        )  # fmt: skip
    for i in sorted(chosen, reverse=True):  # walking back west
        pr = building.rooms[i]
        state, ch = perturb_room(np.random.default_rng([config.seed, 12, 3, i]), pr.room,
                                 config.scene)  # fmt: skip
        visits.append(
            Visit(
                i,
                state,
                config.conditions[(int(offsets[i]) + 1) % len(config.conditions)],
                "cw" if firsts[i] == "ccw" else "ccw",
                {"moved": ch.moved, "added": ch.added, "removed": ch.removed},
            )
        )
    return visits


def _densify(points: np.ndarray, step: float = 0.02) -> np.ndarray:
    """A polyline (K, 2) resampled every ``step`` metres (ends kept)."""
    out = [points[:1]]
    for a, b in itertools.pairwise(points):
        d = float(np.linalg.norm(b - a))
        k = max(1, math.ceil(d / step))
        t = np.arange(1, k + 1)[:, None] / k
        out.append(a + t * (b - a))
    return np.vstack(out)


def _heading(xy: np.ndarray) -> np.ndarray:
    """(N,) direction of travel of a dense polyline (the last point keeps the previous;
    points that do not move keep the neighbouring direction; NaN if none moves)."""
    if len(xy) < 2:
        return np.full(len(xy), np.nan)
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw[np.hypot(d[:, 0], d[:, 1]) < 1e-9] = np.nan
    yaw = np.append(yaw, yaw[-1])
    return _fill(yaw)


def _fill(a: np.ndarray) -> np.ndarray:
    """NaNs replaced by the previous value (leading ones by the first value)."""
    ok = ~np.isnan(a)
    if not ok.any():
        return a
    idx = np.where(ok, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    first = int(np.argmax(ok))
    out[:first] = a[first]
    return out


def _length(xy: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def _free_grid(state: Room, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (X, Y, 2) of a 0.1 m grid over the room and which are free (X, Y):
    at least :data:`WALL_GAP` from the walls and ``margin`` from the footprint of
    anything standing between knee and head height."""
    cell = GRID_CELL
    nx = max(1, int(state.size[0] / cell))
    ny = max(1, int(state.size[1] / cell))
    gx = (np.arange(nx) + 0.5) * state.size[0] / nx
    gy = (np.arange(ny) + 0.5) * state.size[1] / ny
    xy = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1)
    free = (xy[..., 0] >= WALL_GAP) & (xy[..., 0] <= state.size[0] - WALL_GAP)
    free &= (xy[..., 1] >= WALL_GAP) & (xy[..., 1] <= state.size[1] - WALL_GAP)
    for o in state.objects:
        lo, hi = o.aabb
        if hi[2] < 0.5 or lo[2] > 1.8:
            continue  # low things (beds, rugs) or things hung high: the camera passes
        d = xy - o.center[:2]
        c, sn = math.cos(o.yaw), math.sin(o.yaw)
        lx, ly = c * d[..., 0] + sn * d[..., 1], -sn * d[..., 0] + c * d[..., 1]
        free &= ~((np.abs(lx) < o.size[0] / 2 + margin) & (np.abs(ly) < o.size[1] / 2 + margin))
    return xy, free


def _grid_route(xy: np.ndarray, free: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """The shortest 8-connected route over free cells through ``points`` (K, 2) in turn,
    each snapped to the nearest free cell reachable from the first; (N, 2) cell centres,
    or None when the first point has no free cell."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, dijkstra

    nx, ny = free.shape
    ids = np.full(free.shape, -1)
    cells = np.argwhere(free)
    if len(cells) == 0:
        return None
    ids[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    rows, cols, wts = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = cells
        b = a + np.array([di, dj])
        ok = (b[:, 0] >= 0) & (b[:, 0] < nx) & (b[:, 1] >= 0) & (b[:, 1] < ny)
        a, b = a[ok], b[ok]
        nb = ids[b[:, 0], b[:, 1]]
        ok = nb >= 0
        rows.append(ids[a[ok, 0], a[ok, 1]])
        cols.append(nb[ok])
        wts.append(np.full(int(ok.sum()), math.hypot(di, dj)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    graph = coo_matrix((w, (r, c)), shape=(len(cells), len(cells))).tocsr()
    centres = xy[cells[:, 0], cells[:, 1]]
    first = int(np.argmin(np.sum((centres - points[0]) ** 2, axis=1)))
    _, comp = connected_components(graph, directed=False)
    reach = np.flatnonzero(comp == comp[first])
    snapped = []
    for p in points:
        k = reach[int(np.argmin(np.sum((centres[reach] - p) ** 2, axis=1)))]
        if not snapped or snapped[-1] != k:
            snapped.append(int(k))
    if len(snapped) == 1:
        return centres[snapped]
    _, pred = dijkstra(graph, directed=False, indices=snapped[:-1], return_predecessors=True)
    route = [snapped[0]]
    for leg, (a, b) in enumerate(itertools.pairwise(snapped)):
        back = [b]
        while back[-1] != a:
            back.append(int(pred[leg, back[-1]]))
        route.extend(back[::-1][1:])
    return centres[route]


def _room_loop(state: Room, entry: np.ndarray, direction: str) -> tuple[np.ndarray, np.ndarray]:
    """Room-frame path (N, 2) and yaw (N,) from ``entry`` (2,) once round the room and
    back: through the corners and side middles of a rectangle inset from the walls, by
    the shortest routes that keep clear of furniture (a 0.1 m grid, the clearance
    shrinking from 0.35 to 0.12 m in a crowded room), smoothed."""
    w, ln = float(state.size[0]), float(state.size[1])
    mx = float(np.clip(0.25 * w, 0.55, 1.2))
    my = float(np.clip(0.25 * ln, 0.55, 1.2))
    rect = np.array([[mx, my], [w / 2, my], [w - mx, my], [w - mx, ln / 2], [w - mx, ln - my],
                     [w / 2, ln - my], [mx, ln - my], [mx, ln / 2]])  # fmt: skip
    if direction == "cw":
        rect = rect[::-1]
    start = int(np.argmin(np.sum((rect - entry) ** 2, axis=1)))
    ring = np.vstack([rect[start:], rect[:start], rect[start : start + 1]])
    points = np.vstack([entry[None], ring, entry[None]])
    perimeter = 2 * ((w - 2 * mx) + (ln - 2 * my))
    best: np.ndarray | None = None
    for margin in (0.35, 0.25, 0.12):  # the first clearance that lets the walk go round
        xy, free = _free_grid(state, margin)
        route = _grid_route(xy, free, points)
        if route is None:
            continue
        if best is None or _length(route) > _length(best):
            best = route
        if _length(route) >= 0.6 * perimeter:
            break
    route = best if best is not None and len(best) >= 2 else points
    route = np.vstack([entry[None], route, entry[None]])
    k = 5  # round off the grid's steps (0.5 m)
    if len(route) > k:
        pad = np.vstack([np.repeat(route[:1], k // 2, 0), route, np.repeat(route[-1:], k // 2, 0)])
        kern = np.ones(k) / k
        route = np.stack([np.convolve(pad[:, i], kern, mode="valid") for i in (0, 1)], axis=1)
    path = _densify(route)
    sign = 1.0 if direction == "ccw" else -1.0  # the room's centre is on the left (ccw)
    heading = _heading(path)
    k = 25  # the view follows the direction of travel smoothly (0.5 m)
    h = np.unwrap(heading)
    pad = np.concatenate([np.full(k // 2, h[0]), h, np.full(k // 2, h[-1])])
    h = np.convolve(pad, np.ones(k) / k, mode="valid")
    return path, h + sign * LOOK_IN


def _to_world(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ pose[:2, :2].T + pose[:2, 3]


def _yaw_to_world(pose: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return yaw + math.atan2(pose[1, 0], pose[0, 0])


def plan_walk(config: SequenceConfig, building: Building) -> Walk:
    """Sample the walk of ``config`` through ``building`` (module docs)."""
    config = config.validate()
    rng = np.random.default_rng([config.seed, 12, 4])
    visits = _plan_visits(config, building)
    w_c = float(config.corridor_width)
    y_mid = w_c / 2
    xs, yaws, boxes = [], [], []  # dense samples: world xy, yaw, box (-1 corridor, visit)

    def add(xy: np.ndarray, yaw: np.ndarray | None, box: int) -> None:
        xs.append(xy)
        yaws.append(_heading(xy) if yaw is None else yaw)
        boxes.append(np.full(len(xy), box))

    pos = np.array([0.6, y_mid])
    for v, visit in enumerate(visits):
        pr = building.rooms[visit.room]
        inv = np.linalg.inv(pr.pose)
        at_door = np.array([pr.door[0], y_mid])
        add(_densify(np.array([pos, at_door])), None, -1)
        # through the door: the corridor part, then the room part
        wall_in = pr.door - pr.inward * BOX_MARGIN
        add(_densify(np.array([at_door, wall_in])), None, -1)
        inside = pr.door + pr.inward * DOOR_DEPTH
        door_leg = _densify(np.array([pr.door + pr.inward * BOX_MARGIN, inside]))
        add(door_leg, None, v)
        entry = _to_world(inv, inside[None])[0]
        path, yaw = _room_loop(visit.state, entry, visit.direction)
        add(_to_world(pr.pose, path), _yaw_to_world(pr.pose, yaw), v)
        add(door_leg[::-1], None, v)
        add(_densify(np.array([wall_in, at_door])), None, -1)
        pos = at_door
    add(_densify(np.array([pos, np.array([0.6, y_mid])])), None, -1)
    xy = np.vstack(xs)
    yaw = np.unwrap(_fill(np.concatenate(yaws)))
    box = np.concatenate(boxes)
    # turn smoothly: the yaw averaged over 0.4 m of path (turns in place spread out)
    k = 21
    pad = np.concatenate([np.full(k // 2, yaw[0]), yaw, np.full(k // 2, yaw[-1])])
    yaw = np.convolve(pad, np.ones(k) / k, mode="valid")
    # time: walk at speed, slow down to turn at turn_rate at most
    ds = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    dyaw = np.abs(np.diff(yaw))
    dt = np.maximum(ds / config.speed, dyaw / math.radians(config.turn_rate))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    stamps = np.arange(0.0, t[-1], 1.0 / config.fps)
    idx = np.clip(np.searchsorted(t, stamps, side="right") - 1, 0, len(t) - 2)
    frac = np.clip((stamps - t[idx]) / np.maximum(t[idx + 1] - t[idx], 1e-12), 0.0, 1.0)
    fxy = xy[idx] + frac[:, None] * (xy[idx + 1] - xy[idx])
    fyaw = yaw[idx] + frac * (yaw[idx + 1] - yaw[idx])
    fbox = box[idx]
    n = len(stamps)
    # hand-held: height with a step bob, pitch, roll, wobble (seconds) and jitter
    height = float(rng.uniform(1.3, 1.5))
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fxy, axis=0), axis=1))])
    z = height + 0.015 * np.sin(2 * math.pi * dist / 0.7) + _wobble(rng, stamps, 0.03)
    fxy = fxy + np.stack([_wobble(rng, stamps, 0.03), _wobble(rng, stamps, 0.03)], axis=1)
    fxy = fxy + rng.normal(0, 0.002, fxy.shape)
    pitch = math.radians(12) + _wobble(rng, stamps, math.radians(2))
    pitch = pitch + rng.normal(0, math.radians(0.3), n)
    fyaw = fyaw + _wobble(rng, stamps, math.radians(2)) + rng.normal(0, math.radians(0.3), n)
    roll = _wobble(rng, stamps, math.radians(1.5)) + rng.normal(0, math.radians(0.3), n)
    poses = np.zeros((n, 4, 4))
    room_of = np.full(n, -1)
    geoms: dict[int, Any] = {}
    for f in range(n):
        b = int(fbox[f])
        p = np.array([fxy[f, 0], fxy[f, 1], 0.0])
        if b >= 0:
            pr = building.rooms[visits[b].room]
            inv = np.linalg.inv(pr.pose)
            lp = inv[:2, :2] @ fxy[f] + inv[:2, 3]
            size = visits[b].state.size
            lp = np.clip(lp, BOX_MARGIN, size[:2] - BOX_MARGIN)  # inside its box, off the door
            p[:2] = pr.pose[:2, :2] @ lp + pr.pose[:2, 3]
            p[2] = float(np.clip(z[f], 0.3, size[2] - 0.3))
            depth_in = float((fxy[f] - pr.door) @ pr.inward)
            if depth_in > DOORWAY:
                room_of[f] = visits[b].room
        else:
            size = building.corridor.size
            p[:2] = np.clip(fxy[f], BOX_MARGIN, size[:2] - BOX_MARGIN)
            p[2] = float(np.clip(z[f], 0.3, size[2] - 0.3))
        pose = look(p, fyaw[f], pitch[f], roll[f])
        if room_of[f] >= 0:  # facing a wall or a wardrobe inside a room: turn away
            if b not in geoms:
                geoms[b] = geometry(visits[b].state)
            pr = building.rooms[visits[b].room]
            inv = np.linalg.inv(pr.pose)
            local = inv @ pose
            if _view_depth(geoms[b], local) < MIN_VIEW:
                lp = local[:3, 3]
                lyaw = fyaw[f] - math.atan2(pr.pose[1, 0], pr.pose[0, 0])
                best = (_view_depth(geoms[b], local), local)
                for step in range(1, 13):
                    for sgn in (1.0, -1.0):
                        cand = look(lp, lyaw + sgn * step * math.radians(15), pitch[f], roll[f])
                        d = _view_depth(geoms[b], cand)
                        if d > best[0]:
                            best = (d, cand)
                    if best[0] >= MIN_VIEW:
                        break
                pose = pr.pose @ best[1]
        poses[f] = pose
    for v, visit in enumerate(visits):
        frames = np.flatnonzero(fbox == v)
        if len(frames) == 0:
            raise ConfigError(
                f"fps {config.fps:g} at speed {config.speed:g} m/s takes no frame in the "
                f"visit {v} (room {visit.room}): more frames per metre (fps / speed) are needed"
            )
        visit.first, visit.last = int(frames[0]), int(frames[-1])
    return Walk(poses, stamps, fbox.astype(np.int64), room_of.astype(np.int64), visits)


def _wobble(rng: np.random.Generator, t: np.ndarray, amp: float) -> np.ndarray:
    """(F,) smooth random wobble over time ``t`` (s): three sinusoids of 3-12 s periods."""
    out = np.zeros_like(t)
    for _ in range(3):
        period = rng.uniform(3.0, 12.0)
        out += amp / 3 * np.sin(2 * math.pi * (t / period + rng.random()))
    return out


# -- odometry --------------------------------------------------------------------------


def odometry(poses: np.ndarray, drift: DriftConfig, rng: np.random.Generator) -> np.ndarray:
    """Drifting odometry (F, 4, 4) of the true camera-to-world ``poses`` (F, 4, 4).

    The first pose is exact. Step ``k`` (true world displacement ``d_k``, length
    ``l_k``): heading error ``psi_k = psi_{k-1} + b l_k + N(0, (s_yaw)^2 l_k)`` with
    ``b = +-drift.yaw`` (radians per metre; sign drawn once) and ``s_yaw = b / 2``;
    ``p'_k = p'_{k-1} + Rz(psi_k) ((1 +- drift.translation) d_k + N(0, (s_t l_k)^2 I))``
    with ``s_t = drift.translation / 2``; ``R'_k = Rz(psi_k) R_k``.
    """
    n = len(poses)
    out = poses.copy()
    if n < 2:
        return out
    b = math.radians(drift.yaw) * (1.0 if rng.random() < 0.5 else -1.0)
    scale = 1.0 + drift.translation * (1.0 if rng.random() < 0.5 else -1.0)
    g = rng.standard_normal((n, 4))
    psi = 0.0
    p = poses[0, :3, 3].copy()
    for k in range(1, n):
        d = poses[k, :3, 3] - poses[k - 1, :3, 3]
        step = float(np.linalg.norm(d[:2]))
        psi += b * step + abs(b) / 2 * math.sqrt(step) * g[k, 3]
        noisy = scale * d + drift.translation / 2 * step * g[k, :3] * np.array([1, 1, 0.2])
        Rz = _rz(psi)
        p = p + Rz @ noisy
        out[k, :3, :3] = Rz @ poses[k, :3, :3]
        out[k, :3, 3] = p
    return out


def ate(estimate: np.ndarray, truth: np.ndarray, align: bool = True) -> float:
    """Absolute trajectory error: RMSE (m) of the positions of ``estimate`` (F, 4, 4)
    against ``truth`` (F, 4, 4), after the rigid motion that fits them best (Kabsch)
    when ``align``."""
    p, q = estimate[:, :3, 3], truth[:, :3, 3]
    if align and len(p) >= 3:
        T = kabsch(p, q)
        p = p @ T[:3, :3].T + T[:3, 3]
    return float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=1))))


# -- rendering -------------------------------------------------------------------------


def _room_key(b: int) -> str:
    return "corridor" if b < 0 else f"visit-{b}"


def _render_chunk(job: tuple) -> int:
    """Render and write one chunk of frames; returns how many."""
    out, seed, chunk, frames, boxes = job
    cam = Camera()
    model = DepthModel()
    bank = NoiseBank(np.random.default_rng([seed, 12, 6, chunk]), cam.height, cam.width)
    cache: dict[int, tuple] = {}
    for f, b, pose in frames:
        if b not in cache:
            room, light_name, light_key, base = boxes[b]
            geom = geometry(room)
            light = make_lighting(light_name, geom, np.random.default_rng(light_key))
            cache[b] = (geom, light, tone_lut(light), base)
        geom, light, lut, base = cache[b]
        fr = render(geom, pose, cam)
        rgb = shade(fr, light, bank.normal(3), lut)
        depth = sense_depth(fr, bank, model)
        inst = fr.instances.astype(np.uint16)
        if base:
            inst = np.where(inst > 0, inst + np.uint16(base), 0).astype(np.uint16)
        frame = Frame(index=f, rgb=rgb, depth=depth, depth_scale=1000.0, labels=fr.labels,
                      instances=inst)  # fmt: skip
        _save_frame(Path(out), f"{f:06d}", frame)
    return len(frames)


@dataclass
class SequenceResult:
    """What :func:`generate_sequence` wrote: the folder, frames, the sim.json document."""

    path: Path
    frames: int
    sim: dict[str, Any]


def _check_out(out: Path) -> None:
    """``out`` must be absent, empty, or a sequence this simulator wrote (replaced)."""
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", out)
    if out.is_dir() and any(out.iterdir()):
        from ..errors import FormatError
        from ..io.text import read_json

        try:
            doc = read_json(out / "sim.json")
            ours = isinstance(doc, dict) and doc.get("format") == SIM_SEQUENCE_FORMAT
        except FormatError:
            ours = False
        if not ours:
            raise InputError(
                "is not empty and holds no simulated sequence; use an empty or new folder", out
            )


def sim_document(
    config: SequenceConfig, building: Building, walk: Walk, odo: np.ndarray
) -> dict[str, Any]:
    """The sequence's ``sim.json`` (docs/formats.md, "Trajectory sequences")."""
    ids = [r.id for r in building.rooms]
    visits = walk.visits
    revisits = []
    for v, visit in enumerate(visits):
        for e in range(v):
            if visits[e].room == visit.room:
                revisits.append({"room": ids[visit.room], "visit": v, "earlier": e})
    path = float(np.sum(np.linalg.norm(np.diff(walk.poses[:, :3, 3], axis=0), axis=1)))
    end = float(np.linalg.norm(odo[-1, :3, 3] - walk.poses[-1, :3, 3]))
    return {
        "format": SIM_SEQUENCE_FORMAT,
        "rooms": [
            {
                "id": r.id,
                "kind": r.kind,
                "twin_of": r.twin_of,
                "pose": [[round(float(x), 9) for x in row] for row in r.pose],
                "size": [round(float(x), 4) for x in r.room.size],
            }
            for r in building.rooms
        ],
        "frame_room": [ids[i] if i >= 0 else None for i in walk.room.tolist()],
        "visits": [
            {
                "room": ids[v.room],
                "first": v.first,
                "last": v.last,
                "lighting": v.lighting,
                "direction": v.direction,
                "changes": v.changes,
            }
            for v in visits
        ],
        "revisits": revisits,
        "odometry": {
            "path_length": round(path, 3),
            "ate": round(ate(odo, walk.poses), 4),
            "ate_unaligned": round(ate(odo, walk.poses, align=False), 4),
            "final_error": round(end, 4),
        },
        "corridor": {
            "size": [round(float(x), 4) for x in building.corridor.size],
            "lighting": config.corridor_lighting,
        },
        "instance_base": INSTANCE_BASE,
        "config": config.to_json(),
    }


def generate_sequence(
    out_dir: str | os.PathLike[str],
    config: SequenceConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
) -> SequenceResult:
    """Render the trajectory ``config`` describes into the sequence folder ``out_dir``
    (``semloc-sequence/1``, docs/formats.md): rgb/, depth/, labels/, instances/,
    poses.txt (odometry), groundtruth.txt, timestamps.txt, sim.json, and scan.json last.

    ``out_dir`` must be absent, empty or an earlier simulated sequence (its frames are
    replaced). ``progress(done, total)`` counts frames; ``workers > 1`` renders chunks of
    frames in that many processes (same bytes).
    """
    config = (config or SequenceConfig()).validate()
    out = Path(out_dir)
    _check_out(out)
    building = plan_building(config)
    walk = plan_walk(config, building)
    odo = odometry(walk.poses, config.drift, np.random.default_rng([config.seed, 12, 5]))
    doc = sim_document(config, building, walk, odo)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scan.json").unlink(missing_ok=True)  # written last: a complete sequence
    for sub in FRAME_DIRS:
        shutil.rmtree(out / sub, ignore_errors=True)
        (out / sub).mkdir()
    boxes: dict[int, tuple] = {
        -1: (building.corridor, config.corridor_lighting, [config.seed, 12, 7, 0], 0)
    }
    for v, visit in enumerate(walk.visits):
        base = INSTANCE_BASE * (visit.room + 1)
        boxes[v] = (visit.state, visit.lighting, [config.seed, 12, 7, v + 1], base)
    jobs = []
    n = len(walk.poses)
    for c, start in enumerate(range(0, n, CHUNK)):
        frames = []
        for f in range(start, min(n, start + CHUNK)):
            b = int(walk.box[f])
            pose = walk.poses[f]
            if b >= 0:
                pose = np.linalg.inv(building.rooms[walk.visits[b].room].pose) @ pose
            frames.append((f, b, pose))
        need = {b for _, b, _ in frames}
        jobs.append((str(out), config.seed, c, frames, {b: boxes[b] for b in need}))
    done = 0
    if workers <= 1:
        for job in jobs:
            done += _render_chunk(job)
            if progress is not None:
                progress(done, n)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            for k in pool.map(_render_chunk, jobs):
                done += k
                if progress is not None:
                    progress(done, n)
    write_tum(out / "poses.txt", walk.stamps, odo, writer="semloc sim --trajectory (odometry)")
    write_tum(out / "groundtruth.txt", walk.stamps, walk.poses, writer="semloc sim --trajectory")
    with atomic_open(out / "timestamps.txt", "w") as fh:
        fh.write("".join(f"{t:.6f}\n" for t in walk.stamps))
    write_json(out / "sim.json", doc)
    cam = Camera()
    write_scan_info(
        ScanInfo(
            path=out,
            name=out.name or "sequence",
            label_set="sunrgbd37",
            intrinsics=cam.intrinsics(),
            depth_scale=DepthModel().depth_scale,
            extra={
                "up": [0.0, 0.0, 1.0],
                "sequence": {"format": SEQUENCE_FORMAT, "frames": n},
                "sim": {"generator": SIM_SEQUENCE_FORMAT, "seed": config.seed},
            },
        )
    )
    return SequenceResult(out, n, doc)
