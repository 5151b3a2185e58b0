"""ICP refinement and the rigid-geometry helpers it stands on."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.errors import ShapeError
from semloc.geometry import (
    estimate_normals,
    kabsch,
    pose_error,
    rigid,
    rotation_angle,
    rotation_between,
    so3_exp,
    transform,
    voxel_indices,
)
from semloc.matching.icp import IcpConfig, LabelledCloud, icp


def test_rigid_helpers_hand_computed():
    R = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    assert rotation_angle(R) == pytest.approx(np.pi / 2)
    T = rigid(R, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(transform(T, np.array([[1.0, 0.0, 0.0]])), [[1.0, 3.0, 3.0]])
    rot, tr = pose_error(T, rigid(np.eye(3), np.array([1.0, 2.0, 3.0])))
    assert rot == pytest.approx(90.0) and tr == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(
        rotation_between([0, 0, 1], [0, 1, 0]) @ [0, 0, 1], [0, 1, 0], atol=1e-12
    )
    np.testing.assert_allclose(
        rotation_between([0, 0, 1], [0, 0, -1]) @ [0, 0, 1], [0, 0, -1], atol=1e-12
    )


@given(st.integers(0, 10_000))
def test_kabsch_recovers_a_random_motion(seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(6, 3))
    T = rigid(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    q = transform(T, p)
    np.testing.assert_allclose(kabsch(p, q), T, atol=1e-9)


def test_kabsch_checks_shapes():
    with pytest.raises(ShapeError, match=r"expected shape \(4, 3\), found \(3, 3\)"):
        kabsch(np.zeros((4, 3)), np.zeros((3, 3)))


def test_voxel_indices_keep_one_point_per_voxel():
    pts = np.array([[0.01, 0.01, 0.01], [0.02, 0.03, 0.04], [0.11, 0.0, 0.0], [0.0, 0.0, -0.01]])
    assert voxel_indices(pts, 0.1).tolist() == [0, 2, 3]
    assert voxel_indices(np.empty((0, 3)), 0.1).size == 0


def test_normals_of_a_plane_are_its_normal():
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), -1).reshape(-1, 2) * 0.1
    pts = np.column_stack([g, np.zeros(len(g))])
    n = estimate_normals(pts, 8)
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0, atol=1e-9)


def test_normals_of_no_query_points_are_empty():
    from semloc.geometry.normals import numpy_only

    pts = np.random.default_rng(0).normal(size=(20, 3))
    assert estimate_normals(pts, 12, at=np.zeros((0, 3))).shape == (0, 3)
    with numpy_only():
        assert estimate_normals(pts, 12, at=np.zeros((0, 3))).shape == (0, 3)


@given(st.integers(0, 10_000), st.sampled_from([3, 8, 12]))
def test_compiled_normals_equal_the_numpy_ones_up_to_sign(seed, k):
    """The PCA kernel and batched numpy solve the same 3 x 3 eigenproblems."""
    from semloc.geometry.normals import _KERNELS, numpy_only

    if _KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(60, 3)) * [1.0, 1.0, 0.05]
    at = pts[rng.choice(60, 17, replace=False)]
    got = estimate_normals(pts, k, at=at)
    with numpy_only():
        want = estimate_normals(pts, k, at=at)
    sign = np.sign((got * want).sum(axis=1))[:, None]
    np.testing.assert_allclose(got * sign, want, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)


def test_normal_equations_hand_computed():
    """Two pairs, normal z: r = (0.01, -0.05); Huber 0.02 weighs the second 0.4.
    J = [x x n, n]: x = (1, 0, 0) gives (0, -1, 0, 0, 0, 1), x = (0, 2, 0) gives
    (2, 0, 0, 0, 0, 1)."""
    from semloc.matching.icp import _KERNELS, _normal_equations, numpy_step

    x = np.array([[1.0, 0.0, 0.01], [0.0, 2.0, -0.05]])
    q = np.zeros((2, 3))
    q[1, 1] = 2.0
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    up = np.array([0.0, 0.0, 1.0])
    J = np.array([[0.0, -1, 0, 0, 0, 1], [2.0, 0, 0, 0, 0, 1]])
    w = np.array([1.0, 0.4])
    r = np.array([0.01, -0.05])
    paths = [numpy_step] + ([] if _KERNELS.get() is None else [None])
    for path in paths:
        if path is None:
            A, b = _normal_equations(x, q, n, 0.02, 6, up)
            A4, b4 = _normal_equations(x, q, n, 0.02, 4, up)
        else:
            with path():
                A, b = _normal_equations(x, q, n, 0.02, 6, up)
                A4, b4 = _normal_equations(x, q, n, 0.02, 4, up)
        np.testing.assert_allclose(A, (J * w[:, None]).T @ J, atol=1e-15)
        np.testing.assert_allclose(b, -(J * w[:, None]).T @ r, atol=1e-15)
        J4 = np.column_stack([J[:, :3] @ up, J[:, 3:]])  # yaw only: the rotation about z
        np.testing.assert_allclose(A4, (J4 * w[:, None]).T @ J4, atol=1e-15)
        np.testing.assert_allclose(b4, -(J4 * w[:, None]).T @ r, atol=1e-15)


@given(st.integers(0, 10_000), st.sampled_from([4, 6]))
def test_compiled_normal_equations_equal_numpy(seed, dof):
    from semloc.matching.icp import _KERNELS, _normal_equations, numpy_step

    if _KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(200, 3))
    q = x + rng.normal(scale=0.03, size=(200, 3))
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    up = rng.normal(size=3)
    up /= np.linalg.norm(up)
    A, b = _normal_equations(x, q, n, 0.02, dof, up)
    with numpy_step():
        A0, b0 = _normal_equations(x, q, n, 0.02, dof, up)
    np.testing.assert_allclose(A, A0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b, b0, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dof", [6, 4])
def test_icp_converges_from_a_perturbed_start(dof, box_room):
    pts, labs = box_room()
    rng = np.random.default_rng(3)
    yaw_only = dof == 4
    w = np.array([0.0, 0.0, 0.6]) if yaw_only else np.array([0.05, -0.04, 0.6])
    truth = rigid(so3_exp(w), np.array([0.7, -0.4, 0.05 if not yaw_only else 0.0]))
    moved = transform(np.linalg.inv(truth), pts) + rng.normal(0, 0.003, pts.shape)
    src = LabelledCloud(moved, labs, 0.04)
    dst = LabelledCloud(pts, labs, 0.04)
    # start 3 degrees and 12 cm off
    init = rigid(so3_exp(np.array([0.0, 0.0, np.radians(3)])), np.array([0.1, -0.06, 0.0])) @ truth
    r = icp(src, dst, init, IcpConfig(dof=dof))
    rot, tr = pose_error(r.pose, truth)
    assert rot < 0.2 and tr < 0.01
    assert r.overlap > 0.9 and r.rmse < 0.02
    # the start itself was far off: the refinement did the work
    assert pose_error(init, truth)[1] > 0.1


def test_icp_respects_labels(box_room):
    """With every label changed in the source, no pair is found: the pose stays put."""
    pts, labs = box_room()
    src = LabelledCloud(pts + np.array([0.05, 0.0, 0.0]), labs + 100, 0.04)
    dst = LabelledCloud(pts, labs, 0.04)
    r = icp(src, dst, np.eye(4))
    np.testing.assert_allclose(r.pose, np.eye(4))
    assert r.overlap == 0.0 and r.pairs == 0


def test_icp_4dof_keeps_gravity(box_room):
    pts, labs = box_room()
    truth = rigid(so3_exp(np.array([0.0, 0.0, 0.3])), np.array([0.2, 0.1, 0.0]))
    src = LabelledCloud(transform(np.linalg.inv(truth), pts), labs, 0.04)
    dst = LabelledCloud(pts, labs, 0.04)
    r = icp(
        src, dst, np.eye(4) @ rigid(so3_exp(np.array([0, 0, 0.25])), np.zeros(3)), IcpConfig(dof=4)
    )
    np.testing.assert_allclose(r.pose[:3, 2], [0.0, 0.0, 1.0], atol=1e-9)  # z stays z
    assert pose_error(r.pose, truth)[1] < 0.01


def test_labelled_cloud_checks_shapes():
    with pytest.raises(ShapeError, match="labels"):
        LabelledCloud(np.zeros((5, 3)), np.zeros(4))


def test_covisible_overlap_ignores_what_the_target_never_saw(box_room):
    """Source: the room's object points twice, once in place and once 20 m away where
    the target has nothing. Half its object points overlap; all of those the target saw
    the surroundings of do. A copy in place with the labels swapped overlaps nothing
    but is seen: half the co-visible points then agree."""
    pts, labs = box_room()
    obj = ~np.isin(labs, (1, 2))
    here, lab = pts[obj], labs[obj]
    away = here + np.array([20.0, 0.0, 0.0])
    target = LabelledCloud(pts, labs)
    cfg = IcpConfig(radii=(0.05,), iterations=1, overlap_samples=10**6, samples=10**6)
    r = icp(LabelledCloud(np.vstack([here, away]), np.concatenate([lab, lab])), target,
            np.eye(4), cfg)  # fmt: skip
    assert r.object_overlap == pytest.approx(0.5, abs=0.02)
    assert r.covisible_overlap == pytest.approx(1.0, abs=0.02)
    wrong = np.where(lab == 5, 7, 5)  # the same places, the other label
    both = LabelledCloud(np.vstack([here, here]), np.concatenate([lab, wrong]), voxel=0)
    r = icp(both, target, np.eye(4), cfg)
    assert r.covisible_overlap == pytest.approx(0.5, abs=0.05)


def test_abandon_stops_only_hopeless_starts(box_room):
    """With ``abandon`` a start whose object points find no same-label partner within the
    last radius after the first stage stops there (fewer iterations, a low overlap); a
    start near the truth runs to the end exactly as without ``abandon``."""
    from semloc.matching.config import DEFAULT

    pts, labs = box_room()
    truth = rigid(so3_exp(np.array([0.0, 0.0, 0.5])), np.array([0.6, -0.3, 0.0]))
    src = LabelledCloud(transform(np.linalg.inv(truth), pts), labs, 0.04)
    dst = LabelledCloud(pts, labs, 0.04)
    screen = IcpConfig(**{**DEFAULT.align.screen.__dict__, "abandon": 0.4})
    never = IcpConfig(**{**screen.__dict__, "abandon": 0.0})
    near = rigid(so3_exp(np.array([0.0, 0.0, np.radians(2)])), np.array([0.05, 0.0, 0.0])) @ truth
    a, b = icp(src, dst, near, screen), icp(src, dst, near, never)
    np.testing.assert_array_equal(a.pose, b.pose)
    assert (a.iterations, a.object_overlap, a.covisible_overlap) == (
        b.iterations,
        b.object_overlap,
        b.covisible_overlap,
    )
    far = rigid(so3_exp(np.array([0.0, 0.0, np.pi])), np.array([1.5, 1.0, 0.0])) @ truth
    c, d = icp(src, dst, far, screen), icp(src, dst, far, never)
    assert c.iterations <= screen.iterations < d.iterations
    assert c.object_overlap < 0.3 and d.object_overlap < 0.3
