"""Global registration by top-down semantic correlation, and the dense decision on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.errors import ShapeError
from semloc.geometry import plane_frame, pose_error, rigid, so3_exp, transform
from semloc.matching.config import DEFAULT
from semloc.matching.icp import LabelledCloud
from semloc.matching.matcher import ListStore, Matcher, interleaved_places
from semloc.matching.register import (
    RegisterConfig,
    _unique_cells,
    register,
)


def _yaw(deg: float) -> np.ndarray:
    return so3_exp(np.array([0.0, 0.0, math.radians(deg)]))


@given(st.integers(0, 10_000))
def test_unique_cells_equals_numpy_unique(seed):
    rng = np.random.default_rng(seed)
    idx = rng.integers(-5, 6, size=(int(rng.integers(1, 60)), 2))
    lab = rng.integers(0, 38, size=len(idx))
    got_idx, got_lab = _unique_cells(idx, lab)
    want = np.unique(np.column_stack([idx, lab]), axis=0)
    got = np.column_stack([got_idx, got_lab])
    np.testing.assert_array_equal(got[np.lexsort(got.T[::-1])], want)


@given(st.integers(0, 10_000))
def test_compiled_maps_equal_the_numpy_maps_bit_for_bit(seed):
    """Repeated rows, cells off the grid, every label (folded modulo 64): the compiled
    rasteriser gives the numpy maps of the distinct rows exactly."""
    from semloc.matching.register import _KERNELS, _cell_maps, _phases, numpy_maps

    if _KERNELS.get() is None:
        pytest.skip("needs numba (semloc[fast])")
    rng = np.random.default_rng(seed)
    cells = rng.integers(-2, 9, size=(int(rng.integers(0, 200)), 2))
    labels = rng.integers(0, 70, size=len(cells))
    phases = _phases(seed % 5)
    got = _cell_maps(cells, labels, (7, 9), phases)
    with numpy_maps():
        want = _cell_maps(cells, labels, (7, 9), phases)
    assert got.dtype == want.dtype == np.complex64
    np.testing.assert_array_equal(got.view(np.float32), want.view(np.float32))


def test_maps_hand_computed():
    """One cell with a wall, a chair (5) twice and a table (7); one with the floor only
    (nothing); one with a wall only."""
    from semloc.labels import FLOOR, WALL
    from semloc.matching.register import _cell_maps, _phases, numpy_maps

    phases = _phases(0)
    cells = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [1, 1], [2, 0]])
    labels = np.array([WALL, 5, 5, 7, FLOOR, WALL])
    for block in (numpy_maps, None):
        if block is None:
            got = _cell_maps(cells, labels, (3, 2), phases)
        else:
            with block():
                got = _cell_maps(cells, labels, (3, 2), phases)
        assert got[0, 0, 0] == np.complex64(1 + 1j)  # wall 1, objects 1 (once)
        assert got[0, 2, 0] == np.complex64(1) and got[0, 1, 1] == 0
        want = np.complex64(phases[5].astype(np.complex64) + phases[7].astype(np.complex64))
        assert got[1, 0, 0] == want and np.count_nonzero(got[1]) == 1


def test_plane_frame_is_a_rotation_with_up_last():
    for up in ([0, 0, 1], [0.3, -0.2, 0.9], [1, 0, 0]):
        B = plane_frame(np.array(up, float))
        np.testing.assert_allclose(B @ B.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(B[2], np.array(up) / np.linalg.norm(up), atol=1e-12)
        assert np.linalg.det(B) == pytest.approx(1.0)


@pytest.mark.parametrize(("yaw", "shift"), [(0.0, (0.0, 0.0, 0.0)), (70.0, (2.0, -1.0, 0.3)),
                                            (-135.0, (-3.0, 4.0, -0.2))])  # fmt: skip
def test_register_finds_a_known_motion(box_room, yaw, shift):
    pts, labs = box_room()
    truth = rigid(_yaw(yaw), np.array(shift))
    # the source scan: the room moved by inv(truth); register must give truth back
    src = transform(np.linalg.inv(truth), pts)
    hyps = register(src, labs, pts, labs)
    assert hyps, "no hypothesis"
    rot, tr = pose_error(hyps[0].pose, truth)
    assert rot <= 5.0 and tr <= 0.25  # a 0.15 m grid and 5-degree yaw steps
    plain = [h.score for h in hyps if not h.seen]
    assert plain == sorted(plain, reverse=True)
    assert [h.seen for h in hyps] == sorted(h.seen for h in hyps)  # S's first, then S_seen's


def test_register_works_about_any_up(box_room):
    pts, labs = box_room()
    tilt = so3_exp(np.array([0.4, -0.3, 0.0]))  # both clouds share a tilted frame
    up = tilt @ np.array([0.0, 0.0, 1.0])
    truth_z = rigid(_yaw(40.0), np.array([1.0, 0.5, 0.0]))
    target = pts @ tilt.T
    source = transform(np.linalg.inv(truth_z), pts) @ tilt.T
    truth = rigid(tilt, np.zeros(3)) @ truth_z @ rigid(tilt.T, np.zeros(3))
    (best, *_) = register(source, labs, target, labs, up=up)
    rot, tr = pose_error(best.pose, truth)
    assert rot <= 5.0 and tr <= 0.25


def test_register_needs_labels_it_can_use(box_room):
    pts, labs = box_room()
    floor_only = np.full(len(pts), 2)
    assert register(pts, floor_only, pts, labs) == []
    assert register(pts, np.zeros(len(pts), int), pts, labs) == []


def test_register_checks_shapes():
    with pytest.raises(ShapeError):
        register(np.zeros((4, 2)), np.zeros(4), np.zeros((4, 3)), np.zeros(4))
    with pytest.raises(ShapeError):
        register(np.zeros((4, 3)), np.zeros(3), np.zeros((4, 3)), np.zeros(4))


@pytest.mark.parametrize("far", [0.0, 8.0, 20.0])
def test_hypotheses_are_distinct_wherever_the_source_frame_lies(box_room, far):
    """Two hypotheses under ``min_yaw`` apart lay the source's centre at least
    ``min_shift`` apart, however far the source lies from its frame's origin: the
    pose's translation moves with the yaw by that distance times the angle (a source 8 m
    off, turned 5 degrees, moves 0.7 m), so it cannot tell two turns of one peak apart."""
    config = RegisterConfig()
    for seed in range(6):
        pts, labs = box_room(seed)
        src = transform(rigid(_yaw(17.0 + 40 * seed), np.array([far, -far / 2, 0.0])), pts)
        hyps = register(src, labs, pts, labs, config=config)
        centre = src.mean(axis=0)[None]
        lands = [transform(h.pose, centre)[0, :2] for h in hyps]
        for a in range(len(hyps)):
            for b in range(a):
                gap = abs((hyps[a].yaw - hyps[b].yaw + 180) % 360 - 180)
                apart = np.linalg.norm(lands[a] - lands[b])
                assert gap >= config.min_yaw or apart >= config.min_shift - 0.15


def test_hypotheses_are_distinct(box_room):
    pts, labs = box_room()
    cfg = RegisterConfig(hypotheses=4, seen_hypotheses=2, min_yaw=20.0, min_shift=0.6)
    hyps = register(pts, labs, pts, labs, config=cfg)
    assert len(hyps) == 6  # 72 yaws leave plenty of distinct peaks
    assert [h.seen for h in hyps] == [False] * 4 + [True] * 2
    for a in range(len(hyps)):
        for b in range(a):
            rot, tr = pose_error(hyps[a].pose, hyps[b].pose)
            assert rot >= 20.0 - 1e-6 or tr >= 0.6 - 1e-6


def test_align_clouds_refines_to_centimetres(box_room):
    pts, labs = box_room()
    truth = rigid(_yaw(100.0), np.array([1.5, -2.0, 0.1]))
    keep = pts[:, 0] < 3.0  # the source saw part of the room
    src = transform(np.linalg.inv(truth), pts[keep])
    src_cloud = LabelledCloud(src, labs[keep])
    r = Matcher().align_clouds(src_cloud, LabelledCloud(pts, labs), None, None)
    assert r is not None
    rot, tr = pose_error(r.pose, truth)
    assert rot <= 0.5 and tr <= 0.02
    assert r.object_overlap > 0.9


def test_dense_decision_accepts_the_room_and_rejects_another(box_room, make_place):
    """Two database scans: the room, and a room of the same shape whose two pieces of
    furniture stand in each other's place. The query, the room moved, is matched to the
    first with its pose; against the other alone it is a new place."""
    from semloc.matching.index import PlaceIndex

    pts, labs = box_room()
    other_pts = pts
    other_labs = np.select([labs == 5, labs == 7], [7, 5], labs)  # furniture swapped
    truth = rigid(_yaw(30.0), np.array([0.5, 0.2, 0.0]))
    q_pts = transform(np.linalg.inv(truth), pts)
    assert np.count_nonzero(other_labs != labs) > 0.05 * len(labs)
    bosw = np.zeros(34, np.int64)
    bosw[[2, 4]] = 10  # the same words in every place: the clouds must decide
    db = [make_place(bosw, scan="a", place="A"), make_place(bosw, scan="b", place="B")]
    query = make_place(bosw, scan="q", place="A")
    clouds = [LabelledCloud(pts, labs), LabelledCloud(other_pts, other_labs)]
    cfg = DEFAULT.updated(
        {"align": {"method": "dense"}, "accept": {"min_overlap": 0.3, "overlap_ratio": 0.5}}
    )
    index = PlaceIndex.from_places(db)
    scores = index.scores(query, cfg)

    def run(rows):
        sub = PlaceIndex.from_places([db[r] for r in rows])
        store = ListStore([db[r] for r in rows], lambda c: clouds[rows[c]])
        m = Matcher(cfg).match(query, sub, store, query_cloud=LabelledCloud(q_pts, labs))
        return m.decision

    assert scores.rows.size == 2
    both = run([0, 1])
    assert both.accepted and both.best == 0
    rot, tr = pose_error(both.verification.pose, truth)
    assert rot <= 0.5 and tr <= 0.02
    assert set(both.screened) == {0, 1}
    assert both.refinement.object_overlap >= 0.9
    alone = run([1])
    assert not alone.accepted


def test_threads_do_not_change_the_dense_decision(box_room, make_place):
    """Four candidates screened on 1 and on 3 threads: the same screened alignments, in
    the same order, and the same decision."""
    from semloc.matching.index import PlaceIndex

    pts, labs = box_room()
    truth = rigid(_yaw(30.0), np.array([0.5, 0.2, 0.0]))
    q_pts = transform(np.linalg.inv(truth), pts)
    bosw = np.zeros(34, np.int64)
    bosw[[2, 4]] = 10
    swaps = [(5, 7), (7, 5), (5, 5), (7, 7)]  # the room, and rooms with furniture relabelled
    db = [make_place(bosw, scan=f"s{k}", place=f"P{k}") for k in range(4)]
    clouds = [LabelledCloud(pts, np.select([labs == 5, labs == 7], [a, b], labs)) for a, b in swaps]
    query = make_place(bosw, scan="q", place="P0")
    cfg = DEFAULT.updated({"align": {"method": "dense", "top": 4, "per_place": 1}})
    index = PlaceIndex.from_places(db)
    decisions = []
    for threads in (1, 3):
        store = ListStore(db, lambda c: clouds[c])
        m = Matcher(cfg, threads=threads)
        decisions.append(m.match(query, index, store, query_cloud=LabelledCloud(q_pts, labs)))
    one, three = (d.decision for d in decisions)
    assert len(one.screened) == 4 and list(one.screened) == list(three.screened)
    for i in one.screened:
        assert np.array_equal(one.screened[i].pose, three.screened[i].pose)
        assert one.screened[i].object_overlap == three.screened[i].object_overlap
    assert (one.accepted, one.best, one.shared) == (three.accepted, three.best, three.shared)
    assert np.array_equal(one.refinement.pose, three.refinement.pose)
    assert decisions[0].place == "P0"


def test_threads_are_checked():
    from semloc.errors import InputError

    with pytest.raises(InputError, match="threads"):
        Matcher(threads=0)
    assert Matcher(threads=2).threads == 2 and Matcher().threads >= 1


def test_final_icp_resumes_at_the_screens_last_radius():
    from semloc.matching.config import AlignConfig
    from semloc.matching.icp import IcpConfig
    from semloc.matching.matcher import final_icp

    icp = IcpConfig(radii=(0.4, 0.2, 0.1, 0.05))
    screen = IcpConfig(radii=(0.4, 0.2, 0.1))
    assert final_icp(AlignConfig(icp=icp, screen=screen)).radii == (0.1, 0.05)
    assert final_icp(AlignConfig(icp=icp, screen=screen, resume=False)).radii == icp.radii
    # a screen finer than every stage of the full ICP: no stage to start at, all run
    fine = IcpConfig(radii=(0.02,))
    assert final_icp(AlignConfig(icp=icp, screen=fine)).radii == icp.radii
    assert final_icp(AlignConfig(icp=icp, screen=IcpConfig(radii=(0.05,)))).radii == (0.05,)


def test_interleaved_places_hand_case():
    groups = np.array([0, 0, 1, 2, 2, 3])
    score = np.array([0.9, 0.5, 0.8, 0.1, 0.3, 0.7])
    graph = np.array([-np.inf, -np.inf, 0.2, 0.9, 0.1, -np.inf])
    # walk: graph's place 2, score's place 0, graph's place 1, score's place 1 (taken)...
    assert interleaved_places((graph, score), groups, 3, 2, score) == [4, 3, 0, 1, 2]
    assert interleaved_places((graph, score), groups, 1, 1, score) == [4]
    assert interleaved_places((score,), groups, 2, 1, score) == [0, 2]


def _padded_spectra(source, yaws: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The straightforward spectra: each turned map rasterised on the whole grid, as its
    four real channels."""
    import scipy.fft as sfft

    from semloc.matching.register import _real_channels

    return np.stack([sfft.rfft2(_real_channels(source.maps(float(y), shape))) for y in yaws])


def test_source_spectra_equal_those_of_the_padded_maps(box_room):
    """The kept small maps, zero-padded by the transform, give the spectra of the maps
    rasterised on the whole grid, bit for bit; a grid smaller than the source's fails."""
    from semloc.matching.register import Source

    pts, labs = box_room()
    src = Source(transform(rigid(_yaw(20.0), np.array([0.4, -0.3, 0.0])), pts), labs)
    yaws = np.radians(np.arange(0.0, 360.0, 45.0))
    for shape in ((src.nq + 3, src.nq + 40), (src.nq + 64, src.nq + 1)):
        np.testing.assert_array_equal(src.spectra(yaws, shape), _padded_spectra(src, yaws, shape))
    with pytest.raises(ShapeError, match="smaller"):
        src.maps(0.0, (src.nq - 1, src.nq + 10))


def test_source_caches_filled_from_threads_stay_right_and_bounded(box_room, monkeypatch):
    """Eight threads asking one source for the spectra of many grid shapes at once (the
    matcher aligns its candidates on threads that share the query's source), with room
    for only two shapes: every answer equals the one computed alone, and the cache never
    holds more than two shapes."""
    from concurrent.futures import ThreadPoolExecutor

    from semloc.matching import register as reg

    monkeypatch.setattr(reg, "_SPECTRA_KEPT", 2)
    pts, labs = box_room()
    yaws = np.radians(np.arange(0.0, 360.0, 90.0))
    lone = reg.Source(pts, labs)
    shapes = [(lone.nq + k, lone.nq + 2 * k) for k in range(1, 7)]
    expected = {s: lone.spectra(yaws, s).copy() for s in shapes}
    shared = reg.Source(pts, labs)
    sizes: list[int] = []

    def ask(shape):
        got = shared.spectra(yaws, shape)
        seen = shared.occupied_spectra(yaws, shape)
        sizes.append(max(len(shared._spectra), len(shared._occupied_spectra)))
        return shape, got, seen

    with ThreadPoolExecutor(8) as pool:
        for shape, got, seen in pool.map(ask, shapes * 8):
            np.testing.assert_array_equal(got, expected[shape])
            np.testing.assert_array_equal(seen, lone.occupied_spectra(yaws, shape))
    assert max(sizes) <= 2


def test_target_memo_gives_the_same_hypotheses(box_room):
    """register_source with a target memo kept across sources (its cells, maps and
    spectra reused) returns exactly the hypotheses computed afresh for each source."""
    from semloc.matching.register import Source, register_source

    pts, labs = box_room()
    memo: dict = {}
    for yaw, shift in [(30.0, (1.0, 0.5, 0.0)), (-100.0, (-2.0, 1.0, 0.1))] * 2:
        src_pts = transform(rigid(_yaw(yaw), np.array(shift)), pts)
        fresh = register(src_pts, labs, pts, labs)
        kept = register_source(Source(src_pts, labs), pts, labs, memo=memo)
        assert len(kept) == len(fresh) >= 1
        for a, b in zip(kept, fresh):
            np.testing.assert_array_equal(a.pose, b.pose)
            assert (a.score, a.yaw) == (b.score, b.yaw)
    assert any(k[0] == "register" for k in memo)


def test_dense_decision_the_same_with_and_without_abandon(box_room, make_place):
    """The screening's early exit (off by default) does not change this clear-cut dense
    decision: the same best scan,
    acceptance, pose and overlaps of the winner as when every start is refined."""
    from semloc.matching.index import PlaceIndex

    pts, labs = box_room()
    other_labs = np.select([labs == 5, labs == 7], [7, 5], labs)
    truth = rigid(_yaw(-50.0), np.array([0.3, -0.4, 0.0]))
    q = LabelledCloud(transform(np.linalg.inv(truth), pts), labs)
    bosw = np.zeros(34, np.int64)
    bosw[[2, 4]] = 10
    db = [make_place(bosw, scan="a", place="A"), make_place(bosw, scan="b", place="B")]
    clouds = [LabelledCloud(pts, labs), LabelledCloud(pts, other_labs)]
    index = PlaceIndex.from_places(db)
    query = make_place(bosw, scan="q", place="A")
    out = []
    for abandon in (0.4, 0.0):
        cfg = DEFAULT.updated({"align": {"screen": {"abandon": abandon}}})
        m = Matcher(cfg).match(query, index, ListStore(db, lambda i: clouds[i]), query_cloud=q)
        out.append(m)
    fast, slow = out
    assert (fast.accepted, fast.scan) == (slow.accepted, slow.scan) == (True, "a")
    np.testing.assert_array_equal(fast.pose, slow.pose)
    best = fast.decision.best
    a, b = fast.decision.screened[best], slow.decision.screened[best]
    assert a.object_overlap == b.object_overlap


def test_footprint_mask_hand_computed():
    """A ring of 8 cells around (2, 2) in a 5 x 5 box: one closing step fills the hole,
    no closing leaves it; the hole in a ring around a 3 x 3 block stays open after one
    step (it fills holes up to two steps wide) and closes after two."""
    from semloc.geometry.footprint import footprint_mask

    ring = [[r, c] for r in (1, 2, 3) for c in (1, 2, 3) if (r, c) != (2, 2)]
    box = np.array([5, 5])
    assert np.argwhere(footprint_mask(np.array(ring), box, 0)).tolist() == ring
    filled = footprint_mask(np.array(ring), box, 1)
    assert filled[1:4, 1:4].all() and filled.sum() == 9
    big = [[r, c] for r in range(1, 6) for c in range(1, 6) if not (2 <= r <= 4 and 2 <= c <= 4)]
    one = footprint_mask(np.array(big), np.array([7, 7]), 1)
    assert not one[3, 3] and one[2, 2]
    assert footprint_mask(np.array(big), np.array([7, 7]), 2)[1:6, 1:6].all()
    assert footprint_mask(np.zeros((0, 2), np.int64), box, 2).shape == (5, 5)


def test_seen_scores_equal_the_direct_correlation(box_room):
    """V by FFT equals the direct sum over occupied cells, for a few yaws and every
    shift, and it is a share: within [0, 1] (float error aside)."""
    from semloc.bench.register import direct_seen
    from semloc.matching.register import Source, _prepare, seen_scores

    pts, labs = box_room()
    src = Source(transform(rigid(_yaw(25.0), np.array([0.5, -0.2, 0.0])), pts), labs)
    g = _prepare(src, pts, labs.astype(np.int64))
    yaws = np.radians([0.0, 335.0, 115.0])
    V = seen_scores(g, yaws)
    for y, v in zip(yaws, V):
        np.testing.assert_allclose(v, direct_seen(g, float(y)), atol=2e-6)
    assert V.min() >= -1e-5 and V.max() <= 1 + 1e-5


def test_seen_share_is_one_for_a_source_inside_the_footprint():
    """A 1 m block (label 5) alone, against a 6 x 6 m floor walled on its four sides with
    that block in it: where the block meets itself every occupied cell lies well inside
    the footprint (smoothed to exactly 1 there), so the largest V is 1; shifted off the
    footprint it falls to 0."""
    from semloc.labels import FLOOR, WALL
    from semloc.matching.register import Source, _prepare, seen_scores

    g1 = np.arange(0.0, 6.0, 0.05)
    fx, fy = np.meshgrid(g1, g1)
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    edge = np.concatenate([g1, g1, np.zeros_like(g1), np.full_like(g1, 5.95)])
    other = np.concatenate([np.zeros_like(g1), np.full_like(g1, 5.95), g1, g1])
    walls = np.column_stack([edge, other, np.full(edge.size, 1.0)])
    b = np.arange(2.0, 3.0, 0.05)
    bx, by = np.meshgrid(b, b)
    block = np.column_stack([bx.ravel(), by.ravel(), np.full(bx.size, 0.5)])
    target = np.vstack([floor, walls, block])
    labels = np.concatenate([np.full(len(floor), FLOOR), np.full(len(walls), WALL),
                             np.full(len(block), 5)])  # fmt: skip
    g = _prepare(Source(block, np.full(len(block), 5)), target, labels)
    V = seen_scores(g, np.zeros(1))[0]
    assert V.max() == pytest.approx(1.0, abs=1e-5)
    assert V.min() == pytest.approx(0.0, abs=1e-5)


def test_seen_scores_need_a_footprint(box_room):
    from semloc.matching.register import Source, _prepare, seen_scores

    pts, labs = box_room()
    g = _prepare(Source(pts, labs, None, RegisterConfig(seen_hypotheses=0)), pts, labs)
    assert g.FS is None
    with pytest.raises(ValueError, match="footprint"):
        seen_scores(g, np.zeros(1))


def test_seen_hypotheses_only_add_to_the_plain_ones(box_room):
    """With S_seen's hypotheses on, the first ones are exactly those of S alone."""
    pts, labs = box_room()
    src = transform(rigid(_yaw(-60.0), np.array([1.0, 2.0, 0.0])), pts)
    plain = register(src, labs, pts, labs, config=RegisterConfig(seen_hypotheses=0))
    both = register(src, labs, pts, labs, config=RegisterConfig(seen_hypotheses=1))
    assert len(both) == len(plain) + 1 and both[-1].seen and not any(h.seen for h in plain)
    for a, b in zip(plain, both):
        np.testing.assert_array_equal(a.pose, b.pose)


def _partial_views(seed: int):
    from semloc.bench.register import partial_views

    return partial_views(seed)


@pytest.mark.parametrize("seed", [29, 34])
def test_seen_hypothesis_registers_two_partial_views(seed):
    """Two partial views of one office: both hypotheses of the plain correlation lay one
    view over the other (off by about 180 degrees and metres); the footprint-judged one
    finds the true pose."""
    src, sl, tgt, tl, truth = _partial_views(seed)

    def right(h):
        rot, tr = pose_error(h.pose, truth)
        return rot <= 5.0 and tr <= 0.3

    plain = register(src, sl, tgt, tl, config=RegisterConfig(seen_hypotheses=0))
    assert len(plain) == 2 and not any(map(right, plain))
    hyps = register(src, sl, tgt, tl)
    assert hyps[-1].seen and right(hyps[-1])


def test_align_clouds_screens_the_seen_hypotheses_when_the_others_fail(monkeypatch):
    """The partial office: aligned with the footprint-judged starts (``seen_below`` 1,
    and the default 0.5, since the plain starts leave it poorly aligned) it is at its
    true pose to centimetres; without them (0) it is not. A room the plain starts align
    well (the default) never computes them."""
    from semloc.matching.register import Registration

    src, sl, tgt, tl, truth = _partial_views(28)
    source, target = LabelledCloud(src, sl), LabelledCloud(tgt, tl)
    errors = {}
    for below in (0.0, 0.5, 1.0):
        m = Matcher(DEFAULT.updated({"align": {"seen_below": below}}))
        errors[below] = pose_error(m.align_clouds(source, target, None, None).pose, truth)
    assert errors[0.0][0] > 20.0
    for below in (0.5, 1.0):
        assert errors[below][0] <= 1.0 and errors[below][1] <= 0.05

    calls = []
    seen = Registration.seen_hypotheses
    monkeypatch.setattr(Registration, "seen_hypotheses", lambda r: calls.append(1) or seen(r))
    full_src, full_l, *_ = _partial_views(33)  # any room: aligned on itself
    whole = LabelledCloud(full_src, full_l)
    r = Matcher(DEFAULT).align_clouds(whole, whole, None, None)
    assert r.covisible_overlap > 0.9 and calls == []


_BAD_SEEN = [
    ("seen_hypotheses", -1),
    ("min_seen", 0.0),
    ("min_seen", 1.5),
    ("seen_close", -0.1),
    ("cell", 1e-6),
]  # fmt: skip  (a tiny cell would ask for terabytes of maps)


@pytest.mark.parametrize(("field", "value"), _BAD_SEEN)
def test_seen_options_are_checked(field, value):
    from semloc.errors import InputError

    with pytest.raises(InputError, match=field):
        RegisterConfig(**{field: value})


def test_align_seen_reuses_the_registration_align_clouds_kept(monkeypatch):
    """The dense decision's second pass (align_seen after align_clouds with ``seen``
    False, one ``prepared`` dict) correlates the pair once, and gives what one call
    with the starts gives."""
    import semloc.matching.register as reg_module

    src, sl, tgt, tl, _ = _partial_views(29)
    source, target = LabelledCloud(src, sl), LabelledCloud(tgt, tl)
    m = Matcher(DEFAULT.updated({"align": {"seen_below": 1.0}}))
    once = m.align_clouds(source, target, None, None)
    calls = []
    scores = reg_module.correlation_scores
    monkeypatch.setattr(reg_module, "correlation_scores", lambda *a: calls.append(1) or scores(*a))
    prepared: dict = {}
    first = m.align_clouds(source, target, None, None, prepared=prepared, seen=False)
    both = m.align_seen(source, target, None, None, first, prepared=prepared)
    assert len(calls) == 1
    np.testing.assert_array_equal(both.pose, once.pose)
