"""semloc compare: the threshold sweep by hand, and the command on a small simulated set."""

from __future__ import annotations

import json

import numpy as np

from semloc.cli.app import main
from semloc.evaluate.compare import Sweepable, accuracy, at_config, sweep, variants
from semloc.matching.config import AcceptConfig, MatchConfig, RankConfig


def _sweepable() -> Sweepable:
    # queries 0-2 revisit a place (0 and 1 ranked right), 3 is a new place
    return Sweepable(
        top_right=np.array([True, True, False, False]),
        revisit=np.array([True, True, True, False]),
        best=np.array([5.0, 2.0, 3.0, 1.5]),
        ratio=np.array([0.2, 0.5, 0.9, 0.8]),
        margin=np.array([3.0, 0.5, 1.0, 0.2]),
    )


def test_accuracy_by_hand():
    sw = _sweepable()
    # accepting 0 and 1 only: 0, 1 right (accepted, top right), 2 wrong (rejected
    # revisit), 3 right (rejected new place)
    assert accuracy(sw, np.array([True, True, False, False])) == 0.75
    # accepting everything: 2 (wrong place) and 3 (new place accepted) are wrong
    assert accuracy(sw, np.ones(4, bool)) == 0.5
    # a revisit is never right when rejected, a new place always
    assert accuracy(sw, np.zeros(4, bool)) == 0.25


def test_sweep_finds_the_best_thresholds():
    sw = _sweepable()
    ratio = MatchConfig(rank=RankConfig(fusion="product"), accept=AcceptConfig(rule="ratio"))
    best = sweep(sw, ratio)
    # ratio <= 0.5 accepts 0 and 1 (best > 1): 3 of 4; no threshold gets 4 of 4
    assert best["accuracy"] == 0.75 and 0.5 <= best["max_ratio"] < 0.8
    margin = MatchConfig(rank=RankConfig(fusion="zsum"), accept=AcceptConfig(rule="margin"))
    best = sweep(sw, margin)
    assert best["accuracy"] == 0.75
    assert (sw.best >= best["min_score"])[:2].all() and (sw.margin >= best["min_margin"])[:2].all()
    # at the configured thresholds: max_ratio of the config
    strict = ratio.updated({"accept": {"max_ratio": 0.3}})
    assert at_config(sw, strict) == 0.5  # accepts only query 0: 0 and 3 right


def test_variants_grid():
    v = variants()
    assert len(v) == 8
    assert v["idf/sqrt/zsum"].accept.rule == "margin"
    assert v["paper/linear/product"].accept.rule == "ratio"


def test_compare_command(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["sim", str(data), "--rooms", "3", "--scans", "2", "--seed", "3",
                 "--density", "200"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["compare", str(data), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = [r["variant"] for r in doc["variants"]]
    assert names[:8] == list(variants()) and names[-2:] == ["paper (joint)", "default"]
    assert doc["queries"] >= 4
    for r in doc["variants"]:
        assert 0.0 <= r["accuracy_at_config"] <= 1.0
        if r["variant"] in variants():  # the swept rows carry their best thresholds
            assert 0.0 <= r["calibrated"]["accuracy"] <= 1.0
            assert {"max_ratio"} <= r["calibrated"].keys() or {
                "min_score", "min_margin"} <= r["calibrated"].keys()  # fmt: skip
    assert main(["compare", str(tmp_path / "missing")]) == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
