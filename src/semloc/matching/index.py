"""In-memory place index: sparse count matrices, incremental tf-idf statistics, queries.

The index keeps, per descriptor, the raw counts of every place as a sparse (M, W) matrix
and the column statistics tf-idf needs (occurrences per word ``n_w``, places per word
``df_w``), updated as places are added. A query touches only the columns (words) the
query holds (an inverted index), so its cost grows with how common its words are, not
with the number of places times the vocabulary.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..labels import N_WORDS
from ..types import Place
from .config import DESCRIPTORS, MatchConfig
from .likelihood import best_two_by_group, joint_likelihood, likelihood, ratio_test, zscore
from .tfidf import idf_weights

DIMS = {"bosw": N_WORDS, "boswp": N_WORDS * N_WORDS}


def place_vectors(place: Place) -> dict[str, np.ndarray]:
    """The count vectors of a place per descriptor: bosw (34,), boswp (1156,) row-major."""
    return {"bosw": place.bosw.astype(np.float64), "boswp": place.boswp.ravel().astype(np.float64)}


class _Descriptor:
    """Counts of one descriptor for all places plus incremental column statistics."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.col_total = np.zeros(dim)
        self.doc_freq = np.zeros(dim, dtype=np.int64)
        self._rows: list[sp.csr_matrix] = []
        self._csr = sp.csr_matrix((0, dim))
        self._cache: dict[tuple[str, str], tuple[sp.csc_matrix, np.ndarray]] = {}
        self._tf: dict[str, sp.csr_matrix] = {}

    def add_matrix(self, counts: sp.spmatrix) -> None:
        counts = sp.csr_matrix(counts, dtype=np.float64)
        if counts.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} columns, found {counts.shape[1]}")
        self.col_total += np.asarray(counts.sum(axis=0)).ravel()
        self.doc_freq += np.bincount(counts.indices[counts.data > 0], minlength=self.dim)
        self._rows.append(counts)
        self._cache.clear()
        self._tf.clear()

    @property
    def counts(self) -> sp.csr_matrix:
        if self._rows:
            self._csr = sp.vstack([self._csr, *self._rows], format="csr")
            self._rows = []
        return self._csr

    def tf(self, transform: str) -> sp.csr_matrix:
        """(M, W) term frequencies (optionally sqrt), cached."""
        if transform not in self._tf:
            c = self.counts
            total = np.asarray(c.sum(axis=1)).ravel()
            inv = np.divide(1.0, total, out=np.zeros_like(total), where=total > 0)
            tf = sp.diags(inv) @ c
            tf = sp.csr_matrix(tf)
            if transform == "sqrt":
                tf.data = np.sqrt(tf.data)
            self._tf[transform] = tf
        return self._tf[transform]

    def stats(self, exclude: int | None) -> tuple[np.ndarray, np.ndarray, int]:
        m = self.counts.shape[0]
        if exclude is None:
            return self.col_total, self.doc_freq, m
        row = self.counts.getrow(exclude).toarray().ravel()
        return self.col_total - row, self.doc_freq - (row > 0), m - 1

    def similarity(
        self, q: np.ndarray, weighting: str, transform: str, exclude: int | None
    ) -> np.ndarray:
        """Cosine similarity of query counts q (W,) to every place (M,) under tf-idf."""
        col_total, doc_freq, m = self.stats(exclude)
        idf = idf_weights(col_total, doc_freq, m, weighting)
        key = (weighting, transform)
        if exclude is None and key in self._cache:
            csc, norms = self._cache[key]
        else:
            tf = self.tf(transform)
            csc = tf.tocsc() if key not in self._cache else self._cache[key][0]
            sq = tf.copy()
            sq.data **= 2
            norms = np.sqrt(sq @ (idf * idf))
            if exclude is None:
                self._cache[key] = (csc, norms)
        total = q.sum()
        n_rows = csc.shape[0]
        if total <= 0 or n_rows == 0:
            return np.zeros(n_rows)
        qtf = q / total
        if transform == "sqrt":
            qtf = np.sqrt(qtf)
        qw = qtf * idf
        qn = float(np.linalg.norm(qw))
        nz = np.flatnonzero(qw)
        if qn == 0 or nz.size == 0:
            return np.zeros(n_rows)
        coef = qw[nz] * idf[nz]
        rows_parts, vals_parts = [], []
        for w, c in zip(nz, coef):
            lo, hi = csc.indptr[w], csc.indptr[w + 1]
            rows_parts.append(csc.indices[lo:hi])
            vals_parts.append(csc.data[lo:hi] * c)
        dots = np.bincount(
            np.concatenate(rows_parts), np.concatenate(vals_parts), minlength=n_rows
        )
        denom = norms * qn
        return np.divide(dots, denom, out=np.zeros(n_rows), where=denom > 0)


@dataclass
class Decision:
    """The outcome of one query.

    order: (K,) candidate row indices, best first (by ``score``); best / second: row of
    the best candidate and of the best candidate of another place (None if none);
    accepted: whether ``best`` is taken as a match (else: a new place); ratio: the paper's
    joint-likelihood ratio runner-up / best; margin: best - runner-up score.
    """

    best: int | None
    second: int | None
    accepted: bool
    ratio: float
    margin: float
    score: np.ndarray
    order: np.ndarray


@dataclass
class Scores:
    """Similarities and likelihoods of one query against the candidate rows.

    rows: (M,) index rows the arrays refer to (all rows but an excluded one); z, L: per
    descriptor (M,) similarity and Eq. 4/5 likelihood; L_joint (M,) = Eq. 6.
    """

    rows: np.ndarray
    z: dict[str, np.ndarray]
    L: dict[str, np.ndarray]
    L_joint: np.ndarray
    zs: dict[str, np.ndarray] = field(default_factory=dict)


class PlaceIndex:
    """All places of a database in memory; ``query`` scores a place against them all."""

    def __init__(self) -> None:
        self.scans: list[str] = []
        self.places: list[str] = []
        self.conditions: list[str | None] = []
        self._desc = {name: _Descriptor(dim) for name, dim in DIMS.items()}
        self._place_codes: dict[str, int] = {}
        self._groups: list[int] = []

    def __len__(self) -> int:
        return len(self.scans)

    @classmethod
    def from_places(cls, places: Iterable[Place]) -> PlaceIndex:
        index = cls()
        index.add_many(list(places))
        return index

    def add_many(self, places: Sequence[Place]) -> None:
        if not places:
            return
        vecs = [place_vectors(p) for p in places]
        mats = {d: sp.csr_matrix(np.stack([v[d] for v in vecs])) for d in DESCRIPTORS}
        self.add_matrices(
            [p.scan for p in places], [p.place_id for p in places],
            [p.condition for p in places], mats,
        )  # fmt: skip

    def add(self, place: Place) -> None:
        self.add_many([place])

    def add_matrices(
        self,
        scans: Sequence[str],
        places: Sequence[str],
        conditions: Sequence[str | None],
        counts: dict[str, sp.spmatrix],
    ) -> None:
        """Append places given as sparse count matrices, one row per scan, per descriptor."""
        for d in DESCRIPTORS:
            if counts[d].shape[0] != len(scans):
                raise ValueError(f"{d}: {counts[d].shape[0]} rows for {len(scans)} scans")
            self._desc[d].add_matrix(counts[d])
        self.scans.extend(scans)
        self.places.extend(places)
        self.conditions.extend(conditions)
        for p in places:
            self._groups.append(self._place_codes.setdefault(p, len(self._place_codes)))

    @property
    def groups(self) -> np.ndarray:
        """(M,) integer place code per row (rows of one place share a code)."""
        return np.asarray(self._groups, dtype=np.int64)

    def counts(self, descriptor: str) -> sp.csr_matrix:
        return self._desc[descriptor].counts

    def scores(
        self, query: Place | dict[str, np.ndarray], config: MatchConfig, exclude: int | None = None
    ) -> Scores:
        """Similarities and likelihoods of ``query`` against every row but ``exclude``.

        With ``exclude`` the statistics (n_w, df_w, N, M) are those of the index without
        that row, so a leave-one-out evaluation equals querying a database built without
        it.
        """
        vecs = place_vectors(query) if isinstance(query, Place) else query
        m = len(self)
        rows = np.arange(m) if exclude is None else np.delete(np.arange(m), exclude)
        z, L, zs = {}, {}, {}
        for d in DESCRIPTORS:
            sim = self._desc[d].similarity(
                np.asarray(vecs[d], dtype=np.float64), config.weighting, config.tf, exclude
            )
            if exclude is not None:
                sim = sim[rows]
            z[d] = sim
            L[d] = likelihood(sim)
            zs[d] = zscore(sim)
        return Scores(rows, z, L, joint_likelihood(L["bosw"], L["boswp"]), zs)

    def decide(self, scores: Scores, config: MatchConfig, top_k: int = 5) -> Decision:
        """Apply ``config``'s fusion and acceptance rule to ``scores``."""
        groups = self.groups[scores.rows]
        return decide(scores, groups, config, top_k)

    def query(
        self, query: Place, config: MatchConfig, exclude: int | None = None, top_k: int = 5
    ) -> tuple[Scores, Decision]:
        s = self.scores(query, config, exclude)
        return s, self.decide(s, config, top_k)


def fused_score(scores: Scores, config: MatchConfig) -> np.ndarray:
    """The score candidates are ranked by: product of likelihoods or sum of z-scores."""
    if config.fusion == "product":
        out = np.ones_like(scores.L_joint)
        for d in config.descriptors:
            out = out * scores.L[d]
        return out
    return sum(scores.zs[d] for d in config.descriptors)


def decide(scores: Scores, groups: np.ndarray, config: MatchConfig, top_k: int = 5) -> Decision:
    """Rank candidates, pick the best and the best of another place, accept or reject.

    groups: (M,) place code per candidate row. The paper's ``ratio`` rule accepts iff the
    best fused likelihood exceeds 1 and runner-up / best <= ``max_ratio``; the ``margin``
    rule accepts iff best >= ``min_score`` and best - runner-up >= ``min_margin``.
    """
    score = fused_score(scores, config)
    if score.size == 0:
        return Decision(None, None, False, 1.0, 0.0, score, np.empty(0, np.int64))
    best, second = best_two_by_group(score, groups)
    l_best = scores.L_joint[best]
    l_second = scores.L_joint[second] if second is not None else 1.0
    joint_ratio = float(l_second / l_best) if l_best > 0 else 1.0
    if config.fusion == "product":
        s2 = score[second] if second is not None else 1.0
        margin = float(score[best] - s2)
    else:
        s2 = score[second] if second is not None else 0.0
        margin = float(score[best] - s2)
    if config.acceptance == "ratio":
        s_best = float(score[best])
        accepted, ratio = ratio_test(s_best, float(s2), config.max_ratio)
    else:
        accepted = bool(score[best] >= config.min_score and margin >= config.min_margin)
        ratio = joint_ratio
    k = min(top_k, score.size)
    order = np.argsort(-score, kind="stable")[:k]
    return Decision(best, second, accepted, ratio, margin, score, order)
