"""Procedural textures: the same instance looks the same in every rescan of its room."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.sim import textures as tx
from semloc.sim.config import SimConfig
from semloc.sim.dataset import room_scans
from semloc.sim.render import geometry


def _rooms():
    config = SimConfig(rooms=3, scans=3, seed=11, twins=0.0, once=0.0)
    by_place: dict[str, list] = {}
    for plan, _s, _name, _rng, room, _changes in room_scans(config):
        by_place.setdefault(plan.place, []).append(room)
    return by_place


def _albedo_of(geom, k: int, face: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    sid = np.full(s.shape, k, np.intp)
    return tx.albedo(geom.tex, sid, np.full(s.shape, face, np.int8), s, t)


def test_an_instance_keeps_its_texture_across_rescans():
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 0.5, (4, 50)).astype(np.float32)
    t = rng.uniform(0, 0.5, (4, 50)).astype(np.float32)
    checked = 0
    for rooms in _rooms().values():
        geoms = [geometry(r) for r in rooms]
        first = {o.uid: k for k, o in enumerate(rooms[0].objects)}
        for room, g in zip(rooms[1:], geoms[1:]):
            for k, o in enumerate(room.objects):
                if o.uid not in first:
                    continue  # added in this rescan
                k0 = first[o.uid]
                for face in (0, 3):
                    a = _albedo_of(geoms[0], 6 + k0, face, s, t)
                    b = _albedo_of(g, 6 + k, face, s, t)
                    np.testing.assert_array_equal(a, b)
                checked += 1
            # walls, floor and ceiling too
            for k in range(6):
                np.testing.assert_array_equal(
                    _albedo_of(geoms[0], k, 0, s, t), _albedo_of(g, k, 0, s, t)
                )
    assert checked > 20


def test_rooms_differ_and_patterns_vary_on_a_surface():
    rooms = [r[0] for r in _rooms().values()]
    keys = {tx.room_key(r.kind, r.colors) for r in rooms}
    assert len(keys) == len(rooms)
    g = geometry(rooms[0])
    s, t = np.meshgrid(np.linspace(0, 1, 64, dtype=np.float32),
                       np.linspace(0, 1, 64, dtype=np.float32))  # fmt: skip
    for k, kind in enumerate(g.tex.kind):
        if tx.KINDS[kind] in ("wood", "fabric", "paint", "tiles", "poster", "books"):
            a = _albedo_of(g, k, 0, s, t)
            assert a.std(axis=(0, 1)).max() > 0.01, tx.KINDS[kind]
            assert 0 <= a.min() and a.max() <= 1


@pytest.mark.parametrize("kind", ["wood", "tiles", "poster", "books", "paint", "fabric"])
def test_every_kind_is_deterministic(kind):
    k = tx.KINDS.index(kind)
    table = tx.texture_table(
        "bedroom", np.full((3, 3), 120, np.uint8), ["picture"], np.array([3]),
        np.full((1, 3), 100, np.uint8), np.array([[0.6, 0.05, 0.4]]),
    )  # fmt: skip
    kinds = table.kind.copy()
    kinds[:] = k
    table = tx.TextureTable(kinds, *(getattr(table, f) for f in
                                     ("seed", "color", "scale", "amp", "extent", "face_gain",
                                      "aux")))  # fmt: skip
    s = np.linspace(0, 0.6, 100, dtype=np.float32)[None]
    t = np.linspace(0, 0.4, 100, dtype=np.float32)[None]
    sid = np.full(s.shape, 6, np.intp)
    face = np.zeros(s.shape, np.int8)
    a = tx.albedo(table, sid, face, s, t)
    b = tx.albedo(table, sid, face, s.copy(), t.copy())
    assert a.shape == (1, 100, 3)
    np.testing.assert_array_equal(a, b)
