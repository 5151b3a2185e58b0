"""Term weighting (Eq. 3, standard idf) and cosine similarity, by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.matching.tfidf import cosine, idf_weights, term_frequency, tfidf

COUNTS = np.array([[2, 0, 2], [1, 1, 0]])


def _stats(counts):
    return counts.sum(axis=0), (counts > 0).sum(axis=0), len(counts)


def test_paper_idf_hand_case():
    # n_w = [3, 1, 2], N = 6
    idf = idf_weights(*_stats(COUNTS), "paper")
    np.testing.assert_allclose(idf, [np.log(6 / 3), np.log(6 / 1), np.log(6 / 2)])


def test_paper_tfidf_hand_case():
    idf = idf_weights(*_stats(COUNTS), "paper")
    v = tfidf(COUNTS, idf)
    # tf = [[1/2, 0, 1/2], [1/2, 1/2, 0]]
    np.testing.assert_allclose(
        v, [[0.5 * np.log(2), 0, 0.5 * np.log(3)], [0.5 * np.log(2), 0.5 * np.log(6), 0]]
    )
    # cosine between the two places: only word 0 is shared
    expected = (0.25 * np.log(2) ** 2) / (
        0.5 * np.hypot(np.log(2), np.log(3)) * 0.5 * np.hypot(np.log(2), np.log(6))
    )
    assert cosine(v[0], v[1:])[0] == pytest.approx(expected)
    assert expected == pytest.approx(0.19252, abs=1e-4)  # 0.12011 / (0.64952 * 0.96061)


def test_standard_idf_hand_case():
    # df = [2, 1, 1], M = 2
    idf = idf_weights(*_stats(COUNTS), "idf")
    np.testing.assert_allclose(idf, [0.0, np.log(2), np.log(2)])
    counts = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 0]])
    idf = idf_weights(*_stats(counts), "idf")
    np.testing.assert_allclose(idf, [np.log(1), np.log(3 / 2), np.log(3), 0])


def test_unseen_words_weigh_zero_and_none_weighting():
    col, df, m = np.array([4, 0, 1]), np.array([2, 0, 1]), 2
    for w in ("paper", "idf", "none"):
        assert idf_weights(col, df, m, w)[1] == 0.0
    np.testing.assert_array_equal(idf_weights(col, df, m, "none"), [1, 0, 1])
    with pytest.raises(ValueError, match="bm25"):
        idf_weights(col, df, m, "bm25")


def test_term_frequency():
    np.testing.assert_allclose(term_frequency(np.array([1, 3, 0])), [0.25, 0.75, 0])
    np.testing.assert_allclose(term_frequency(np.array([1, 3, 0]), "sqrt"), [0.5, np.sqrt(0.75), 0])
    np.testing.assert_array_equal(term_frequency(np.zeros((2, 3))), np.zeros((2, 3)))
    np.testing.assert_allclose(term_frequency(COUNTS), [[0.5, 0, 0.5], [0.5, 0.5, 0]])
    with pytest.raises(ValueError, match="log"):
        term_frequency(COUNTS, "log")


def test_cosine_hand_cases():
    db = np.array([[1.0, 0, 0], [0, 1, 0], [1, 1, 0], [-2, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(cosine(np.array([3.0, 0, 0]), db), [1, 0, 1 / np.sqrt(2), -1, 0])
    np.testing.assert_array_equal(cosine(np.zeros(3), db), np.zeros(5))
    assert cosine(np.ones(3), np.zeros((0, 3))).shape == (0,)


@given(
    hnp.arrays(np.float64, 6, elements=st.one_of(st.just(0.0), st.floats(1e-6, 100))),
    hnp.arrays(np.float64, (4, 6), elements=st.one_of(st.just(0.0), st.floats(1e-6, 100))),
    st.floats(0.01, 100),
)
def test_cosine_properties(q, db, scale):
    c = cosine(q, db)
    assert ((c >= -1e-12) & (c <= 1 + 1e-12)).all()  # non-negative vectors
    np.testing.assert_allclose(cosine(q * scale, db), c, atol=1e-9)  # scale invariant
    for i in range(len(db)):
        qn, dn = np.linalg.norm(q), np.linalg.norm(db[i])
        expected = q @ db[i] / (qn * dn) if qn * dn > 0 else 0.0
        assert c[i] == pytest.approx(expected, abs=1e-9)
