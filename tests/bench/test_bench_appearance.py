"""bench query's appearance part: the synthetic index agrees with the reference."""

from __future__ import annotations

import numpy as np

from semloc.bench.appearance import bytes_per_place, run_appearance_bench, scan_query
from semloc.bench.appearance import synthetic_index as make_index


def test_index_scores_match_the_image_by_image_reference():
    doc = run_appearance_bench([300], queries=3, vocabulary=2000, words=100,
                               reference_images=120)  # fmt: skip
    row = doc["results"][0]
    assert row["places"] == 300 and row["postings"] > 300 * 50
    assert row["reference_max_abs_diff"] < 1e-5
    assert {"p50_ms", "p99_ms", "reference_p50_ms", "speedup_vs_reference"} <= row.keys()


def test_scan_query_picks_the_place_holding_the_query_keyframes():
    rng = np.random.default_rng(0)
    index = make_index(60, 500, 40, rng)  # 20 places of 3 keyframes
    # a query made of place 7's own keyframes (image 21..23): each scores 1 there
    img = index.image
    bags = []
    for i in (21, 22, 23):
        words = np.flatnonzero([(img[a:b] == i).any() for a, b in
                                zip(index.indptr[:-1], index.indptr[1:])])  # fmt: skip
        w = np.array([index.weight[index.indptr[k] + np.flatnonzero(
            img[index.indptr[k]:index.indptr[k + 1]] == i)[0]] for k in words])  # fmt: skip
        bags.append((words, (w / w.sum()).astype(np.float32)))
    best, ratio = scan_query(index, bags, 3)
    assert best == 7 and ratio < 1.0


def test_bytes_per_place_by_hand():
    b = bytes_per_place(2)
    # 1000 ORB features x (32 descriptor + 8 keypoint + 4 depth) + 500 words x 8, twice
    assert b["appearance"] == 2 * (1000 * 44 + 500 * 8)
    assert b["geometry"] == 20 * 60 * 4 + 20 * 4
