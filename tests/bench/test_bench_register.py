"""``semloc bench register``: the document, and the FFT scores equal the direct ones."""

from __future__ import annotations

import json

import numpy as np

from semloc.bench.register import direct_scores, direct_seen
from semloc.cli.app import main
from semloc.matching.register import (
    RegisterConfig,
    Source,
    _prepare,
    correlation_scores,
    seen_scores,
)


def test_bench_register_reports_and_finds_the_pose(capsys):
    assert main(["bench", "register", "--repeats", "1", "--reference-yaws", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"ms_per_registration", "reference_ms", "speedup_vs_reference"} <= doc.keys()
    assert doc["max_score_difference"] < 1e-4
    assert doc["seen_hypotheses"] == 1 and doc["max_seen_difference"] < 1e-4
    err = doc["closest_hypothesis_error"]
    assert err["rotation_deg"] < 5.0 and err["translation_m"] < 0.3


def test_bench_register_partial_views(capsys):
    """Two partial-view pairs (rooms seeded 0 and 1): the footprint-judged hypothesis
    registers one that the plain correlation does not."""
    args = ["bench", "register", "--repeats", "1", "--reference-yaws", "1", "--partial", "2"]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)["partial"]
    assert doc["pairs"] == 2 and doc["found_with_seen"] > doc["found_plain"]


def test_fft_correlation_equals_direct_correlation_hand_grid():
    """A source of three labelled points against a target holding the same points moved
    by two cells: both ways give the same scores."""
    cfg = RegisterConfig(cell=1.0)
    src = np.array([[0.2, 0.2, 0.0], [3.2, 0.2, 0.0], [0.2, 2.2, 0.0]])
    labels = np.array([1, 5, 7])  # a wall, two objects
    g = _prepare(Source(src, labels, None, cfg), src + np.array([2.0, 0.0, 0.0]), labels)
    fft = correlation_scores(g, np.array([0.0]))[0]
    direct = direct_scores(g, 0.0)
    np.testing.assert_allclose(fft, direct, atol=1e-5)
    assert fft.max() > 0


def test_fft_correlation_equals_direct_correlation_on_odd_grids(monkeypatch):
    """The real transforms with an odd grid width and height (the half spectrum then
    holds no Nyquist column): the same scores as direct correlation, at several yaws."""
    import semloc.matching.register as reg

    monkeypatch.setattr(reg, "_grid_len", lambda n: n | 1)  # odd, at least n
    rng = np.random.default_rng(3)
    src = rng.uniform(0, 4, (60, 3)) * [1, 1, 0.2]
    labels = rng.choice([1, 5, 7, 9, 12], 60)
    cfg = RegisterConfig(cell=0.5)
    g = _prepare(Source(src, labels, None, cfg), src + np.array([1.0, -0.5, 0.0]), labels)
    assert g.shape[0] % 2 == 1 and g.shape[1] % 2 == 1
    yaws = np.radians([0.0, 35.0, 190.0])
    fft = correlation_scores(g, yaws)
    seen = seen_scores(g, yaws)
    for k, yaw in enumerate(yaws):
        np.testing.assert_allclose(fft[k], direct_scores(g, float(yaw)), atol=1e-5)
        np.testing.assert_allclose(seen[k], direct_seen(g, float(yaw)), atol=1e-5)
    assert fft[0].max() > 0 and seen[0].max() > 0
