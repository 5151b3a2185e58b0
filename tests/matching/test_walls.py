"""The wall-through-floor test: open floor and shares by hand, the decision with it."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.labels import FLOOR, WALL
from semloc.matching.config import DEFAULT, MatchConfig
from semloc.matching.icp import LabelledCloud
from semloc.matching.walls import (
    WallsConfig,
    open_floor,
    trusted_floor,
    wall_contradiction,
    walls_on_floor,
)

ON = WallsConfig(max_share=0.02)  # cell 0.1 m, margin 0.3 m, close 0.2 m


def _room(width, length, *, keep=lambda x, y: np.ones_like(x, bool)):
    """A box room's floor (a point at every 10 cm cell centre, x, y = 0.05, 0.15, ...)
    and walls (a point every 10 cm along each wall, at the same offsets, 1 m high),
    keeping the points where ``keep(x, y)``."""
    gx, gy = np.meshgrid(np.arange(0.05, width, 0.1), np.arange(0.05, length, 0.1))
    floor = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    walls = []
    for x in np.arange(0.05, width, 0.1):
        walls += [(x, 0.0, 1.0), (x, length, 1.0)]
    for y in np.arange(0.05, length, 0.1):
        walls += [(0.0, y, 1.0), (width, y, 1.0)]
    walls = np.array(walls)
    pts = np.vstack([floor, walls])
    labels = np.r_[np.full(len(floor), FLOOR), np.full(len(walls), WALL)]
    ok = keep(pts[:, 0], pts[:, 1])
    return pts[ok], labels[ok]


def test_open_floor_is_the_floor_eroded_by_the_margin():
    """A 4 x 3 m floor (40 x 30 cells) eroded by 3 cells on every side: 34 x 24 cells,
    the points with x in [0.3, 3.7) and y in (0.3, 2.7]."""
    pts, labels = _room(4.0, 3.0)
    f = open_floor(pts, labels, None, ON)
    assert f is not None and int(f.mask.sum()) == 34 * 24
    probe = np.array([[0.31, 1.5, 0], [0.29, 1.5, 0], [3.69, 1.5, 0], [3.71, 1.5, 0],
                      [2.0, 0.31, 0], [2.0, 2.71, 0], [-5.0, 1.0, 0], [99.0, 99.0, 0]])  # fmt: skip
    assert f.covers(probe).tolist() == [True, False, True, False, True, False, False, False]


def test_a_smaller_look_alike_stands_its_wall_on_the_open_floor():
    """A 3 x 3 m room aligned at the corner of a 4 x 3 m room (identity pose): its wall
    x = 3 (30 points at y = 0.05 .. 2.95) crosses the larger room's open floor where y
    lies in (0.3, 2.7]: 24 of its 120 wall points, 0.2; no wall of the larger room
    stands on the smaller one's open floor (it ends where they stand)."""
    big, small = _room(4.0, 3.0), _room(3.0, 3.0)
    a = walls_on_floor(*small, np.eye(4), open_floor(*big, None, ON))
    b = walls_on_floor(*big, np.eye(4), open_floor(*small, None, ON))
    assert a == pytest.approx(24 / 120) and b == 0.0
    A, B = LabelledCloud(*small, voxel=0.0), LabelledCloud(*big, voxel=0.0)
    assert wall_contradiction(A, B, np.eye(4), None, None, ON) == pytest.approx(0.2)
    assert wall_contradiction(B, A, np.eye(4), None, None, ON) == pytest.approx(0.2)


def test_two_halves_of_one_room_contradict_nothing():
    """Two views of one 4 x 3 m room, x < 2.4 and x > 1.6 kept (each about half, 78
    wall points: 30 on the end wall, 24 on each long wall): at the true pose their walls
    stand where the room ends, on no open floor of the other. Moved 2 m along x, the
    left view's end wall (x = 0 -> 2) stands on the right view's open floor (x >= 1.9)
    for its 24 points with y in (0.3, 2.7], and the right view's (x = 4 -> 2 in the left
    view's frame) on the left view's (x < 2.1) likewise: 24 / 78."""
    left = _room(4.0, 3.0, keep=lambda x, y: x < 2.4)
    right = _room(4.0, 3.0, keep=lambda x, y: x > 1.6)
    A, B = LabelledCloud(*left, voxel=0.0), LabelledCloud(*right, voxel=0.0)
    assert int((left[1] == WALL).sum()) == int((right[1] == WALL).sum()) == 78
    assert wall_contradiction(A, B, np.eye(4), None, None, ON) == 0.0
    T = np.eye(4)
    T[0, 3] = 2.0
    assert wall_contradiction(A, B, T, None, None, ON) == pytest.approx(24 / 78)


def test_holes_in_the_floor_are_closed_and_a_cloud_without_floor_contradicts_nothing():
    pts, labels = _room(4.0, 3.0)
    hole = (np.abs(pts[:, 0] - 2.0) < 0.1) & (np.abs(pts[:, 1] - 1.5) < 0.1) & (labels == FLOOR)
    f = open_floor(pts[~hole], labels[~hole], None, ON)
    assert f.covers(np.array([[2.0, 1.5, 0.0]])).tolist() == [True]
    walls_only = labels == WALL
    assert open_floor(pts[walls_only], labels[walls_only], None, ON) is None
    assert walls_on_floor(pts, labels, np.eye(4), None) == 0.0


def test_open_floor_follows_up():
    """The same room with y up instead of z (points (x, z, y)): the same open floor."""
    pts, labels = _room(4.0, 3.0)
    turned = pts[:, [0, 2, 1]]
    f = open_floor(turned, labels, np.array([0.0, 1.0, 0.0]), ON)
    assert int(f.mask.sum()) == 34 * 24


def test_walls_options_are_checked():
    with pytest.raises(InputError, match=r"accept\.walls\.max_share"):
        MatchConfig.from_json({"accept": {"walls": {"max_share": 1.5}}})
    with pytest.raises(InputError, match=r"accept\.walls\.cell"):
        MatchConfig.from_json({"accept": {"walls": {"cell": 0}}})
    with pytest.raises(InputError, match=r"accept\.walls\.cell"):  # petabytes of grid
        MatchConfig.from_json({"accept": {"walls": {"cell": 1e-7}}})
    with pytest.raises(InputError, match=r"accept\.shared_voxel"):
        MatchConfig.from_json({"accept": {"shared_voxel": 1e-7}})
    assert DEFAULT.accept.walls.on and not MatchConfig().accept.walls.on


def test_each_direction_is_measured_in_its_own_frame():
    """The large room as source, the small one as target in a frame turned 90° and
    shifted (T maps the source onto it): no source wall stands on the target's open
    floor, and the target's walls, brought back by T^-1, stand on the source's as at
    the identity (24 of 120): 0.2. Moving them by T instead would put them elsewhere."""
    big, small = _room(4.0, 3.0), _room(3.0, 3.0)
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [5.0, -2.0, 0.0]
    turned = (small[0] @ T[:3, :3].T + T[:3, 3], small[1])
    A, B = LabelledCloud(*big, voxel=0.0), LabelledCloud(*turned, voxel=0.0)
    assert walls_on_floor(*big, T, open_floor(*turned, None, ON)) == 0.0
    assert wall_contradiction(A, B, T, None, None, ON) == pytest.approx(0.2)
    assert walls_on_floor(*turned, T, open_floor(*big, None, ON)) != pytest.approx(0.2)


def test_open_floors_are_kept_per_config_and_up():
    """A cloud keeps one open floor per (up, cell, margin, close): asking with another
    margin gives that margin's answer, not the first one's."""
    left = _room(4.0, 3.0, keep=lambda x, y: x < 2.4)
    right = _room(4.0, 3.0, keep=lambda x, y: x > 1.6)
    T = np.eye(4)
    T[0, 3] = 2.0
    wide = WallsConfig(max_share=0.02, margin=0.1)
    A, B = LabelledCloud(*left, voxel=0.0), LabelledCloud(*right, voxel=0.0)
    first = wall_contradiction(A, B, T, None, None, ON)
    second = wall_contradiction(A, B, T, None, None, wide)
    fresh = wall_contradiction(LabelledCloud(*left, voxel=0.0),
                               LabelledCloud(*right, voxel=0.0), T, None, None, wide)  # fmt: skip
    assert second == fresh and second > first  # less erosion: more of the wall on floor


def test_floor_points_that_are_not_finite_are_ignored():
    pts, labels = _room(4.0, 3.0)
    pts = pts.copy()
    pts[0] = np.nan
    f = open_floor(pts, labels, None, ON)
    assert f is not None and int(f.mask.sum()) == 34 * 24


def test_a_cloud_whose_own_walls_stand_on_its_floor_is_not_trusted():
    """The 4 x 3 m room with a 2 m partition labelled wall across it (x = 3.5, y = 0.5 ..
    2.5, a point every 10 cm: 20 of its 160 wall points on its own open floor, 0.125 >
    max_self 0.01): its open floor is not used, so the smaller room's wall that stood on
    it (0.2 above) contradicts nothing; the partition lies beyond the smaller room."""
    pts, labels = _room(4.0, 3.0)
    part = np.column_stack([np.full(20, 3.5), np.arange(0.55, 2.5, 0.1), np.ones(20)])
    pts, labels = np.vstack([pts, part]), np.r_[labels, np.full(20, WALL)]
    assert walls_on_floor(pts, labels, np.eye(4), open_floor(pts, labels, None, ON)) > 0.1
    assert trusted_floor(pts, labels, None, ON) is None
    assert trusted_floor(*_room(4.0, 3.0), None, ON) is not None
    small = _room(3.0, 3.0)
    A, B = LabelledCloud(*small, voxel=0.0), LabelledCloud(pts, labels, voxel=0.0)
    assert wall_contradiction(A, B, np.eye(4), None, None, ON) == 0.0
    # trusting every floor again (max_self 1), the partition room's floor is used
    lax = WallsConfig(max_share=0.02, max_self=1.0)
    assert wall_contradiction(A, B, np.eye(4), None, None, lax) > 0.1
