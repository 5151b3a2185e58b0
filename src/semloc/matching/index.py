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
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..labels import N_WORDS
from ..labels.vocab import BOSWD_DIM
from ..types import ScanDescription
from .calibrate import logit_of, sigmoid
from .config import ALL_DESCRIPTORS, MatchConfig, RankConfig
from .likelihood import best_two_by_group, joint_likelihood, likelihood, ratio_test, zscore
from .tfidf import idf_weights

DIMS = {"bosw": N_WORDS, "boswp": N_WORDS * N_WORDS, "boswd": BOSWD_DIM}
# vocabularies up to this size are scored with one dense (M, W) product instead of the
# inverted index: every bosw word is common, so the per-word gather would touch most rows
DENSE_MAX_DIM = 64


def place_vectors(
    place: ScanDescription, descriptors: Sequence[str] = ALL_DESCRIPTORS
) -> dict[str, np.ndarray]:
    """The count vectors of a place per descriptor: bosw (34,), boswp (1156,) row-major,
    boswd (3570,)."""
    get = {
        "bosw": lambda: place.bosw,
        "boswp": lambda: place.boswp.ravel(),
        "boswd": place.get_boswd,
    }
    return {d: np.asarray(get[d](), dtype=np.float64) for d in descriptors}


class _Descriptor:
    """Counts of one descriptor for all places plus incremental column statistics."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.col_total = np.zeros(dim)
        self.doc_freq = np.zeros(dim, dtype=np.int64)
        self._rows: list[sp.csr_matrix] = []
        self._csr = sp.csr_matrix((0, dim))
        self._cache: dict[tuple[str, str], tuple[sp.csc_matrix, np.ndarray, np.ndarray]] = {}
        self._tf: dict[str, sp.csr_matrix] = {}
        self._dense: dict[str, np.ndarray] = {}

    def add_matrix(
        self,
        counts: sp.spmatrix,
        canonical: bool = False,
        stats: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Append rows; ``canonical``: ``counts`` is a csr matrix with sorted, unique
        column indices per row already (as the database's index cache holds), so it is
        taken without a copy or a duplicate check; ``stats``: its (W,) column totals and
        (W,) document frequencies when known (the cache holds them too)."""
        if canonical and sp.issparse(counts) and counts.format == "csr":
            counts = sp.csr_matrix(
                (counts.data.astype(np.float64), counts.indices, counts.indptr),
                shape=counts.shape,
            )
        else:
            counts = sp.csr_matrix(counts, dtype=np.float64, copy=True)
            counts.sum_duplicates()  # one stored entry per (place, word): df counts places
        if counts.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} columns, found {counts.shape[1]}")
        if stats is not None:
            self.col_total += stats[0]
            self.doc_freq += stats[1]
        else:
            self.col_total += np.asarray(counts.sum(axis=0)).ravel()
            self.doc_freq += np.bincount(counts.indices[counts.data > 0], minlength=self.dim)
        self._rows.append(counts)
        self._cache.clear()
        self._tf.clear()
        self._dense.clear()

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
            csc, norms, inv_norms = self._cache[key]
        else:
            tf = self.tf(transform)
            csc = tf.tocsc() if key not in self._cache else self._cache[key][0]
            sq = tf.copy()
            sq.data **= 2
            norms = np.sqrt(sq @ (idf * idf))
            inv_norms = np.divide(1.0, norms, out=np.zeros_like(norms), where=norms > 0)
            if exclude is None:
                self._cache[key] = (csc, norms, inv_norms)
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
        if self.dim <= DENSE_MAX_DIM:
            if transform not in self._dense:
                self._dense[transform] = np.asfortranarray(self.tf(transform).toarray())
            dots = self._dense[transform] @ (qw * idf)
            dots *= inv_norms  # in place, no masks: rows with norm 0 get 0
            dots *= 1.0 / qn
            return dots
        # inverted index: only the columns (words) the query holds are read; scipy's
        # column gather + matvec runs in compiled code (measured 2.4x faster than a
        # Python loop over the postings with one bincount)
        dots = np.asarray(csc[:, nz] @ (qw[nz] * idf[nz]), dtype=np.float64).ravel()
        dots *= inv_norms
        dots *= 1.0 / qn
        return dots


@dataclass
class Decision:
    """The outcome of one query.

    order: (K,) candidate row indices, best first (by ``score``); best / second: row of
    the best candidate and of the best candidate of another place (None if none);
    accepted: whether ``best`` is taken as a match (else: a new place); ratio: the paper's
    joint-likelihood ratio runner-up / best; margin: best - runner-up score;
    verification / verified: set by the verify stage of
    :class:`semloc.matching.matcher.Matcher`; refinement: by its align stage (which, for
    ``align.method == "dense"``, also sets ``screened``: the
    coarse ICP result of every candidate it aligned).
    """

    best: int | None
    second: int | None
    accepted: bool
    ratio: float
    margin: float
    score: np.ndarray
    order: np.ndarray
    verification: Any = None  # Verification of ``best`` when verified
    verified: dict[int, Any] = field(default_factory=dict)  # candidate -> Verification
    refinement: Any = None  # IcpResult of ``best`` when its pose was refined
    graph: dict[int, Any] = field(default_factory=dict)  # candidate -> GraphMatch
    screened: dict[int, Any] = field(default_factory=dict)  # candidate -> IcpResult (dense)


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
        self._groups_array = np.empty(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.scans)

    @classmethod
    def from_places(cls, places: Iterable[ScanDescription]) -> PlaceIndex:
        index = cls()
        index.add_many(list(places))
        return index

    def add_many(self, places: Sequence[ScanDescription]) -> None:
        if not places:
            return
        vecs = [place_vectors(p) for p in places]
        mats = {d: sp.csr_matrix(np.stack([v[d] for v in vecs])) for d in ALL_DESCRIPTORS}
        self.add_matrices(
            [p.scan for p in places], [p.place_id for p in places],
            [p.condition for p in places], mats,
        )  # fmt: skip

    def add(self, place: ScanDescription) -> None:
        self.add_many([place])

    def add_matrices(
        self,
        scans: Sequence[str],
        places: Sequence[str],
        conditions: Sequence[str | None],
        counts: dict[str, sp.spmatrix],
        *,
        canonical: bool = False,
        stats: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        """Append places given as sparse count matrices, one row per scan, per descriptor
        (``canonical``, ``stats``: see ``add_matrix``)."""
        for d in ALL_DESCRIPTORS:
            if counts[d].shape[0] != len(scans):
                raise ValueError(f"{d}: {counts[d].shape[0]} rows for {len(scans)} scans")
            known = None if stats is None else stats.get(d)
            self._desc[d].add_matrix(counts[d], canonical=canonical, stats=known)
        self.scans.extend(scans)
        self.places.extend(places)
        self.conditions.extend(conditions)
        for p in places:
            self._groups.append(self._place_codes.setdefault(p, len(self._place_codes)))

    def column_stats(self, descriptor: str) -> tuple[np.ndarray, np.ndarray]:
        """(W,) column totals and (W,) document frequencies of ``descriptor``."""
        d = self._desc[descriptor]
        return d.col_total, d.doc_freq

    @property
    def groups(self) -> np.ndarray:
        """(M,) integer place code per row (rows of one place share a code)."""
        if self._groups_array.size != len(self._groups):  # rows are only ever appended
            self._groups_array = np.asarray(self._groups, dtype=np.int64)
        return self._groups_array

    def counts(self, descriptor: str) -> sp.csr_matrix:
        return self._desc[descriptor].counts

    def scores(
        self,
        query: ScanDescription | dict[str, np.ndarray],
        config: RankConfig | MatchConfig,
        exclude: int | None = None,
    ) -> Scores:
        """Similarities and likelihoods of ``query`` against every row but ``exclude``.

        With ``exclude`` the statistics (n_w, df_w, N, M) are those of the index without
        that row, so a leave-one-out evaluation equals querying a database built without
        it. config: the rank stage's config (or a whole :class:`MatchConfig`).
        """
        if isinstance(config, MatchConfig):
            config = config.rank
        vecs = place_vectors(query, config.needed) if isinstance(query, ScanDescription) else query
        m = len(self)
        rows = np.arange(m) if exclude is None else np.delete(np.arange(m), exclude)
        z, L, zs = {}, {}, {}
        for d in config.needed:
            sim = self._desc[d].similarity(
                np.asarray(vecs[d], dtype=np.float64), config.weighting, config.tf, exclude
            )
            if exclude is not None:
                sim = sim[rows]
            z[d] = sim
            mu, sigma = (float(sim.mean()), float(sim.std())) if sim.size else (None, None)
            L[d] = likelihood(sim, mu, sigma)
            zs[d] = zscore(sim, mu, sigma)
        return Scores(rows, z, L, joint_likelihood(L["bosw"], L["boswp"]), zs)

    def decide(self, scores: Scores, config: MatchConfig, top_k: int = 5) -> Decision:
        """Apply ``config``'s fusion and acceptance rule to ``scores``."""
        # all rows (no exclude): skip the (M,) gather
        groups = self.groups if scores.rows.size == len(self) else self.groups[scores.rows]
        return decide(scores, groups, config, top_k)

    def query(
        self,
        query: ScanDescription,
        config: MatchConfig,
        exclude: int | None = None,
        top_k: int = 5,
    ) -> tuple[Scores, Decision]:
        s = self.scores(query, config, exclude)
        return s, self.decide(s, config, top_k)


def fused_score(scores: Scores, config: RankConfig) -> np.ndarray:
    """The score candidates are ranked by (M,): product of likelihoods, sum of standard
    scores, or the calibrated logit."""
    if config.fusion == "product":
        out = np.ones_like(scores.L_joint)
        for d in config.descriptors:
            out = out * scores.L[d]
        return out
    if config.fusion == "logistic":
        return logit_of(scores.z, scores.zs, config.weights, config.bias)
    return sum(scores.zs[d] for d in config.descriptors)


def missing_runner_up(config: RankConfig) -> float:
    """The score a missing runner-up place counts as: likelihood 1, standard score 0, or
    the logit of a candidate with all-zero features."""
    return {"product": 1.0, "zsum": 0.0, "logistic": config.bias}[config.fusion]


def decide(scores: Scores, groups: np.ndarray, config: MatchConfig, top_k: int = 5) -> Decision:
    """Rank candidates, pick the best and the best of another place, accept or reject.

    groups: (M,) place code per candidate row. The paper's ``ratio`` rule accepts iff the
    best fused likelihood exceeds 1 and runner-up / best <= ``max_ratio``; the ``margin``
    rule accepts iff best >= ``min_score`` and best - runner-up >= ``min_margin``; the
    ``probability`` rule iff sigmoid(best logit) >= ``min_prob`` and best - runner-up >=
    ``min_margin``.
    """
    rank, accept = config.rank, config.accept
    score = fused_score(scores, rank)
    if score.size == 0:
        return Decision(None, None, False, 1.0, 0.0, score, np.empty(0, np.int64))
    best, second = best_two_by_group(score, groups)
    l_best = scores.L_joint[best]
    l_second = scores.L_joint[second] if second is not None else 1.0
    joint_ratio = float(l_second / l_best) if l_best > 0 else 1.0
    s2 = float(score[second]) if second is not None else missing_runner_up(rank)
    margin = float(score[best] - s2)
    if accept.rule == "ratio":
        accepted, ratio = ratio_test(float(score[best]), s2, accept.max_ratio)
    elif accept.rule == "probability":
        prob = float(sigmoid(score[best]))
        accepted = bool(prob >= accept.min_prob and margin >= accept.min_margin)
        ratio = joint_ratio
    else:
        accepted = bool(score[best] >= accept.min_score and margin >= accept.min_margin)
        ratio = joint_ratio
    order = top_k_order(score, top_k)
    return Decision(best, second, accepted, ratio, margin, score, order)


def top_k_order(score: np.ndarray, k: int) -> np.ndarray:
    """``np.argsort(-score, kind="stable")[:k]`` in O(M) for small k. score: (M,) -> (<=k,)."""
    k = min(k, score.size)
    if k <= 0:
        return np.empty(0, np.int64)
    if 4 * k >= score.size:
        return np.argsort(-score, kind="stable")[:k]
    kth = np.partition(score, score.size - k)[score.size - k]  # the k-th largest score
    cand = np.flatnonzero(score >= kth)  # every tie of it too, so ties break by index
    return cand[np.argsort(-score[cand], kind="stable")[:k]]
