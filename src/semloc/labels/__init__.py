"""Label sets and their mapping into the 34-word descriptor vocabulary.

Every label set uses id 0 for "unknown / unannotated". The paper's label space is SUN
RGB-D's 37 classes (ids 1..37, identical to NYU40 ids 1..37). The descriptor vocabulary
(:data:`WORDS`) is those 37 minus wall, floor and ceiling: 34 words, in sunrgbd37 order.
A label that has no counterpart (NYU40 38-40, ScanNet's ``otherfurniture``, ADE20K's
outdoor and other classes listed in :mod:`semloc.labels.ade20k`, 0) counts for no word;
:mod:`semloc.labels.mapping` maps per-pixel probabilities of any label set into sunrgbd37.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import LabelSetError

SUNRGBD37: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window",
    "bookshelf", "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser",
    "pillow", "mirror", "floor_mat", "clothes", "ceiling", "books", "refridgerator",
    "television", "paper", "towel", "shower_curtain", "box", "whiteboard", "person",
    "night_stand", "toilet", "sink", "lamp", "bathtub", "bag",
)  # fmt: skip
STRUCTURE = ("wall", "floor", "ceiling")
# sunrgbd37 ids (1-based) of the room's structure: the classes no word counts
WALL, FLOOR, CEILING = (SUNRGBD37.index(n) + 1 for n in STRUCTURE)
STRUCTURE_IDS: tuple[int, ...] = (WALL, FLOOR, CEILING)
WORDS: tuple[str, ...] = tuple(n for n in SUNRGBD37 if n not in STRUCTURE)
N_WORDS = len(WORDS)  # 34
N_CLASSES = len(SUNRGBD37)  # 37
NYU40: tuple[str, ...] = (*SUNRGBD37, "otherstructure", "otherfurniture", "otherprop")
# ScanNet v2 benchmark classes, ids 1..20 in this order; each maps to the NYU40 id given.
SCANNET20: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window",
    "bookshelf", "picture", "counter", "desk", "curtain", "refridgerator",
    "shower_curtain", "toilet", "sink", "bathtub", "otherfurniture",
)  # fmt: skip


@dataclass(frozen=True)
class LabelSet:
    """A label set: ``names[k - 1]`` is the class with id ``k``; id 0 is unknown.

    ``to_sunrgbd37[k]`` is the sunrgbd37 id of class ``k`` (0 when it has none) and
    ``to_word[k]`` its index in :data:`WORDS` (-1 when it counts for no word).
    """

    name: str
    names: tuple[str, ...]
    to_sunrgbd37: np.ndarray = field(repr=False)
    to_word: np.ndarray = field(repr=False)

    @property
    def n_classes(self) -> int:
        return len(self.names)


def _make(name: str, names: tuple[str, ...], mapping: dict[str, str] | None = None) -> LabelSet:
    """A label set whose classes map to sunrgbd37 by ``mapping`` (source name -> sunrgbd37
    name) or, without one, by equal names; classes mapped to nothing are unknown."""
    sun = np.zeros(len(names) + 1, dtype=np.int16)
    word = np.full(len(names) + 1, -1, dtype=np.int16)
    for k, n in enumerate(names, start=1):
        target = n if mapping is None else mapping.get(n)
        if target in SUNRGBD37:
            sun[k] = SUNRGBD37.index(target) + 1
        if target in WORDS:
            word[k] = WORDS.index(target)
    sun.flags.writeable = False
    word.flags.writeable = False
    return LabelSet(name, names, sun, word)


from .ade20k import ADE20K150, ADE20K_TO_SUNRGBD37  # noqa: E402  (needs SUNRGBD37 above)

LABEL_SETS: dict[str, LabelSet] = {
    "sunrgbd37": _make("sunrgbd37", SUNRGBD37),
    "nyu40": _make("nyu40", NYU40),
    "scannet20": _make("scannet20", SCANNET20),
    "ade20k150": _make("ade20k150", ADE20K150, ADE20K_TO_SUNRGBD37),
}


def get_label_set(name: str) -> LabelSet:
    """The label set called ``name``; :class:`LabelSetError` listing the known ones if none."""
    try:
        return LABEL_SETS[name]
    except KeyError:
        known = ", ".join(sorted(LABEL_SETS))
        raise LabelSetError(f"unknown label set {name!r} (known: {known})") from None


def labels_to_words(labels: np.ndarray, label_set: str = "sunrgbd37") -> np.ndarray:
    """Map per-point labels to word indices.

    labels: (N,) integer ids in ``label_set`` (0 = unknown).
    Returns (N,) int16 word indices in ``0..33``, -1 for labels that count for no word.
    Ids outside the label set raise :class:`LabelSetError`.
    """
    ls = get_label_set(label_set)
    labels = np.asarray(labels)
    if labels.size == 0:
        return np.empty(0, dtype=np.int16)
    if not np.issubdtype(labels.dtype, np.integer):
        raise LabelSetError(f"labels must be integers, found dtype {labels.dtype}")
    lo, hi = int(labels.min()), int(labels.max())
    if lo < 0 or hi > ls.n_classes:
        raise LabelSetError(
            f"label ids must lie in 0..{ls.n_classes} for {label_set}, found {lo}..{hi}"
        )
    return ls.to_word[labels]
