"""The dimension prior: a segment's class beliefs re-weighted by how well its dimensions
fit each of its candidate classes."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import InputError
from semloc.labels import SUNRGBD37
from semloc.regularise.size import (
    DIMENSION_PRIORS,
    SIZE_PRIORS,
    ClassDimensions,
    SizePriorConfig,
    dimension_log_likelihood,
    prior_table,
    segment_dimensions,
    segment_shift,
    size_prior_weighting,
)

C = 37
WALL, FLOOR, CHAIR, PICTURE, LAMP = (
    SUNRGBD37.index(n) for n in ("wall", "floor", "chair", "picture", "lamp")
)


def wall_segment(length=3.0, height=1.0, spacing=0.02):
    """Points of a vertical 3 m x 1 m rectangle (x along its length, z up)."""
    x, z = np.meshgrid(np.arange(0, length, spacing), np.arange(0, height, spacing))
    return np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])


def box_surface(size, origin=(0.0, 0.0, 0.0), spacing=0.02):
    """Points on the four sides and the top of an axis-aligned box of ``size`` (x, y, z)
    whose lowest corner is ``origin``."""
    sx, sy, sz = size
    a = np.arange(0, sx + 1e-9, spacing)
    b = np.arange(0, sy + 1e-9, spacing)
    c = np.arange(0, sz + 1e-9, spacing)
    faces = []
    for y in (0.0, sy):
        u, w = np.meshgrid(a, c)
        faces.append(np.column_stack([u.ravel(), np.full(u.size, y), w.ravel()]))
    for x in (0.0, sx):
        v, w = np.meshgrid(b, c)
        faces.append(np.column_stack([np.full(v.size, x), v.ravel(), w.ravel()]))
    u, v = np.meshgrid(a, b)
    faces.append(np.column_stack([u.ravel(), v.ravel(), np.full(u.size, sz)]))
    return np.unique(np.round(np.vstack(faces), 6), axis=0) + np.asarray(origin)


def floor_patch(x0=-1.0, x1=2.0, y0=-1.0, y1=2.0, spacing=0.05):
    x, y = np.meshgrid(np.arange(x0, x1, spacing), np.arange(y0, y1, spacing))
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])


def probs_for(n, first, second, p_first=0.6, p_second=0.3, observations=10):
    per = np.full((n, C), (1 - p_first - p_second) / (C - 2))
    per[:, first], per[:, second] = p_first, p_second
    p = per**observations
    return (p / p.sum(axis=1, keepdims=True)).astype(np.float32), np.full(n, observations)


def scene(obj_points, first, second, **kw):
    """The object's points labelled ``first`` (``second`` runner-up) on a floor labelled
    floor: (points, probs, counts, object rows)."""
    fl = floor_patch()
    pts = np.vstack([obj_points, fl])
    p1, c1 = probs_for(len(obj_points), first, second, **kw)
    p2, c2 = probs_for(len(fl), FLOOR, WALL, 0.9, 0.05)
    return pts, np.vstack([p1, p2]), np.concatenate([c1, c2]), slice(0, len(obj_points))


def test_chair_labelled_3m_wall_segment_is_down_weighted():
    pts = wall_segment()
    probs, counts = probs_for(len(pts), CHAIR, WALL)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert (probs.argmax(axis=1) == CHAIR).all()
    assert (out.argmax(axis=1) == WALL).all()
    assert facts["rounds"][0] == {"segments": 1, "reweighted": 1}
    assert facts["gravity"] is False  # no floor: the principal extents
    assert facts["relabelled"] == len(pts)
    assert (out[:, CHAIR] < probs[:, CHAIR]).all()


def test_chair_labelled_3m_wall_segment_on_a_floor_is_down_weighted():
    pts, probs, counts, obj = scene(wall_segment(), CHAIR, WALL)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert facts["gravity"] is True and facts["floor_level"] == 0.0
    assert (out[obj].argmax(axis=1) == WALL).all()


def test_a_chair_sized_chair_keeps_its_label():
    pts, probs, counts, obj = scene(box_surface((0.55, 0.5, 0.85)), CHAIR, WALL)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert facts["relabelled"] == 0
    assert (out[obj].argmax(axis=1) == CHAIR).all()
    # the chair fits best and loses nothing; its runner-up, wall, is down-weighted
    assert (out[obj, CHAIR] >= probs[obj, CHAIR] - 1e-6).all()
    assert (out[obj, WALL] < probs[obj, WALL]).all()


def test_a_lamp_on_a_table_labelled_picture_becomes_lamp():
    # 0.35 x 0.35 x 0.6 m, from 0.75 m up: not flat and not on a wall
    lamp = box_surface((0.35, 0.35, 0.6), (0.0, 0.0, 0.75))
    pts, probs, counts, obj = scene(lamp, PICTURE, LAMP)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert (out[obj].argmax(axis=1) == LAMP).all()
    assert facts["rounds"][0]["reweighted"] == 1


def test_a_picture_on_a_wall_labelled_picture_keeps_its_label():
    # 0.6 m wide, 0.5 m high, flat, from 1.2 m up
    pic = wall_segment(0.6, 0.5) + np.array([0.0, 0.0, 1.2])
    pts, probs, counts, obj = scene(pic, PICTURE, LAMP)
    out, facts = size_prior_weighting(pts, probs, counts)
    assert (out[obj].argmax(axis=1) == PICTURE).all()
    assert facts["relabelled"] == 0


def test_a_firm_label_survives_the_penalty():
    # every frame gives chair 0.995, wall 0.004: log(0.995 / 0.004) = 5.5 nats per
    # observation, more than the 4 nat cap on the penalty, in every round
    pts = wall_segment()
    probs, counts = probs_for(len(pts), CHAIR, WALL, 0.995, 0.004)
    out, _ = size_prior_weighting(pts, probs, counts)
    assert (out.argmax(axis=1) == CHAIR).all()


def test_rounds_do_not_count_the_prior_twice():
    # the lamp labelled picture is found again as a segment in every round: each round's
    # shift is computed afresh from the fusion's own beliefs, so more rounds change nothing
    lamp = box_surface((0.35, 0.35, 0.6), (0.0, 0.0, 0.75))
    pts, probs, counts, _ = scene(lamp, PICTURE, LAMP)
    one, _ = size_prior_weighting(pts, probs, counts, SizePriorConfig(rounds=1))
    three, facts = size_prior_weighting(pts, probs, counts, SizePriorConfig(rounds=3))
    assert len(facts["rounds"]) == 3 and all(r["segments"] > 0 for r in facts["rounds"])
    np.testing.assert_allclose(one, three, atol=1e-6)


def test_bad_inputs_are_one_line_errors():
    pts = wall_segment()
    probs, counts = probs_for(len(pts), CHAIR, WALL)
    for kw, needle in (
        ({"up": np.zeros(3)}, "up"),
        ({"up": np.array([0.0, np.nan, 1.0])}, "up"),
        ({"distance": 0.0}, "distance"),
        ({"segments": np.full(len(pts), 0.5)}, "segments"),
    ):
        with pytest.raises(InputError, match=needle):
            size_prior_weighting(pts, probs, counts, **kw)
    bad = pts.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="finite"):
        size_prior_weighting(bad, probs, counts)
    with pytest.raises(InputError, match="normalise"):
        SizePriorConfig(normalise="no")


def test_log_likelihood_hand_computed():
    priors = {"chair": ClassDimensions(0.5, 0.5, 1.0, (0.5, 0.25, 0.5), 0.2, 0.1)}
    m = 0.05
    cfg = SizePriorConfig(priors=priors, measure_floor=m, z_max=2.5)
    dims = np.array([[0.5, 0.5, 1.0], [1.1 * np.e - m, 0.5, 1.0]])  # (L, W, H)
    bottom = np.array([0.35, 0.2])
    ll = dimension_log_likelihood(dims, bottom, cfg)
    i = CHAIR + 1
    assert np.isnan(ll[:, 0]).all() and np.isnan(ll[:, WALL + 1]).all()
    # row 0: every dimension fits, the bottom is 1.5 sigma off: -1.5^2 / 2
    np.testing.assert_allclose(ll[0, i], -(1.5**2) / 2)
    # row 1: length log(1.1 e / 0.55) = 1 + log 2 over, z = (1 + log 2) / 0.5 = 3.39,
    # capped at 2.5: -2.5^2 / 2
    np.testing.assert_allclose(ll[1, i], -(2.5**2) / 2)
    # with the normalising term: - log s per dimension, - log t for the bottom
    cfg_n = SizePriorConfig(priors=priors, normalise=True)
    lln = dimension_log_likelihood(dims[:1], bottom[:1], cfg_n)
    norm = -np.log(0.5) - np.log(0.25) - np.log(0.5) - np.log(0.1)
    np.testing.assert_allclose(lln[0, i], -(1.5**2) / 2 + norm)
    # no floor known: no bottom term
    np.testing.assert_allclose(dimension_log_likelihood(dims[:1], None, cfg)[0, i], 0.0)


def test_log_likelihood_without_gravity_sorts_both():
    priors = {"chair": ClassDimensions(0.5, 0.4, 2.0, 0.5)}
    cfg = SizePriorConfig(priors=priors, measure_floor=0.05)
    # extents (2.0, 0.5, 0.4) in any order match sorted (2.0, 0.5, 0.4) exactly
    ll = dimension_log_likelihood(np.array([[0.4, 2.0, 0.5]]), None, cfg, gravity=False)
    np.testing.assert_allclose(ll[0, CHAIR + 1], 0.0, atol=1e-12)


def test_shift_hand_computed():
    cfg = SizePriorConfig(weight=0.5, candidates=2, max_penalty=4.0)
    mean_logp = np.full((2, C), -9.0)
    mean_logp[:, CHAIR], mean_logp[:, WALL], mean_logp[:, LAMP] = -0.5, -1.0, -2.0
    ll = np.full((2, C + 1), np.nan)
    ll[0, [CHAIR + 1, WALL + 1, LAMP + 1]] = [-6.0, -1.0, 0.0]
    ll[1, [CHAIR + 1, WALL + 1, LAMP + 1]] = [-1.0, -20.0, 0.0]
    delta = segment_shift(mean_logp, ll, cfg)
    # row 0: candidates chair, wall (the 2 most likely); wall fits best: chair loses
    # 0.5 * (-6 - -1) = -2.5; every other class gets the worst candidate's -2.5 (lamp too,
    # however well it fits: it is no candidate)
    expect0 = np.full(C, -2.5)
    expect0[WALL] = 0.0
    np.testing.assert_allclose(delta[0], expect0)
    # row 1: wall loses 0.5 * 19 = 9.5, capped at 4
    expect1 = np.full(C, -4.0)
    expect1[CHAIR] = 0.0
    np.testing.assert_allclose(delta[1], expect1)


def test_segment_dimensions_of_a_turned_box():
    box = box_surface((2.0, 1.0, 0.5), (0.0, 0.0, 0.3), spacing=0.05)
    a = np.radians(30)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    pts = box @ rot.T + [5.0, -2.0, 0.1]
    dims, bottom = segment_dimensions(pts, np.zeros(len(pts), np.int64), 1, np.r_[0, 0, 1.0], 0.1)
    np.testing.assert_allclose(dims[0], [2.0, 1.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(bottom, [0.3], atol=1e-9)
    dims, bottom = segment_dimensions(pts, np.zeros(len(pts), np.int64), 1, None, None)
    assert bottom is None
    np.testing.assert_allclose(dims[0], [2.0, 1.0, 0.5], atol=1e-6)  # the box's own axes


def test_table_covers_every_class():
    assert SIZE_PRIORS is DIMENSION_PRIORS
    assert set(DIMENSION_PRIORS) == set(SUNRGBD37)
    mu, s, _, t, has = prior_table()
    assert has[1:].all() and not has[0]
    assert (mu[1:, 0] >= mu[1:, 1]).all() and (s[1:] > 0).all() and (t[1:] > 0).all()


@pytest.mark.parametrize(
    "kw",
    [
        {"weight": 0},
        {"max_penalty": -1},
        {"rounds": 0},
        {"candidates": 1},
        {"z_max": float("inf")},
        {"measure_floor": "5cm"},
        {"bottom": 1},
        {"priors": {"sofa_bed": ClassDimensions(2.0, 1.0, 0.5)}},
        {"priors": {"chair": (0.5, 0.5, 0.9)}},
    ],
)
def test_parameter_validation_one_line(kw):
    with pytest.raises(InputError) as exc:
        SizePriorConfig(**kw)
    assert "\n" not in str(exc.value) and next(iter(kw)) in str(exc.value)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"length": 0}, "length"),
        ({"width": 3.0}, "width"),
        ({"spread": (0.3, 0.3)}, "spread"),
        ({"spread": -0.1}, "spread"),
        ({"bottom": -0.5}, "bottom"),
        ({"bottom_spread": 0}, "bottom_spread"),
    ],
)
def test_class_dimensions_validation_one_line(kw, name):
    args = {"length": 2.0, "width": 1.0, "height": 0.5, **kw}
    with pytest.raises(InputError) as exc:
        ClassDimensions(**args)
    assert "\n" not in str(exc.value) and name in str(exc.value)


def test_given_segments_are_weighed_as_units():
    # two 3 m wall stretches labelled chair, given as segments 7 and 3 (ids need not be
    # contiguous); the points of neither are clustered
    a = wall_segment()
    b = wall_segment() + np.array([0.0, 5.0, 0.0])
    pts = np.vstack([a, b])
    probs, counts = probs_for(len(pts), CHAIR, WALL)
    seg = np.r_[np.full(len(a), 7), np.full(len(b), 3)]
    out, facts = size_prior_weighting(pts, probs, counts, segments=seg)
    assert facts["rounds"] == [{"segments": 2, "reweighted": 2}]
    assert (out.argmax(axis=1) == WALL).all()
