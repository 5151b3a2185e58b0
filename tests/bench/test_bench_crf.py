"""``semloc bench crf``: the document, agreement with the dense reference, and a gain."""

from __future__ import annotations

import json

from semloc.cli.app import main


def test_bench_crf_agrees_with_reference_and_corrects(capsys):
    code = main(["bench", "crf", "--points", "20000", "--reference-points", "400", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"seconds", "cpu_seconds", "speedup_vs_reference", "reference_seconds"} <= doc.keys()
    assert doc["labels_agree_with_reference"] == 1.0
    assert doc["max_probability_difference"] < 1e-3
    # 10% of the points carry a wrong label at random; the CRF corrects most of them
    assert doc["accuracy_before"] < 0.92
    assert doc["accuracy_after"] > doc["accuracy_before"] + 0.05


def test_bench_crf_reference_size_is_bounded(capsys):
    code = main(["bench", "crf", "--points", "2000", "--reference-points", "9000"])
    err = capsys.readouterr().err
    assert code == 1 and "--reference-points" in err and err.count("\n") == 1
