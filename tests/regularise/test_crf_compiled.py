"""The CRF's compiled kernels (numba) against its numpy/scipy path, and the grid k-NN
against a KD-tree."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.bench.crf import bench_inputs
from semloc.regularise import crf, kernels
from semloc.regularise.crf import CrfConfig, crf_regularise, geometric_segments, knn

pytest.importorskip("numba")


@pytest.fixture
def compiled_everywhere(monkeypatch):
    """The compiled kernels also for the small clouds of these tests."""
    monkeypatch.setattr(crf, "COMPILED_MIN_POINTS", 0)
    assert kernels.compiled()


def _both(*args, config=None):
    fast, facts_fast = crf_regularise(*args, None, config)
    with kernels.numpy_only():
        assert not kernels.compiled()
        slow, facts_slow = crf_regularise(*args, None, config)
    return fast, facts_fast, slow, facts_slow


@pytest.mark.parametrize(
    "config",
    [CrfConfig(), CrfConfig(tolerance=None), CrfConfig(w_segment=0.0, iterations=3)],
    ids=["default", "every-iteration", "no-segments"],
)
def test_compiled_and_numpy_paths_agree(compiled_everywhere, config):
    pts, probs, counts, colors, _ = bench_inputs(6000, seed=4)
    counts = counts.copy()
    counts[::9] = 0  # some points never seen: they keep their row and send nothing
    fast, ff, slow, fs = _both(pts, probs, counts, colors, config=config)
    assert ff == fs  # iterations run, segments, points changed, active classes
    assert ff["changed"] > 100
    assert (fast.argmax(1) == slow.argmax(1)).all()
    np.testing.assert_allclose(fast, slow, atol=1e-5)
    np.testing.assert_array_equal(fast[::9], probs[::9])


def test_compiled_and_numpy_paths_agree_with_inactive_classes_and_no_colours(
    compiled_everywhere,
):
    pts, _, _, _, truth = bench_inputs(5000, seed=5)
    rng = np.random.default_rng(5)
    labels = truth % 5
    wrong = rng.random(len(labels)) < 0.15
    labels[wrong] = rng.integers(0, 5, wrong.sum())
    per = np.full((len(labels), 37), 0.3 / 36, np.float32)
    per[np.arange(len(labels)), labels] = 0.7
    counts = rng.integers(1, 6, len(labels)).astype(np.int32)
    probs = crf.from_per_observation(np.log(per), counts)
    cfg = CrfConfig(active_min=0.05)
    fast, ff, slow, fs = _both(pts, probs, counts, None, config=cfg)
    assert ff == fs and ff["active_classes"] == 5
    assert (fast.argmax(1) == slow.argmax(1)).all()
    np.testing.assert_allclose(fast, slow, atol=1e-5)


def _tree(points, k):
    with kernels.numpy_only():
        return knn(points, k)


@pytest.mark.parametrize("shape", ["uniform", "plane", "clusters-and-outliers", "line"])
def test_grid_knn_is_exact(shape):
    rng = np.random.default_rng(7)
    if shape == "uniform":
        pts = rng.uniform(0, 2, (4000, 3))
    elif shape == "plane":
        pts = np.column_stack([rng.uniform(0, 3, (4000, 2)), np.zeros(4000)])
    elif shape == "line":
        pts = np.column_stack([np.sort(rng.uniform(0, 5, 3000)), np.zeros((3000, 2))])
    else:  # dense clusters far apart and lone points: the search must widen a lot
        centres = rng.uniform(0, 3, (5, 3))
        pts = np.vstack(
            [c + rng.normal(0, 0.05, (800, 3)) for c in centres] + [rng.uniform(-1, 4, (6, 3))]
        )
    pts = pts.astype(np.float32)
    if shape != "clusters-and-outliers":  # the compiled search, not the fallback
        assert crf._knn_grid(pts, 8) is not None
    d, idx = knn(pts, 8)
    d_ref, idx_ref = _tree(pts, 8)
    np.testing.assert_array_equal(d, d_ref)
    distinct = np.diff(d_ref, axis=1, prepend=-1, append=np.inf)
    unique = (distinct[:, :-1] > 0) & (distinct[:, 1:] > 0)  # not tied with a neighbour
    assert (idx[unique] == idx_ref[unique]).all()
    assert not (idx == np.arange(len(pts))[:, None]).any()


def test_knn_of_a_cloud_too_sparse_for_the_grid_takes_the_tree():
    rng = np.random.default_rng(9)
    pts = np.vstack([rng.normal(0, 0.01, (2000, 3)), [[500.0, 0, 0]]]).astype(np.float32)
    assert crf._knn_grid(pts, 8) is None
    np.testing.assert_array_equal(knn(pts, 8)[0], _tree(pts, 8)[0])


def test_knn_with_duplicates_lists_the_others_not_the_point():
    rng = np.random.default_rng(8)
    base = rng.uniform(0, 1, (300, 3)).astype(np.float32)
    pts = np.vstack([base, base[:100], base[:20]])  # points that coincide
    for d, idx in (knn(pts, 6), _tree(pts, 6)):
        assert not (idx == np.arange(len(pts))[:, None]).any()
        assert (d[:100, 0] == 0).all()
    np.testing.assert_array_equal(knn(pts, 6)[0], _tree(pts, 6)[0])


def test_knn_of_identical_points_and_of_a_tiny_cloud():
    pts = np.zeros((12, 3), np.float32)
    d, idx = knn(pts, 4)
    assert (d == 0).all() and not (idx == np.arange(12)[:, None]).any()
    d, idx = knn(np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], np.float32), 4)
    assert idx[0, :2].tolist() == [1, 2] and (idx[0, 2:] == 0).all()
    np.testing.assert_allclose(d[0], [1, 2, 0, 0])


def test_union_find_segments_are_the_connected_components():
    pts, _, counts, colors, _ = bench_inputs(8000, seed=6)
    counts = counts.copy()
    counts[::13] = 0
    order = np.lexsort(np.floor(pts / 0.25).T[::-1])
    pts, counts, colors = pts[order], counts[order], colors[order]
    cfg = CrfConfig()
    dist, nb = knn(pts, cfg.k)
    spacing = float(np.median(dist[:, 0]))
    normals = crf.estimate_normals(pts, cfg.normal_cell * spacing)
    seen = counts > 0
    kern = kernels.active()
    weights, edges = crf._pair_terms_compiled(kern, dist, nb, normals, colors, seen, spacing, cfg)
    seg = kern.union_segments(nb, edges, seen, cfg.segment_min_points)
    ref = geometric_segments(dist, nb, normals, colors, seen, spacing, cfg)
    assert ref.max() >= 5
    np.testing.assert_array_equal(seg, ref)
    ref_w = crf.pairwise_weights(pts, dist, nb, normals, colors, cfg, spacing)
    np.testing.assert_allclose(weights, ref_w, rtol=1e-5, atol=1e-7)


def test_without_numba_the_numpy_path_runs(monkeypatch):
    monkeypatch.setattr(kernels, "_kernels", lambda: None)
    monkeypatch.setattr(crf, "COMPILED_MIN_POINTS", 0)
    assert not kernels.compiled()
    pts, probs, counts, colors, truth = bench_inputs(3000, seed=2)
    out, facts = crf_regularise(pts, probs, counts, colors)
    assert facts["changed"] > 0
    assert (out.argmax(1) == truth).mean() > (probs.argmax(1) == truth).mean()
