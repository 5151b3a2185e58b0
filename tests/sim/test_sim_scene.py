"""Rooms: deterministic, objects inside and plausibly placed, twins, rescan changes."""

from __future__ import annotations

from collections import Counter
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.sim import SimConfig, make_room, make_twin, perturb_room
from semloc.sim.catalog import CATALOG, KINDS, MOVABLE, REMOVABLE, label_of

CFG = SimConfig()
SEEDS = range(4)


@cache
def _room(kind: str, seed: int):
    return make_room(np.random.default_rng([seed, 99]), kind, CFG)


def _snapshot(room):
    return [(o.uid, o.label, o.center.tolist(), o.size.tolist(), o.yaw) for o in room.objects]


def _overlap(a, b) -> float:
    """Overlap of two objects' bounding boxes as a share of the smaller one's volume."""
    (alo, ahi), (blo, bhi) = a.aabb, b.aabb
    inter = np.clip(np.minimum(ahi, bhi) - np.maximum(alo, blo), 0, None).prod()
    return float(inter / min(np.prod(ahi - alo), np.prod(bhi - blo)))


def test_same_rng_same_room_different_seed_different_room():
    a = make_room(np.random.default_rng([1, 2]), "office", CFG)
    b = make_room(np.random.default_rng([1, 2]), "office", CFG)
    c = make_room(np.random.default_rng([1, 3]), "office", CFG)
    assert _snapshot(a) == _snapshot(b)
    assert np.array_equal(a.size, b.size) and np.array_equal(a.colors, b.colors)
    assert _snapshot(a) != _snapshot(c)


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from([k for k in KINDS if k != "classroom"]), seed=st.integers(0, 2**32))
def test_objects_inside_room(kind, seed):
    room = make_room(np.random.default_rng(seed), kind, CFG)
    assert room.objects
    for o in room.objects:
        c = o.corners()
        assert (c >= -1e-6).all() and (c <= room.size + 1e-6).all(), (o.name, c)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_counts_sizes_and_room_size_within_catalog(kind, seed):
    room = _room(kind, seed)
    spec = CATALOG[kind]
    lo = np.array([r[0] for r in spec.size])
    hi = np.array([r[1] for r in spec.size])
    assert (room.size >= lo).all() and (room.size <= hi).all()
    counts = Counter(o.label for o in room.objects)
    items = {it.label: it for it in spec.items}
    assert set(counts) <= set(items)
    for label, it in items.items():
        assert it.count[0] <= counts.get(label, 0) <= it.count[1], it.name
    for o in room.objects:
        rng = items[o.label].sizes
        for k in range(3):
            assert rng[k][0] <= o.size[k] <= rng[k][1], (o.name, k, o.size)
    uids = [o.uid for o in room.objects]
    assert len(set(uids)) == len(uids) and min(uids) >= 1


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_objects_rest_on_floor_walls_or_anchors(kind, seed):
    room = _room(kind, seed)
    by_uid = {o.uid: o for o in room.objects}
    for o in room.objects:
        lo, hi = o.aabb
        if o.mount in ("floor", "near", "grid") or (o.mount == "on" and not o.parent):
            assert lo[2] == pytest.approx(0.0, abs=1e-9), o.name
        elif o.mount == "wall" or (o.mount == "over" and by_uid.get(o.parent, o).name != "bathtub"):
            # back against one of the walls (curtains: in front of a window on it)
            gaps = [lo[1], room.size[0] - hi[0], room.size[1] - hi[1], lo[0]]
            assert min(gaps) < 0.3 and o.wall >= 0, o.name
        elif o.mount == "on":
            parent = by_uid[o.parent]
            p_lo, p_hi = parent.aabb
            assert p_lo[2] - 1e-9 <= lo[2] <= p_hi[2] + 1e-9, (o.name, parent.name)
            assert o.name in {"books"} or lo[2] == pytest.approx(p_hi[2], abs=1e-9)
        assert hi[2] <= room.size[2] + 1e-9


def test_no_heavy_overlap():
    heavy = total = 0
    for kind in KINDS:
        for seed in SEEDS:
            room = _room(kind, seed)
            objs = [o for o in room.objects if o.name != "floor_mat"]
            parents = {o.uid: o.parent for o in objs}
            for i, a in enumerate(objs):
                total += 1
                for b in objs[i + 1 :]:
                    if parents[a.uid] == b.uid or parents[b.uid] == a.uid:
                        continue  # a thing on its support
                    if _overlap(a, b) > 0.25:
                        heavy += 1
                        break
    assert heavy <= 0.02 * total, f"{heavy} of {total} objects overlap another by > 25%"


def test_chairs_at_desks_and_tables():
    near = total = 0
    for kind in ("office", "classroom", "kitchen"):
        for seed in SEEDS:
            room = _room(kind, seed)
            anchors = [o for o in room.objects if o.name in ("desk", "table")]
            for chair in (o for o in room.objects if o.name == "chair"):
                total += 1
                if anchors:
                    d = min(
                        np.linalg.norm(chair.center[:2] - a.center[:2])
                        - np.linalg.norm(a.size[:2]) / 2
                        for a in anchors
                    )
                    near += d < 0.6
    assert total > 20 and near >= 0.7 * total


def test_pillows_on_beds_and_sofas_night_stands_beside_beds():
    for kind, support in (("bedroom", {"bed"}), ("living_room", {"sofa"})):
        for seed in SEEDS:
            room = _room(kind, seed)
            by_uid = {o.uid: o for o in room.objects}
            for p in (o for o in room.objects if o.name == "pillow"):
                s = by_uid[p.parent]
                assert s.name in support
                s_lo, s_hi = s.aabb
                assert p.aabb[0][2] == pytest.approx(s_hi[2])
                assert (p.center[:2] >= s_lo[:2]).all() and (p.center[:2] <= s_hi[:2]).all()
    for seed in SEEDS:
        room = _room("bedroom", seed)
        bed = next(o for o in room.objects if o.name == "bed")
        for ns in (o for o in room.objects if o.name == "night_stand"):
            if ns.parent == bed.uid:
                assert np.linalg.norm(ns.center[:2] - bed.center[:2]) < 1.8


def test_curtains_and_blinds_cover_windows():
    covered = total = 0
    for kind in ("living_room", "office", "classroom"):
        for seed in SEEDS:
            room = _room(kind, seed)
            by_uid = {o.uid: o for o in room.objects}
            for c in (o for o in room.objects if o.name in ("curtain", "blinds")):
                total += 1
                w = by_uid.get(c.parent)
                covered += w is not None and w.name == "window" and w.wall == c.wall
    assert total > 5 and covered >= 0.8 * total


def test_classroom_desks_in_rows_facing_the_whiteboard():
    for seed in SEEDS:
        room = _room("classroom", seed)
        board = next(o for o in room.objects if o.name == "whiteboard")
        desks = [o for o in room.objects if o.name == "desk"]
        facing = [abs(np.angle(np.exp(1j * (d.yaw - board.yaw)))) < 0.2 for d in desks]
        assert np.mean(facing) >= 0.8


def _multiset(room):
    return Counter((o.label, tuple(np.round(o.size, 9))) for o in room.objects)


@pytest.mark.parametrize("kind", KINDS)
def test_twin_same_furniture_other_arrangement(kind):
    room = _room(kind, 0)
    twin = make_twin(np.random.default_rng(5), room, CFG)
    assert twin.kind == room.kind
    assert np.array_equal(twin.size, room.size)
    assert _multiset(twin) == _multiset(room)
    assert [o.uid for o in twin.objects] == [o.uid for o in room.objects]
    for o in twin.objects:
        c = o.corners()
        assert (c >= -1e-6).all() and (c <= twin.size + 1e-6).all()
    disp = np.array(
        [
            np.linalg.norm(a.center - b.center)
            for a, b in zip(room.objects, twin.objects, strict=True)
        ]
    )
    assert np.mean(disp > 0.2) >= 0.5 and disp.mean() > 0.5
    again = make_twin(np.random.default_rng(5), room, CFG)
    assert _snapshot(again) == _snapshot(twin)


def test_perturb_changes_a_few_objects():
    cfg = SimConfig(moved_max=2, added_max=1, removed_max=1)
    room = _room("office", 1)
    before = _snapshot(room)
    seen_change = False
    for s in range(8):
        new, ch = perturb_room(np.random.default_rng(s), room, cfg)
        assert _snapshot(room) == before, "input room unchanged"
        assert len(ch.moved) <= 2 and len(ch.added) <= 1 and len(ch.removed) <= 1
        old = {o.uid: o for o in room.objects}
        now = {o.uid: o for o in new.objects}
        assert set(now) == (set(old) - set(ch.removed)) | set(ch.added)
        assert not set(ch.added) & set(old)
        for uid in ch.removed:
            assert old[uid].name in REMOVABLE
        for uid in ch.moved:
            assert old[uid].name in MOVABLE and uid in now
        for uid in set(now) - set(ch.added) - set(ch.moved):
            assert np.array_equal(now[uid].center, old[uid].center)
        shared = len(set(now) & set(old)) / len(old)
        assert shared >= 0.9
        seen_change |= bool(ch.moved or ch.added or ch.removed)
        for o in new.objects:
            c = o.corners()
            assert (c >= -1e-6).all() and (c <= new.size + 1e-6).all()
    assert seen_change


def test_perturb_without_changes_is_identity():
    cfg = SimConfig(moved_max=0, added_max=0, removed_max=0)
    room = _room("bedroom", 2)
    new, ch = perturb_room(np.random.default_rng(0), room, cfg)
    assert _snapshot(new) == _snapshot(room)
    assert not (ch.moved or ch.added or ch.removed)


def test_unknown_kind():
    with pytest.raises(KeyError):
        make_room(np.random.default_rng(0), "garage", CFG)


def test_labels_are_sunrgbd_objects():
    for kind in KINDS:
        labels = _room(kind, 0).labels
        assert labels.min() >= 1 and labels.max() <= 37
        assert not set(labels) & {label_of("wall"), label_of("floor"), label_of("ceiling")}
