"""BoSW, BoSWP and pair edges on hand-made objects."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.descriptors import bosw, boswp, pair_edges
from semloc.labels import WORDS
from semloc.types import Objects

TABLE, CHAIR, LAMP = WORDS.index("table"), WORDS.index("chair"), WORDS.index("lamp")


def objects(words, centers, radii) -> Objects:
    return Objects(
        np.asarray(words, np.int16),
        np.asarray(centers, np.float64).reshape(-1, 3),
        np.asarray(radii, np.float64),
        np.full(len(words), 100, np.int64),
    )


def test_bosw_counts():
    b = bosw(np.array([3, 3, -1, 0, 33, 3, -1]))
    assert b.shape == (34,) and b.dtype == np.int64
    expected = np.zeros(34, np.int64)
    expected[[0, 3, 33]] = [1, 3, 1]
    np.testing.assert_array_equal(b, expected)
    np.testing.assert_array_equal(bosw(np.array([], np.int16)), np.zeros(34))
    np.testing.assert_array_equal(bosw(np.full(5, -1)), np.zeros(34))


def test_table_holds_chair_not_the_reverse():
    objs = objects([TABLE, CHAIR], [[0, 0, 0], [0.5, 0, 0]], [1.0, 0.3])
    p = boswp(objs)
    assert p.shape == (34, 34) and p.dtype == np.int64
    assert p[TABLE, CHAIR] == 1
    assert p[CHAIR, TABLE] == 0
    assert p.sum() == 1


def test_both_directions_when_spheres_hold_each_other():
    objs = objects([TABLE, CHAIR], [[0, 0, 0], [0.5, 0, 0]], [1.0, 0.6])
    p = boswp(objs)
    assert p[TABLE, CHAIR] == 1 and p[CHAIR, TABLE] == 1 and p.sum() == 2


def test_same_word_pairs_count_and_self_pairs_never():
    objs = objects([CHAIR, CHAIR, CHAIR], [[0, 0, 0], [0.2, 0, 0], [5, 0, 0]], [0.5, 0.5, 0.5])
    p = boswp(objs)
    assert p[CHAIR, CHAIR] == 2  # (0, 1) and (1, 0); the far chair pairs with nobody
    assert p.sum() == 2
    # a lone object never pairs with itself, whatever its radius
    assert boswp(objects([LAMP], [[0, 0, 0]], [10.0])).sum() == 0
    # two objects at the same centre: both ordered pairs, no self-pairs
    p = boswp(objects([LAMP, CHAIR], [[1, 1, 1], [1, 1, 1]], [0.0, 0.0]))
    assert p[LAMP, CHAIR] == 1 and p[CHAIR, LAMP] == 1 and p.sum() == 2


def test_boundary_inclusive():
    # distance exactly equals the radius (values exact in binary floating point)
    objs = objects([TABLE, CHAIR], [[0, 0, 0], [0.5, 0, 0]], [0.5, 0.25])
    assert boswp(objs)[TABLE, CHAIR] == 1
    objs = objects([TABLE, CHAIR], [[0, 0, 0], [0, 3, 4]], [5.0, 0.25])  # |(0, 3, 4)| = 5
    assert boswp(objs)[TABLE, CHAIR] == 1
    objs = objects([TABLE, CHAIR], [[0, 0, 0], [0, 3, 4]], [np.nextafter(5.0, 0), 0.25])
    assert boswp(objs).sum() == 0


def test_boswp_hand_scene():
    # table (r=1) at origin holds chair A (0.5 away) and lamp (0.9 away), not chair B (1.5)
    # chair A (r=0.6) holds the table (0.5) and the lamp (0.4); chair B (r=0.7) holds lamp (0.6)
    objs = objects(
        [TABLE, CHAIR, CHAIR, LAMP],
        [[0, 0, 0], [0.5, 0, 0], [1.5, 0, 0], [0.9, 0, 0]],
        [1.0, 0.6, 0.7, 0.1],
    )
    expected = np.zeros((34, 34), np.int64)
    expected[TABLE, CHAIR] = 1
    expected[TABLE, LAMP] = 1
    expected[CHAIR, TABLE] = 1
    expected[CHAIR, LAMP] = 2
    np.testing.assert_array_equal(boswp(objs), expected)
    edges = pair_edges(objs)
    np.testing.assert_allclose(
        edges, [[0, 1, 0.5], [0, 3, 0.9], [1, 3, 0.4], [2, 3, 0.6]], atol=1e-12
    )


def test_pair_edges_small_and_shape():
    assert pair_edges(Objects.empty()).shape == (0, 3)
    assert pair_edges(objects([TABLE], [[0, 0, 0]], [1.0])).shape == (0, 3)
    e = pair_edges(objects([TABLE, CHAIR], [[0, 0, 0], [0, 2, 0]], [0.1, 0.1]))
    assert e.shape == (0, 3)
    assert boswp(Objects.empty()).shape == (34, 34)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 8).flatmap(
        lambda m: st.tuples(
            hnp.arrays(np.int16, m, elements=st.integers(0, 33)),
            hnp.arrays(np.float64, (m, 3), elements=st.integers(-4, 4).map(float)),
            hnp.arrays(np.float64, m, elements=st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.0])),
        )
    )
)
def test_boswp_matches_brute_force(data):
    words, centers, radii = data
    objs = objects(words, centers, radii)
    expected = np.zeros((34, 34), np.int64)
    linked = set()
    for a in range(len(words)):
        for b in range(len(words)):
            if a != b and np.linalg.norm(centers[b] - centers[a]) <= radii[a]:
                expected[words[a], words[b]] += 1
                linked.add((min(a, b), max(a, b)))
    np.testing.assert_array_equal(boswp(objs), expected)
    edges = pair_edges(objs)
    assert [(int(a), int(b)) for a, b, _ in edges] == sorted(linked)
    for a, b, d in edges:
        assert d == pytest.approx(np.linalg.norm(centers[int(a)] - centers[int(b)]))
