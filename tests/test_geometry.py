"""The rigid-geometry helpers, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.geometry import (
    kabsch,
    pose_error,
    rigid,
    rotation_angle,
    rotation_between,
    run_starts,
    so3_exp,
    unique_values,
)


def test_so3_exp_quarter_turn_about_z_by_hand():
    R = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(so3_exp(np.zeros(3)), np.eye(3))
    assert rotation_angle(R) == pytest.approx(np.pi / 2)


def test_kabsch_recovers_a_motion_and_never_reflects():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20, 3))
    T = rigid(so3_exp(np.array([0.3, -0.5, 1.2])), np.array([1.0, 2.0, -0.5]))
    q = p @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(kabsch(p, q), T, atol=1e-9)
    mirrored = p * [1, 1, -1]  # a reflection is not a rotation: the best proper one
    assert np.linalg.det(kabsch(p, mirrored)[:3, :3]) == pytest.approx(1.0)
    rot, tr = pose_error(kabsch(p, q), T)
    assert rot < 1e-6 and tr < 1e-9


def test_rotation_between_takes_a_onto_b_and_handles_opposites():
    for a, b in (([0, 0, 1], [0, 1, 0]), ([1, 0, 0], [-1, 0, 0]), ([0, 0, 1], [0, 0, 1])):
        R = rotation_between(np.array(a, float), np.array(b, float))
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "values",
    [[], [7], [3, 3, 3], [5, -2, 5, 0, -2, 9], [0.5, -0.0, 0.0, 2.5, 0.5], list(range(50, 0, -3))],
)
def test_unique_values_equals_numpy_unique(values):
    a = np.asarray(
        values, dtype=np.float64 if any(isinstance(v, float) for v in values) else np.int64
    )
    got = unique_values(a)
    np.testing.assert_array_equal(got, np.unique(a))
    assert got.dtype == a.dtype


def test_unique_values_on_many_random_keys():
    a = np.random.default_rng(3).integers(-(10**12), 10**12, 20_000)
    a = np.concatenate([a, a[:5000]])
    np.testing.assert_array_equal(unique_values(a), np.unique(a))


def test_run_starts_by_hand():
    assert run_starts(np.array([1, 1, 2, 5, 5, 5, 7])).tolist() == [0, 2, 3, 6]
    assert run_starts(np.array([3])).tolist() == [0]
    assert run_starts(np.array([], np.int64)).tolist() == []
