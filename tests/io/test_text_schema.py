"""Strict text reading (file and line of a bad byte) and the JSON schema validator."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.errors import FormatError
from semloc.io import schema as S
from semloc.io.text import json_depth_problem, parse_json, read_json, read_lines, read_text


def test_read_text_names_line_and_column_of_a_bad_byte(tmp_path):
    path = tmp_path / "a.txt"
    path.write_bytes(b"one\ntwo\nth\xffree\n")
    with pytest.raises(FormatError) as err:
        read_text(path)
    assert str(err.value) == f"{path}: line 3: not UTF-8 text (byte 0xff at column 3)"


def test_read_text_rejects_nul_and_accepts_bom(tmp_path):
    path = tmp_path / "a.txt"
    path.write_bytes(b"a\nb\x00\n")
    with pytest.raises(FormatError, match="line 2: NUL byte"):
        read_text(path)
    path.write_bytes(b"\xef\xbb\xbfx y\r\nz")
    assert read_text(path) == "x y\r\nz"
    assert read_lines(path) == [(1, "x y"), (2, "z")]


def test_read_text_missing_and_folder(tmp_path):
    with pytest.raises(FormatError, match="file not found"):
        read_text(tmp_path / "nope")
    with pytest.raises(FormatError, match="is a folder"):
        read_text(tmp_path)


@given(st.binary(max_size=200))
def test_read_text_never_raises_anything_else(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("t") / "x"
    path.write_bytes(raw)
    try:
        text = read_text(path)
    except FormatError as exc:
        assert str(exc).startswith(f"{path}: line ")
    else:
        assert (raw.startswith(b"\xef\xbb\xbf") or text.encode() == raw) and "\x00" not in text


def test_json_depth_limit_counts_brackets_outside_strings():
    assert json_depth_problem("[" * 64 + "]" * 64) is None
    assert json_depth_problem("[" * 65 + "]" * 65) == "line 1: JSON nested more than 64 levels deep"
    assert json_depth_problem('["' + "[" * 100 + '"]') is None  # inside a string
    assert (
        json_depth_problem('{"a":\n' + "[" * 65) == "line 2: JSON nested more than 64 levels deep"
    )


def test_parse_json_errors_name_the_line(tmp_path):
    with pytest.raises(FormatError, match=r"not valid JSON \(line 2: "):
        parse_json('{"a": 1,\n}', "f.json")
    with pytest.raises(FormatError, match="not valid JSON"):
        parse_json("1" * 5000, "f.json")  # more digits than Python converts
    path = tmp_path / "d.json"
    path.write_text('{"a": [1, 2]}')
    assert read_json(path) == {"a": [1, 2]}


def test_numbers():
    node = S.Num(0, 10)
    assert S.problems(5, node) == []
    assert S.problems(True, node) == ["the document must be a number in [0, 10], found a boolean"]
    assert S.problems(11, node) == ["the document must be a number in [0, 10], found 11"]
    assert S.problems(10**400, node) == [
        "the document must be a number in [0, 10], found a number too large"
    ]
    assert S.problems(float("nan"), S.Num()) == ["the document must be a finite number, found nan"]
    assert S.problems(0, S.Num(0, lo_open=True)) == [
        "the document must be a positive number, found 0"
    ]
    assert S.problems(2.5, S.Num(0, 9, integer=True)) == [
        "the document must be a whole number in [0, 9], found 2.5"
    ]
    assert S.problems(1e-9, S.Num(-1, 1, min_abs=1e-6)) != []


def test_objects_report_every_problem_with_its_path():
    node = S.Obj(
        required={"name": S.Str(nonempty=True), "xs": S.NumArray((None, 2), S.Num(0, 1))},
        optional={"tag": S.Str(choices=("a", "b"))},
        extra=None,
    )
    doc = {"name": "", "xs": [[0, 1], [0.5, 2], [0, "z"]], "tag": "c", "odd": 1}
    assert S.problems(doc, node) == [
        "'name' must be a non-empty string, found ''",
        "'xs[1][1]' must be a number in [0, 1], found 2",
        "'xs[2][1]' must be a number in [0, 1], found a string",
        "'tag' must be one of a, b, found 'c'",
        "unknown key: odd",
    ]
    assert S.problems({"xs": []}, node) == ["missing field 'name'"]
    with pytest.raises(FormatError) as err:
        S.check(doc, node, "f.json")
    assert (
        str(err.value)
        == "f.json: 'name' must be a non-empty string, found '' (and 4 more problems)"
    )


def test_num_array_fast_and_slow_paths_agree():
    node = S.NumArray((3,), S.coord(), check=S.not_all_zero)
    assert S.problems([0, 0, 1], node) == []
    assert S.problems([0, 0, 0], node) == ["the document must not be all zero"]
    assert S.problems([1e-300, 0, 0], node) == [
        "the document must be a direction (a length of at least 1e-9)"
    ]  # it would normalise to NaN
    assert S.problems([1e-6, 0, 0], node) == []
    assert S.problems([0, 0], node) == ["the document must hold 3 items, found 2"]
    assert S.problems([0, 0, 2e6], node) == [
        "'[2]' must be a number in [-1e+06, 1e+06], found 2000000.0"
    ]
    assert S.problems([True, 0, 1], node)[0].endswith("found a boolean")
    assert S.problems([[1], 0, 1], node)[0].endswith("found an array")


def test_problem_lists_are_capped():
    found = S.problems(list(range(1000)), S.Arr(S.Str()))
    assert len(found) == S.MAX_PROBLEMS + 1 and found[-1] == "(more problems not listed)"


@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(),
        lambda c: st.lists(c) | st.dictionaries(st.text(), c),
        max_leaves=20,
    )
)
def test_any_json_value_gives_problems_not_exceptions(value):
    from semloc.io.place import PLACE_SCHEMA
    from semloc.io.scan import SCAN_SCHEMA

    for node in (SCAN_SCHEMA, PLACE_SCHEMA):
        found = S.problems(value, node)
        assert all(isinstance(p, str) and p for p in found)
        json.dumps(found)
