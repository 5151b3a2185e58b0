"""PlaceIndex against a direct dense computation; leave-one-out; incremental adds; decide()."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from semloc.errors import FormatError, InputError
from semloc.labels import N_WORDS
from semloc.labels.vocab import BOSWD_DIM
from semloc.matching.config import (
    DEFAULT,
    PAPER,
    AcceptConfig,
    MatchConfig,
    RankConfig,
    get_preset,
)
from semloc.matching.index import PlaceIndex, Scores, decide, fused_score, place_vectors
from semloc.matching.likelihood import likelihood
from semloc.matching.tfidf import cosine, idf_weights, tfidf
from semloc.types import Objects, ScanDescription

CONFIGS = [
    MatchConfig(rank=RankConfig(weighting=w, tf=t))
    for w in ("paper", "idf", "none")
    for t in ("linear", "sqrt")
]


def _place(bosw, boswp, scan, place=None):
    return ScanDescription(scan, place, bosw, boswp, Objects.empty())


@st.composite
def place_sets(draw, min_size=1, max_size=7):
    m = draw(st.integers(min_size, max_size))
    out = []
    for k in range(m):
        # few words, small counts: shared words, absent words and empty places all occur
        bosw = np.zeros(N_WORDS, np.int64)
        words = draw(st.lists(st.integers(0, 5), max_size=5))
        for w in words:
            bosw[w] += draw(st.integers(1, 20))
        boswp = np.zeros((N_WORDS, N_WORDS), np.int64)
        for a, b in draw(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)), max_size=4)):
            boswp[a, b] += 1
        out.append(_place(bosw, boswp, f"scan{k}", f"p{draw(st.integers(0, 3))}"))
    return out


def _dense_z(
    db: list[ScanDescription], query: ScanDescription, cfg: MatchConfig
) -> dict[str, np.ndarray]:
    """tf-idf + cosine from tfidf.py on dense matrices: the reference."""
    out = {}
    for d in ("bosw", "boswp"):
        counts = np.stack([place_vectors(p)[d] for p in db]) if db else np.zeros((0, 1))
        q = place_vectors(query)[d]
        if not db:
            out[d] = np.zeros(0)
            continue
        idf = idf_weights(counts.sum(0), (counts > 0).sum(0), len(db), cfg.rank.weighting)
        out[d] = cosine(tfidf(q, idf, cfg.rank.tf), tfidf(counts, idf, cfg.rank.tf))
    return out


def _assert_scores_equal(a: Scores, b: Scores):
    for d in ("bosw", "boswp"):
        np.testing.assert_allclose(a.z[d], b.z[d], atol=1e-12)
        np.testing.assert_allclose(a.L[d], b.L[d], rtol=1e-9)
        np.testing.assert_allclose(a.zs[d], b.zs[d], atol=1e-6)
    np.testing.assert_allclose(a.L_joint, b.L_joint, rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(db=place_sets(), query=place_sets(1, 1), cfg=st.sampled_from(CONFIGS))
def test_similarities_equal_dense_computation(db, query, cfg):
    (q,) = query
    index = PlaceIndex.from_places(db)
    s = index.scores(q, cfg)
    ref = _dense_z(db, q, cfg)
    np.testing.assert_array_equal(s.rows, np.arange(len(db)))
    for d in ("bosw", "boswp"):
        np.testing.assert_allclose(s.z[d], ref[d], atol=1e-12)
        np.testing.assert_allclose(s.L[d], likelihood(ref[d]), rtol=1e-9)
    np.testing.assert_allclose(s.L_joint, s.L["bosw"] * s.L["boswp"])
    # a second call (cached statistics) gives the same result
    _assert_scores_equal(index.scores(q, cfg), s)


def test_hand_case_paper_weighting():
    bosw_a = np.zeros(N_WORDS)
    bosw_a[[0, 2]] = [2, 2]
    bosw_b = np.zeros(N_WORDS)
    bosw_b[[0, 1]] = [1, 1]
    zero = np.zeros((N_WORDS, N_WORDS))
    index = PlaceIndex.from_places([_place(bosw_a, zero, "a"), _place(bosw_b, zero, "b")])
    s = index.scores(_place(bosw_a, zero, "q"), PAPER)
    l2, l3, l6 = np.log(2), np.log(3), np.log(6)
    expected_b = 0.25 * l2**2 / (0.5 * np.hypot(l2, l3) * 0.5 * np.hypot(l2, l6))
    np.testing.assert_allclose(s.z["bosw"], [1.0, expected_b])
    np.testing.assert_array_equal(s.z["boswp"], [0.0, 0.0])  # empty descriptors
    np.testing.assert_array_equal(s.L["boswp"], [1.0, 1.0])


@settings(max_examples=60, deadline=None)
@given(db=place_sets(2, 7), query=place_sets(1, 1), cfg=st.sampled_from(CONFIGS), data=st.data())
def test_leave_one_out_equals_index_without_row(db, query, cfg, data):
    (q,) = query
    i = data.draw(st.integers(0, len(db) - 1))
    full = PlaceIndex.from_places(db)
    full.scores(q, cfg)  # fill the cache first: exclude must not use stale statistics
    loo = full.scores(q, cfg, exclude=i)
    without = PlaceIndex.from_places(db[:i] + db[i + 1 :])
    ref = without.scores(q, cfg)
    np.testing.assert_array_equal(loo.rows, np.delete(np.arange(len(db)), i))
    _assert_scores_equal(loo, ref)
    # and the decision is the same, up to the row numbering
    d_loo, d_ref = full.decide(loo, cfg), without.decide(ref, cfg)
    top2 = np.sort(d_ref.score)[-2:]
    # the two ways of computing the statistics differ in the last bits: skip near ties
    assume(top2.size < 2 or abs(top2[1] - top2[0]) > 1e-9 * max(1.0, abs(top2[1])))
    assert d_loo.accepted == d_ref.accepted
    assert d_loo.ratio == pytest.approx(d_ref.ratio)
    assert d_loo.best == d_ref.best and d_loo.second == d_ref.second
    # excluding did not disturb the full index
    _assert_scores_equal(full.scores(q, cfg), PlaceIndex.from_places(db).scores(q, cfg))


@settings(max_examples=40, deadline=None)
@given(db=place_sets(2, 7), query=place_sets(1, 1), cfg=st.sampled_from(CONFIGS), data=st.data())
def test_two_batches_equal_one(db, query, cfg, data):
    (q,) = query
    k = data.draw(st.integers(1, len(db) - 1))
    one = PlaceIndex.from_places(db)
    two = PlaceIndex()
    two.add_many(db[:k])
    two.scores(q, cfg)  # a query between the batches must not leave stale caches
    for p in db[k:]:
        two.add(p)
    assert two.scans == one.scans and two.places == one.places
    np.testing.assert_array_equal(two.groups, one.groups)
    for d in ("bosw", "boswp"):
        assert (two.counts(d) != one.counts(d)).nnz == 0
    _assert_scores_equal(two.scores(q, cfg), one.scores(q, cfg))


def test_groups_and_metadata():
    z = np.zeros(N_WORDS)
    zp = np.zeros((N_WORDS, N_WORDS))
    index = PlaceIndex()
    index.add_many([])
    assert len(index) == 0
    index.add_many([_place(z, zp, "a1", "A"), _place(z, zp, "b1", "B"), _place(z, zp, "a2", "A")])
    index.add(ScanDescription("c", None, z, zp, Objects.empty(), condition="dim"))
    assert len(index) == 4
    np.testing.assert_array_equal(index.groups, [0, 1, 0, 2])
    assert index.places == ["A", "B", "A", "c"]  # a scan without place is its own place
    assert index.conditions == [None, None, None, "dim"]
    with pytest.raises(ValueError):
        index.add_matrices(
            ["x"],
            ["X"],
            [None],
            {"bosw": sp.csr_matrix((2, N_WORDS)), "boswp": sp.csr_matrix((1, N_WORDS**2))},
        )


def test_empty_index_and_empty_query():
    index = PlaceIndex()
    q = _place(np.ones(N_WORDS), np.zeros((N_WORDS, N_WORDS)), "q")
    s = index.scores(q, PAPER)
    assert s.rows.shape == (0,) and s.z["bosw"].shape == (0,)
    d = index.decide(s, PAPER)
    assert d.best is None and not d.accepted and d.order.shape == (0,)
    index.add(q)
    empty = _place(np.zeros(N_WORDS), np.zeros((N_WORDS, N_WORDS)), "e")
    np.testing.assert_array_equal(index.scores(empty, PAPER).z["bosw"], [0.0])


# ---------------------------------------------------------------- decide() on hand-made Scores


def _scores(l_sw, l_swp, zs_sw=None, zs_swp=None):
    l_sw, l_swp = np.asarray(l_sw, float), np.asarray(l_swp, float)
    zs = {}
    if zs_sw is not None:
        zs = {"bosw": np.asarray(zs_sw, float), "boswp": np.asarray(zs_swp, float)}
    return Scores(
        np.arange(len(l_sw)),
        {"bosw": l_sw * 0, "boswp": l_swp * 0},
        {"bosw": l_sw, "boswp": l_swp},
        l_sw * l_swp,
        zs,
    )


def test_ratio_rule_accepts():
    s = _scores([2.0, 1.0, 1.5], [2.0, 1.0, 1.0])  # joint [4, 1, 1.5]
    d = decide(s, np.array([0, 1, 2]), PAPER)
    assert d.best == 0 and d.second == 2
    assert d.accepted and d.ratio == pytest.approx(1.5 / 4)
    assert d.margin == pytest.approx(2.5)
    np.testing.assert_array_equal(d.order, [0, 2, 1])
    np.testing.assert_allclose(d.score, [4, 1, 1.5])


def test_ratio_rule_runner_up_from_other_place():
    s = _scores([2.0, 1.0, 1.9], [2.0, 1.0, 2.0])  # joint [4, 1, 3.8]
    assert not decide(s, np.array([0, 1, 2]), PAPER).accepted  # 3.8 / 4 > 0.8
    d = decide(s, np.array([0, 1, 0]), PAPER)  # row 2 is the same place as row 0
    assert d.second == 1 and d.accepted and d.ratio == pytest.approx(0.25)


def test_ratio_rule_threshold_and_nothing_remarkable():
    s = _scores([5.0, 4.0], [1.0, 1.0])
    d = decide(s, np.array([0, 1]), PAPER)
    assert d.accepted and d.ratio == pytest.approx(0.8)  # inclusive
    d = decide(s, np.array([0, 1]), PAPER.updated({"accept": {"max_ratio": 0.79}}))
    assert not d.accepted
    d = decide(_scores([1.0, 1.0], [1.0, 1.0]), np.array([0, 1]), PAPER)
    assert not d.accepted and d.ratio == 1.0
    d = decide(_scores([3.0, 1.0], [1.0, 1.0]), np.array([5, 5]), PAPER)  # one place only
    assert d.second is None and d.accepted and d.ratio == pytest.approx(1 / 3)


def test_ratio_rule_single_descriptor():
    s = _scores([1.0, 1.0], [4.0, 1.0])  # boswp alone is decisive, bosw is not
    cfg = PAPER.updated({"rank": {"descriptors": ["bosw"]}})
    np.testing.assert_array_equal(fused_score(s, cfg.rank), [1.0, 1.0])
    assert not decide(s, np.array([0, 1]), cfg).accepted
    assert decide(s, np.array([0, 1]), PAPER.updated({"rank": {"descriptors": ["boswp"]}})).accepted


ZSUM = MatchConfig(
    rank=RankConfig(weighting="idf", tf="sqrt", fusion="zsum"),
    accept=AcceptConfig(rule="margin", min_score=4.0, min_margin=1.5),
)


def test_margin_rule():
    cfg = ZSUM  # zsum fusion, margin rule: min_score 4.0, min_margin 1.5
    s = _scores([3.0, 1.0, 1.0], [2.0, 1.0, 1.0], [3.0, 1.0, 0.0], [2.0, 0.5, 0.0])
    d = decide(s, np.array([0, 1, 2]), cfg)  # zsum [5, 1.5, 0]
    assert d.best == 0 and d.second == 1
    assert d.accepted and d.margin == pytest.approx(3.5)
    assert d.ratio == pytest.approx(1.0 / 6.0)  # the joint-likelihood ratio, reported
    np.testing.assert_array_equal(d.order, [0, 1, 2])


@pytest.mark.parametrize(
    "best,second,accepted",
    [(4.0, 2.5, True), (3.75, 2.0, False), (6.0, 4.75, False), (6.0, 4.5, True)],
)
def test_margin_rule_boundaries(best, second, accepted):
    s = _scores([1.0, 1.0], [1.0, 1.0], [best / 2, second / 2], [best / 2, second / 2])
    d = decide(s, np.array([0, 1]), ZSUM)
    assert d.accepted is accepted
    assert d.margin == pytest.approx(best - second)


def test_margin_rule_without_runner_up():
    s = _scores([1.0], [1.0], [2.5], [2.0])
    d = decide(s, np.array([3]), ZSUM)
    assert d.second is None and d.margin == pytest.approx(4.5) and d.accepted
    d = decide(s, np.array([3]), ZSUM.updated({"accept": {"min_score": 5.0}}))
    assert not d.accepted


def test_top_k():
    s = _scores([2.0, 3.0, 1.5, 1.2], [1.0, 1.0, 1.0, 1.0])
    d = decide(s, np.arange(4), PAPER, top_k=2)
    np.testing.assert_array_equal(d.order, [1, 0])
    assert decide(s, np.arange(4), PAPER, top_k=10).order.shape == (4,)


def test_index_query_end_to_end():
    rng = np.random.default_rng(3)
    db = []
    for k in range(6):
        bosw = np.zeros(N_WORDS, np.int64)
        bosw[rng.choice(N_WORDS, 6, replace=False)] = rng.integers(50, 500, 6)
        boswp = np.zeros((N_WORDS, N_WORDS), np.int64)
        boswp[rng.integers(0, N_WORDS, 5), rng.integers(0, N_WORDS, 5)] = 1
        db.append(_place(bosw, boswp, f"s{k}", f"room{k}"))
    index = PlaceIndex.from_places(db)
    q = _place(db[4].bosw, db[4].boswp, "q", "room4")
    scores, d = index.query(q, PAPER)
    assert d.best == 4 and d.accepted
    assert scores.z["bosw"][4] == pytest.approx(1.0)
    scores, d = index.query(q, PAPER, exclude=4)
    assert 4 not in scores.rows and len(scores.rows) == 5


def _bosw_similarities(bosw_a, bosw_b, cfg):
    """BoSW similarities of one query (words 3 and 5) to two 2-place indices built from
    the given (2, 34) BoSW matrices; BoSWP and BoSWD empty."""
    w = N_WORDS
    empty = {"boswp": sp.csr_matrix((2, w * w)), "boswd": sp.csr_matrix((2, BOSWD_DIM))}
    q = {"bosw": np.eye(w)[3] + np.eye(w)[5], "boswp": np.zeros(w * w),
         "boswd": np.zeros(BOSWD_DIM)}  # fmt: skip
    out = []
    for m in (bosw_a, bosw_b):
        index = PlaceIndex()
        index.add_matrices(["x", "y"], ["X", "Y"], [None, None], {"bosw": m, **empty})
        out.append(index.scores(q, cfg).z["bosw"])
    return out


def test_explicit_zeros_in_csr_do_not_count_as_places():
    w = N_WORDS
    # row 0 stores an explicit 0 for word 3; only row 1 really holds word 3
    stored = sp.csr_matrix(
        (np.array([0.0, 2.0, 1.0, 4.0]), np.array([3, 5, 3, 5]), np.array([0, 2, 4])),
        shape=(2, w),
    )
    assert stored.nnz == 4
    cfg = RankConfig(weighting="idf")  # df = [1, 2] for words 3, 5: idf = [log 2, 0]
    za, zb = _bosw_similarities(stored, stored.toarray(), cfg)
    np.testing.assert_allclose(za, zb)
    np.testing.assert_allclose(za, [0.0, 1.0])


def test_doc_freq_counts_places_not_stored_entries():
    w = N_WORDS
    # row 0 holds word 3 twice as two stored entries of 1 (a valid, non-canonical CSR)
    dup = sp.csr_matrix(
        (np.array([1.0, 1.0, 4.0]), np.array([3, 3, 5]), np.array([0, 2, 3])), shape=(2, w)
    )
    canon = sp.csr_matrix(dup.toarray())
    za, zb = _bosw_similarities(dup, canon, RankConfig(weighting="idf"))
    np.testing.assert_allclose(za, zb)


def test_match_config_validation_and_presets():
    with pytest.raises(InputError, match="weighting"):
        RankConfig(weighting="bm25")
    with pytest.raises(InputError, match="tf"):
        RankConfig(tf="log")
    with pytest.raises(InputError, match="descriptors"):
        RankConfig(descriptors=())
    with pytest.raises(InputError, match="descriptors"):
        RankConfig(descriptors=("graph",))
    with pytest.raises(InputError, match="paper"):
        get_preset("nope")
    assert get_preset("paper") == PAPER == MatchConfig()
    assert get_preset("default") is DEFAULT
    assert PAPER.to_json()["rank"]["descriptors"] == ["bosw", "boswp"]
    half = PAPER.updated({"accept": {"max_ratio": 0.5}})
    assert half.accept.max_ratio == 0.5 and PAPER.accept.max_ratio == 0.8


def test_match_config_tree_round_trips_through_json():
    for cfg in (PAPER, DEFAULT, get_preset("graph")):
        assert MatchConfig.from_json(cfg.to_json()) == cfg
    assert MatchConfig.from_json({"preset": "paper"}) == PAPER
    deep = DEFAULT.updated({"align": {"screen": {"samples": 700}}})
    assert deep.align.screen.samples == 700 and deep.align.icp == DEFAULT.align.icp


def test_config_json_is_a_fresh_copy_of_each_tree():
    doc = DEFAULT.to_json()
    doc["rank"]["weights"].append(99.0)
    doc["verify"]["top"] = -1
    again = DEFAULT.to_json()  # the values a query echoes cannot be changed by a caller
    assert again["verify"]["top"] == DEFAULT.verify.top
    assert again["rank"]["weights"] == list(DEFAULT.rank.weights)
    deep = DEFAULT.updated({"verify": {"top": 7}})
    assert deep.to_json()["verify"]["top"] == 7 and DEFAULT.to_json()["verify"]["top"] != 7


@pytest.mark.parametrize(
    "doc,message",
    [
        ({"verify": {"tops": 2}}, "'verify.tops'"),
        ({"align": {"icp": {"radius": 1}}}, "'align.icp.radius'"),
        ({"nope": 1}, "'nope'"),
        ({"verify": {"top": "3"}}, "verify.top: expected an integer"),
        ({"verify": {"top": 2.5}}, "verify.top: expected an integer"),
        ({"accept": {"min_prob": True}}, "accept.min_prob: expected a number"),
        ({"accept": {"min_prob": 2.0}}, "min_prob"),
        ({"rank": {"descriptors": "bosw"}}, "rank.descriptors: expected a list"),
        ({"align": []}, "align: expected an object"),
        ({"preset": "nope"}, "preset"),
        ([1, 2], "expected an object"),
    ],
)
def test_match_config_errors_name_the_key(doc, message):
    with pytest.raises(FormatError, match=message.replace(".", r"\.").replace("[", r"\[")):
        MatchConfig.from_json(doc, "cfg.json")


@pytest.mark.parametrize("k", [1, 3, 7, 40, 100])
def test_top_k_order_matches_stable_argsort_with_ties(k):
    rng = np.random.default_rng(k)
    score = rng.integers(0, 6, 60).astype(float)  # many ties
    n = 60
    s = _scores(score, np.ones(n))
    d = decide(s, np.arange(n) % 7, PAPER, top_k=k)
    np.testing.assert_array_equal(d.order, np.argsort(-score, kind="stable")[:k])
    assert d.best == d.order[0] == int(np.argmax(score))


@settings(max_examples=40, deadline=None)
@given(
    m=st.integers(0, 30),
    w=st.integers(1, 12),
    density=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_postings_walk_equals_scipy_column_product(m, w, density, seed):
    """The compiled walk over the inverted index gives scipy's ``csc[:, cols] @ w[cols]``
    bit for bit, for any matrix and any column subset (repeats, unsorted, empty)."""
    from semloc.matching import index as I

    rng = np.random.default_rng(seed)
    A = sp.random(m, w, density=density, format="csc", random_state=rng)
    cols = rng.integers(0, w, rng.integers(0, 2 * w + 1))
    x = rng.normal(size=w)
    got = I._column_dots(A, x, cols)
    with I.numpy_postings():
        want = I._column_dots(A, x, cols)
    assert got.shape == want.shape == (m,)
    np.testing.assert_array_equal(got, want)


def test_postings_walk_hand_computed():
    """A = [[1, 0, 2], [0, 3, 0]] (csc), w = (10, 100, 1000): columns (0, 2) give row 0
    1*10 + 2*1000 = 2010 and row 1 nothing; column 1 alone gives (0, 300)."""
    from semloc.matching import index as I

    A = sp.csc_matrix(np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]]))
    x = np.array([10.0, 100.0, 1000.0])
    for block in (I.numpy_postings, None):
        if block is None:
            a, b = I._column_dots(A, x, np.array([0, 2])), I._column_dots(A, x, np.array([1]))
        else:
            with block():
                a = I._column_dots(A, x, np.array([0, 2]))
                b = I._column_dots(A, x, np.array([1]))
        assert a.tolist() == [2010.0, 0.0] and b.tolist() == [0.0, 300.0]


@settings(max_examples=25, deadline=None)
@given(m=st.integers(2, 400), seed=st.integers(0, 2**16))
def test_postings_walk_split_over_two_threads_equals_one_walk(m, seed):
    """Split over two threads (each over half of the rows, the postings cut by binary
    search), the walk gives scipy's numbers bit for bit: forced here on small indexes."""
    from semloc.matching import index as I

    if I._KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    A = sp.random(m, 9, density=0.4, format="csc", random_state=rng)
    A.sort_indices()
    cols = rng.integers(0, 9, 12)
    x = rng.normal(size=9)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(I, "_SPLIT_ROWS", 2)
        patch.setattr(I, "walk_threads", lambda: 2)
        got = I._column_dots(A, x, cols)
    with I.numpy_postings():
        want = I._column_dots(A, x, cols)
    np.testing.assert_array_equal(got, want)


def _walk_in_child(q) -> None:
    from semloc.matching import index as I

    A = sp.random(50, 6, density=0.5, format="csc", random_state=1)
    A.sort_indices()
    q.put(I._column_dots(A, np.arange(6.0), np.arange(6)).tolist())


def test_a_forked_child_walks_the_split_index_without_the_parent_thread():
    """The parent's walk thread does not exist in a forked child: the child starts its
    own instead of waiting forever for the parent's (the evaluation's workers fork)."""
    import multiprocessing as mp

    from semloc.matching import index as I

    if I._KERNELS.get() is None or not hasattr(__import__("os"), "fork"):
        pytest.skip("needs numba and fork")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(I, "_SPLIT_ROWS", 2)
        patch.setattr(I, "walk_threads", lambda: 2)
        A = sp.random(50, 6, density=0.5, format="csc", random_state=1)
        A.sort_indices()
        want = I._column_dots(A, np.arange(6.0), np.arange(6)).tolist()  # the pool starts
        ctx = mp.get_context("fork")
        q = ctx.Queue()
        p = ctx.Process(target=_walk_in_child, args=(q,))
        p.start()
        p.join(timeout=60)
        alive = p.is_alive()
        if alive:
            p.kill()
        assert not alive and p.exitcode == 0
        assert q.get(timeout=5) == want


def test_walk_threads_follow_the_limit():
    from semloc.matching import index as I

    saved = list(I._WALK_THREADS)
    try:
        I.limit_walk_threads(1)
        assert I.walk_threads() == 1
        I.limit_walk_threads(8)
        assert I.walk_threads() == 2
    finally:
        I._WALK_THREADS[:] = saved


def test_postings_walk_of_unsorted_postings_equals_scipy():
    """A csc whose postings are not sorted by row is sorted first (the walk cuts row
    ranges by binary search): still scipy's numbers, whole or split."""
    from semloc.matching import index as I

    rng = np.random.default_rng(3)
    A = sp.random(60, 7, density=0.5, format="csc", random_state=rng)
    for c in range(7):  # reverse each column's postings
        a, b = A.indptr[c], A.indptr[c + 1]
        A.indices[a:b], A.data[a:b] = A.indices[a:b][::-1].copy(), A.data[a:b][::-1].copy()
    A.has_sorted_indices = False
    cols, x = np.array([3, 0, 6, 3]), rng.normal(size=7)
    with I.numpy_postings():
        want = I._column_dots(A, x, cols)
    np.testing.assert_array_equal(I._column_dots(A, x, cols), want)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(I, "_SPLIT_ROWS", 2)
        patch.setattr(I, "walk_threads", lambda: 2)
        np.testing.assert_array_equal(I._column_dots(A, x, cols), want)


def test_scores_computed_on_use_equal_the_eq_4_5_6_arrays():
    from semloc.matching.likelihood import joint_likelihood, zscore

    rng = np.random.default_rng(3)
    z = {"bosw": rng.random(40), "boswp": rng.random(40) ** 3, "boswd": np.zeros(40)}
    s = Scores(np.arange(40), z)
    stats = {d: (float(v.mean()), float(v.std())) for d, v in z.items()}
    L = {d: likelihood(v, *stats[d]) for d, v in z.items()}
    assert (L["bosw"] > 1).any() and (L["bosw"] == 1).any()  # both branches of Eq. 4/5
    for r in range(40):  # the per-row numbers are the arrays' numbers, bit for bit
        for d in z:
            assert s.likelihood_at(d, r) == L[d][r]
        assert s.joint_at(r) == L["bosw"][r] * L["boswp"][r]
    np.testing.assert_array_equal(s.L_joint, joint_likelihood(L["bosw"], L["boswp"]))
    np.testing.assert_array_equal(s.zs["bosw"], zscore(z["bosw"], *stats["bosw"]))
    np.testing.assert_array_equal(s.zs["boswd"], np.zeros(40))  # sigma 0
    assert s.likelihood_at("boswd", 0) == 1.0  # mu 0: nothing is remarkable


def test_counts_of_rows_equals_fancy_row_indexing():
    rng = np.random.default_rng(8)
    index = PlaceIndex()
    for i in range(12):
        pairs = rng.integers(0, 4, (N_WORDS, N_WORDS)) * (rng.random((N_WORDS, N_WORDS)) < 0.02)
        index.add(_place(rng.integers(0, 9, N_WORDS), pairs, f"s{i}"))
    for rows in ([3, 0, 3, 11], [5], []):
        for d in ("bosw", "boswp"):
            got = index.counts_of(d, rows)
            want = index.counts(d)[rows] if rows else index.counts(d)[:0]
            assert got.dtype == np.int64 and got.shape == want.shape
            np.testing.assert_array_equal(got.toarray(), want.toarray())


def test_hand_made_scores_rank_by_their_own_standard_scores_whatever_is_read_first():
    z = {d: np.array([0.1, 0.5, 0.2]) for d in ("bosw", "boswp", "boswd")}
    zs = {d: np.array([3.0, -1.0, 0.0]) for d in z}
    s = Scores(np.arange(3), z, zs=zs)
    first = fused_score(s, DEFAULT.rank).copy()
    s.joint_at(1)  # reading a likelihood computes statistics from z ...
    np.testing.assert_array_equal(fused_score(s, DEFAULT.rank), first)  # ... zs still rank
