"""In-memory place index: sparse count matrices, incremental tf-idf statistics, queries.

The index keeps, per descriptor, the raw counts of every place as a sparse (M, W) matrix
and the column statistics tf-idf needs (occurrences per word ``n_w``, places per word
``df_w``), updated as places are added. A query touches only the columns (words) the
query holds (an inverted index), so its cost grows with how common its words are, not
with the number of places times the vocabulary.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .._optional import OptionalKernels
from ..labels import N_WORDS
from ..labels.vocab import BOSWD_DIM
from ..types import ScanDescription
from .calibrate import logit_folded, logit_of, sigmoid
from .config import ALL_DESCRIPTORS, MatchConfig, RankConfig
from .likelihood import (
    best_two_by_group,
    joint_likelihood,
    likelihood,
    likelihood_at,
    ratio_test,
    zscore,
)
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


class _Weighted:
    """The term frequencies of one descriptor under one transform, kept as places are
    added: a merged part (csr rows, their squares, and the csc inverted index) and a
    tail of the blocks added since, merged once the tail holds more than
    ``_TAIL_FRACTION`` of the rows (and ``_TAIL_MIN`` rows at least). Every per-row
    number (its tf, its norm, its dot product with a query) is computed in the same
    order whether a row is in the merged part or in the tail, so scores do not depend
    on how the places were added."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.csr = sp.csr_matrix((0, dim))
        self.sq = sp.csr_matrix((0, dim))
        self.csc = sp.csc_matrix((0, dim))
        self.tail: list[tuple[sp.csr_matrix, sp.csr_matrix]] = []  # (tf, tf**2) blocks
        self.tail_rows = 0
        self.dense: np.ndarray | None = None  # (capacity, W) Fortran, rows [0, m) set
        self.m = 0

    def add(self, tf: sp.csr_matrix, sq: sp.csr_matrix, dense: bool) -> None:
        """Append rows: ``tf`` (K, W) with sorted column indices, ``sq`` its squares
        (in the order the norms sum them)."""
        self.tail.append((tf, sq))
        self.tail_rows += tf.shape[0]
        if dense:
            need = self.m + tf.shape[0]
            if self.dense is None or self.dense.shape[0] < need:
                grown = np.zeros((max(need, 2 * self.m, 64), self.dim), order="F")
                if self.dense is not None:
                    grown[: self.m] = self.dense[: self.m]
                self.dense = grown
            self.dense[self.m : need] = tf.toarray()
        self.m += tf.shape[0]
        if self.tail_rows > max(_TAIL_MIN, _TAIL_FRACTION * (self.m - self.tail_rows)):
            self.merge()

    def merge(self) -> None:
        if not self.tail:
            return
        self.csr = _stacked(self.csr, [b for b, _ in self.tail])
        self.sq = _stacked(self.sq, [q for _, q in self.tail])
        self.csc = self.csr.tocsc()
        self.tail, self.tail_rows = [], 0

    def norms(self, idf2: np.ndarray) -> np.ndarray:
        """(M,) tf-idf norms of every row: sqrt(sum_w tf_w**2 idf_w**2)."""
        parts = [self.sq @ idf2, *(q @ idf2 for _, q in self.tail)]
        return np.sqrt(np.concatenate(parts))

    def dots(self, w: np.ndarray, nz: np.ndarray) -> np.ndarray:
        """(M,) dot products of every row with ``w`` (W,), zero outside ``nz``: the
        inverted index (columns ``nz`` of the csc) for the merged rows, the tail's csr
        rows (the same sums: the zeros of ``w`` add nothing) for the others."""
        head = _column_dots(self.csc, w, nz)
        if not self.tail:
            return head
        return np.concatenate(
            [head, *(np.asarray(b @ w, np.float64).ravel() for b, _ in self.tail)]
        )


_KERNELS = OptionalKernels.of_module("semloc.matching._index_kernels")

#: within the block, the inverted index is read by scipy (tests compare the two paths)
numpy_postings = _KERNELS.off


def _column_dots(csc: sp.csc_matrix, w: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(M,) ``csc[:, cols] @ w[cols]``: one compiled walk over the postings of the
    columns with numba (on two threads, each over half of the rows, for an index of
    :data:`_SPLIT_ROWS` rows or more), else scipy's column gather and product: the same
    sums in the same order, so the same numbers either way (a row's sum runs over the
    columns in ``cols`` order, however each column's postings are stored)."""
    kernels = _KERNELS.get()
    if kernels is None or _KERNELS.switched_off:
        return np.asarray(csc[:, cols] @ w[cols], dtype=np.float64).ravel()
    m = csc.shape[0]
    if not csc.has_sorted_indices:  # the row ranges need postings sorted by row
        csc = csc.sorted_indices()
    args = (csc.indptr, csc.indices, np.asarray(csc.data, np.float64),
            np.ascontiguousarray(cols, np.int64), np.ascontiguousarray(w, np.float64))  # fmt: skip
    out = np.zeros(m, np.float64)
    if m < _SPLIT_ROWS or walk_threads() < 2:
        kernels.column_dots_rows(*args, 0, m, out)
        return out
    half = m // 2
    other = _split_pool().submit(kernels.column_dots_rows, *args, half, m, out)
    kernels.column_dots_rows(*args, 0, half, out)
    other.result()
    return out


# an index of this many rows or more is walked on two threads (below it, handing half of
# the walk to a thread costs more than it saves)
_SPLIT_ROWS = 20_000
_POOL: list = []
_POOL_LOCK = threading.Lock()
_WALK_THREADS: list[int] = []  # set by limit_walk_threads; empty: the usable cores, <= 2


def walk_threads() -> int:
    """Threads the inverted index is walked on in this process: 2 where 2 cores are
    usable (this process's CPU affinity), unless :func:`limit_walk_threads` said 1."""
    if _WALK_THREADS:
        return _WALK_THREADS[0]
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return min(2, cores)


def limit_walk_threads(n: int) -> None:
    """Walk the inverted index on at most ``n`` threads in this process (1: one walk;
    a process that is one of several query workers sets it, so that N workers use N
    cores)."""
    _WALK_THREADS[:] = [max(1, min(2, int(n)))]


def _split_pool():
    """The one worker thread that walks the other half of a split inverted index."""
    with _POOL_LOCK:
        if not _POOL:
            from concurrent.futures import ThreadPoolExecutor

            _POOL.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="semloc-index"))
        return _POOL[0]


def _forget_pool_after_fork() -> None:
    """A forked child inherits the pool but not its thread (a walk handed to it would
    never finish): the child starts a pool of its own when it needs one."""
    global _POOL_LOCK
    _POOL_LOCK = threading.Lock()
    _POOL.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_after_fork)


def _stacked(head: sp.csr_matrix, blocks: list[sp.csr_matrix]) -> sp.csr_matrix:
    """``head`` with ``blocks`` below it, as one csr matrix; the one block itself when
    ``head`` has no rows (an index built at once: a copy of every row saved)."""
    if head.shape[0] == 0 and len(blocks) == 1 and blocks[0].format == "csr":
        return blocks[0]
    return sp.vstack([head, *blocks], format="csr")


# the tail of rows added since the last merge is merged once it exceeds this share of
# the merged rows, and this count (a merge rebuilds the inverted index: O(nnz))
_TAIL_FRACTION, _TAIL_MIN = 0.125, 256


class _Descriptor:
    """Counts of one descriptor for all places plus incremental column statistics, and
    the term frequencies per transform, kept incrementally (:class:`_Weighted`): adding
    places costs the new rows, and a query after an add rebuilds nothing (the norms,
    which every row's idf changes, are one sparse product)."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.col_total = np.zeros(dim)
        self.doc_freq = np.zeros(dim, dtype=np.int64)
        self._rows: list[sp.csr_matrix] = []
        self._csr = sp.csr_matrix((0, dim))
        self._weighted: dict[str, _Weighted] = {}
        self._norms: dict[tuple[str, str], tuple[int, np.ndarray]] = {}  # key -> (M, 1/norm)
        self.m = 0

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
        self.m += counts.shape[0]
        for transform, weighted in self._weighted.items():
            weighted.add(*_tf(counts, transform), self.dim <= DENSE_MAX_DIM)

    @property
    def counts(self) -> sp.csr_matrix:
        if self._rows:
            self._csr = _stacked(self._csr, self._rows)
            self._rows = []
        return self._csr

    def weighted(self, transform: str) -> _Weighted:
        """The term frequencies under ``transform``, built from every row on first use
        and kept up to date by every later add."""
        if transform not in self._weighted:
            w = _Weighted(self.dim)
            w.add(*_tf(self.counts, transform), self.dim <= DENSE_MAX_DIM)
            w.merge()
            self._weighted[transform] = w
        return self._weighted[transform]

    def tf(self, transform: str) -> sp.csr_matrix:
        """(M, W) term frequencies (optionally sqrt)."""
        w = self.weighted(transform)
        w.merge()
        return w.csr

    def stats(self, exclude: int | None) -> tuple[np.ndarray, np.ndarray, int]:
        m = self.m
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
        weighted = self.weighted(transform)
        key = (weighting, transform)
        kept = self._norms.get(key)
        if exclude is None and kept is not None and kept[0] == self.m:
            inv_norms = kept[1]
        else:
            norms = weighted.norms(idf * idf)
            inv_norms = np.divide(1.0, norms, out=np.zeros_like(norms), where=norms > 0)
            if exclude is None:
                self._norms[key] = (self.m, inv_norms)
        total = q.sum()
        n_rows = self.m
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
        if weighted.dense is not None:
            dots = weighted.dense[:n_rows] @ (qw * idf)
            dots *= inv_norms  # in place, no masks: rows with norm 0 get 0
            dots *= 1.0 / qn
            return dots
        # inverted index: only the columns (words) the query holds are read; scipy's
        # column gather + matvec runs in compiled code (measured 2.4x faster than a
        # Python loop over the postings with one bincount)
        dots = weighted.dots(qw * idf, nz)
        dots *= inv_norms
        dots *= 1.0 / qn
        return dots


def _tf(counts: sp.csr_matrix, transform: str) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(K, W) term frequencies of count rows (K, W), each row over its total and square
    rooted for ``sqrt``, with sorted column indices; and their squares, whose rows keep
    the order of the product that made them (the order the norms were always summed
    in: every per-row number is the one an index built at once computes)."""
    total = np.asarray(counts.sum(axis=1)).ravel()
    inv = np.divide(1.0, total, out=np.zeros_like(total), where=total > 0)
    tf = sp.csr_matrix(sp.diags(inv) @ counts)
    if transform == "sqrt":
        tf.data = np.sqrt(tf.data)
    sq = tf.copy()
    sq.data **= 2
    tf.sort_indices()
    return tf, sq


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
    coarse ICP result of every candidate it aligned, ``contradicted``: those of them
    the wall-through-floor test ruled out, with their shares, ``shared`` and
    ``seen_shared``: the space shared with ``best``, and the same where both saw).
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
    shared: float = float("nan")  # space shared with ``best`` once aligned (dense)
    # the same where both saw, when measured (dense, ``accept.seen_shared`` > 0)
    seen_shared: float = float("nan")
    walls: float = float("nan")  # wall-through-floor share with ``best`` (dense, test on)
    # candidate -> its share, for the screened alignments the wall test ruled out (dense)
    contradicted: dict[int, float] = field(default_factory=dict)


class Scores:
    """Similarities and likelihoods of one query against the candidate rows.

    rows: (M,) index rows the arrays refer to (all rows but an excluded one); z: per
    descriptor (M,) similarity; stats: per descriptor (mu, sigma), the mean and
    population standard deviation of its z over the M rows (None when M = 0).

    L (per descriptor (M,) Eq. 4/5 likelihood), L_joint ((M,) Eq. 6) and zs (per
    descriptor (M,) standard score) are computed from z and stats on first use and kept:
    a query ranked by the calibrated logit needs them only at the few rows it reports
    (:meth:`joint_at`), not over all M. Hand-made scores may pass them instead of stats.
    """

    def __init__(
        self,
        rows: np.ndarray,
        z: dict[str, np.ndarray],
        L: dict[str, np.ndarray] | None = None,
        L_joint: np.ndarray | None = None,
        zs: dict[str, np.ndarray] | None = None,
        stats: dict[str, tuple[float | None, float | None]] | None = None,
    ) -> None:
        self.rows = rows
        self.z = z
        self.stats = stats  # as given: hand-made scores without it keep their own zs
        self._L, self._L_joint, self._zs = L, L_joint, zs
        self._computed: dict[str, tuple[float | None, float | None]] = {}

    def _stats(self, d: str) -> tuple[float | None, float | None]:
        if self.stats is not None:
            return self.stats[d]
        if d not in self._computed:
            self._computed[d] = _mean_std(self.z[d])
        return self._computed[d]

    @property
    def L(self) -> dict[str, np.ndarray]:
        if self._L is None:
            self._L = {d: likelihood(v, *self._stats(d)) for d, v in self.z.items()}
        return self._L

    @property
    def L_joint(self) -> np.ndarray:
        if self._L_joint is None:
            self._L_joint = joint_likelihood(self.L["bosw"], self.L["boswp"])
        return self._L_joint

    @property
    def zs(self) -> dict[str, np.ndarray]:
        if self._zs is None:
            self._zs = {d: zscore(v, *self._stats(d)) for d, v in self.z.items()}
        return self._zs

    def likelihood_at(self, d: str, r: int) -> float:
        """Eq. 4/5 of descriptor ``d`` at row position ``r`` (the number ``L[d][r]``
        holds, without computing all M)."""
        if self._L is not None:
            return float(self._L[d][r])
        return likelihood_at(float(self.z[d][r]), *self._stats(d))

    def joint_at(self, r: int) -> float:
        """Eq. 6 at row position ``r`` (``L_joint[r]``)."""
        if self._L_joint is not None:
            return float(self._L_joint[r])
        return self.likelihood_at("bosw", r) * self.likelihood_at("boswp", r)


def _mean_std(z: np.ndarray) -> tuple[float | None, float | None]:
    return (float(z.mean()), float(z.std())) if z.size else (None, None)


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

    def counts_of(self, descriptor: str, rows: Sequence[int]) -> sp.csr_matrix:
        """(len(rows), W) int64 csr: the counts of ``descriptor`` of the given rows, in
        that order (a gather of their entries: a few rows out of 100k without scipy's
        general fancy indexing)."""
        c = self.counts(descriptor)
        rows = np.asarray(rows, dtype=np.int64)
        lo, hi = c.indptr[rows], c.indptr[rows + 1]
        k = hi - lo
        indptr = np.zeros(len(rows) + 1, np.int64)
        np.cumsum(k, out=indptr[1:])
        at = np.repeat(lo - indptr[:-1], k) + np.arange(indptr[-1])
        return sp.csr_matrix(
            (c.data[at].astype(np.int64), c.indices[at], indptr), shape=(len(rows), c.shape[1])
        )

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
        z, stats = {}, {}
        for d in config.needed:
            sim = self._desc[d].similarity(
                np.asarray(vecs[d], dtype=np.float64), config.weighting, config.tf, exclude
            )
            if exclude is not None:
                sim = sim[rows]
            z[d] = sim
            stats[d] = _mean_std(sim)
        return Scores(rows, z, stats=stats)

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
        if scores.stats is not None:
            return logit_folded(scores.z, scores.stats, config.weights, config.bias)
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
    l_best = scores.joint_at(best)
    l_second = scores.joint_at(second) if second is not None else 1.0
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
