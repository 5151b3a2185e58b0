"""Clustering labelled points into objects: geometry, parameters, rigid-motion invariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.descriptors import bosw
from semloc.errors import ShapeError
from semloc.io.poses import quat_to_matrix
from semloc.objects import (
    ObjectConfig,
    cluster_objects,
    median_spacing,
    object_geometry,
    resolve_params,
)

METHODS = ["voxel", "kdtree"]


@pytest.fixture
def scene(grid_box):
    """Two separated blobs of word 4, one blob of word 2, a 5-point blob of word 2 (noise),
    and points of no word (-1) that bridge the two word-4 blobs."""
    a = grid_box([0, 0, 0], [0.4, 0.2, 0.1], 0.05)  # 9*5*3 = 135 points
    b = grid_box([2, 0, 0], [0.2, 0.3, 0.1], 0.05)  # 5*7*3 = 105 points
    c = grid_box([0, 2, 0], [0.3, 0.1, 0.2], 0.05)  # 7*3*5 = 105 points
    noise = grid_box([0, -2, 0], [0.2, 0, 0], 0.05)  # 5 points
    bridge = np.column_stack([np.arange(0.2, 1.9, 0.02), np.zeros(85), np.zeros(85)])
    points = np.vstack([b, a, c, noise, bridge])
    words = np.concatenate(
        [
            np.full(len(b), 4),
            np.full(len(a), 4),
            np.full(len(c), 2),
            np.full(5, 2),
            np.full(len(bridge), -1),
        ]
    )
    return points, words


@pytest.mark.parametrize("method", METHODS)
def test_hand_made_clusters(scene, method):
    points, words = scene
    objs, point_object = cluster_objects(points, words, 0.06, 10, method=method)
    assert len(objs) == 3
    # ordered by word, then by first point: word 2 blob, then b (first in the cloud), then a
    np.testing.assert_array_equal(objs.words, [2, 4, 4])
    np.testing.assert_array_equal(objs.counts, [105, 105, 135])
    np.testing.assert_allclose(objs.centers, [[0, 2, 0], [2, 0, 0], [0, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(objs.radii, [0.15, 0.15, 0.2], atol=1e-12)
    assert objs.words.dtype == np.int16 and objs.counts.dtype == np.int64
    # per-point ids
    assert point_object.dtype == np.int64 and point_object.shape == (len(points),)
    np.testing.assert_array_equal(point_object[:105], 1)
    np.testing.assert_array_equal(point_object[105:240], 2)
    np.testing.assert_array_equal(point_object[240:345], 0)
    np.testing.assert_array_equal(point_object[345:], -1)  # noise and no-word points
    np.testing.assert_array_equal(np.bincount(point_object[point_object >= 0]), objs.counts)


@pytest.mark.parametrize("method", METHODS)
def test_same_word_blobs_merge_when_linked(grid_box, method):
    a = grid_box([0, 0, 0], [0.4, 0.2, 0.1], 0.05)
    b = a + np.array([0.45, 0, 0])  # gap 0.05 < distance: one object
    objs, _ = cluster_objects(np.vstack([a, b]), np.zeros(2 * len(a), int), 0.06, 10, method=method)
    assert len(objs) == 1 and objs.counts[0] == 2 * len(a)
    np.testing.assert_allclose(objs.centers[0], [0.225, 0, 0], atol=1e-12)
    np.testing.assert_allclose(objs.radii[0], 0.425, atol=1e-12)


def test_min_points_boundary(grid_box):
    blob = grid_box([0, 0, 0], [0.2, 0.1, 0], 0.05)  # 5*3 = 15 points
    words = np.zeros(len(blob), int)
    assert len(cluster_objects(blob, words, 0.06, 15)[0]) == 1
    assert len(cluster_objects(blob, words, 0.06, 16)[0]) == 0


def test_nothing_labelled():
    objs, po = cluster_objects(np.zeros((4, 3)), np.full(4, -1), 0.1, 1)
    assert len(objs) == 0 and objs.centers.shape == (0, 3)
    np.testing.assert_array_equal(po, -1)


def test_shape_errors():
    with pytest.raises(ShapeError, match="points"):
        cluster_objects(np.zeros((4, 2)), np.zeros(4, int), 0.1, 1)
    with pytest.raises(ShapeError, match="words"):
        cluster_objects(np.zeros((4, 3)), np.zeros(3, int), 0.1, 1)


def test_geometry_of_a_box(grid_box):
    pts = grid_box([1, -2, 0.5], [0.6, 0.4, 0.2], 0.02)
    objs = object_geometry(pts, np.zeros(len(pts), int), np.array([5]))
    np.testing.assert_allclose(objs.centers[0], [1, -2, 0.5], atol=1e-9)
    np.testing.assert_allclose(objs.radii[0], 0.3, atol=1e-9)
    assert objs.counts[0] == len(pts)
    assert objs.words[0] == 5


def test_box_centre_is_extent_middle_under_uneven_density():
    # x sampled densely in its left half: the mean moves left, the centre does not
    x = np.concatenate([np.linspace(0, 0.5, 51), np.linspace(0.6, 1.0, 5)])
    y = np.linspace(0, 0.4, 5)
    z = np.linspace(0, 0.2, 3)
    pts = np.stack(np.meshgrid(x, y, z, indexing="ij"), -1).reshape(-1, 3)
    assert pts[:, 0].mean() < 0.4
    objs = object_geometry(pts, np.zeros(len(pts), int), np.array([0]))
    np.testing.assert_allclose(objs.centers[0], [0.5, 0.2, 0.1], atol=1e-9)
    np.testing.assert_allclose(objs.radii[0], 0.5, atol=1e-9)


def test_geometry_is_extent_middle_not_mean():
    # a segment sampled densely at one end: mean is near the dense end, centre is the midpoint
    t = np.concatenate([np.linspace(0, 1, 11), np.linspace(0, 0.1, 200)])
    direction = np.array([1.0, 2.0, 2.0]) / 3.0
    pts = np.array([3.0, 0, 0]) + t[:, None] * direction * 3.0  # length 3
    objs = object_geometry(pts, np.zeros(len(pts), int), np.array([0]))
    np.testing.assert_allclose(objs.centers[0], [3, 0, 0] + direction * 1.5, atol=1e-9)
    np.testing.assert_allclose(objs.radii[0], 1.5, atol=1e-9)


def test_geometry_of_a_rotated_box(grid_box):
    # principal axes, not the cloud's: a rotated box keeps its radius (half its longest side)
    r = quat_to_matrix([0.1, 0.3, 0.5, 0.8])
    pts = grid_box([0, 0, 0], [0.8, 0.4, 0.2], 0.04) @ r.T + [1, 2, 3]
    objs = object_geometry(pts, np.zeros(len(pts), int), np.array([0]))
    np.testing.assert_allclose(objs.centers[0], [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(objs.radii[0], 0.4, atol=1e-9)


def test_geometry_several_objects_and_unassigned():
    pts = np.array([[0, 0, 0], [2, 0, 0], [9, 9, 9], [10, 0, 0], [10, 4, 0], [10, 1, 0]], float)
    po = np.array([0, 0, -1, 1, 1, 1])
    objs = object_geometry(pts, po, np.array([3, 7]))
    np.testing.assert_allclose(objs.centers, [[1, 0, 0], [10, 2, 0]], atol=1e-12)
    np.testing.assert_allclose(objs.radii, [1, 2], atol=1e-12)
    np.testing.assert_array_equal(objs.counts, [2, 3])
    np.testing.assert_array_equal(objs.words, [3, 7])


def test_word_counts():
    c = bosw(np.array([-1, 0, 0, 33, 5, -1, 5, 5]))
    assert c.shape == (34,) and c.dtype == np.int64
    assert c[0] == 2 and c[5] == 3 and c[33] == 1 and c.sum() == 6


def test_voxel_and_kdtree_agree(grid_box):
    rng = np.random.default_rng(7)
    parts, words = [], []
    for k in range(12):
        centre = [(k % 4) * 1.5, (k // 4) * 1.5, rng.uniform(0, 1)]
        size = rng.uniform(0.1, 0.5, 3)
        pts = grid_box(centre, size, 0.04)
        parts.append(pts + rng.uniform(-0.004, 0.004, pts.shape))
        words.append(np.full(len(pts), rng.integers(0, 3)))
    points, words = np.vstack(parts), np.concatenate(words)
    perm = rng.permutation(len(points))
    points, words = points[perm], words[perm]
    a, pa = cluster_objects(points, words, 0.06, 10, method="voxel")
    b, pb = cluster_objects(points, words, 0.06, 10, method="kdtree")
    assert len(a) == len(b) == 12
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.words, b.words)
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_allclose(a.centers, b.centers)
    np.testing.assert_allclose(a.radii, b.radii)


def test_voxel_links_more_than_kdtree_within_2sqrt3_distance():
    # two points 1.8 * distance apart in touching voxels: voxel links them, kdtree does not
    pts = np.array([[0.01, 0.05, 0.05], [0.19, 0.05, 0.05]])
    w = np.zeros(2, int)
    assert len(cluster_objects(pts, w, 0.1, 2, method="voxel")[0]) == 1
    assert len(cluster_objects(pts, w, 0.1, 2, method="kdtree")[0]) == 0
    # 3.5 * distance apart: never linked
    far = np.array([[0.0, 0, 0], [0.35, 0, 0]])
    assert len(cluster_objects(far, w, 0.1, 2, method="voxel")[0]) == 0


def test_median_spacing_regular_grid(grid_box):
    grid = grid_box([0, 0, 0], [0.49, 0.49, 0], 0.01)  # 50 x 50 = 2500 points
    assert len(grid) == 2500
    assert median_spacing(grid) == pytest.approx(0.01, rel=1e-6)  # N <= sample: exact
    assert median_spacing(grid, sample=300) == pytest.approx(0.01, rel=1e-6)  # N > sample
    assert median_spacing(grid * 3, sample=300, seed=5) == pytest.approx(0.03, rel=1e-6)


def test_median_spacing_samples_whole_cubes(grid_box):
    # 300 points at spacing 0.01 in one 0.25 m cube, 300 at spacing 0.05 in three far
    # cubes: the exact median lies between; a sample of 100 points draws one whole cube
    fine = grid_box([0.1, 0.1, 0.1], [0.14, 0.19, 0.04], 0.01)[:300]
    coarse = grid_box([5.1, 5.1, 5.1], [0.2, 0.2, 0.2], 0.05)[:100]
    coarse = np.vstack([coarse + np.array([0, 0, 10 * k]) for k in range(3)])
    pts = np.vstack([fine, coarse])
    exact = median_spacing(pts)
    assert 0.01 < exact <= 0.05 and exact != pytest.approx(0.01)
    estimates = {round(median_spacing(pts, sample=100, seed=s), 6) for s in range(6)}
    assert estimates <= {0.01, 0.05}
    assert 0.01 in estimates


def test_median_spacing_small_inputs():
    assert median_spacing(np.zeros((1, 3))) == 0.0
    assert median_spacing(np.array([[0, 0, 0], [0, 0, 0.5]])) == 0.5
    with pytest.raises(ShapeError):
        median_spacing(np.zeros((5, 2)))


def test_median_spacing_sampled_large_cloud():
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(200), np.arange(200), indexing="ij"), -1).reshape(-1, 2)
    pts = np.column_stack([g * 0.02, rng.normal(0, 1e-6, len(g))])  # 40000 > sample=20000
    assert median_spacing(pts) == pytest.approx(0.02, rel=1e-3)


@pytest.mark.parametrize(
    "spacing,distance,min_points",
    [
        (0.01, 0.025, 100),  # 2.5 * 0.01, 0.01 m^2 / 0.01^2
        (0.004, 0.02, 625),  # 2.5 * 0.004 = 0.01 -> clamped up to 0.02
        (0.1, 0.10, 10),  # 0.25 -> clamped down to 0.10; 1 point -> floor of 10
    ],
)
def test_resolve_params_clamps(grid_box, spacing, distance, min_points):
    pts = grid_box([0, 0, 0], [spacing * 20, spacing * 20, 0], spacing)
    d, m, s = resolve_params(pts, ObjectConfig())
    assert s == pytest.approx(spacing, rel=1e-6)
    assert d == pytest.approx(distance, rel=1e-6)
    assert m == min_points


def test_resolve_params_explicit_values_win(grid_box):
    pts = grid_box([0, 0, 0], [0.2, 0.2, 0], 0.01)
    cfg = ObjectConfig(distance=0.3, min_points=7)
    assert resolve_params(pts, cfg) == (0.3, 7, pytest.approx(0.01))
    cfg = ObjectConfig(
        distance_factor=4, min_distance=0.0, max_distance=1.0, min_area=0.02, min_points_floor=1
    )
    d, m, _ = resolve_params(pts, cfg)
    assert d == pytest.approx(0.04) and m == 200
    assert ObjectConfig().to_json()["method"] == "voxel"


# ---------------------------------------------------------------- rigid motion (property)

SIZES = [(7, 5, 3), (3, 7, 5), (5, 3, 7), (8, 4, 2), (6, 2, 4)]  # distinct -> unique axes


@st.composite
def motions(draw):
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-2:
        q = np.array([0.0, 0, 0, 1])
    t = np.array(draw(st.lists(st.floats(-20, 20), min_size=3, max_size=3)))
    return quat_to_matrix(q), t


@st.composite
def layouts(draw):
    n = draw(st.integers(1, 5))
    objs = []
    for k in range(n):
        word = draw(st.integers(0, 2))
        size = draw(st.sampled_from(SIZES))
        jitter = draw(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3))
        centre = np.array([k * 2.0, 0, 0]) + jitter  # gaps >= 0.6 m
        objs.append((word, size, centre))
    return objs


def _layout_cloud(grid_box, layout, spacing=0.05):
    pts, words = [], []
    for word, size, centre in layout:
        box = grid_box(centre, [(s - 1) * spacing for s in size], spacing)
        pts.append(box)
        words.append(np.full(len(box), word))
    return np.vstack(pts), np.concatenate(words)


def _check_motion(points, words, r, t, method, distance):
    a, pa = cluster_objects(points, words, distance, 10, method=method)
    b, pb = cluster_objects(points @ r.T + t, words, distance, 10, method=method)
    assert len(a) == len(b)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.words, b.words)
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_allclose(b.radii, a.radii, atol=1e-9)
    np.testing.assert_allclose(b.centers, a.centers @ r.T + t, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(layout=layouts(), motion=motions())
def test_rigid_motion_kdtree(grid_box, layout, motion):
    points, words = _layout_cloud(grid_box, layout)
    _check_motion(points, words, *motion, method="kdtree", distance=0.06)


@settings(max_examples=40, deadline=None)
@given(layout=layouts(), motion=motions())
def test_rigid_motion_voxel(grid_box, layout, motion):
    # gaps between objects (>= 0.6 m) exceed 4 * distance (0.4 m)
    points, words = _layout_cloud(grid_box, layout)
    _check_motion(points, words, *motion, method="voxel", distance=0.06)
    a, _ = cluster_objects(points, words, 0.06, 10, method="voxel")
    assert len(a) == len(layout)
    np.testing.assert_allclose(
        a.radii,
        [(max(s) - 1) * 0.05 / 2 for _, s, _ in sorted(layout, key=lambda o: o[0])],
        atol=1e-9,
    )
