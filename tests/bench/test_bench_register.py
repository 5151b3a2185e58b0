"""``semloc bench register``: the document, and the FFT scores equal the direct ones."""

from __future__ import annotations

import json

import numpy as np

from semloc.bench.register import direct_scores
from semloc.cli.app import main
from semloc.matching.register import RegisterConfig, Source, _prepare, correlation_scores


def test_bench_register_reports_and_finds_the_pose(capsys):
    assert main(["bench", "register", "--repeats", "1", "--reference-yaws", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"ms_per_registration", "reference_ms", "speedup_vs_reference"} <= doc.keys()
    assert doc["max_score_difference"] < 1e-4
    err = doc["closest_hypothesis_error"]
    assert err["rotation_deg"] < 5.0 and err["translation_m"] < 0.3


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
