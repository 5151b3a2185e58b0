"""Term weighting and similarity (the paper's Eq. 3 and cosine similarity).

For a database of M places over W words with counts ``n[i, w]``:

* ``tf[i, w] = n[i, w] / n_i`` with ``n_i = sum_w n[i, w]``;
* paper idf (Eq. 3): ``idf_w = log(N / n_w)`` with ``n_w = sum_i n[i, w]`` (occurrences
  of word w over all places) and ``N = sum_w n_w`` (all words over all places);
* standard idf: ``idf_w = log(M / df_w)`` with ``df_w`` the number of places holding w;
* ``tf-idf[i, w] = tf[i, w] * idf_w``, compared by cosine similarity.

A word no database place holds gets weight 0: it cannot contribute to any dot product,
and it would only rescale the query's norm, to which the paper's likelihood (Eq. 4/5,
a ratio of similarities) is invariant.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError

WEIGHTINGS = ("paper", "idf", "none")


def idf_weights(
    col_total: np.ndarray,
    doc_freq: np.ndarray,
    n_places: int,
    weighting: str = "paper",
) -> np.ndarray:
    """Per-word weights.

    col_total: (W,) ``n_w`` occurrences of each word over all places;
    doc_freq: (W,) number of places holding each word; n_places: M.
    Returns (W,) float64; 0 for words no place holds.
    """
    col_total = np.asarray(col_total, dtype=np.float64)
    doc_freq = np.asarray(doc_freq, dtype=np.float64)
    out = np.zeros(col_total.shape, dtype=np.float64)
    if weighting == "paper":
        n_all = col_total.sum()
        seen = col_total > 0
        out[seen] = np.log(n_all / col_total[seen])
    elif weighting == "idf":
        seen = doc_freq > 0
        out[seen] = np.log(n_places / doc_freq[seen])
    elif weighting == "none":
        out[col_total > 0] = 1.0
    else:
        raise ConfigError(f"unknown weighting {weighting!r} (known: {', '.join(WEIGHTINGS)})")
    return out


def term_frequency(counts: np.ndarray, transform: str = "linear") -> np.ndarray:
    """``tf = n[i, w] / n_i`` per row; rows summing to 0 stay 0.

    counts: (M, W) or (W,) non-negative. ``transform="sqrt"`` returns ``sqrt(tf)``
    (cosine on it is the Bhattacharyya / Hellinger similarity of the distributions).
    """
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum(axis=-1, keepdims=True)
    tf = np.divide(counts, total, out=np.zeros_like(counts), where=total > 0)
    if transform == "sqrt":
        return np.sqrt(tf)
    if transform != "linear":
        raise ConfigError(f"unknown tf transform {transform!r} (known: linear, sqrt)")
    return tf


def tfidf(counts: np.ndarray, idf: np.ndarray, transform: str = "linear") -> np.ndarray:
    """Weighted vectors ``tf * idf``. counts: (M, W) or (W,); idf: (W,). Same shape out."""
    return term_frequency(counts, transform) * np.asarray(idf, dtype=np.float64)


def cosine(query: np.ndarray, database: np.ndarray) -> np.ndarray:
    """Cosine similarity of ``query`` (W,) with each row of ``database`` (M, W) -> (M,).

    A zero vector has similarity 0 with everything.
    """
    q = np.asarray(query, dtype=np.float64)
    d = np.asarray(database, dtype=np.float64)
    qn = np.linalg.norm(q)
    dn = np.linalg.norm(d, axis=1)
    denom = qn * dn
    dots = d @ q
    return np.divide(dots, denom, out=np.zeros_like(dots), where=denom > 0)
