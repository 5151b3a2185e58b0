"""What a simulated room holds: room kinds, their objects, sizes, counts and label confusions.

All sizes are in metres, as ``(width, depth, height)`` in the object's own frame: ``width``
runs along its local x axis, ``depth`` along local y (its front faces local +y, its back
faces -y, e.g. the wall a cabinet stands against), ``height`` along z. Class names are
sunrgbd37 names (:data:`semloc.labels.SUNRGBD37`).

Each :class:`ItemSpec` says how many objects of a class a room of that kind holds and how
they are placed (``mount``):

``floor``
    stands on the floor anywhere (``wall_prob``: chance it stands with its back to a wall).
``wall``
    hangs on a wall, its back against it, its bottom ``elevation`` metres above the floor.
``near``
    stands on the floor beside an object of one of ``anchors`` (chairs at desks and tables,
    night stands beside beds, a coffee table in front of a sofa); free floor if none.
``on``
    rests on top of an object of one of ``anchors`` (books on a desk, pillows on a bed, a
    sink in a counter); ``in`` anchors (``inside``) hold it within their height (books in
    a bookshelf); free floor if no anchor exists.
``over``
    covers an object of one of ``anchors`` on the same wall, slightly in front of it
    (curtains and blinds over windows, a shower curtain along a bathtub); free wall spot
    if none.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..labels import SUNRGBD37

Range = tuple[float, float]
Size = tuple[Range, Range, Range]

MOUNTS = ("floor", "wall", "near", "on", "over")

# Default (width, depth, height) ranges per class, metres.
SIZES: dict[str, Size] = {
    "chair": ((0.42, 0.60), (0.42, 0.60), (0.78, 1.05)),
    "table": ((0.80, 1.80), (0.60, 1.00), (0.70, 0.78)),
    "desk": ((1.00, 1.80), (0.60, 0.85), (0.70, 0.78)),
    "bed": ((0.90, 1.80), (1.90, 2.20), (0.45, 0.65)),
    "sofa": ((1.50, 2.40), (0.80, 1.00), (0.75, 0.95)),
    "cabinet": ((0.40, 1.20), (0.40, 0.65), (0.60, 2.00)),
    "bookshelf": ((0.60, 1.20), (0.28, 0.40), (1.20, 2.10)),
    "shelves": ((0.60, 1.50), (0.25, 0.45), (0.80, 1.90)),
    "counter": ((1.20, 3.00), (0.55, 0.70), (0.86, 0.94)),
    "refridgerator": ((0.55, 0.90), (0.60, 0.75), (1.50, 1.90)),
    "television": ((0.70, 1.40), (0.06, 0.15), (0.40, 0.80)),
    "toilet": ((0.36, 0.45), (0.60, 0.75), (0.70, 0.80)),
    "sink": ((0.45, 0.65), (0.40, 0.55), (0.80, 0.90)),
    "bathtub": ((1.50, 1.80), (0.70, 0.80), (0.50, 0.60)),
    "lamp": ((0.15, 0.25), (0.15, 0.25), (0.30, 0.50)),
    "night_stand": ((0.40, 0.55), (0.35, 0.45), (0.45, 0.65)),
    "pillow": ((0.40, 0.70), (0.30, 0.45), (0.10, 0.20)),
    "picture": ((0.30, 1.00), (0.02, 0.04), (0.25, 0.80)),
    "window": ((0.80, 1.80), (0.08, 0.15), (0.90, 1.40)),
    "door": ((0.80, 0.95), (0.04, 0.08), (2.00, 2.10)),
    "whiteboard": ((1.20, 2.40), (0.02, 0.05), (0.90, 1.20)),
    "box": ((0.20, 0.60), (0.20, 0.50), (0.15, 0.50)),
    "books": ((0.15, 0.30), (0.15, 0.25), (0.03, 0.25)),
    "towel": ((0.30, 0.60), (0.04, 0.08), (0.40, 0.80)),
    "mirror": ((0.40, 1.00), (0.02, 0.04), (0.50, 1.00)),
    "curtain": ((1.00, 2.20), (0.05, 0.15), (1.50, 2.20)),
    "blinds": ((0.80, 1.80), (0.03, 0.06), (0.90, 1.40)),
    "dresser": ((0.80, 1.60), (0.45, 0.60), (0.75, 1.20)),
    "bag": ((0.30, 0.50), (0.15, 0.30), (0.30, 0.50)),
    "paper": ((0.21, 0.30), (0.21, 0.42), (0.002, 0.02)),
    "clothes": ((0.30, 0.60), (0.30, 0.60), (0.05, 0.30)),
    "floor_mat": ((0.50, 1.20), (0.40, 0.80), (0.005, 0.015)),
    "shower_curtain": ((0.70, 1.60), (0.02, 0.05), (1.50, 1.80)),
    "person": ((0.40, 0.55), (0.25, 0.35), (1.55, 1.90)),
}

# A few kind-specific variants of the defaults above.
MONITOR: Size = ((0.50, 0.70), (0.15, 0.25), (0.35, 0.50))
FLOOR_LAMP: Size = ((0.30, 0.45), (0.30, 0.45), (1.40, 1.80))
KITCHEN_SINK: Size = ((0.50, 0.80), (0.40, 0.50), (0.15, 0.25))
WARDROBE: Size = ((0.80, 1.60), (0.55, 0.65), (1.80, 2.20))
TV_STAND: Size = ((1.00, 1.80), (0.40, 0.50), (0.40, 0.60))
COFFEE_TABLE: Size = ((0.80, 1.30), (0.50, 0.80), (0.35, 0.50))
RUG: Size = ((1.40, 2.60), (1.00, 2.00), (0.005, 0.015))
WALL_CABINET: Size = ((0.40, 1.20), (0.30, 0.40), (0.60, 0.80))
KITCHEN_CABINET: Size = ((0.40, 1.00), (0.55, 0.65), (0.85, 2.00))
TEACHER_TABLE: Size = ((1.20, 1.80), (0.60, 0.80), (0.72, 0.78))
STUDENT_DESK: Size = ((1.00, 1.30), (0.50, 0.65), (0.70, 0.76))


@dataclass(frozen=True)
class ItemSpec:
    """How many objects of one class a room kind holds and where they go.

    ``count``: inclusive range of the number of objects. ``per_anchor``: when set, the
    count is drawn as ``round(n_anchors * U(per_anchor))`` clipped to ``count`` (e.g.
    chairs per desk). ``size``: (width, depth, height) ranges. ``elevation``: range of
    the bottom's height above the floor for ``wall`` items. ``wall_prob``: chance that a
    ``floor`` item stands against a wall. ``inside``: anchors that hold the item within
    their height instead of on top (bookshelves). ``grid``: lay these out in rows
    (classroom desks).
    """

    name: str
    count: tuple[int, int]
    mount: str = "floor"
    size: Size | None = None
    anchors: tuple[str, ...] = ()
    per_anchor: Range | None = None
    elevation: Range = (0.0, 0.0)
    wall_prob: float = 0.0
    inside: tuple[str, ...] = ()
    grid: bool = False

    def __post_init__(self) -> None:
        if self.name not in SUNRGBD37:
            raise ValueError(f"unknown sunrgbd37 class {self.name!r}")
        if self.mount not in MOUNTS:
            raise ValueError(f"unknown mount {self.mount!r} (known: {', '.join(MOUNTS)})")
        for a in (*self.anchors, *self.inside):
            if a not in SUNRGBD37:
                raise ValueError(f"unknown anchor class {a!r}")
        if not 0 <= self.count[0] <= self.count[1]:
            raise ValueError(f"bad count range {self.count}")

    @property
    def label(self) -> int:
        """The sunrgbd37 id of this class (1..37)."""
        return SUNRGBD37.index(self.name) + 1

    @property
    def sizes(self) -> Size:
        """(width, depth, height) ranges in metres."""
        return self.size if self.size is not None else SIZES[self.name]


@dataclass(frozen=True)
class RoomKind:
    """A kind of room: its size ranges (width x, length y, height z; metres) and items.

    Items are placed in the order given, so anchors (desks, beds, windows) come before
    what goes near, on or over them.
    """

    name: str
    size: Size
    items: tuple[ItemSpec, ...]


_WALL_ART = (1.20, 1.60)
_WINDOW_SILL = (0.80, 1.00)


CATALOG: dict[str, RoomKind] = {
    "office": RoomKind(
        "office",
        ((3.5, 6.0), (3.0, 5.0), (2.6, 3.0)),
        (
            ItemSpec("door", (1, 1), "wall"),
            ItemSpec("window", (1, 3), "wall", elevation=_WINDOW_SILL),
            ItemSpec("desk", (1, 4), wall_prob=0.7),
            ItemSpec("table", (0, 1)),
            ItemSpec("cabinet", (0, 2), wall_prob=1.0),
            ItemSpec("bookshelf", (0, 2), wall_prob=1.0),
            ItemSpec("shelves", (0, 1), wall_prob=1.0),
            ItemSpec("chair", (2, 6), "near", anchors=("desk", "table"), per_anchor=(1.0, 2.0)),
            ItemSpec("television", (1, 4), "on", size=MONITOR, anchors=("desk",)),
            ItemSpec(
                "books",
                (0, 6),
                "on",
                anchors=("desk", "bookshelf", "shelves"),
                inside=("bookshelf", "shelves"),
            ),
            ItemSpec("paper", (0, 5), "on", anchors=("desk", "table")),
            ItemSpec("lamp", (0, 2), "on", anchors=("desk",)),
            ItemSpec("box", (0, 3), "floor", wall_prob=0.5),
            ItemSpec("bag", (0, 2), "near", anchors=("desk",)),
            ItemSpec("blinds", (0, 2), "over", anchors=("window",), per_anchor=(0.0, 1.0)),
            ItemSpec("picture", (0, 2), "wall", elevation=_WALL_ART),
            ItemSpec("whiteboard", (0, 1), "wall", elevation=(0.85, 1.00)),
            ItemSpec("person", (0, 2)),
        ),
    ),
    "kitchen": RoomKind(
        "kitchen",
        ((3.0, 5.0), (2.6, 4.5), (2.5, 2.9)),
        (
            ItemSpec("door", (1, 1), "wall"),
            ItemSpec("window", (0, 2), "wall", elevation=(1.00, 1.10)),
            ItemSpec("refridgerator", (1, 1), wall_prob=1.0),
            ItemSpec("counter", (1, 3), wall_prob=1.0),
            ItemSpec("cabinet", (1, 4), size=KITCHEN_CABINET, wall_prob=1.0),
            ItemSpec("table", (0, 1)),
            ItemSpec("chair", (0, 4), "near", anchors=("table",), per_anchor=(2.0, 4.0)),
            ItemSpec("sink", (1, 1), "on", size=KITCHEN_SINK, anchors=("counter",)),
            ItemSpec("box", (0, 2), "on", anchors=("counter", "table")),
            ItemSpec("paper", (0, 2), "on", anchors=("counter", "table")),
            ItemSpec("television", (0, 1), "on", anchors=("counter",)),
            ItemSpec("shelves", (0, 1), "wall", size=WALL_CABINET, elevation=(1.40, 1.60)),
            ItemSpec("towel", (0, 2), "wall", elevation=(0.50, 0.90)),
            ItemSpec("curtain", (0, 1), "over", anchors=("window",), per_anchor=(0.0, 1.0)),
            ItemSpec("blinds", (0, 1), "over", anchors=("window",), per_anchor=(0.0, 1.0)),
            ItemSpec("bag", (0, 1)),
            ItemSpec("picture", (0, 1), "wall", elevation=_WALL_ART),
            ItemSpec("person", (0, 1)),
        ),
    ),
    "bedroom": RoomKind(
        "bedroom",
        ((3.0, 5.0), (3.0, 4.5), (2.5, 2.8)),
        (
            ItemSpec("door", (1, 1), "wall"),
            ItemSpec("window", (1, 2), "wall", elevation=_WINDOW_SILL),
            ItemSpec("bed", (1, 1), wall_prob=1.0),
            ItemSpec("night_stand", (1, 2), "near", anchors=("bed",)),
            ItemSpec("dresser", (0, 1), wall_prob=1.0),
            ItemSpec("cabinet", (0, 2), size=WARDROBE, wall_prob=1.0),
            ItemSpec("desk", (0, 1), wall_prob=1.0),
            ItemSpec("chair", (0, 1), "near", anchors=("desk",)),
            ItemSpec("pillow", (1, 4), "on", anchors=("bed",)),
            ItemSpec("lamp", (0, 2), "on", anchors=("night_stand", "dresser")),
            ItemSpec("television", (0, 1), "on", anchors=("dresser",)),
            ItemSpec("books", (0, 3), "on", anchors=("night_stand", "desk")),
            ItemSpec("clothes", (0, 3), "on", anchors=("bed", "chair")),
            ItemSpec("curtain", (0, 2), "over", anchors=("window",), per_anchor=(0.3, 1.0)),
            ItemSpec("blinds", (0, 1), "over", anchors=("window",), per_anchor=(0.0, 0.6)),
            ItemSpec("mirror", (0, 1), "wall", elevation=(0.90, 1.30)),
            ItemSpec("picture", (0, 3), "wall", elevation=_WALL_ART),
            ItemSpec("floor_mat", (0, 1)),
            ItemSpec("bag", (0, 1)),
            ItemSpec("box", (0, 2), wall_prob=0.5),
        ),
    ),
    "living_room": RoomKind(
        "living_room",
        ((4.0, 7.0), (3.5, 6.0), (2.5, 3.0)),
        (
            ItemSpec("door", (1, 2), "wall"),
            ItemSpec("window", (1, 3), "wall", elevation=(0.60, 0.90)),
            ItemSpec("sofa", (1, 3), wall_prob=0.6),
            ItemSpec("cabinet", (1, 2), size=TV_STAND, wall_prob=1.0),
            ItemSpec("table", (1, 2), "near", size=COFFEE_TABLE, anchors=("sofa",)),
            ItemSpec("bookshelf", (0, 2), wall_prob=1.0),
            ItemSpec("shelves", (0, 1), wall_prob=1.0),
            ItemSpec("chair", (0, 3), "near", anchors=("table",)),
            ItemSpec("television", (1, 1), "on", anchors=("cabinet",)),
            ItemSpec("pillow", (2, 6), "on", anchors=("sofa",)),
            ItemSpec("books", (0, 4), "on", anchors=("bookshelf", "table"), inside=("bookshelf",)),
            ItemSpec("lamp", (0, 2), size=FLOOR_LAMP),
            ItemSpec("floor_mat", (0, 1), size=RUG),
            ItemSpec("curtain", (1, 3), "over", anchors=("window",), per_anchor=(0.6, 1.0)),
            ItemSpec("blinds", (0, 1), "over", anchors=("window",), per_anchor=(0.0, 0.5)),
            ItemSpec("picture", (1, 4), "wall", elevation=_WALL_ART),
            ItemSpec("box", (0, 2)),
            ItemSpec("bag", (0, 1)),
            ItemSpec("person", (0, 2)),
        ),
    ),
    "bathroom": RoomKind(
        "bathroom",
        ((2.2, 3.5), (2.0, 3.2), (2.3, 2.6)),
        (
            ItemSpec("door", (1, 1), "wall"),
            ItemSpec(
                "window",
                (0, 1),
                "wall",
                size=((0.5, 0.9), (0.08, 0.12), (0.5, 0.8)),
                elevation=(1.30, 1.50),
            ),
            ItemSpec("bathtub", (0, 1), wall_prob=1.0),
            ItemSpec("toilet", (1, 1), wall_prob=1.0),
            ItemSpec("sink", (1, 2), wall_prob=1.0),
            ItemSpec("cabinet", (0, 2), "wall", size=WALL_CABINET, elevation=(1.40, 1.60)),
            ItemSpec("shower_curtain", (0, 1), "over", anchors=("bathtub",), per_anchor=(0.6, 1.0)),
            ItemSpec("mirror", (1, 2), "wall", elevation=(1.10, 1.30)),
            ItemSpec("towel", (1, 4), "wall", elevation=(0.60, 1.10)),
            ItemSpec("shelves", (0, 1), "wall", size=WALL_CABINET, elevation=(1.00, 1.40)),
            ItemSpec("floor_mat", (0, 2)),
            ItemSpec("clothes", (0, 1)),
            ItemSpec("box", (0, 1)),
        ),
    ),
    "classroom": RoomKind(
        "classroom",
        ((7.0, 10.0), (6.0, 9.0), (2.8, 3.3)),
        (
            ItemSpec("door", (1, 2), "wall"),
            ItemSpec("whiteboard", (1, 1), "wall", elevation=(0.85, 1.00)),
            ItemSpec("window", (2, 5), "wall", elevation=_WINDOW_SILL),
            ItemSpec("desk", (6, 15), size=STUDENT_DESK, grid=True),
            ItemSpec("table", (0, 2), size=TEACHER_TABLE),
            ItemSpec("bookshelf", (0, 2), wall_prob=1.0),
            ItemSpec("shelves", (0, 2), wall_prob=1.0),
            ItemSpec("cabinet", (0, 2), wall_prob=1.0),
            ItemSpec("chair", (12, 30), "near", anchors=("desk", "table"), per_anchor=(1.5, 2.2)),
            ItemSpec("books", (0, 10), "on", anchors=("desk",)),
            ItemSpec("paper", (0, 10), "on", anchors=("desk", "table")),
            ItemSpec("television", (0, 1), "on", anchors=("table",)),
            ItemSpec("bag", (0, 8), "near", anchors=("desk",)),
            ItemSpec("blinds", (0, 4), "over", anchors=("window",), per_anchor=(0.0, 1.0)),
            ItemSpec("picture", (0, 3), "wall", elevation=_WALL_ART),
            ItemSpec("box", (0, 2), wall_prob=0.5),
            ItemSpec("person", (0, 5)),
        ),
    ),
}

KINDS: tuple[str, ...] = tuple(CATALOG)

# Plausible confusions of a segmenter: a mislabelled object (or point) of the key class
# gets one of these classes instead.
CONFUSIONS: dict[str, tuple[str, ...]] = {
    "chair": ("sofa",),
    "sofa": ("chair", "bed"),
    "table": ("desk",),
    "desk": ("table",),
    "cabinet": ("dresser", "night_stand", "shelves"),
    "dresser": ("cabinet", "night_stand"),
    "night_stand": ("cabinet", "dresser"),
    "bookshelf": ("shelves",),
    "shelves": ("bookshelf", "cabinet"),
    "curtain": ("blinds", "shower_curtain"),
    "blinds": ("curtain", "window"),
    "shower_curtain": ("curtain",),
    "picture": ("whiteboard", "mirror", "television"),
    "whiteboard": ("picture",),
    "mirror": ("picture", "window"),
    "window": ("picture", "mirror"),
    "box": ("bag",),
    "bag": ("box", "clothes"),
    "clothes": ("bag", "towel"),
    "towel": ("clothes",),
    "books": ("paper", "box"),
    "paper": ("books",),
    "counter": ("table", "cabinet"),
    "television": ("picture",),
    "pillow": ("clothes",),
    "bed": ("sofa",),
    "floor_mat": ("floor",),
    "sink": ("toilet",),
    "toilet": ("sink",),
    "bathtub": ("sink",),
    "refridgerator": ("cabinet",),
    "door": ("wall",),
}

# Classes that can move, appear or disappear between two scans of a room.
MOVABLE: frozenset[str] = frozenset({"chair", "box", "bag", "person"})
REMOVABLE: frozenset[str] = frozenset(
    {"chair", "box", "bag", "person", "books", "paper", "clothes", "pillow", "towel"}
)
ADDABLE: frozenset[str] = frozenset({"chair", "box", "bag", "person", "books", "paper"})


def label_of(name: str) -> int:
    """The sunrgbd37 id (1..37) of class ``name``."""
    return SUNRGBD37.index(name) + 1


def name_of(label: int) -> str:
    """The sunrgbd37 class name of id ``label`` (1..37)."""
    return SUNRGBD37[label - 1]


def get_kind(name: str) -> RoomKind:
    """The :class:`RoomKind` called ``name``; ``KeyError`` naming the known kinds if none."""
    try:
        return CATALOG[name]
    except KeyError:
        raise KeyError(f"unknown room kind {name!r} (known: {', '.join(KINDS)})") from None
