"""place.json: round trip and malformed documents."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.errors import FormatError
from semloc.io.place import PLACE_FORMAT, place_from_json, place_to_json, read_place, write_place
from semloc.labels import N_WORDS, WORDS
from semloc.types import Objects, ScanDescription


def _objects(words, centers, radii, counts) -> Objects:
    return Objects(
        np.asarray(words, np.int16),
        np.asarray(centers, np.float64).reshape(-1, 3),
        np.asarray(radii, np.float64),
        np.asarray(counts, np.int64),
    )


def _assert_same_place(a: ScanDescription, b: ScanDescription) -> None:
    assert (a.scan, a.place, a.condition) == (b.scan, b.place, b.condition)
    np.testing.assert_array_equal(a.bosw, b.bosw)
    np.testing.assert_array_equal(a.boswp, b.boswp)
    np.testing.assert_array_equal(a.objects.words, b.objects.words)
    np.testing.assert_allclose(a.objects.centers, b.objects.centers, atol=6e-6)
    np.testing.assert_allclose(a.objects.radii, b.objects.radii, atol=6e-6)
    np.testing.assert_array_equal(a.objects.counts, b.objects.counts)
    np.testing.assert_allclose(a.edges.reshape(-1, 3), b.edges.reshape(-1, 3), atol=6e-6)
    assert a.params == b.params


def _example() -> ScanDescription:
    bosw = np.zeros(N_WORDS, np.int64)
    bosw[[2, 4]] = [500, 120]
    boswp = np.zeros((N_WORDS, N_WORDS), np.int64)
    boswp[4, 2] = 1
    boswp[2, 2] = 3
    objs = _objects(
        [2, 4, 4], [[0, 0, 0], [0.5, 0, 0], [3, 1, 0.25]], [1.0, 0.3, 0.3], [500, 60, 60]
    )
    return ScanDescription(
        "office-2-dim",
        "office-2",
        bosw,
        boswp,
        objs,
        edges=np.array([[0.0, 1.0, 0.5]]),
        condition="dim",
        params={"cluster_distance": 0.05, "min_points": 50},
    )


def test_document_layout():
    doc = place_to_json(_example())
    assert doc["format"] == PLACE_FORMAT == "semloc-place/1"
    assert doc["scan"] == "office-2-dim" and doc["place"] == "office-2"
    assert doc["words"] == list(WORDS)
    assert len(doc["bosw"]) == 34 and doc["bosw"][2] == 500
    assert sorted(doc["boswp"]) == [[2, 2, 3], [4, 2, 1]]
    assert doc["objects"][1] == {
        "id": 1,
        "word": WORDS[4],
        "center": [0.5, 0.0, 0.0],
        "radius": 0.3,
        "points": 60,
    }
    assert doc["graph"]["edges"] == [[0, 1, 0.5]]
    assert doc["params"] == {"cluster_distance": 0.05, "min_points": 50}
    json.dumps(doc)  # plain JSON types only


def test_file_round_trip(tmp_path):
    p = _example()
    write_place(tmp_path / "place.json", p)
    _assert_same_place(read_place(tmp_path / "place.json"), p)
    assert [f.name for f in tmp_path.iterdir()] == ["place.json"]


def test_empty_place_round_trip():
    p = ScanDescription("e", None, np.zeros(N_WORDS), np.zeros((N_WORDS, N_WORDS)), Objects.empty())
    back = place_from_json(json.loads(json.dumps(place_to_json(p))))
    _assert_same_place(back, p)
    assert back.place_id == "e"


coord = st.floats(-100, 100, allow_nan=False)


@st.composite
def places(draw):
    bosw = draw(hnp.arrays(np.int64, N_WORDS, elements=st.integers(0, 10**9)))
    dense = draw(st.booleans())
    boswp = draw(
        hnp.arrays(
            np.int64,
            (N_WORDS, N_WORDS),
            elements=st.integers(0, 50) if dense else st.sampled_from([0, 0, 0, 7]),
        )
    )
    m = draw(st.integers(0, 12))
    objs = _objects(
        draw(hnp.arrays(np.int16, m, elements=st.integers(0, N_WORDS - 1))),
        draw(hnp.arrays(np.float64, (m, 3), elements=coord)),
        draw(hnp.arrays(np.float64, m, elements=st.floats(0, 10))),
        draw(hnp.arrays(np.int64, m, elements=st.integers(1, 10**7))),
    )
    e = draw(st.integers(0, 5))
    edges = np.column_stack(
        [
            draw(hnp.arrays(np.float64, (e, 2), elements=st.integers(0, 20).map(float))),
            draw(hnp.arrays(np.float64, e, elements=st.floats(0, 50))),
        ]
    )
    name = st.text(min_size=1, max_size=12)
    return ScanDescription(
        draw(name),
        draw(st.none() | name),
        bosw,
        boswp,
        objs,
        edges=edges,
        condition=draw(st.none() | name),
        params=draw(st.dictionaries(st.text(max_size=5), st.integers(), max_size=3)),
    )


@settings(max_examples=60, deadline=None)
@given(places())
def test_round_trip_property(place):
    doc = json.loads(json.dumps(place_to_json(place)))
    _assert_same_place(place_from_json(doc), place)


def _doc(**changes):
    doc = json.loads(json.dumps(place_to_json(_example())))
    doc.update(changes)
    return doc


@pytest.mark.parametrize(
    "doc,match",
    [
        ([1, 2], "JSON object"),
        (_doc(format="semloc-place/2"), "semloc-place/1"),
        ({k: v for k, v in _doc().items() if k != "bosw"}, "bosw"),
        (_doc(bosw=[0] * 33), "34"),
        (_doc(bosw=[[0] * 34]), "34"),
        (_doc(words=list(WORDS[::-1])), "words"),
        (
            _doc(
                objects=[
                    {"id": 0, "word": "unicorn", "center": [0, 0, 0], "radius": 1, "points": 5}
                ]
            ),
            "unicorn",
        ),
        (_doc(objects=[{"id": 0, "word": "chair", "radius": 1, "points": 5}]), "center"),
        (_doc(boswp=[[1, 2]]), r"'boswp\[0\]' must hold 3 items"),
        (_doc(boswp=[[34, 0, 1]]), "0..33"),
        (_doc(boswp=[[0, -1, 1]]), "boswp"),
        (_doc(bosw=["a"] * 34), r"'bosw\[0\]' must be a non-negative whole number"),
    ],
)
def test_malformed_documents(doc, match):
    with pytest.raises(FormatError, match=match) as err:
        place_from_json(doc, "some/place.json")
    assert str(err.value).startswith("some/place.json: ")


def test_read_place_errors_name_the_file(tmp_path):
    path = tmp_path / "place.json"
    with pytest.raises(FormatError, match="not found") as err:
        read_place(path)
    assert str(path) in str(err.value)
    path.write_text("{")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_place(path)
    path.write_text(json.dumps(_doc(bosw=[1, 2])))
    with pytest.raises(FormatError) as err:
        read_place(path)
    assert str(path) in str(err.value)


def _graph_place() -> ScanDescription:
    objs = Objects(
        np.array([0, 3], np.int16),
        np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 1.5]]),
        np.array([0.4, 0.2]),
        np.array([100, 50]),
        extents=np.array([[0.8, 0.5, 0.3], [0.4, 0.3, 0.1]]),
        colors=np.array([[50.0, 10.0, -5.0], [70.0, 0.0, 0.0]]),
        hists=np.array([[1.0, 0, 0, 0, 0, 0, 0, 0], [0.125] * 8]),
    )
    return ScanDescription(
        "g", None, np.zeros(N_WORDS), np.zeros((N_WORDS, N_WORDS)), objs, up=[0, 0, 2.0]
    )


def test_graph_nodes_links_and_up_round_trip():
    place = _graph_place()
    doc = place_to_json(place)
    assert doc["objects"][0]["size"] == [0.8, 0.5, 0.3]
    assert doc["objects"][1]["hist"] == [0.125] * 8
    assert doc["graph"]["up"] == [0.0, 0.0, 1.0]  # normalised
    (link,) = doc["graph"]["links"]  # [a, b, distance, elevation, log size ratio]
    assert link[:2] == [0, 1]
    assert link[2] == pytest.approx(np.sqrt(2), abs=1e-4)
    assert link[3] == pytest.approx(np.pi / 4, abs=1e-4)
    assert link[4] == pytest.approx(np.log(2), abs=1e-4)
    back = place_from_json(json.loads(json.dumps(doc)))
    np.testing.assert_allclose(back.objects.extents, place.objects.extents)
    np.testing.assert_allclose(back.objects.colors, place.objects.colors)
    np.testing.assert_allclose(back.objects.hists, place.objects.hists)
    np.testing.assert_allclose(back.up, [0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d["objects"][0].pop("size"), "'size' must be on every object or on none"),
        (lambda d: d["objects"][0].update(lab=[1, 2]), r"'objects\[0\].lab' must hold 3 items"),
        (lambda d: d["graph"].update(up=[0, 0, 0]), "'graph.up' must not be all zero"),
    ],
)
def test_malformed_graph_fields(edit, match):
    doc = json.loads(json.dumps(place_to_json(_graph_place())))
    edit(doc)
    with pytest.raises(FormatError, match=match):
        place_from_json(doc)
