"""The k-NN CRF on toy clouds: an isolated error is corrected, a boundary stays sharp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.errors import InputError, ShapeError
from semloc.regularise.crf import (
    CrfConfig,
    crf_regularise,
    estimate_normals,
    from_per_observation,
    geometric_segments,
    knn,
    mean_field,
    per_observation_log,
)

C = 37


def grid_plane(n=20, spacing=0.02):
    """(n*n, 3) points of a square grid in the z = 0 plane."""
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing, indexing="ij")
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])


def fused(labels, confidence=0.8, observations=10):
    """Fused probabilities of ``observations`` frames that each gave ``confidence`` to the
    point's label (0-based class) and spread the rest evenly."""
    per = np.full((len(labels), C), (1 - confidence) / (C - 1))
    per[np.arange(len(labels)), labels] = confidence
    p = per**observations
    p /= p.sum(axis=1, keepdims=True)
    return p.astype(np.float32), np.full(len(labels), observations, np.int32)


def test_isolated_mislabel_inside_a_uniform_surface_is_corrected():
    pts = grid_plane()
    labels = np.zeros(len(pts), int)  # wall everywhere ...
    odd = 10 * 20 + 10
    labels[odd] = 4  # ... but one point says chair
    probs, counts = fused(labels)
    colors = np.full((len(pts), 3), 200, np.uint8)
    out, facts = crf_regularise(pts, probs, counts, colors)
    assert probs[odd].argmax() == 4  # the fusion's label was wrong
    assert out[odd].argmax() == 0
    assert (out.argmax(axis=1) == 0).all()
    assert facts["changed"] == 1
    np.testing.assert_allclose(out.sum(axis=1), 1, rtol=1e-5)


def test_boundary_between_two_classes_stays_sharp():
    # a floor (z = 0, grey) meets a wall (x = 0.4, white) at a right angle
    floor = grid_plane(20)
    wall = grid_plane(20)[:, [2, 1, 0]] + [0.4, 0, 0.02]
    pts = np.vstack([floor, wall])
    labels = np.r_[np.full(len(floor), 1), np.zeros(len(wall), int)]
    probs, counts = fused(labels)
    colors = np.vstack([np.full((len(floor), 3), 90), np.full((len(wall), 3), 230)])
    out, facts = crf_regularise(pts, probs, counts, colors.astype(np.uint8))
    assert (out.argmax(axis=1) == labels).all()
    assert facts["changed"] == 0


def test_boundary_within_one_plane_kept_by_colour():
    pts = grid_plane(30)
    left = pts[:, 0] < 0.3
    labels = np.where(left, 6, 13)  # table | desk, meeting along a line
    probs, counts = fused(labels)
    colors = np.where(left[:, None], 60, 220).repeat(3, axis=1).astype(np.uint8)
    out, _ = crf_regularise(pts, probs, counts, colors)
    assert (out.argmax(axis=1) == labels).all()


def test_unobserved_points_are_returned_unchanged():
    pts = grid_plane(10)
    probs, counts = fused(np.zeros(len(pts), int))
    counts[:5] = 0
    probs[:5] = 1.0 / C
    out, _ = crf_regularise(pts, probs, counts)
    np.testing.assert_array_equal(out[:5], probs[:5])


def test_mean_field_hand_computed_two_points():
    # two points, two classes, one neighbour each with weight w: one update from
    # Q = softmax(u) gives log Q_i = u_i + w Q_j (up to a constant)
    u = np.log(np.array([[0.9, 0.1], [0.3, 0.7]], np.float32))
    w = np.array([[0.5], [0.5]], np.float32)
    nb = np.array([[1], [0]])
    got, facts = mean_field(u, w, nb, np.array([True, True]), 1, 0.0)
    q = np.exp(u) / np.exp(u).sum(axis=1, keepdims=True)
    want = u + 0.5 * q[[1, 0]]
    assert facts == {"active": 2, "iterations": 1}
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_per_observation_round_trip():
    probs, counts = fused(np.array([0, 3, 5]), 0.6, 7)
    back = from_per_observation(per_observation_log(probs, counts), counts)
    np.testing.assert_allclose(back, probs, atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_rigid_motion_leaves_the_result_unchanged(seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1, (200, 3))
    probs = rng.dirichlet(np.ones(C), 200).astype(np.float32)
    counts = rng.integers(0, 5, 200)
    colors = rng.integers(0, 255, (200, 3)).astype(np.uint8)
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    R = Rotation.random(random_state=seed).as_matrix()
    # given normals (estimated ones come from an axis-aligned grid of cubes)
    a, _ = crf_regularise(pts, probs, counts, colors, normals)
    b, _ = crf_regularise(pts @ R.T + [1, -2, 3], probs, counts, colors, normals @ R.T)
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_normals_of_a_plane():
    pts = grid_plane(12)
    n = estimate_normals(pts, 0.08)
    np.testing.assert_allclose(np.abs(n[:, 2]), 1, atol=1e-6)


def test_knn_of_a_tiny_cloud_pads_with_itself():
    d, idx = knn(np.array([[0, 0, 0], [1, 0, 0.0]]), 3)
    assert idx.shape == (2, 3)
    assert idx[0, 0] == 1 and d[0, 0] == pytest.approx(1)
    assert (idx[0, 1:] == 0).all()


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"k": 0}, "k"),
        ({"iterations": -1}, "iterations"),
        ({"theta_color": 0}, "theta_color"),
        ({"w_app": -1}, "w_app"),
        ({"unary_weight": float("nan")}, "unary_weight"),
        ({"active_min": 1.5}, "active_min"),
        ({"tolerance": 1.0}, "tolerance"),
        ({"tolerance": "x"}, "tolerance"),
        ({"w_segment": -1}, "w_segment"),
        ({"segment_normal": 1.5}, "segment_normal"),
        ({"segment_color": 0}, "segment_color"),
        ({"segment_min_points": 1}, "segment_min_points"),
    ],
)
def test_parameter_validation_one_line(kw, word):
    with pytest.raises(InputError) as exc:
        CrfConfig(**kw)
    msg = str(exc.value)
    assert word in msg and "\n" not in msg


def test_shapes_checked():
    with pytest.raises(ShapeError):
        crf_regularise(np.zeros((4, 3)), np.zeros((3, C)), np.zeros(4))


def test_mean_field_segment_term_hand_computed():
    # three points of one segment, no k-NN weight: one update from Q = softmax(u) gives
    # log Q_i = u_i + w_s * (sum of the other two Q) / 2
    u = np.log(np.array([[0.9, 0.1], [0.6, 0.4], [0.2, 0.8]], np.float32))
    w = np.zeros((3, 1), np.float32)
    nb = np.array([[1], [2], [0]])
    seg = np.array([0, 0, 0])
    got, _ = mean_field(u, w, nb, np.ones(3, bool), 1, 0.0, None, seg, 3.0)
    q = np.exp(u) / np.exp(u).sum(axis=1, keepdims=True)
    want = u + 3.0 * (q.sum(axis=0) - q) / 2
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # a point outside any segment (-1) gets no segment message
    got, _ = mean_field(u, w, nb, np.ones(3, bool), 1, 0.0, None, np.array([0, 0, -1]), 3.0)
    np.testing.assert_allclose(got[2], u[2], rtol=1e-6)
    np.testing.assert_allclose(got[0], u[0] + 3.0 * q[1], rtol=1e-6)


def test_geometric_segments_split_by_colour_and_fold():
    floor = grid_plane(20)
    wall = grid_plane(20)[:, [2, 1, 0]] + [0.4, 0, 0.02]
    pts = np.vstack([floor, wall]).astype(np.float32)
    colors = np.full((len(pts), 3), 150, np.uint8)
    colors[: len(floor)][floor[:, 0] < 0.2] = 40  # half of the floor is dark
    dist, nb = knn(pts, 8)
    normals = estimate_normals(pts, 0.08)
    members = np.ones(len(pts), bool)
    members[-5:] = False
    seg = geometric_segments(dist, nb, normals, colors, members, 0.02, CrfConfig())
    dark = np.zeros(len(pts), bool)
    dark[: len(floor)] = floor[:, 0] < 0.2
    light = ~dark
    light[len(floor) :] = False
    parts = [dark, light, np.r_[np.zeros(len(floor), bool), members[len(floor) :]]]
    ids = [np.unique(seg[p]) for p in parts]
    assert all(len(i) == 1 and i[0] >= 0 for i in ids)  # each part is one segment ...
    assert len({int(i[0]) for i in ids}) == 3  # ... of its own
    assert (seg[-5:] == -1).all()  # non-members are in none


def test_segment_term_corrects_an_unsure_patch_the_neighbours_keep():
    # a uniform surface; a 10 x 10 patch whose frames slightly prefer chair over wall
    pts = grid_plane(20)
    patch = (np.abs(pts[:, 0] - 0.19) < 0.095) & (np.abs(pts[:, 1] - 0.19) < 0.095)
    per = np.full((len(pts), C), 0.2 / (C - 1))
    per[:, 0] = 0.8
    per[patch] = 0.2 / (C - 2)
    per[patch, 4], per[patch, 0] = 0.45, 0.35
    probs = from_per_observation(np.log(per), np.full(len(pts), 10))
    counts = np.full(len(pts), 10, np.int32)
    colors = np.full((len(pts), 3), 200, np.uint8)
    assert patch.sum() == 100 and (probs[patch].argmax(axis=1) == 4).all()
    plain, _ = crf_regularise(pts, probs, counts, colors, config=CrfConfig(w_segment=0.0))
    assert (plain[patch].argmax(axis=1) == 4).sum() > 25  # the neighbours keep the core
    out, facts = crf_regularise(pts, probs, counts, colors)  # w_segment 6 by default
    assert (out.argmax(axis=1) == 0).all()  # the segment (the whole surface) votes wall
    assert facts["segments"] == 1


def test_early_stop_once_no_label_changes():
    pts = grid_plane()
    labels = np.zeros(len(pts), int)
    labels[210] = 4
    probs, counts = fused(labels)
    colors = np.full((len(pts), 3), 200, np.uint8)
    full, f_full = crf_regularise(pts, probs, counts, colors, config=CrfConfig(tolerance=None))
    early, f_early = crf_regularise(pts, probs, counts, colors, config=CrfConfig(tolerance=0.0))
    assert f_full["iterations"] == 8
    assert 2 <= f_early["iterations"] < 8  # the label flips in the first update, then rests
    np.testing.assert_array_equal(early.argmax(axis=1), full.argmax(axis=1))
