"""The in-memory index kept incrementally ranks exactly as one built at once."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.matching import index as index_module
from semloc.matching.config import ALL_DESCRIPTORS, DEFAULT, PAPER
from semloc.matching.index import DIMS, PlaceIndex

CONFIGS = (DEFAULT.rank, PAPER.rank, PAPER.updated({"rank": {"tf": "sqrt"}}).rank)


def _counts(rng: np.random.Generator, n: int) -> dict[str, sp.csr_matrix]:
    """n random count rows per descriptor, a few words each (some rows empty)."""
    out = {}
    for d in ALL_DESCRIPTORS:
        dim = DIMS[d]
        dense = np.zeros((n, dim))
        for i in range(n):
            k = int(rng.integers(0, 12))
            dense[i, rng.integers(0, min(dim, 60), k)] += rng.integers(1, 5, k)
        out[d] = sp.csr_matrix(dense)
    return out


def _add(index: PlaceIndex, counts: dict[str, sp.csr_matrix], start: int) -> None:
    n = counts["bosw"].shape[0]
    names = [f"s{start + i}" for i in range(n)]
    places = [f"p{(start + i) // 2}" for i in range(n)]
    index.add_matrices(names, places, [None] * n, counts)


def _scores(index: PlaceIndex, queries: list[dict[str, np.ndarray]], exclude=None):
    return [
        index.scores(q, cfg, exclude).z[d] for cfg in CONFIGS for q in queries for d in cfg.needed
    ]


@pytest.mark.parametrize("tail_min", [256, 2])
@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    batches=st.lists(st.integers(1, 6), min_size=1, max_size=8),
    query_every=st.integers(1, 3),
)
def test_incremental_index_equals_rebuilt(tail_min, seed, batches, query_every):
    """Places added in random batches, with queries (which build and keep the term
    frequencies, norms and inverted index) between them, score every row bit for bit as
    an index built from all of them at once; so the rankings are the same. tail_min 2
    merges the tail into the inverted index several times along the way."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(index_module, "_TAIL_MIN", tail_min)
        _check_incremental(np.random.default_rng(seed), batches, query_every)


def _check_incremental(rng: np.random.Generator, batches: list[int], query_every: int) -> None:
    first = _counts(rng, 5)
    more = [_counts(rng, n) for n in batches]
    queries = [{d: m.toarray()[0] for d, m in _counts(rng, 1).items()} for _ in range(3)]
    grown = PlaceIndex()
    _add(grown, first, 0)
    _scores(grown, queries)
    start = 5
    for k, c in enumerate(more):
        _add(grown, c, start)
        start += c["bosw"].shape[0]
        if k % query_every == 0:
            _scores(grown, queries)
    rebuilt = PlaceIndex()
    every = {d: sp.vstack([first[d], *(c[d] for c in more)], format="csr") for d in first}
    _add(rebuilt, every, 0)
    for exclude in (None, 3):
        a, b = _scores(grown, queries, exclude), _scores(rebuilt, queries, exclude)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
            assert np.array_equal(np.argsort(-x, kind="stable"), np.argsort(-y, kind="stable"))
    assert np.array_equal(grown.groups, rebuilt.groups)
    for d in ALL_DESCRIPTORS:
        assert (grown.counts(d) != rebuilt.counts(d)).nnz == 0


def test_an_add_after_a_query_changes_the_scores():
    """The kept norms and term frequencies follow an add (a stale cache would not see
    the new row, nor the idf it changes)."""
    index = PlaceIndex()
    rows = np.zeros((6, 34))
    rows[np.arange(6), [1, 2, 7, 9, 20, 30]] = 1.0  # rows 0, 2, 4 share a query word
    _add(index, {d: sp.csr_matrix(rows, shape=(6, DIMS[d])) for d in ALL_DESCRIPTORS}, 0)
    q = {d: np.zeros(DIMS[d]) for d in ALL_DESCRIPTORS}
    for d in ALL_DESCRIPTORS:
        q[d][[1, 7, 20]] = [2.0, 1.0, 3.0]
    before = index.scores(q, DEFAULT.rank).z["boswp"]
    new = {d: sp.csr_matrix(q[d][None, :]) for d in ALL_DESCRIPTORS}
    _add(index, new, 6)
    after = index.scores(q, DEFAULT.rank).z["boswp"]
    assert after.shape == (7,)
    assert after[6] == pytest.approx(1.0)  # the query itself, now stored
    rebuilt = PlaceIndex()
    every = {d: sp.vstack([index.counts(d)], format="csr") for d in ALL_DESCRIPTORS}
    _add(rebuilt, every, 0)
    np.testing.assert_array_equal(after, rebuilt.scores(q, DEFAULT.rank).z["boswp"])
    assert not np.array_equal(after[:6], before)  # the idf of the query's words changed
