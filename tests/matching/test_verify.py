"""Geometric verification: 4-DoF RANSAC over object centres, fit_yaw, size gating."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.labels import WORDS
from semloc.matching.verify import Verification, VerifyConfig, fit_yaw, verify
from semloc.types import Objects

W = {w: k for k, w in enumerate(WORDS)}

# a hand-made room: 8 objects, three chairs, distinct radii per word
LAYOUT_WORDS = ["chair", "chair", "table", "sofa", "lamp", "bed", "cabinet", "chair"]
LAYOUT_CENTERS = [
    [0.5, 0.5, 0.45], [1.6, 0.4, 0.45], [1.0, 1.2, 0.4], [3.5, 0.8, 0.4],
    [4.2, 2.5, 0.8], [2.0, 3.2, 0.3], [0.3, 3.8, 0.9], [3.0, 2.0, 0.45],
]  # fmt: skip
LAYOUT_RADII = [0.35, 0.35, 0.6, 0.9, 0.2, 1.0, 0.5, 0.35]


def _objects(words, centers, radii) -> Objects:
    n = len(words)
    return Objects(
        np.asarray([W[w] if isinstance(w, str) else w for w in words], np.int16).reshape(n),
        np.asarray(centers, np.float64).reshape(n, 3),
        np.asarray(radii, np.float64).reshape(n),
        np.full(n, 100, np.int64),
    )


def _layout() -> Objects:
    return _objects(LAYOUT_WORDS, LAYOUT_CENTERS, LAYOUT_RADII)


def _motion(yaw: float, t) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


def _moved(objs: Objects, m: np.ndarray, noise: float = 0.0, seed: int = 0) -> Objects:
    rng = np.random.default_rng(seed)
    c = objs.centers @ m[:3, :3].T + m[:3, 3] + rng.normal(0, noise, objs.centers.shape)
    return Objects(objs.words.copy(), c, objs.radii.copy(), objs.counts.copy())


def _concat(*parts: Objects) -> Objects:
    return Objects(
        np.concatenate([p.words for p in parts]),
        np.concatenate([p.centers for p in parts]),
        np.concatenate([p.radii for p in parts]),
        np.concatenate([p.counts for p in parts]),
    )


def _take(objs: Objects, idx) -> Objects:
    idx = np.asarray(idx)
    return Objects(objs.words[idx], objs.centers[idx], objs.radii[idx], objs.counts[idx])


def _assert_yaw_pose(pose: np.ndarray) -> None:
    """A rotation about z plus a translation."""
    np.testing.assert_allclose(pose[3], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(pose[2, :2], [0, 0], atol=1e-12)
    r = pose[:2, :2]
    np.testing.assert_allclose(r @ r.T, np.eye(2), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


MOTION = _motion(0.7, [2.0, -1.0, 0.3])


def test_copy_under_known_motion_recovers_it():
    q = _layout()
    perm = np.array([5, 2, 7, 0, 3, 6, 1, 4])  # candidate objects in another order
    cand = _take(_moved(q, MOTION, noise=0.01, seed=1), perm)
    v = verify(q, cand)
    assert isinstance(v, Verification)
    assert v.inliers == 8 and v.fraction == 1.0
    _assert_yaw_pose(v.pose)
    np.testing.assert_allclose(v.pose[:3, :3], MOTION[:3, :3], atol=0.01)
    np.testing.assert_allclose(v.pose[:3, 3], MOTION[:3, 3], atol=0.03)
    assert 0 < v.rmse < 0.03
    # pairs: (query k, candidate index where k went)
    inv = np.argsort(perm)
    assert sorted(map(tuple, v.pairs.tolist())) == [(k, int(inv[k])) for k in range(8)]
    # p_candidate = pose @ p_query
    moved = q.centers @ v.pose[:3, :3].T + v.pose[:3, 3]
    np.testing.assert_allclose(moved, cand.centers[inv], atol=0.05)


def test_noise_free_copy_is_exact():
    q = _layout()
    v = verify(q, _moved(q, MOTION))
    assert v.inliers == 8
    np.testing.assert_allclose(v.pose, MOTION, atol=1e-9)
    assert v.rmse == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pose_recovered_with_40_percent_outliers_in_the_candidate(seed):
    q = _layout()
    rng = np.random.default_rng(seed)
    src = rng.integers(0, 8, 6)  # 6 outliers of 14 candidate objects (43%), same words
    room = np.column_stack([rng.uniform(-1, 6, 6), rng.uniform(-1, 5, 6), rng.uniform(0.3, 0.9, 6)])
    outliers = Objects(
        q.words[src].copy(),
        room @ MOTION[:3, :3].T + MOTION[:3, 3],
        q.radii[src].copy(),
        q.counts[src].copy(),
    )
    cand = _concat(_moved(q, MOTION, noise=0.01, seed=seed), outliers)
    order = rng.permutation(len(cand))
    v = verify(q, _take(cand, order))
    assert v.inliers == 8 and v.fraction == 1.0  # 8 / min(8, 14)
    np.testing.assert_allclose(v.pose[:3, :3], MOTION[:3, :3], atol=0.01)
    np.testing.assert_allclose(v.pose[:3, 3], MOTION[:3, 3], atol=0.03)


def test_fraction_is_inliers_over_the_smaller_object_count():
    q = _layout()
    cand_true = _take(_moved(q, MOTION), [0, 2, 3, 5, 6])
    far = _moved(_take(q, [1, 4, 7]), _motion(0.0, [20.0, 20.0, 0.0]))  # same words, elsewhere
    v = verify(q, _concat(cand_true, far))  # 8 query, 8 candidate, 5 shared
    assert v.inliers == 5 and v.fraction == pytest.approx(5 / 8)
    v = verify(q, cand_true)  # 8 query, 5 candidate, all 5 found
    assert v.inliers == 5 and v.fraction == 1.0
    v = verify(cand_true, q)
    assert v.inliers == 5 and v.fraction == 1.0


def _random_room(rng: np.random.Generator, words: np.ndarray) -> Objects:
    n = len(words)
    xy = rng.uniform(0, 6, (n, 2))
    return _objects(words, np.column_stack([xy, rng.uniform(0, 1, n)]), np.full(n, 0.3))


def test_unrelated_layouts_of_the_same_words_agree_little():
    fractions = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        words = rng.integers(0, 5, 10)
        a = _random_room(rng, words)
        b = _random_room(rng, rng.permutation(words))
        fractions.append(verify(a, b).fraction)
        # the same room moved is found: the gap is the layout, not the words
        assert verify(a, _moved(a, MOTION, 0.01, seed)).fraction == 1.0
    assert max(fractions) < 0.45  # DEFAULT.min_fraction
    assert np.mean(fractions) <= 0.3


@pytest.mark.parametrize("m, n", [(0, 0), (1, 8), (8, 1), (0, 8), (1, 1)])
def test_fewer_than_two_objects_gives_no_pose(m, n):
    q = _layout()
    a, b = _take(q, np.arange(m)), _take(_moved(q, MOTION), np.arange(n))
    v = verify(a, b)
    assert v.inliers == 0 and v.fraction == 0.0 and v.pose is None
    assert v.pairs.shape == (0, 2)


def test_no_correspondence_of_one_word_gives_no_pose():
    q = _layout()
    other = _objects(["bathtub"] * 8, q.centers, q.radii)
    v = verify(q, other)
    assert v.inliers == 0 and v.pose is None


def test_size_ratio_blocks_objects_of_very_different_radii():
    q = _layout()
    cand = _moved(q, MOTION)
    cand.radii[3] = 2.0 * q.radii[3]  # the sofa looks twice as large
    v = verify(q, cand)
    assert v.inliers == 7 and (3, 3) not in map(tuple, v.pairs.tolist())
    np.testing.assert_allclose(v.pose, MOTION, atol=1e-9)
    v = verify(q, cand, VerifyConfig(size_ratio=0))  # 0: any sizes
    assert v.inliers == 8
    cand.radii[3] = 1.4 * q.radii[3]  # within the factor 1.5
    assert verify(q, cand).inliers == 8
    # every object 3x larger: nothing may correspond
    big = Objects(cand.words, cand.centers, q.radii * 3.0, cand.counts)
    v = verify(q, big)
    assert v.inliers == 0 and v.pose is None
    assert verify(q, big, VerifyConfig(size_ratio=4.0)).inliers == 8


def test_fit_yaw_hand_case():
    p = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    q = np.array([[0.0, 1, 5], [0.0, -1, 5]])
    r, t = fit_yaw(p, q)
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(t, [0, 0, 5], atol=1e-15)
    r, t = fit_yaw(np.array([[1.0, 2, 3]]), np.array([[4.0, 4, 4]]))  # one point: translation
    np.testing.assert_allclose(r, np.eye(3))
    np.testing.assert_allclose(t, [3, 2, 1])


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    t=st.tuples(*[st.floats(-10, 10)] * 3),
    n=st.integers(2, 12),
    seed=st.integers(0, 2**32 - 1),
)
def test_fit_yaw_exact_on_noise_free_points(yaw, t, n, seed):
    p = np.random.default_rng(seed).uniform(-3, 3, (n, 3))
    p[1, :2] = p[0, :2] + [1.0, 0.5]  # two points apart horizontally: yaw is defined
    m = _motion(yaw, t)
    r, tt = fit_yaw(p, p @ m[:3, :3].T + m[:3, 3])
    np.testing.assert_allclose(r, m[:3, :3], atol=1e-9)
    np.testing.assert_allclose(tt, m[:3, 3], atol=1e-9)


def _grid_room(rng: np.random.Generator, n: int) -> Objects:
    """n objects on a jittered 1.2 m grid (well apart), 4 words, radii by word."""
    cells = rng.choice(30, size=n, replace=False)
    xy = np.column_stack([cells % 6, cells // 6]) * 1.2 + rng.uniform(-0.2, 0.2, (n, 2))
    words = rng.integers(0, 4, n)
    radii = np.array([0.3, 0.5, 0.8, 0.4])[words]
    return _objects(words, np.column_stack([xy, rng.uniform(0, 1, n)]), radii)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(3, 12),
    yaw=st.floats(-np.pi, np.pi),
    t=st.tuples(*[st.floats(-8, 8)] * 3),
    seed=st.integers(0, 2**32 - 1),
)
def test_pose_is_inverse_consistent(n, yaw, t, seed):
    rng = np.random.default_rng(seed)
    a = _grid_room(rng, n)
    m = _motion(yaw, t)
    b = _take(_moved(a, m, noise=0.005, seed=seed), rng.permutation(n))
    ab, ba = verify(a, b), verify(b, a)
    assert ab.inliers == ba.inliers == n
    _assert_yaw_pose(ab.pose)
    np.testing.assert_allclose(ab.pose @ ba.pose, np.eye(4), atol=1e-6)
    np.testing.assert_allclose(ab.pose, m, atol=0.05)
    assert ab.rmse == pytest.approx(ba.rmse, rel=1e-6)


@given(st.integers(0, 10_000))
@settings(max_examples=25)
def test_6dof_recovers_any_rigid_motion(seed):
    """A tilted, turned and shifted copy with 30% of the objects replaced: the 6-DoF
    search finds the motion from triples of correspondences."""
    from semloc.geometry import pose_error, rigid, so3_exp

    rng = np.random.default_rng(seed)
    objs = _layout()
    T = rigid(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    moved = _moved(objs, T, noise=0.01, seed=seed)
    k = int(0.3 * len(objs))
    moved.centers[:k] = rng.uniform(-5, 5, (k, 3))
    v = verify(moved, objs, VerifyConfig(dof=6, tol=0.1))
    rot, tr = pose_error(v.pose, np.linalg.inv(T))
    assert rot < 2.0 and tr < 0.1
    assert v.inliers >= len(objs) - k


def test_4dof_turns_each_cloud_onto_its_up_direction():
    """Two clouds tilted differently (not gravity-aligned) verify with their up vectors;
    the pose comes back in the original frames."""
    from semloc.geometry import pose_error, rigid, so3_exp

    objs = _layout()
    tilt_q = rigid(so3_exp(np.array([0.3, -0.2, 0.0])), np.zeros(3))
    tilt_c = rigid(so3_exp(np.array([-0.1, 0.25, 0.0])), np.zeros(3))
    yaw = _motion(0.7, [1.0, -2.0, 0.0])
    query = _moved(objs, tilt_q)
    cand = _moved(objs, tilt_c @ yaw)
    truth = tilt_c @ yaw @ np.linalg.inv(tilt_q)  # p_cand = truth @ p_query
    v = verify(query, cand, up_query=tilt_q[:3, 2], up_candidate=tilt_c[:3, 2])
    rot, tr = pose_error(v.pose, truth)
    assert rot < 1e-6 and tr < 1e-6 and v.fraction == 1.0
    # without the up vectors the 4-DoF search cannot explain the tilt
    assert verify(query, cand).fraction < 1.0


@given(st.integers(0, 10_000))
def test_compiled_inlier_counts_equal_the_numpy_ones(seed):
    """The hypotheses' inlier counts, compiled or vectorised: the same integers."""
    from semloc.matching import verify as V

    if V._KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    m, n, h = int(rng.integers(2, 25)), int(rng.integers(2, 25)), int(rng.integers(1, 40))
    qc, cc = rng.normal(size=(m, 3)) * 3, rng.normal(size=(n, 3)) * 3
    corr = np.argwhere(rng.random((m, n)) < 0.4)
    if len(corr) == 0:
        return
    r, t = V._yaw_matrices(rng.uniform(0, 2 * np.pi, h)), rng.normal(size=(h, 3))
    qi, cj = corr[:, 0], corr[:, 1]
    tol = rng.uniform(0.3, 3.0, len(corr))
    got = V._inlier_counts(r, t, qc, cc, qi, cj, tol)
    with V.numpy_counts():
        want = V._inlier_counts(r, t, qc, cc, qi, cj, tol)
    np.testing.assert_array_equal(got, want)


def test_inlier_counts_hand_computed():
    """Identity and a 1 m shift along x; query object 0 pairs with candidates 0 and 1,
    object 1 with candidate 1 only: the identity puts both on a partner (2), the shift
    only object 0, on candidate 1 (1)."""
    from semloc.matching import verify as V

    qc = np.array([[0.0, 0, 0], [5.0, 0, 0]])
    cc = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    cc2 = np.vstack([cc, [[5.0, 0, 0]]])
    qi, cj = np.array([0, 0, 1]), np.array([0, 1, 2])
    r = np.stack([np.eye(3)] * 2)
    t = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    tol = np.full(3, 0.1)
    for block in (V.numpy_counts, None):
        if block is None:
            got = V._inlier_counts(r, t, qc, cc2, qi, cj, tol)
        else:
            with block():
                got = V._inlier_counts(r, t, qc, cc2, qi, cj, tol)
        assert got.tolist() == [2, 1]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_compiled_verification_equals_the_numpy_one(seed):
    """A whole verification (hypotheses, inliers, refinement, one-to-one pairs) with the
    compiled kernels and with numpy alone: the same pairs and the same pose up to
    rounding (the compiled search sums in loop order), on random object sets with a few
    shared words and a partial revisit."""
    from semloc.matching import verify as V

    if V._KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    m, n = int(rng.integers(2, 30)), int(rng.integers(2, 30))
    words = int(rng.integers(1, 6))
    q = Objects(rng.integers(0, words, m), rng.normal(size=(m, 3)) * 2,
                rng.uniform(0.1, 1.0, m), np.ones(m, np.int64))  # fmt: skip
    keep = rng.random(m) < 0.6  # a revisit of part of the query's objects, plus others
    kept = Objects(q.words[keep], q.centers[keep], q.radii[keep], q.counts[keep])
    moved = _moved(kept, _motion(float(rng.uniform(0, 6.28)), rng.normal(size=3)), 0.03, seed)
    k = int(rng.integers(0, n))
    extra = Objects(rng.integers(0, words, k), rng.normal(size=(k, 3)) * 2,
                    rng.uniform(0.1, 1.0, k), np.ones(k, np.int64))  # fmt: skip
    c = _concat(moved, extra)
    got = verify(q, c)
    with V.numpy_counts():
        want = verify(q, c)
    assert got.inliers == want.inliers and got.fraction == want.fraction
    np.testing.assert_array_equal(got.pairs, want.pairs)
    if want.pose is None:
        assert got.pose is None
    else:
        np.testing.assert_allclose(got.pose, want.pose, rtol=0, atol=1e-12)
        assert got.rmse == pytest.approx(want.rmse, abs=1e-12)


def test_scaled_distances_by_hand():
    """Query centre (0, 0, 0); candidates at (3, 4, 0) (5 m) and (1, 0, 0) (1 m), tol 2
    and 0.5: 2.5 and 2.0; the second pair not admissible: inf."""
    from semloc.matching import verify as V

    x = np.zeros((1, 3))
    cand = np.array([[3.0, 4.0, 0.0], [1.0, 0.0, 0.0]])
    tol = np.array([[2.0, 0.5]])
    for same, want in (([[True, True]], [[2.5, 2.0]]), ([[True, False]], [[2.5, np.inf]])):
        got = V._scaled_distances(x, cand, np.array(same), tol)
        with V.numpy_counts():
            ref = V._scaled_distances(x, cand, np.array(same), tol)
        assert got.tolist() == want and ref.tolist() == want


def test_compiled_verification_takes_a_nan_centre_as_numpy_does():
    """A NaN distance is the minimum of its row for numpy's min / argmin (the object is
    no inlier); the compiled search agrees, so both refine the same inliers."""
    from semloc.matching import verify as V

    if V._KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(1)
    qc = rng.normal(size=(8, 3)) * 2
    shift = np.array([1.0, 2.0, 0.0])
    cc = qc @ _motion(0.7, shift)[:3, :3].T + shift + rng.normal(size=(8, 3)) * 0.05
    cc = np.r_[cc, [[np.nan, 0.0, 0.0]]]
    q = Objects(np.zeros(8, np.int64), qc, np.full(8, 0.3), np.ones(8, np.int64))
    c = Objects(np.zeros(9, np.int64), cc, np.full(9, 0.3), np.ones(9, np.int64))
    cfg = VerifyConfig(size_ratio=0)
    got = verify(q, c, cfg)
    with V.numpy_counts():
        want = verify(q, c, cfg)
    assert got.inliers == want.inliers
    np.testing.assert_allclose(got.pose, want.pose, rtol=0, atol=1e-12)
