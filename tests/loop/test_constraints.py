"""Loop constraints: the adjoint, and information matrices from an alignment."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.geometry import rigid, so3_exp, transform
from semloc.loop.constraints import (
    InformationConfig,
    adjoint,
    alignment_information,
    alignment_jacobian,
    left_to_right,
    skew,
)
from semloc.matching.icp import LabelledCloud


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rigid(so3_exp(rng.normal(0, 0.8, 3)), rng.normal(0, 2, 3))


def test_adjoint_moves_a_perturbation_across_the_pose():
    gtsam = pytest.importorskip("gtsam")
    T = _pose(1)
    xi = np.array([0.01, -0.02, 0.03, 0.1, -0.05, 0.2])  # rotation, translation
    left = gtsam.Pose3.Expmap(adjoint(T) @ xi).matrix()
    right = T @ gtsam.Pose3.Expmap(xi).matrix() @ np.linalg.inv(T)
    np.testing.assert_allclose(left, right, atol=1e-12)


def test_adjoint_by_hand():
    # a pure translation t: Ad = [[I, 0], [t^, I]]
    t = np.array([1.0, 2.0, 3.0])
    A = adjoint(rigid(np.eye(3), t))
    np.testing.assert_allclose(A[:3, :3], np.eye(3))
    np.testing.assert_allclose(A[3:, :3], skew(t))
    np.testing.assert_allclose(A[:3, 3:], 0)
    assert skew(t) @ np.array([0.0, 0, 1]) == pytest.approx(np.cross(t, [0, 0, 1]))


def test_left_to_right_keeps_the_cost():
    # the same motion written on the left (delta) or the right (xi = Ad(T^-1) delta)
    # costs the same: delta' H delta = xi' H' xi
    T = _pose(2)
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    H = M @ M.T
    Hr = left_to_right(H, T)
    for _ in range(5):
        delta = rng.normal(size=6)
        xi = np.linalg.solve(adjoint(T), delta)
        assert delta @ H @ delta == pytest.approx(xi @ Hr @ xi, rel=1e-9)


def test_jacobian_rows_by_hand():
    J = alignment_jacobian(np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]]))
    np.testing.assert_allclose(J, [[0, 0, 1, 0, 1, 0]])  # x cross n = z; then n


def test_information_of_a_room_alignment(box_room):
    pts, labs = box_room(0, 0.03)
    T = _pose(3)
    src = LabelledCloud(pts, labs)  # the same room seen from the query's anchor
    dst = LabelledCloud(transform(T, pts), labs)
    cfg = InformationConfig()
    info, pairs, rms = alignment_information(src, dst, T, cfg)
    assert pairs > 1000 and rms < 0.01
    np.testing.assert_allclose(info, info.T)
    assert np.linalg.eigvalsh(info).min() > 0
    # never more certain than the floor: std per axis >= floor
    std = np.sqrt(np.diag(np.linalg.inv(info)))
    assert (std[:3] >= np.radians(cfg.floor_deg) * 0.999).all()
    assert (std[3:] >= cfg.floor_m * 0.999).all()
    assert (std[3:] < 0.1).all()  # a room pins every direction


def test_a_floor_alone_leaves_sliding_unobserved(box_room):
    pts, labs = box_room(0, 0.03)
    floor = labs == 2
    T = np.eye(4)
    cloud = LabelledCloud(pts[floor], labs[floor])
    info, pairs, _ = alignment_information(cloud, cloud, T)
    cov = np.linalg.inv(info)
    std_t = np.sqrt(np.diag(cov)[3:])
    assert pairs > 1000
    assert std_t[2] < 0.03  # height is pinned by the plane
    # sliding along the floor is not (only the normals' noise says anything about it)
    assert std_t[0] > 3 * std_t[2] and std_t[1] > 3 * std_t[2]


def test_no_overlap_means_almost_no_information(box_room):
    pts, labs = box_room(0, 0.03)
    a = LabelledCloud(pts, labs)
    b = LabelledCloud(pts + np.array([50.0, 0, 0]), labs)
    info, pairs, rms = alignment_information(a, b, np.eye(4))
    assert pairs == 0 and np.isnan(rms)
    std = np.sqrt(np.diag(np.linalg.inv(info)))
    assert (std[3:] > 0.5).all()
