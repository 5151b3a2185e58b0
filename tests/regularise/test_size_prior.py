"""The size prior: a segment too long for its label loses that label."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.labels import SUNRGBD37
from semloc.regularise.size import (
    SIZE_PRIORS,
    SizePriorConfig,
    prior_table,
    size_penalty,
    size_prior_weighting,
)

C = 37
WALL, CHAIR, TABLE = (SUNRGBD37.index(n) for n in ("wall", "chair", "table"))


def wall_segment(length=3.0, height=1.0, spacing=0.02):
    """Points of a vertical 3 m x 1 m rectangle (x along its length, z up)."""
    x, z = np.meshgrid(np.arange(0, length, spacing), np.arange(0, height, spacing))
    return np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])


def probs_for(n, first, second, p_first=0.6, p_second=0.3, observations=10):
    per = np.full((n, C), (1 - p_first - p_second) / (C - 2))
    per[:, first], per[:, second] = p_first, p_second
    p = per**observations
    return (p / p.sum(axis=1, keepdims=True)).astype(np.float32), np.full(n, observations)


def test_chair_labelled_3m_wall_segment_is_down_weighted():
    pts = wall_segment()
    probs, counts = probs_for(len(pts), CHAIR, WALL)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert (probs.argmax(axis=1) == CHAIR).all()
    assert (out.argmax(axis=1) == WALL).all()
    assert facts["rounds"][0]["contradicting"] == 1
    assert facts["relabelled"] == len(pts)
    assert (out[:, CHAIR] < probs[:, CHAIR]).all()


def test_a_chair_sized_chair_keeps_its_label():
    pts = wall_segment(0.8, 0.8)
    probs, counts = probs_for(len(pts), CHAIR, WALL)
    out, facts = size_prior_weighting(pts, probs, counts)
    np.testing.assert_allclose(out, probs, atol=1e-6)
    assert facts["relabelled"] == 0


def test_a_firm_label_survives_the_penalty():
    # every frame gives chair 0.995, wall 0.004: log(0.995 / 0.004) = 5.5 nats per
    # observation, more than the 4 nat cap on the penalty, in every round
    pts = wall_segment()
    probs, counts = probs_for(len(pts), CHAIR, WALL, 0.995, 0.004)
    out, _ = size_prior_weighting(pts, probs, counts)
    assert (out.argmax(axis=1) == CHAIR).all()


def test_penalty_hand_computed():
    cfg = SizePriorConfig(sigma=0.25, max_penalty=4.0)
    lo, hi = np.array([0.4, 0.4, 0.4]), np.array([1.2, 1.2, 1.2])
    got = size_penalty(np.array([0.8, 1.2 * np.e**0.25, 0.2]), lo, hi, cfg)
    # inside: 0; 0.25 log-units over: 0.25^2 / (2 0.25^2) = 0.5; log 2 under: capped 4
    np.testing.assert_allclose(got, [0.0, 0.5, min(4.0, np.log(2) ** 2 / (2 * 0.0625))])


def test_table_covers_every_word_and_no_structure():
    lo, hi = prior_table()
    assert set(SIZE_PRIORS) == set(SUNRGBD37) - {"wall", "floor", "ceiling"}
    assert (lo < hi).all()
    assert hi[WALL + 1] == np.inf


@pytest.mark.parametrize(
    "kw", [{"sigma": 0}, {"max_penalty": -1}, {"rounds": 0}, {"sigma": float("inf")}]
)
def test_parameter_validation_one_line(kw):
    with pytest.raises(InputError) as exc:
        SizePriorConfig(**kw)
    assert "\n" not in str(exc.value) and next(iter(kw)) in str(exc.value)
