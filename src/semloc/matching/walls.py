"""The wall-through-floor test: an alignment that stands one view's walls on the open
floor the other view saw is contradicted (pure).

Overlap measures agreement: how many of one side's points find a same-label partner.
Two partial views of one room agree on little (they saw different halves), so a
look-alike room of the same kind, aligned on a few of its objects, can agree as much.
What tells them apart is a contradiction rather than an agreement: once aligned, a
look-alike's walls cut through floor the other side saw, since its room has another
size or shape, while the walls of a second view of the same room stand where the room
ends, on no floor either side saw (a part that only one side saw contradicts nothing).

Each cloud's floor points are projected along its ``up`` onto a grid of ``cell``
metres; holes in the floor up to twice ``close`` metres wide (furniture standing on it,
sparse points) are closed, and the floor is eroded by ``margin`` metres, so that what is left
(the *open floor*) is floor seen well inside the room. The test moves one side's wall
points into the other's frame and counts those above its open floor:

    share(A on B) = |{p in walls(A) : cell(T p) in open_floor(B)}| / |walls(A)|

and the larger of ``share(source on target)`` and ``share(target on source)`` is the
contradiction of the pair; a match is refused when it exceeds
:attr:`WallsConfig.max_share`. A cloud whose own walls stand on its own open floor
(``share(A on A)`` above :attr:`WallsConfig.max_self`: an up that is not gravity's, a
partition or a cabinet labelled wall in the middle of a room) is not trusted: its open
floor counts as none, and it contradicts nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..configs import check
from ..errors import check_shape
from ..geometry import plane_frame, transform
from ..labels import FLOOR, WALL


@dataclass(frozen=True)
class WallsConfig:
    """max_share: an alignment is contradicted when more than this share of either
    side's wall points stands on the other side's open floor (1: the test is off);
    cell: grid cell, metres; margin: the floor is eroded by this much, metres (walls
    seen a little inside the other side's floor, by alignment error or the floor points
    running up to a wall, do not count); close: the radius of the closing that fills
    holes in the floor first, metres (``round(close / cell)`` steps of dilation then
    erosion: holes up to twice this wide are filled; the footprint of furniture, sparse
    points); max_self: a cloud whose own wall points stand on its own open floor for more
    than this share is not trusted, and its open floor is not used (an up that is not
    gravity's projects walls onto the floor, and a real segmentation may label a
    partition, or a cabinet, as wall in the middle of the floor: the test then knows
    nothing about that cloud; simulated scans stay under 0.008)."""

    max_share: float = 1.0
    cell: float = 0.1
    margin: float = 0.3
    close: float = 0.2
    max_self: float = 0.01

    def __post_init__(self) -> None:
        share = self.max_share
        check(0 <= share <= 1, f"accept.walls.max_share={share!r} must lie in [0, 1]")
        # finer than 2 cm is below a stored cloud's own spacing (4 cm voxels), and the
        # grids grow with the inverse square
        check(self.cell >= 0.02, f"accept.walls.cell={self.cell!r} must be >= 0.02 (metres)")
        check(self.margin >= 0 and self.close >= 0, "accept.walls margin and close must be >= 0")
        check(0 <= self.max_self <= 1, "accept.walls.max_self must lie in [0, 1]")

    @property
    def on(self) -> bool:
        return self.max_share < 1


@dataclass(frozen=True)
class OpenFloor:
    """A cloud's open floor: ``mask`` (H, W) bool over the cells of side ``cell`` whose
    corner ``lo`` (2,) lies in the plane of ``frame`` (3, 3; rows: two plane axes, up),
    the coordinates of a point ``p`` being ``frame[:2] @ p``."""

    frame: np.ndarray
    lo: np.ndarray
    cell: float
    mask: np.ndarray

    def covers(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which of ``points`` (N, 3) stand above an open-floor cell."""
        ij = np.floor((points @ self.frame[:2].T - self.lo) / self.cell).astype(np.int64)
        h, w = self.mask.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < h) & (ij[:, 1] >= 0) & (ij[:, 1] < w)
        out = np.zeros(len(points), bool)
        out[ok] = self.mask[ij[ok, 0], ij[ok, 1]]
        return out


def open_floor(
    points: np.ndarray, labels: np.ndarray, up: np.ndarray | None, config: WallsConfig
) -> OpenFloor | None:
    """The open floor (:class:`OpenFloor`) of a cloud: points (N, 3), labels (N,)
    sunrgbd37 ids, up (3,) (z when None); None when it has no floor point."""
    points = np.asarray(points, np.float64)
    check_shape("points", points, (None, 3))
    labels = np.asarray(labels).ravel()
    check_shape("labels", labels, (len(points),))
    frame = plane_frame(up)
    floor = points[labels == FLOOR] @ frame[:2].T
    floor = floor[np.isfinite(floor).all(axis=1)]
    if len(floor) == 0:
        return None
    cell = config.cell
    close = round(config.close / cell)
    margin = round(config.margin / cell)
    pad = close + 1  # room for the closing to work at the edges
    # the lowest floor point mid-cell: points on a regular grid do not fall on edges
    lo = floor.min(axis=0) - (pad + 0.5) * cell
    ij = np.floor((floor - lo) / cell).astype(np.int64)
    mask = np.zeros(tuple(ij.max(axis=0) + pad + 1), bool)
    mask[ij[:, 0], ij[:, 1]] = True
    if close:
        mask = ndimage.binary_closing(mask, iterations=close)
    if margin:
        mask = ndimage.binary_erosion(mask, iterations=margin, border_value=0)
    return OpenFloor(frame, lo, cell, mask)


def walls_on_floor(
    points: np.ndarray, labels: np.ndarray, pose: np.ndarray, floor: OpenFloor | None
) -> float:
    """share(A on B) of the module doc: the share of the wall points of A (points (N,
    3), labels (N,)), moved by ``pose`` (4, 4) into B's frame, that stand on B's open
    ``floor``; 0 when A has no wall point or B no floor."""
    walls = np.asarray(points, np.float64)[np.asarray(labels).ravel() == WALL]
    if floor is None or len(walls) == 0:
        return 0.0
    return float(floor.covers(transform(pose, walls)).mean())


def wall_contradiction(source, target, pose: np.ndarray, up_source, up_target,
                       config: WallsConfig) -> float:  # fmt: skip
    """The contradiction of an alignment (module doc): the larger share of either
    side's walls standing on the other's open floor, ``source`` moved onto ``target``
    by ``pose`` (4, 4). source, target: labelled clouds (``points``, ``labels`` and a
    ``memo`` dict, where each keeps its open floor); up_source, up_target: (3,) or
    None (z)."""
    pose = np.asarray(pose, np.float64)
    check_shape("pose", pose, (4, 4))
    a = walls_on_floor(source.points, source.labels, pose,
                       _kept_floor(target, up_target, config))  # fmt: skip
    b = walls_on_floor(target.points, target.labels, np.linalg.inv(pose),
                       _kept_floor(source, up_source, config))  # fmt: skip
    return max(a, b)


def trusted_floor(
    points: np.ndarray, labels: np.ndarray, up: np.ndarray | None, config: WallsConfig
) -> OpenFloor | None:
    """:func:`open_floor` of a cloud, or None when its own walls stand on it for more
    than ``config.max_self`` of them (:class:`WallsConfig`): a floor the test cannot
    trust."""
    floor = open_floor(points, labels, up, config)
    if floor is not None and walls_on_floor(points, labels, np.eye(4), floor) > config.max_self:
        return None
    return floor


def _kept_floor(cloud, up, config: WallsConfig) -> OpenFloor | None:
    """:func:`trusted_floor` of a labelled cloud, computed once per up and config and
    kept in its ``memo``."""
    u = None if up is None else tuple(np.round(np.asarray(up, float), 9).tolist())
    key = ("open_floor", u, config.cell, config.margin, config.close, config.max_self)
    memo = cloud.memo
    if key not in memo:
        memo[key] = trusted_floor(cloud.points, cloud.labels, up, config)
    return memo[key]
