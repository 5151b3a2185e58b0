"""Eq. 4/5 likelihood, Eq. 6 joint, runner-up by group, ratio test."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.matching.likelihood import (
    best_two_by_group,
    joint_likelihood,
    likelihood,
    likelihood_at,
    ratio_test,
    zscore,
)


def test_eq4_eq5_hand_case():
    z = np.array([0.9, 0.1, 0.2, 0.2])
    # mu = 1.4 / 4 = 0.35; deviations 0.55, -0.25, -0.15, -0.15
    # sigma^2 = (0.3025 + 0.0625 + 0.0225 + 0.0225) / 4 = 0.1025
    mu, sigma = 0.35, np.sqrt(0.1025)
    assert mu + sigma == pytest.approx(0.670156, abs=1e-6)
    out = likelihood(z)
    assert out[0] == pytest.approx((0.9 - sigma) / mu)
    assert out[0] == pytest.approx(1.656696, abs=1e-6)
    assert out[1] == 1.0 and out[2] == 1.0 and out[3] == 1.0


def test_given_mu_sigma_are_used_and_l_is_continuous_at_threshold():
    z = np.array([0.5, 0.3, 0.7])
    out = likelihood(z, mu=0.25, sigma=0.25)  # mu + sigma = 0.5 exactly
    # at z = mu + sigma, Eq. 4 gives (mu + sigma - sigma) / mu = 1, the value of Eq. 5
    np.testing.assert_allclose(out, [1.0, 1.0, (0.7 - 0.25) / 0.25])
    out = likelihood(z, mu=0.2, sigma=0.05)  # threshold 0.25: all three above
    np.testing.assert_allclose(out, [(0.5 - 0.05) / 0.2, (0.3 - 0.05) / 0.2, (0.7 - 0.05) / 0.2])


def test_mu_not_positive_gives_ones():
    np.testing.assert_array_equal(likelihood(np.zeros(4)), np.ones(4))
    np.testing.assert_array_equal(likelihood(np.array([0.9, 0.1]), mu=0.0, sigma=0.1), [1, 1])
    np.testing.assert_array_equal(likelihood(np.array([-0.5, 0.2, 0.1])), np.ones(3))
    assert likelihood(np.array([])).shape == (0,)


def test_single_candidate():
    # sigma = 0, z = mu: L = z / z = 1
    assert likelihood(np.array([0.4]))[0] == pytest.approx(1.0)


@given(hnp.arrays(np.float64, st.integers(1, 30), elements=st.floats(0, 1)))
def test_likelihood_properties(z):
    out = likelihood(z)
    mu, sigma = z.mean(), z.std()
    hit = z >= mu + sigma
    if mu > 0:
        np.testing.assert_allclose(out[hit], (z[hit] - sigma) / mu)
    else:
        hit[:] = False
    assert (out[~hit] == 1.0).all()
    assert (out >= 1.0 - 1e-12).all()  # (z - sigma) / mu >= 1 when z >= mu + sigma


@given(hnp.arrays(np.float64, st.integers(1, 30), elements=st.floats(-1, 1)))
def test_likelihood_at_is_the_arrays_number_bit_for_bit(z):
    mu, sigma = float(z.mean()), float(z.std())
    want = likelihood(z, mu, sigma)
    for r in range(len(z)):
        assert likelihood_at(float(z[r]), mu, sigma) == want[r]


def test_likelihood_at_hand_values():
    assert likelihood_at(0.7, 0.25, 0.25) == pytest.approx((0.7 - 0.25) / 0.25)
    assert likelihood_at(0.5, 0.25, 0.25) == 1.0  # (0.5 - 0.25) / 0.25 = 1 at the threshold
    assert likelihood_at(0.3, 0.25, 0.25) == 1.0  # below mu + sigma: Eq. 5
    assert likelihood_at(0.9, 0.0, 0.1) == 1.0 and likelihood_at(0.9, None, None) == 1.0


def test_zscore():
    np.testing.assert_allclose(zscore(np.array([1.0, 3.0])), [-1.0, 1.0])
    np.testing.assert_array_equal(zscore(np.array([2.0, 2.0])), [0.0, 0.0])
    np.testing.assert_allclose(zscore(np.array([4.0]), mu=2.0, sigma=0.5), [4.0])
    assert zscore(np.array([])).shape == (0,)


def test_joint_product():
    np.testing.assert_allclose(joint_likelihood([1.0, 2.0, 1.5], [3.0, 1.0, 2.0]), [3, 2, 3])


def test_best_two_by_group_second_from_another_group():
    score = np.array([5.0, 4.0, 3.0, 2.0])
    assert best_two_by_group(score, np.array([0, 0, 1, 1])) == (0, 2)
    assert best_two_by_group(score, np.array([0, 1, 0, 1])) == (0, 1)
    assert best_two_by_group(np.array([1.0, 9.0, 8.0]), [7, 7, 3]) == (1, 2)


def test_best_two_by_group_single_group_and_empty():
    assert best_two_by_group(np.array([1.0, 3.0]), np.array([4, 4])) == (1, None)
    assert best_two_by_group(np.array([1.0]), np.array([0])) == (0, None)
    with pytest.raises(ValueError):
        best_two_by_group(np.array([]), np.array([]))


def test_best_two_by_group_ties_break_by_index():
    assert best_two_by_group(np.array([2.0, 5.0, 5.0, 5.0]), np.array([0, 1, 2, 3])) == (1, 2)
    assert best_two_by_group(np.array([5.0, 5.0, 1.0, 5.0]), np.array([0, 0, 1, 2])) == (0, 3)


@given(
    hnp.arrays(np.float64, st.integers(1, 12), elements=st.integers(0, 5).map(float)),
    st.data(),
)
def test_best_two_by_group_property(score, data):
    groups = data.draw(hnp.arrays(np.int64, len(score), elements=st.integers(0, 3)))
    best, second = best_two_by_group(score, groups)
    assert score[best] == score.max() and best == int(np.flatnonzero(score == score.max())[0])
    others = np.flatnonzero(groups != groups[best])
    if others.size == 0:
        assert second is None
    else:
        top = score[others].max()
        assert second == int(others[score[others] == top][0])


def test_ratio_test():
    assert ratio_test(1.0, 0.5, 0.8) == (False, 1.0)  # nothing remarkable
    assert ratio_test(0.9, 0.1, 0.8) == (False, 1.0)
    accepted, ratio = ratio_test(4.0, 2.0, 0.8)
    assert accepted and ratio == 0.5
    assert ratio_test(5.0, 4.0, 0.8) == (True, 0.8)  # inclusive threshold
    accepted, ratio = ratio_test(5.0, 4.5, 0.8)
    assert not accepted and ratio == pytest.approx(0.9)
    assert ratio_test(2.0, 1.0, 0.5) == (True, 0.5)  # missing runner-up counts as 1
    assert ratio_test(1.5, 1.0, 0.5) == (False, pytest.approx(2 / 3))
