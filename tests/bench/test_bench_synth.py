"""Synthetic places: shapes, realistic ranges, the place file's BoSWP rule, determinism."""

from __future__ import annotations

import numpy as np

from semloc.bench.synth import synthetic_places
from semloc.descriptors import boswp
from semloc.labels import N_WORDS


def test_shapes_and_realistic_ranges():
    b = synthetic_places(400, seed=0)
    assert len(b) == 400 and len(set(b.scans)) == 400
    assert b.bosw.shape == (400, N_WORDS) and b.boswp.shape == (400, N_WORDS * N_WORDS)
    k = np.diff(b.obj_indptr)
    assert b.obj_indptr[-1] == len(b.obj_words) == len(b.obj_centers) == len(b.obj_points)
    assert 20 <= np.median(k) <= 60
    assert 8 <= np.median(np.diff(b.bosw.indptr)) <= 20  # nonzero words per place
    assert 15 <= np.median(np.diff(b.boswp.indptr)) <= 60  # nonzero pairs per place
    assert 1000 <= np.median(b.bosw.data) <= 20000  # point counts in the thousands
    assert np.median(b.boswp.data) <= 10  # small pair counts
    assert b.obj_words.min() >= 0 and b.obj_words.max() < N_WORDS
    assert np.all(b.obj_radii > 0) and np.all(b.obj_points > 0)
    # two scans per room: a place id holds two scans
    assert b.places[0] == b.places[1] != b.places[2]


def test_descriptors_follow_the_design_rules():
    b = synthetic_places(60, seed=4)
    for i in range(len(b)):
        p = b.place(i)
        np.testing.assert_array_equal(p.boswp, boswp(p.objects))
        per_word = np.bincount(p.objects.words, weights=p.objects.counts, minlength=N_WORDS)
        np.testing.assert_array_equal(p.bosw, per_word.astype(np.int64))


def test_deterministic_in_seed():
    a, b, c = synthetic_places(50, 7), synthetic_places(50, 7), synthetic_places(50, 8)
    assert (a.bosw != b.bosw).nnz == 0 and np.array_equal(a.obj_centers, b.obj_centers)
    assert (a.bosw != c.bosw).nnz > 0
