"""BoSWD (word pairs by distance): pair indexing, hand-counted bins, invariance, place.json."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from semloc.descriptors.pairs import BOSWD_DIM, DISTANCE_EDGES, MAX_DISTANCE, N_BINS, boswd
from semloc.errors import FormatError
from semloc.io.place import place_from_json, place_to_json
from semloc.labels import N_WORDS, WORDS
from semloc.labels.vocab import N_PAIRS, pair_index
from semloc.types import Objects, ScanDescription

W = {w: k for k, w in enumerate(WORDS)}


def _objects(words, centers, radii=None) -> Objects:
    n = len(words)
    return Objects(
        np.asarray([W[w] if isinstance(w, str) else w for w in words], np.int16),
        np.asarray(centers, np.float64).reshape(-1, 3),
        np.full(n, 0.3) if radii is None else np.asarray(radii, np.float64),
        np.full(n, 100, np.int64),
    )


def _nonzero(v: np.ndarray) -> dict[int, int]:
    return {int(i): int(v[i]) for i in np.flatnonzero(v)}


def test_vocabulary_sizes():
    assert DISTANCE_EDGES == (0.5, 1.0, 1.5, 2.0, 2.5) and MAX_DISTANCE == 3.0
    assert N_BINS == 6 and N_PAIRS == 595 and BOSWD_DIM == 3570


def test_pair_index_is_a_bijection_of_unordered_pairs_in_row_major_order():
    i, j = np.triu_indices(N_WORDS)  # i <= j, row-major
    idx = pair_index(i, j)
    np.testing.assert_array_equal(idx, np.arange(595))  # onto 0..594, one each, in order
    np.testing.assert_array_equal(pair_index(j, i), idx)  # unordered: {i, j} == {j, i}
    assert idx.dtype == np.int64


def test_pair_index_hand_values():
    # row lo starts at sum_{r < lo} (34 - r)
    assert int(pair_index(np.array(0), np.array(0))) == 0
    assert int(pair_index(np.array(0), np.array(33))) == 33
    assert int(pair_index(np.array(1), np.array(1))) == 34
    assert int(pair_index(np.array(2), np.array(4))) == 34 + 33 + 2
    assert int(pair_index(np.array(31), np.array(4))) == 34 + 33 + 32 + 31 + 27
    assert int(pair_index(np.array(33), np.array(33))) == 594


def test_three_objects_hand_case():
    # table first: the pair's lower word index must come from the second object
    objs = _objects(["table", "chair", "chair"], [[1.2, 0, 0], [0, 0, 0], [0, 0.7, 0]])
    # d(table, chair0) = 1.2 -> bin 2; d(table, chair1) = hypot(1.2, 0.7) = 1.389 -> bin 2;
    # d(chair0, chair1) = 0.7 -> bin 1
    chair_table = pair_index(np.array(W["chair"]), np.array(W["table"]))
    chair_chair = pair_index(np.array(W["chair"]), np.array(W["chair"]))
    assert (int(chair_table), int(chair_chair)) == (69, 67)
    v = boswd(objs)
    assert v.shape == (3570,) and v.dtype == np.int64
    assert _nonzero(v) == {69 * 6 + 2: 2, 67 * 6 + 1: 1}


def test_bin_edges_go_to_the_upper_bin_and_three_metres_is_not_counted():
    objs = _objects(
        ["chair", "table", "chair", "lamp", "cabinet"],
        [[0, 0, 0], [1.0, 0, 0], [0, 0, 0.5], [3.0, 0, 0], [-2.75, 0, 0]],
    )
    # chair0-table 1.0 (edge) -> bin 2; chair0-chair2 0.5 (edge, along z) -> bin 1;
    # table-chair2 sqrt(1.25) -> bin 2; table-lamp 2.0 (edge) -> bin 4;
    # chair0-cabinet 2.75, chair2-cabinet sqrt(7.8125) = 2.795 -> bin 5;
    # chair0-lamp exactly 3.0 -> not counted; all others > 3 m.
    chair_chair, chair_table = 67, 69
    table_lamp = 34 + 33 + 32 + 31 + (W["lamp"] - W["table"])
    cabinet_chair = W["chair"]
    assert table_lamp == 157
    expected = {
        chair_table * 6 + 2: 2,
        chair_chair * 6 + 1: 1,
        table_lamp * 6 + 4: 1,
        cabinet_chair * 6 + 5: 2,
    }
    assert _nonzero(boswd(objs)) == expected


def test_just_below_three_metres_is_the_last_bin():
    v = boswd(_objects(["bed", "bed"], [[0, 0, 0], [2.999, 0, 0]]))
    assert _nonzero(v) == {int(pair_index(np.array(1), np.array(1))) * 6 + 5: 1}
    assert not boswd(_objects(["bed", "bed"], [[0, 0, 0], [3.0, 0, 0]])).any()


def test_fewer_than_two_objects_is_empty():
    assert not boswd(Objects.empty()).any()
    assert not boswd(_objects(["bed"], [[0, 0, 0]])).any()


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@st.composite
def layouts(draw):
    m = draw(st.integers(0, 12))
    words = draw(st.lists(st.integers(0, 5), min_size=m, max_size=m))
    coord = st.floats(-2.5, 2.5, allow_nan=False, width=32)
    centers = draw(st.lists(st.tuples(coord, coord, coord), min_size=m, max_size=m))
    return _objects(words, centers if m else np.empty((0, 3)))


def _far_from_edges(objs: Objects, margin: float = 1e-6) -> bool:
    c = objs.centers
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(len(objs), 1)]
    edges = np.array([*DISTANCE_EDGES, MAX_DISTANCE])
    return bool((np.abs(d[:, None] - edges[None]) > margin).all())


@settings(max_examples=80, deadline=None)
@given(objs=layouts(), seed=st.integers(0, 2**32 - 1))
def test_invariant_under_rigid_motion_and_object_order(objs, seed):
    assume(_far_from_edges(objs))  # a distance on a bin edge may flip bins by rounding
    rng = np.random.default_rng(seed)
    r, t = _rotation(rng), rng.uniform(-20, 20, 3)
    perm = rng.permutation(len(objs))
    moved = Objects(objs.words[perm], objs.centers[perm] @ r.T + t, objs.radii, objs.counts)
    v = boswd(objs)
    np.testing.assert_array_equal(boswd(moved), v)
    # every pair closer than 3 m counted once, no other
    c = objs.centers
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(len(objs), 1)]
    assert v.sum() == int((d < MAX_DISTANCE).sum())


def _place(objs: Objects, boswd_counts=None) -> ScanDescription:
    bosw = np.bincount(objs.words, minlength=N_WORDS) * 100
    return ScanDescription(
        "s1", "p1", bosw, np.zeros((N_WORDS, N_WORDS)), objs, condition="full",
        boswd=boswd_counts,
    )  # fmt: skip


def test_place_json_rows_and_round_trip_keep_boswd():
    objs = _objects(["table", "chair", "chair"], [[1.2, 0, 0], [0, 0, 0], [0, 0.7, 0]])
    doc = json.loads(json.dumps(place_to_json(_place(objs))))
    assert sorted(doc["boswd"]) == [[W["chair"], W["chair"], 1, 1], [W["chair"], W["table"], 2, 2]]
    back = place_from_json(doc)
    assert back.boswd is not None  # read from the file, not recomputed
    np.testing.assert_array_equal(back.get_boswd(), boswd(objs))


def test_stored_boswd_is_kept_as_stored():
    objs = _objects(["table", "chair"], [[1.2, 0, 0], [0, 0, 0]])
    stored = np.zeros(BOSWD_DIM, np.int64)
    stored[[5, 3569]] = [7, 2]  # not what the objects give: the file's rows win
    back = place_from_json(json.loads(json.dumps(place_to_json(_place(objs, stored)))))
    np.testing.assert_array_equal(back.get_boswd(), stored)
    assert place_to_json(back)["boswd"] == [[0, 0, 5, 7], [33, 33, 5, 2]]


def test_place_json_without_boswd_derives_it_from_objects():
    objs = _objects(
        ["chair", "table", "chair", "lamp", "cabinet"],
        [[0, 0, 0], [1.0, 0, 0], [0, 0, 0.5], [3.0, 0, 0], [-2.75, 0, 0]],
    )
    doc = json.loads(json.dumps(place_to_json(_place(objs))))
    del doc["boswd"]
    back = place_from_json(doc)
    assert back.boswd is None
    expected = {69 * 6 + 2: 2, 67 * 6 + 1: 1, 157 * 6 + 4: 1, 2 * 6 + 5: 2}
    assert _nonzero(back.get_boswd()) == expected
    assert back.boswd is not None  # cached after the first call


@pytest.mark.parametrize(
    "row", [[4, 2, 0, 1], [0, 34, 0, 1], [0, 0, 6, 1], [0, 0, -1, 1], [0, 0, 0, -1], [0, 0, 0]]
)
def test_malformed_boswd_rows_are_format_errors(row):
    doc = json.loads(json.dumps(place_to_json(_place(_objects([], np.empty((0, 3)))))))
    doc["boswd"] = [row]
    with pytest.raises(FormatError, match=r"boswd|malformed"):
        place_from_json(doc, "x/place.json")
