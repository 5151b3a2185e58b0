"""Graph matching: object correspondences between two places and a graph similarity.

1. **Node similarity** ``s_ij`` between query object i and candidate object j: zero
   unless they share a word; otherwise the product of a size term
   ``exp(-(log e_i - log e_j)^2 / (2 size_sigma^2))`` over the sizes along the
   principal axes (the radius when sizes are unknown), a neighbourhood term, the cosine
   of their neighbourhood signatures (:func:`semloc.descriptors.graph.node_signatures`)
   mixed as ``neighbourhood_floor + (1 - neighbourhood_floor) * cos``, and, with
   ``color_weight > 0``, a colour term over the hue histograms.
2. **Candidates**: the ``candidates`` best j for each i (and s_ij >= ``min_node``).
3. **Consistency** (spectral matching, Leordeanu & Hebert 2005): two candidate
   correspondences (i, j), (k, l) agree when the link i-k has the length and the height
   difference (along ``up``) of the link j-l; the affinity
   ``A_ab = sqrt(s_a s_b) exp(-(dd^2 + dh^2) / (2 sigma^2))`` (0 beyond 3 sigma or when
   they share an object), ``A_aa = s_a``. The principal eigenvector of A scores every
   correspondence by how well it fits a large mutually consistent set; correspondences are
   taken greedily by that score, one-to-one, each consistent with the majority of those
   already taken.
4. **Graph similarity**: the summed node similarity of the consistent correspondences
   over ``sqrt(M N)``, in [0, 1]: 1 for a place against itself, near 0 for unrelated
   rooms, low for a twin (same furniture, another layout: neighbourhoods and links
   disagree).

Everything here is invariant to a rigid motion of either scan that keeps ``up``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..color import N_HIST
from ..configs import check
from ..descriptors.graph import LINK_RADIUS, node_signatures
from ..types import Objects


@dataclass(frozen=True)
class GraphConfig:
    """size_sigma: spread of the log size ratio; neighbourhood_floor: node similarity
    kept when neighbourhoods share nothing; color_weight: weight of the hue histogram
    term (0: colour ignored, the default: lighting changes colour); candidates: per query
    object; min_node: smallest node similarity considered; sigma: link agreement scale,
    metres; radius: neighbourhood radius, metres."""

    size_sigma: float = 0.35
    neighbourhood_floor: float = 0.2
    color_weight: float = 0.0
    candidates: int = 4
    min_node: float = 0.05
    sigma: float = 0.12
    radius: float = LINK_RADIUS

    def __post_init__(self) -> None:
        check(self.size_sigma > 0 and self.sigma > 0 and self.radius > 0,
              "graph size_sigma, sigma and radius must be > 0")  # fmt: skip
        check(0 <= self.neighbourhood_floor <= 1, "graph.neighbourhood_floor must lie in [0, 1]")
        check(self.color_weight >= 0, "graph.color_weight must be >= 0")
        check(self.candidates >= 1, "graph.candidates must be >= 1")
        check(0 <= self.min_node <= 1, "graph.min_node must lie in [0, 1]")


@dataclass
class GraphMatch:
    """pairs: (K, 2) consistent (query, candidate) object indices; weights: (K,) their
    node similarity; similarity: the graph similarity in [0, 1]."""

    pairs: np.ndarray
    weights: np.ndarray
    similarity: float


def _sizes(o: Objects) -> np.ndarray:
    if o.extents is not None:
        return np.maximum(np.asarray(o.extents, dtype=np.float64), 0.01)
    r = np.maximum(np.asarray(o.radii, dtype=np.float64), 0.005)
    return (2 * r)[:, None]


def node_similarity(
    query: Objects,
    candidate: Objects,
    config: GraphConfig | None = None,
    *,
    prepared: dict | None = None,
) -> np.ndarray:
    """(M, N) node similarity in [0, 1] (module doc, step 1). prepared: a dict kept
    across calls with one query (its log sizes and neighbourhood signatures)."""
    config = config or GraphConfig()
    same = np.asarray(query.words)[:, None] == np.asarray(candidate.words)[None, :]

    def query_nodes():
        return np.log(_sizes(query)), node_signatures(query, config.radius)

    lq, sig_q = _query_side(query, config.radius, prepared, "nodes", query_nodes)
    lc = np.log(_sizes(candidate))
    if lq.shape[1] != lc.shape[1]:  # one side has only radii
        lq, lc = lq[:, :1], lc[:, :1]
    dlog = lq[:, None, :] - lc[None, :, :]
    size = np.exp(-(dlog**2).mean(axis=2) / (2 * config.size_sigma**2))
    cos = sig_q @ node_signatures(candidate, config.radius).T
    f = config.neighbourhood_floor
    s = size * (f + (1 - f) * cos)
    if config.color_weight > 0 and query.hists is not None and candidate.hists is not None:
        hq = np.sqrt(np.asarray(query.hists).reshape(-1, N_HIST))
        hc = np.sqrt(np.asarray(candidate.hists).reshape(-1, N_HIST))
        bhatt = np.clip(hq @ hc.T, 0.0, 1.0)  # Bhattacharyya coefficient
        s = s * ((1 - config.color_weight) + config.color_weight * bhatt)
    return np.where(same, s, 0.0)


def _query_side(query: Objects, radius: float, prepared: dict | None, what: object, make):
    """``make()``, kept in ``prepared`` (a dict that lives as long as one query, None:
    nothing kept) under ``(what, radius, the query's identity)``: what a query
    contributes to every candidate's match is computed once."""
    if prepared is None:
        return make()
    key = (what, radius, id(query))
    if key not in prepared:
        prepared[key] = make()
    return prepared[key]


def _heights(o: Objects, up: np.ndarray | None) -> np.ndarray:
    u = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    return np.asarray(o.centers, dtype=np.float64) @ u


def _distances(c: np.ndarray) -> np.ndarray:
    """(M, M) distances between the rows of c (M, 3)."""
    sq = (c * c).sum(axis=1)
    return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * c @ c.T, 0.0))


def match_graphs(
    query: Objects,
    candidate: Objects,
    config: GraphConfig | None = None,
    *,
    up_query: np.ndarray | None = None,
    up_candidate: np.ndarray | None = None,
    prepared: dict | None = None,
) -> GraphMatch:
    """Consistent object correspondences and the graph similarity (module doc).
    prepared: a dict kept across the calls of one query with one ``up_query`` (what the
    query side needs is computed once: the same numbers)."""
    config = config or GraphConfig()
    m, n = len(query), len(candidate)
    empty = GraphMatch(np.empty((0, 2), np.int64), np.empty(0), 0.0)
    if m == 0 or n == 0:
        return empty
    s = node_similarity(query, candidate, config, prepared=prepared)
    k = min(config.candidates, n)
    top = np.argsort(-s, axis=1, kind="stable")[:, :k]
    qi = np.repeat(np.arange(m), k)
    cj = top.ravel()
    sa = s[qi, cj]
    keep = sa >= config.min_node
    qi, cj, sa = qi[keep], cj[keep], sa[keep]
    if len(qi) == 0:
        return empty
    cq = np.asarray(query.centers, dtype=np.float64)
    cc = np.asarray(candidate.centers, dtype=np.float64)
    up_key = None if up_query is None else tuple(np.asarray(up_query, float).ravel().tolist())
    hq, dq_all = _query_side(query, config.radius, prepared, ("links", up_key),
                             lambda: (_heights(query, up_query), _distances(cq)))  # fmt: skip
    hc = _heights(candidate, up_candidate)
    dq = dq_all[np.ix_(qi, qi)]
    dc = _distances(cc)[np.ix_(cj, cj)]
    dd = dq - dc
    dh = (hq[qi][:, None] - hq[qi][None]) - (hc[cj][:, None] - hc[cj][None])
    e = (dd**2 + dh**2) / (2 * config.sigma**2)
    A = np.sqrt(sa[:, None] * sa[None, :]) * np.exp(-e)
    A[e > 4.5] = 0.0  # beyond 3 sigma: inconsistent
    conflict = (qi[:, None] == qi[None, :]) | (cj[:, None] == cj[None, :])
    A[conflict] = 0.0
    A[np.diag_indices_from(A)] = sa
    x = np.full(len(sa), 1.0 / np.sqrt(len(sa)))
    for it in range(40):  # power iteration; A is non-negative and symmetric
        y = A @ x
        norm = float(np.sqrt(y @ y))
        if norm == 0:
            break
        y /= norm
        done = it % 4 == 3 and float(np.abs(y - x).max()) < 1e-4
        x = y
        if done:
            break
    consistent = A > 0
    support = np.zeros(len(sa), dtype=np.int64)  # how many taken ones each agrees with
    taken: list[int] = []
    used_q: set[int] = set()
    used_c: set[int] = set()
    qs, cs = qi.tolist(), cj.tolist()
    floor = 0.1 * float(x.max())
    for a in np.argsort(-x, kind="stable").tolist():
        if x[a] < floor:
            break
        if qs[a] in used_q or cs[a] in used_c or support[a] * 2 < len(taken):
            continue
        taken.append(a)
        support += consistent[:, a]
        used_q.add(qs[a])
        used_c.add(cs[a])
    t = np.asarray(taken, dtype=np.int64)
    pairs = np.column_stack([qi[t], cj[t]]).astype(np.int64)
    w = sa[t]
    sim = float(w.sum() / np.sqrt(m * n)) if len(t) > 1 else 0.0
    return GraphMatch(pairs, w, min(sim, 1.0))
