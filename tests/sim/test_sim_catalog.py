"""The catalog: valid classes, sane ranges, anchors placed before their dependents."""

from __future__ import annotations

import pytest

from semloc.labels import SUNRGBD37
from semloc.sim.catalog import CATALOG, CONFUSIONS, KINDS, SIZES, get_kind, label_of, name_of


def test_six_kinds():
    assert set(KINDS) == {"office", "kitchen", "bedroom", "living_room", "bathroom", "classroom"}


@pytest.mark.parametrize("kind", KINDS)
def test_items_are_sunrgbd_objects_with_sane_ranges(kind):
    spec = get_kind(kind)
    names = [it.name for it in spec.items]
    assert len(names) == len(set(names)), "one spec per class and kind"
    for it in spec.items:
        assert it.name in SUNRGBD37 and it.name not in ("wall", "floor", "ceiling")
        assert 0 <= it.count[0] <= it.count[1]
        for lo, hi in it.sizes:
            assert 0 < lo <= hi < 4.0
    for lo, hi in spec.size:
        assert 1.5 < lo <= hi < 15


@pytest.mark.parametrize("kind", KINDS)
def test_anchors_come_first(kind):
    spec = get_kind(kind)
    for i, it in enumerate(spec.items):
        earlier = {s.name for s in spec.items[:i]}
        for a in (*it.anchors, *it.inside):
            assert a in earlier, f"{kind}: {it.name}'s anchor {a} must be placed before it"


def test_brief_ranges():
    items = {it.name: it for it in CATALOG["classroom"].items}
    assert items["chair"].count == (12, 30)
    assert items["desk"].count == (6, 15)
    assert items["whiteboard"].count == (1, 1)
    office = {it.name: it for it in CATALOG["office"].items}
    assert office["chair"].count == (2, 6)
    assert office["desk"].count == (1, 4)


def test_confusions_are_other_valid_classes():
    for name, alts in CONFUSIONS.items():
        assert name in SUNRGBD37
        assert alts and name not in alts
        assert all(a in SUNRGBD37 for a in alts)
    assert "desk" in CONFUSIONS["table"] and "table" in CONFUSIONS["desk"]
    assert "sofa" in CONFUSIONS["chair"]


def test_every_sized_class_is_a_class():
    assert all(n in SUNRGBD37 for n in SIZES)


def test_label_round_trip_and_unknown_kind():
    for k, n in enumerate(SUNRGBD37, start=1):
        assert label_of(n) == k and name_of(k) == n
    with pytest.raises(KeyError, match="unknown room kind 'garage'"):
        get_kind("garage")
