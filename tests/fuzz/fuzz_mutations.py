"""Hypothesis strategies that damage a valid file the way a hostile user would.

Byte level (any file): truncation, flipped and overwritten bytes, bytes that are not
UTF-8, deleted and duplicated spans, and numbers replaced by NaN, inf, 1e308, -3e38,
huge integers or negatives. JSON level: a value anywhere in the document replaced by
another type, a huge or non-finite number, a deep nesting, or deleted.
"""

from __future__ import annotations

import copy
import json
import re

from hypothesis import strategies as st

#: what a number in a text file may become
HOSTILE_NUMBERS = (
    "nan",
    "NaN",
    "inf",
    "-inf",
    "Infinity",
    "1e308",
    "-1e308",
    "-3e38",
    "1e400",
    "9" * 30,
    "-" + "9" * 30,
    "1" + "0" * 400,
    "-1",
    "0",
    "-0",
    "1e-320",
    "0x10",
    "1_000",
    "",
    "1.5",
    "65536",
    "4294967296",
    "-2147483649",
)

HOSTILE_BYTES = (
    b"\xff",
    b"\xfe\xff",
    b"\x80",
    b"\xc3\x28",
    b"\xed\xa0\x80",
    b"\x00",
    b"\r",
    b"\n",
    b"#",
    b" ",
    b"\t",
    b",",
    b"=",
    b"[",
    b"{",
    b'"',
)

_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


@st.composite
def mutate_bytes(draw, data: bytes, *, numbers: bool = True) -> bytes:
    """``data`` with 1-3 damaging edits."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        kinds = ["truncate", "flip", "insert", "delete", "duplicate", "overwrite"]
        if numbers and _NUMBER.search(out):
            kinds += ["number", "number", "number"]
        kind = draw(st.sampled_from(kinds))
        n = len(out)
        if kind == "truncate" and n:
            out = out[: draw(st.integers(0, n - 1))]
        elif kind == "flip" and n:
            i = draw(st.integers(0, n - 1))
            out[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "overwrite" and n:
            i = draw(st.integers(0, n - 1))
            out[i] = draw(st.integers(0, 255))
        elif kind == "insert":
            i = draw(st.integers(0, n))
            piece = draw(st.sampled_from(HOSTILE_BYTES))
            out[i:i] = piece
        elif kind == "delete" and n:
            i = draw(st.integers(0, n - 1))
            out[i : i + draw(st.integers(1, 64))] = b""
        elif kind == "duplicate" and n:
            i = draw(st.integers(0, n - 1))
            span = out[i : i + draw(st.integers(1, 64))]
            out[i:i] = span * draw(st.integers(1, 4))
        elif kind == "number":
            matches = list(_NUMBER.finditer(out))
            if matches:
                m = matches[draw(st.integers(0, len(matches) - 1))]
                new = draw(st.sampled_from(HOSTILE_NUMBERS)).encode()
                out[m.start() : m.end()] = new
    return bytes(out)


def _paths(doc, prefix=()):
    """Every path (tuple of keys / indices) to a value in a JSON document."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for k, v in enumerate(doc[:8]):  # the first items of long lists stand for all
            yield from _paths(v, (*prefix, k))


def _deep(depth: int) -> str:
    """A placeholder that :func:`mutate_json` turns into ``depth`` nested arrays."""
    return f"__deep_{depth}__"


_DEEP = re.compile(r'"__deep_(\d+)__"')


HOSTILE_VALUES = (
    None,
    True,
    False,
    0,
    -1,
    1.5,
    10**400,
    -(10**30),
    2**63,
    float("nan"),
    float("inf"),
    -float("inf"),
    1e308,
    -3e38,
    "",
    "x",
    "\udcff",
    [],
    [1],
    [[1, 2, 3]],
    {},
    {"a": 1},
    [None] * 3,
    ["a", "b", "c"],
    list(range(50)),
)


def _hostile_value(draw):
    """One of HOSTILE_VALUES, a fresh copy (later edits must not change the constant)."""
    return copy.deepcopy(draw(st.sampled_from(HOSTILE_VALUES)))


@st.composite
def mutate_json(draw, doc) -> bytes:
    """The JSON text of ``doc`` with 1-3 values replaced, deleted or nested deeply
    (or, now and then, its bytes damaged instead)."""
    if draw(st.integers(0, 5)) == 0:
        return draw(mutate_bytes(json.dumps(doc, indent=1).encode()))
    doc = json.loads(json.dumps(doc))
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        path = draw(st.sampled_from(paths))
        kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "deep", "wrap"]))
        if not path:
            if kind in ("replace", "deep"):
                doc = (
                    _hostile_value(draw)
                    if kind == "replace"
                    else _deep(draw(st.sampled_from([70, 2000, 100_000])))
                )
            continue
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        if kind == "delete":
            del parent[key]
        elif kind == "deep":
            parent[key] = _deep(draw(st.sampled_from([3, 70, 2000, 100_000])))
        elif kind == "wrap":
            parent[key] = [parent[key]]
        else:
            parent[key] = _hostile_value(draw)
    text = json.dumps(doc, indent=None)  # NaN / Infinity as Python writes them
    text = _DEEP.sub(lambda m: "[" * int(m.group(1)) + "1" + "]" * int(m.group(1)), text)
    return text.encode("utf-8")
