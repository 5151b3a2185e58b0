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
    assert doc["labels_agree_with_reference_all_iterations"] == 1.0
    assert doc["max_probability_difference_all_iterations"] < 1e-3
    # 10% of the points carry a wrong label at random; the CRF corrects most of them
    assert doc["accuracy_before"] < 0.92
    assert doc["accuracy_after"] > doc["accuracy_before"] + 0.05
    stages = {"order", "knn", "normals", "kernels", "unary", "segments", "mean_field", "output"}
    assert set(doc["stage_seconds"]) == stages == set(doc["stage_cpu_seconds"])
    if doc["compiled_kernels"]:  # the whole cloud also ran on the numpy/scipy path
        assert doc["labels_agree_with_fallback"] == 1.0
        assert doc["max_probability_difference_fallback"] < 1e-4


def test_bench_crf_reference_size_is_bounded(capsys):
    code = main(["bench", "crf", "--points", "2000", "--reference-points", "9000"])
    err = capsys.readouterr().err
    assert code == 1 and "--reference-points" in err and err.count("\n") == 1


def test_segment_term_matches_the_direct_reference():
    # two flat patches of two colours, noisy labels: segments form, and the CRF with
    # its segment term gives the reference's probabilities (every iteration run)
    import numpy as np

    from semloc.bench.crf import C, reference_crf
    from semloc.regularise.crf import CrfConfig, crf_regularise, from_per_observation

    rng = np.random.default_rng(3)
    x, y = np.meshgrid(np.arange(24) * 0.02, np.arange(12) * 0.02, indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]).astype(np.float32)
    left = pts[:, 0] < 0.24
    labels = np.where(left, 3, 7)
    labels[rng.random(len(pts)) < 0.15] = 11
    per = np.full((len(pts), C), 0.5 / (C - 1))
    per[np.arange(len(pts)), labels] = 0.5
    counts = np.ones(len(pts), np.int32)  # one frame: the output is Q itself
    probs = from_per_observation(np.log(per), counts)
    colors = np.where(left[:, None], 60, 200).repeat(3, axis=1).astype(np.uint8)
    cfg = CrfConfig(tolerance=None, w_segment=6.0)
    mine, facts = crf_regularise(pts, probs, counts, colors, None, cfg)
    ref = reference_crf(pts, probs, counts, colors, cfg)
    assert facts["segments"] == 2
    np.testing.assert_allclose(mine, ref, atol=1e-4)
    plain = reference_crf(pts, probs, counts, colors, CrfConfig(tolerance=None, w_segment=0.0))
    assert np.abs(plain - ref).max() > 0.01  # the segment term does change the result
    assert (mine.argmax(1) == np.where(left, 3, 7)).all()
