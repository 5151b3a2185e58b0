"""The calibrated decision: logistic fit, features, training pairs, threshold choice."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.descriptors import boswp, pair_edges
from semloc.evaluate.calibration import calibrate_places
from semloc.evaluate.protocol import evaluate_places, summarise
from semloc.labels import N_WORDS
from semloc.matching.calibrate import (
    FEATURES,
    MARGIN_GRID,
    PROB_GRID,
    candidate_features,
    choose_thresholds,
    fit,
    logit,
    sigmoid,
    training_pairs,
)
from semloc.matching.config import DEFAULT, MatchConfig, RankConfig
from semloc.types import Objects, ScanDescription


def test_sigmoid_hand_values():
    assert float(sigmoid(0.0)) == 0.5
    np.testing.assert_allclose(sigmoid(np.log([3.0, 1 / 3, 9.0])), [0.75, 0.25, 0.9], rtol=1e-12)
    np.testing.assert_allclose(sigmoid(np.array([-40.0, 40.0])), [0.0, 1.0], atol=1e-15)
    x = np.linspace(-5, 5, 11)
    np.testing.assert_allclose(sigmoid(x) + sigmoid(-x), 1.0, rtol=1e-12)


def test_logit_hand_values():
    f = np.array([[1.0, 2.0], [3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(logit(f, [0.5, -1.0], 2.0), [0.5, -0.5, 2.0])


def test_candidate_features_order():
    z = {"bosw": np.array([1.0, 2]), "boswp": np.array([3.0, 4]), "boswd": np.array([5.0, 6])}
    zs = {k: -v for k, v in z.items()}
    f = candidate_features(z, zs)
    assert FEATURES == ("z_bosw", "z_boswp", "z_boswd", "s_bosw", "s_boswp", "s_boswd")
    np.testing.assert_array_equal(f, [[1, 3, 5, -1, -3, -5], [2, 4, 6, -2, -4, -6]])


def test_fit_recovers_sign_and_boundary_in_1d():
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.7, 1.3, 2000)  # symmetric about the boundary 0.3
    noisy = x + rng.normal(0, 0.05, x.size)
    w, b = fit(x[:, None], (noisy > 0.3).astype(float))
    assert w.shape == (1,) and w[0] > 0
    assert -b / w[0] == pytest.approx(0.3, abs=0.02)
    w, b = fit(x[:, None], (noisy < 0.3).astype(float))  # the other way round
    assert w[0] < 0
    assert -b / w[0] == pytest.approx(0.3, abs=0.02)


def test_fit_ignores_an_irrelevant_feature():
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(-1, 1, 3000), rng.normal(size=3000)])
    y = (x[:, 0] + rng.normal(0, 0.1, 3000) > 0).astype(float)
    w, _ = fit(x, y)
    assert w[0] > 2 and abs(w[1]) < 0.1 * w[0]


def test_fit_solves_the_weighted_regularised_score_equations():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(300, 3))
    y = (x @ [1.0, -2.0, 0.5] + rng.normal(0, 1.0, 300) > 0.8).astype(float)
    l2 = 0.05
    w, b = fit(x, y, l2=l2)
    p = sigmoid(x @ w + b)
    pos = y.mean()
    sw = np.where(y > 0, 0.5 / pos, 0.5 / (1 - pos))
    # gradient of sum_k sw_k * logloss_k + l2 * K / 2 * |w|^2 (bias not penalised) is 0
    np.testing.assert_allclose(x.T @ (sw * (p - y)) + l2 * len(x) * w, 0, atol=1e-8)
    assert float((sw * (p - y)).sum()) == pytest.approx(0, abs=1e-8)


def test_fit_classes_count_equally_so_duplicating_one_class_changes_nothing():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 2))
    y = (x[:, 0] - x[:, 1] + rng.normal(0, 0.5, 200) > 0.5).astype(float)
    w, b = fit(x, y)
    pos = y > 0
    x2 = np.concatenate([x, x[pos], x[pos]])  # every positive three times
    y2 = np.concatenate([y, y[pos], y[pos]])
    w2, b2 = fit(x2, y2)
    np.testing.assert_allclose(w2, w, rtol=1e-6)
    assert b2 == pytest.approx(b, rel=1e-6)


@pytest.mark.parametrize(
    "x, y",
    [
        (np.zeros((4, 2)), np.ones(4)),  # one class
        (np.zeros((4, 2)), np.zeros(4)),  # the other class
        (np.zeros(4), np.array([0, 1, 0, 1])),  # 1-D features
        (np.zeros((3, 2)), np.array([0, 1, 0, 1])),  # lengths differ
    ],
)
def test_fit_rejects_bad_input(x, y):
    with pytest.raises(ValueError, match="both classes"):
        fit(x, y)


def test_training_pairs_keeps_positives_and_hardest_negatives_by_standard_score():
    # per row: z columns (0..2) large where the s columns (3..5) are small, so ranking by
    # all six features would pick other negatives than ranking by the standard scores
    f0 = np.array(
        [
            [9, 9, 9, 0.1, 0.0, 0.0],  # neg, hardness 0.1
            [0, 0, 0, 5.0, 5.0, 5.0],  # positive
            [0, 0, 0, 1.0, 0.5, 0.5],  # neg, hardness 2.0
            [9, 9, 9, -1.0, 0.0, 0.0],  # neg, hardness -1
            [0, 0, 0, 0.5, 0.5, 0.0],  # neg, hardness 1.0
        ]
    )
    s0 = np.array([False, True, False, False, False])
    f1 = np.arange(12, dtype=float).reshape(2, 6)  # two negatives, no positive
    s1 = np.array([False, False])
    f2 = np.ones((3, 6))  # every candidate a positive
    s2 = np.array([True, True, True])
    x, y = training_pairs([f0, f1, f2], [s0, s1, s2], hard_negatives=2)
    expected = np.concatenate([f0[[1, 2, 4]], f1[[1, 0]], f2])
    np.testing.assert_array_equal(x, expected)
    np.testing.assert_array_equal(y, [1, 0, 0, 0, 0, 1, 1, 1])
    assert y.dtype == np.float64


@settings(max_examples=50, deadline=None)
@given(
    sizes=st.lists(st.integers(1, 15), min_size=1, max_size=5),
    k=st.integers(0, 6),
    seed=st.integers(0, 2**32 - 1),
)
def test_training_pairs_counts(sizes, k, seed):
    rng = np.random.default_rng(seed)
    feats = [rng.normal(size=(m, 6)) for m in sizes]
    same = [rng.random(m) < 0.3 for m in sizes]
    x, y = training_pairs(feats, same, hard_negatives=k)
    assert int(y.sum()) == sum(int(s.sum()) for s in same)  # all positives
    assert len(y) - int(y.sum()) == sum(min(k, int((~s).sum())) for s in same)
    assert x.shape == (len(y), 6)
    # each kept negative is at least as hard as every dropped negative of its query
    start = 0
    for f, s in zip(feats, same):
        n_keep = int(s.sum()) + min(k, int((~s).sum()))
        kept_neg = x[start : start + n_keep][y[start : start + n_keep] == 0]
        start += n_keep
        hard = np.sort(f[~s, 3:].sum(axis=1))[::-1]
        np.testing.assert_allclose(np.sort(kept_neg[:, 3:].sum(axis=1))[::-1], hard[:k])


def _logit_of(p):
    p = np.asarray(p, dtype=np.float64)
    return np.log(p / (1 - p))


def test_grids():
    np.testing.assert_allclose(PROB_GRID, np.arange(1, 20) * 0.05)
    np.testing.assert_allclose(MARGIN_GRID, np.arange(25) * 0.25)


def test_choose_thresholds_hand_case():
    # q0, q1: revisits ranked right (accept); q2: a new place (reject); q3: a revisit
    # ranked wrong, wrong whether accepted or not. The best, 3 of 4, needs q0, q1 in and
    # q2 out: p in (0.72, 0.82] and m <= 1.1, or p <= 0.72 and m in (0.6, 1.1]. On the
    # grid the strictest of these is p 0.8, m 1.0.
    th = choose_thresholds(
        _logit_of([0.92, 0.82, 0.72, 0.62]),
        np.array([2.1, 1.1, 0.6, 3.1]),
        np.array([True, True, True, False]),
        np.array([True, True, False, True]),
    )
    assert th["accuracy"] == 0.75
    assert th["min_prob"] == pytest.approx(0.8) and th["min_margin"] == 1.0
    assert th["false_accept_new"] == 0.0


def test_choose_thresholds_accept_all_prefers_the_strictest_rule():
    th = choose_thresholds(
        _logit_of([0.93, 0.97]), np.array([0.3, 5.0]), np.array([True, True]),
        np.array([True, True]),
    )  # fmt: skip
    assert th == {
        "accuracy": 1.0, "min_prob": pytest.approx(0.9), "min_margin": 0.25,
        "false_accept_new": 0.0,
    }  # fmt: skip


def test_choose_thresholds_when_no_rule_rejects_the_new_place():
    # one new place that every grid rule accepts: accuracy 0, and it is reported
    th = choose_thresholds(_logit_of([0.99]), np.array([10.0]), np.array([False]),
                           np.array([False]))  # fmt: skip
    assert th["accuracy"] == 0.0 and th["false_accept_new"] == 1.0
    assert th["min_prob"] == pytest.approx(0.95) and th["min_margin"] == 6.0


def test_choose_thresholds_rejects_a_new_place_by_its_margin():
    # three revisits ranked right at p 0.9 / margin 2; one new place at p 0.9 / margin 1:
    # rejecting it costs nothing (margin rule), so accuracy 1 with m in (1, 2]
    th = choose_thresholds(
        _logit_of([0.9, 0.9, 0.9, 0.9]), np.array([2.0, 2.0, 2.0, 1.0]),
        np.array([True, True, True, True]), np.array([True, True, True, False]),
    )  # fmt: skip
    assert th["accuracy"] == 1.0 and th["min_margin"] == 2.0
    assert th["min_prob"] <= 0.9 and th["false_accept_new"] == 0.0


# --- calibrate_places (semloc.evaluate.calibration) on hand-made places -------------------


def _places():
    """A twice and B twice (the second scan moved), C once; random furniture of 4 words."""
    out = []
    scans = [("a1", "A", 0), ("a2", "A", 2), ("b1", "B", 0), ("b2", "B", -3), ("c1", "C", 0)]
    for scan, place, shift in scans:
        rng = np.random.default_rng({"A": 0, "B": 1, "C": 2}[place])
        n = 7
        words = rng.integers(0, 4, n).astype(np.int16)
        centers = rng.uniform(0, 5, (n, 3)) + np.array([shift, -shift, 0.0])
        objs = Objects(words, centers, rng.uniform(0.2, 0.8, n), np.full(n, 60, np.int64))
        bosw = np.bincount(words, weights=objs.counts, minlength=N_WORDS)
        out.append(ScanDescription(scan, place, bosw, boswp(objs), objs, pair_edges(objs)))
    return out


def test_calibrate_places_hand_counts_and_a_consistent_config():
    places = _places()
    seen = []
    cfg, report = calibrate_places(places, on_query=seen.append)
    assert seen == [0, 1, 2, 3, 4]
    # 5 queries x 4 candidates, all kept (fewer than 10 negatives each); 4 same-place pairs
    assert (report["queries"], report["pairs"], report["positives"]) == (5, 20, 4)
    assert list(report["features"]) == list(FEATURES)
    assert cfg.rank.fusion == "logistic" and cfg.accept.rule == "probability"
    assert len(cfg.rank.weights) == 6 and cfg.verify.top == DEFAULT.verify.top
    assert cfg.rank.weights != DEFAULT.rank.weights
    assert report["accuracy"] == 1.0 and report["false_accept_new"] == 0.0
    # the calibrated config scores what the report says on the same places
    s = summarise(evaluate_places(places, {"cal": cfg}))["descriptors"]["cal"]
    assert (s["correct"], s["incorrect"]) == (5, 0)


def test_calibrate_places_without_verification_sets_probability_thresholds():
    cfg, report = calibrate_places(_places(), DEFAULT.updated({"verify": {"top": 0}}))
    assert cfg.verify.top == 0
    acc = cfg.accept
    assert acc.min_prob == report["min_prob"] and acc.min_margin == report["min_margin"]
    assert report["min_prob"] in PROB_GRID and report["min_margin"] in MARGIN_GRID


def test_calibrate_places_with_a_non_logistic_base():
    base = MatchConfig(rank=RankConfig(weighting="idf", tf="sqrt"))  # "base fixes ... tf"
    cfg, report = calibrate_places(_places(), base)
    assert cfg.rank.fusion == "logistic" and len(cfg.rank.weights) == 6
    assert (report["pairs"], report["positives"]) == (20, 4)


def test_logit_of_equals_logit_of_the_feature_matrix():
    from semloc.matching.calibrate import logit_of

    rng = np.random.default_rng(4)
    z = {d: rng.random(7) for d in ("bosw", "boswp", "boswd")}
    zs = {d: rng.normal(size=7) for d in ("bosw", "boswp", "boswd")}
    w = rng.normal(size=6)
    np.testing.assert_allclose(
        logit_of(z, zs, w, -1.5), logit(candidate_features(z, zs), w, -1.5), rtol=1e-12
    )


def test_logit_folded_equals_logit_of_the_standard_scores():
    from semloc.matching.calibrate import logit_folded, logit_of
    from semloc.matching.likelihood import zscore

    rng = np.random.default_rng(5)
    z = {d: rng.random(50) for d in ("bosw", "boswp", "boswd")}
    z["boswd"][:] = 0.25  # sigma 0: its standard score is 0, its cosine still counts
    stats = {d: (float(v.mean()), float(v.std())) for d, v in z.items()}
    zs = {d: zscore(v, *stats[d]) for d, v in z.items()}
    w = rng.normal(size=6)
    got = logit_folded(z, stats, w, -1.5)
    np.testing.assert_allclose(got, logit_of(z, zs, w, -1.5), rtol=1e-12, atol=1e-12)
    # hand value for one row: bias + sum of w * feature
    x = [z["bosw"][3], z["boswp"][3], 0.25, zs["bosw"][3], zs["boswp"][3], 0.0]
    assert got[3] == pytest.approx(-1.5 + float(np.dot(w, x)), abs=1e-12)


def test_logit_folded_keeps_a_near_constant_descriptor_from_swamping_the_others():
    """A column of one value has a computed sigma of about 1e-17, not 0: its standard
    scores are rounding noise times its weight, and folded into large cancelling
    constants they would bury the other descriptors' terms (a gap of about 2 found)."""
    from semloc.matching.calibrate import logit_folded, logit_of
    from semloc.matching.likelihood import zscore

    rng = np.random.default_rng(6)
    z = {"bosw": rng.random(1000), "boswp": rng.random(1000), "boswd": np.full(1000, 0.1)}
    stats = {d: (float(v.mean()), float(v.std())) for d, v in z.items()}
    assert 0 < stats["boswd"][1] < 1e-15
    zs = {d: zscore(v, *stats[d]) for d, v in z.items()}
    w = list(DEFAULT.rank.weights)
    got, want = logit_folded(z, stats, w, -1.0), logit_of(z, zs, w, -1.0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.argsort(-got, kind="stable"), np.argsort(-want, kind="stable"))
