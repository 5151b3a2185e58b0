"""The object graph, graph matching and the colour statistics of objects."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.color import color_histogram, object_colors, rgb_to_lab
from semloc.descriptors.graph import estimate_up, node_signatures, object_graph
from semloc.geometry import rigid, so3_exp, transform
from semloc.matching.graph import match_graphs, node_similarity
from semloc.types import Objects


def _layout(seed: int = 0, n: int = 14) -> Objects:
    """A room's worth of objects: words from a few kinds, spread over 5 x 4 m."""
    rng = np.random.default_rng(seed)
    words = rng.integers(0, 6, n).astype(np.int16)
    centers = np.column_stack(
        [rng.uniform(0, 5, n), rng.uniform(0, 4, n), rng.uniform(0.2, 1.5, n)]
    )
    extents = np.sort(rng.uniform(0.2, 1.5, (n, 3)), axis=1)[:, ::-1]
    return Objects(words, centers, extents[:, 0] / 2, np.full(n, 500), extents=extents)


def _moved(o: Objects, T: np.ndarray, perm: np.ndarray) -> Objects:
    return Objects(
        o.words[perm], transform(T, o.centers)[perm], o.radii[perm], o.counts[perm],
        extents=o.extents[perm],
    )  # fmt: skip


def test_graph_links_hand_computed():
    o = Objects(
        np.array([0, 1, 2], np.int16),
        np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [5.0, 0.0, 0.0]]),
        np.array([0.5, 0.25, 0.5]),
        np.array([10, 10, 10]),
    )
    g = object_graph(o, radius=3.0)
    assert g.links.tolist() == [[0, 1]]  # object 2 is 4+ m from both
    assert g.distance[0] == pytest.approx(np.sqrt(2))
    assert g.elevation[0] == pytest.approx(np.pi / 4)
    assert g.size_ratio[0] == pytest.approx(np.log(2))
    # "up" along x instead: the link rises at 45 degrees along x too
    assert object_graph(o, np.array([1.0, 0, 0])).elevation[0] == pytest.approx(np.pi / 4)
    sig = node_signatures(o)
    assert sig.shape == (3, 34 * 6)
    assert np.count_nonzero(sig[0]) == 1 and np.count_nonzero(sig[2]) == 0
    np.testing.assert_allclose(np.linalg.norm(sig[:2], axis=1), 1.0)


@given(st.integers(0, 10_000))
def test_graph_is_invariant_to_a_rigid_motion(seed):
    """Rotating about gravity and shifting a scan (and reordering its objects) changes no
    link feature and no similarity; the correspondences are the true ones."""
    rng = np.random.default_rng(seed)
    o = _layout(seed)
    T = rigid(so3_exp(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])), rng.normal(size=3))
    perm = rng.permutation(len(o))
    m = _moved(o, T, perm)
    g0, g1 = object_graph(o), object_graph(m)
    assert sorted(np.round(g0.distance, 9)) == sorted(np.round(g1.distance, 9))
    assert sorted(np.round(np.abs(g0.elevation), 9)) == sorted(np.round(np.abs(g1.elevation), 9))
    a = match_graphs(o, o)
    b = match_graphs(m, o)
    assert b.similarity == pytest.approx(a.similarity)
    for qi, cj in b.pairs:  # object qi of m is object perm[qi] of o
        assert perm[qi] == cj
    assert len(b.pairs) >= len(o) - 2  # nearly every object is matched


def test_self_similarity_is_high_and_twin_low():
    """Same furniture in another layout (a twin) scores far below the room itself."""
    o = _layout(1)
    rng = np.random.default_rng(5)
    twin = Objects(
        o.words, o.centers[rng.permutation(len(o))], o.radii, o.counts, extents=o.extents
    )
    own = match_graphs(o, o).similarity
    other = match_graphs(o, twin).similarity
    assert own > 0.9 and other < 0.5 * own


def test_known_correspondences_with_outliers():
    """Four objects kept, two moved 3.6 m together: the kept four are found, the moved
    two (consistent only with each other) are not."""
    o = _layout(2, n=6)
    q = Objects(
        o.words.copy(), o.centers.copy(), o.radii.copy(), o.counts.copy(), extents=o.extents.copy()
    )
    q.centers[4:] += [3.0, -2.0, 0.0]  # two objects moved across the room
    m = match_graphs(q, o)
    found = {tuple(p) for p in m.pairs.tolist()}
    assert {(0, 0), (1, 1), (2, 2), (3, 3)} <= found
    assert (4, 4) not in found and (5, 5) not in found  # inconsistent with the majority


def test_node_similarity_needs_the_same_word():
    o = _layout(3, n=5)
    other = Objects((o.words + 1) % 6, o.centers, o.radii, o.counts, extents=o.extents)
    s = node_similarity(o, other)
    same = o.words[:, None] == other.words[None, :]
    assert np.all(s[~same] == 0) and np.all(s <= 1.0)


def test_empty_graphs():
    e = Objects.empty()
    assert match_graphs(e, _layout()).similarity == 0.0
    assert len(object_graph(e)) == 0


def test_color_conversion_hand_values():
    lab = rgb_to_lab(np.array([[255, 255, 255], [0, 0, 0], [255, 0, 0]], np.uint8))
    np.testing.assert_allclose(lab[0], [100.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(lab[1], [0.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(lab[2], [53.24, 80.09, 67.20], atol=0.05)  # sRGB red
    h = color_histogram(lab)
    np.testing.assert_allclose(h[0], 1 / 8)  # white: grey, spread evenly
    assert h[2].argmax() == 0 and h[2].sum() == 1.0  # red: hue angle 40 degrees


def test_object_colors_average_per_object():
    rgb = np.array([[255, 0, 0], [255, 0, 0], [0, 0, 0], [10, 10, 10]], np.uint8)
    mean, hist = object_colors(rgb, np.array([0, 0, 1, -1]), 2)
    np.testing.assert_allclose(mean[0], rgb_to_lab(rgb[:1])[0])
    np.testing.assert_allclose(hist.sum(axis=1), 1.0)


@given(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4))
def test_estimate_up_from_a_tilted_floor(ax, ay):
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 4, 2000), rng.uniform(0, 3, 2000), np.zeros(2000)])
    rest = np.column_stack(
        [rng.uniform(0, 4, 500), rng.uniform(0, 3, 500), rng.uniform(0.1, 2, 500)]
    )
    R = so3_exp(np.array([ax, ay, 0.0]))
    pts = np.vstack([floor, rest]) @ R.T
    is_floor = np.r_[np.ones(2000, bool), np.zeros(500, bool)]
    up = estimate_up(pts, is_floor)
    np.testing.assert_allclose(up, R[:, 2], atol=1e-6)
    assert estimate_up(pts[:10], is_floor[:10]) is None  # too few floor points


@given(st.integers(0, 500))
def test_a_query_prepared_once_matches_every_candidate_as_alone(seed):
    """One query matched against several candidates with its side kept in ``prepared``
    (signatures, sizes, heights, distances computed once): the same pairs and the same
    similarity, bit for bit, as each match computed alone, including a candidate with
    radii only (no extents)."""
    q = _layout(seed)
    rng = np.random.default_rng(seed)
    cands = [_layout(seed + 1 + k, n=int(rng.integers(3, 16))) for k in range(3)]
    c = cands[0]
    cands.append(Objects(c.words, c.centers, c.radii, c.counts))  # radii only
    up = np.array([0.0, 0.1, 1.0])
    prepared: dict = {}
    for c in cands:
        kept = match_graphs(q, c, up_query=up, prepared=prepared)
        alone = match_graphs(q, c, up_query=up)
        np.testing.assert_array_equal(kept.pairs, alone.pairs)
        np.testing.assert_array_equal(kept.weights, alone.weights)
        assert kept.similarity == alone.similarity
    assert "nodes" in {k[0] for k in prepared}
    # another up: the query's links are computed again, not taken from the first up
    other = match_graphs(q, cands[0], up_query=np.array([0.0, 0.0, 1.0]), prepared=prepared)
    alone = match_graphs(q, cands[0], up_query=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(other.pairs, alone.pairs)
    assert other.similarity == alone.similarity
