"""place.json (format ``semloc-place/1``): read and write."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..color import N_HIST
from ..errors import FormatError
from ..labels import N_WORDS, WORDS
from ..types import Objects, ScanDescription
from . import schema
from .atomic import write_json
from .text import read_json

PLACE_FORMAT = "semloc-place/1"

#: a count of points, objects or pairs
_COUNT = schema.Num(0, 1e12, integer=True, what="a non-negative whole number")
_COUNTS = "non-negative whole numbers"

#: one entry of ``objects``
OBJECT_SCHEMA = schema.Obj(
    required={
        "word": schema.Str(choices=tuple(WORDS), what="a word of the 34-word vocabulary"),
        "center": schema.NumArray((3,), schema.coord()),
        "radius": schema.Num(0, schema.MAX_COORD),
        "points": _COUNT,
    },
    optional={
        "id": schema.Num(0, 1e12, integer=True),
        "size": schema.NumArray((3,), schema.Num(0, schema.MAX_COORD)),
        "lab": schema.NumArray((3,), schema.Num(-1e3, 1e3)),
        "hist": schema.NumArray((N_HIST,), schema.Num(0, 1)),
    },
)

#: place.json (``semloc-place/1``)
PLACE_SCHEMA = schema.Obj(
    required={
        "format": schema.Str(choices=(PLACE_FORMAT,)),
        "scan": schema.Str(nonempty=True),
        "bosw": schema.NumArray((N_WORDS,), _COUNT, what=f"{N_WORDS} {_COUNTS}"),
        "boswp": schema.NumArray((None, 3), _COUNT, what=f"rows [i, j, count] of {_COUNTS}"),
        "objects": schema.Arr(OBJECT_SCHEMA, max_len=10_000_000),
    },
    optional={
        "place": schema.Optional(schema.Str()),
        "condition": schema.Optional(schema.Str()),
        "words": schema.Arr(schema.Str(), length=N_WORDS),
        "boswd": schema.NumArray((None, 4), _COUNT, what=f"rows [i, j, bin, count] of {_COUNTS}"),
        "graph": schema.Obj(
            optional={
                "edges": schema.NumArray((None, 3), schema.coord()),
                "up": schema.NumArray(
                    (3,),
                    schema.coord(),
                    check=schema.not_all_zero,
                    what="3 finite numbers, not all zero",
                ),
            }
        ),
        "params": schema.Obj(),
    },
)


def place_to_json(place: ScanDescription) -> dict[str, Any]:
    """The JSON document for ``place`` (the place file, docs/formats.md)."""
    i, j = np.nonzero(place.boswp)
    obj = place.objects
    return {
        "format": PLACE_FORMAT,
        "scan": place.scan,
        "place": place.place,
        "condition": place.condition,
        "words": list(WORDS),
        "bosw": [int(v) for v in place.bosw],
        "boswp": [[int(a), int(b), int(place.boswp[a, b])] for a, b in zip(i, j)],
        "boswd": _boswd_rows(place.get_boswd()),
        "objects": [_object_doc(obj, k) for k in range(len(obj))],
        "graph": _graph_doc(place),
        "params": place.params,
    }


def _object_doc(obj: Objects, k: int) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "id": k,
        "word": WORDS[int(obj.words[k])],
        "center": [round(float(c), 5) for c in obj.centers[k]],
        "radius": round(float(obj.radii[k]), 5),
        "points": int(obj.counts[k]),
    }
    if obj.extents is not None:
        doc["size"] = [round(float(v), 4) for v in obj.extents[k]]
    if obj.colors is not None:
        doc["lab"] = [round(float(v), 2) for v in obj.colors[k]]
    if obj.hists is not None:
        doc["hist"] = [round(float(v), 4) for v in obj.hists[k]]
    return doc


def _graph_doc(place: ScanDescription) -> dict[str, Any]:
    """The pair edges, plus the object graph's links and the up direction."""
    from ..descriptors.graph import object_graph

    doc: dict[str, Any] = {
        "edges": [[int(a), int(b), round(float(d), 5)] for a, b, d in place.edges]
    }
    if place.up is not None:
        doc["up"] = [round(float(v), 6) for v in place.up]
    links = object_graph(place.objects, place.up)
    doc["links"] = [
        [int(a), int(b), round(float(d), 4), round(float(e), 4), round(float(r), 4)]
        for (a, b), d, e, r in zip(links.links, links.distance, links.elevation, links.size_ratio)
    ]
    return doc


def _boswd_rows(counts: np.ndarray) -> list[list[int]]:
    """Sparse rows ``[i, j, bin, count]`` (word i <= word j) of a BoSWD vector."""
    from ..labels.vocab import N_BINS

    iu, ju = np.triu_indices(N_WORDS)
    nz = np.flatnonzero(counts)
    pair, k = np.divmod(nz, N_BINS)
    return [[int(iu[p]), int(ju[p]), int(b), int(counts[n])] for p, b, n in zip(pair, k, nz)]


def _boswd_from_rows(rows: Any) -> np.ndarray:
    from ..labels.vocab import BOSWD_DIM, N_BINS, pair_index

    out = np.zeros(BOSWD_DIM, dtype=np.int64)
    for row in rows:
        i, j, k, c = (int(v) for v in row)
        if not (0 <= i <= j < N_WORDS and 0 <= k < N_BINS) or c < 0:
            raise ValueError(f"'boswd' entry {row!r} out of range")
        out[int(pair_index(np.array(i), np.array(j))) * N_BINS + k] = c
    return out


def place_from_json(doc: Any, source: str | os.PathLike[str] | None = None) -> ScanDescription:
    """Parse a place document; :class:`FormatError` naming ``source`` if malformed."""

    def bad(msg: str) -> FormatError:
        return FormatError(msg, source)

    if not isinstance(doc, dict):
        raise bad("place file must hold a JSON object")
    if doc.get("format") != PLACE_FORMAT:
        raise bad(f"format must be {PLACE_FORMAT!r}, found {doc.get('format')!r}"[:200])
    schema.check(doc, PLACE_SCHEMA, source)
    words = doc.get("words", list(WORDS))
    if list(words) != list(WORDS):
        raise bad("field 'words' does not match the 34-word vocabulary of this version")
    try:
        bosw = _counts(doc["bosw"], "bosw", bad)
        if bosw.shape != (N_WORDS,):
            raise bad(f"'bosw' must hold {N_WORDS} counts, found shape {bosw.shape}")
        boswp = np.zeros((N_WORDS, N_WORDS), dtype=np.int64)
        for row in doc["boswp"]:
            a, b, c = _counts(row, "boswp entry", bad).tolist()
            if not (0 <= a < N_WORDS and 0 <= b < N_WORDS):
                raise bad(f"'boswp' entry {row!r}: word indices must lie in 0..{N_WORDS - 1}")
            boswp[a, b] = c
        objs = doc["objects"]
        index = {w: k for k, w in enumerate(WORDS)}
        centers = np.asarray([o["center"] for o in objs], dtype=np.float64)
        radii = np.asarray([o["radius"] for o in objs], dtype=np.float64)
        if len(objs) and centers.shape != (len(objs), 3):
            raise bad(f"object centres must be 3 numbers each, found shape {centers.shape}")
        if not (np.isfinite(centers).all() and np.isfinite(radii).all() and (radii >= 0).all()):
            raise bad("object centres and radii must be finite (radii >= 0)")
        objects = Objects(
            np.asarray([index[o["word"]] for o in objs], dtype=np.int16),
            centers.reshape(-1, 3),
            radii,
            _counts([o["points"] for o in objs], "object points", bad),
            extents=_node_attr(objs, "size", 3, bad),
            colors=_node_attr(objs, "lab", 3, bad),
            hists=_node_attr(objs, "hist", N_HIST, bad),
        )
        graph = doc.get("graph", {})
        if not isinstance(graph, dict):
            raise bad("field 'graph' must be an object")
        up = None
        if "up" in graph:
            up = np.asarray(graph["up"], dtype=np.float64)
            if up.shape != (3,) or not np.isfinite(up).all() or not np.linalg.norm(up) > 0:
                raise bad(f"graph.up must be 3 finite numbers, not all zero, found {graph['up']!r}")
            up = up / np.linalg.norm(up)
        edges = np.asarray(graph.get("edges", []), dtype=np.float64).reshape(-1, 3)
        boswd = _boswd_from_rows(doc["boswd"]) if "boswd" in doc else None
        params = doc.get("params", {})
        if not isinstance(params, dict):
            raise bad("field 'params' must be an object")
    except FormatError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise bad(f"malformed place data ({type(exc).__name__}: {exc})") from None
    return ScanDescription(
        scan=str(doc["scan"]),
        place=doc.get("place"),
        condition=doc.get("condition"),
        bosw=bosw,
        boswp=boswp,
        boswd=boswd,
        objects=objects,
        edges=edges,
        params=dict(params),
        up=up,
    )


def _node_attr(objs: list, key: str, width: int, bad) -> np.ndarray | None:
    """An optional per-object attribute: (M, width) float64 when every object has it,
    None when none has it; anything else is malformed."""
    have = [key in o for o in objs]
    if not objs or not any(have):
        return None
    if not all(have):
        raise bad(f"object field {key!r} must be on every object or on none")
    rows = [o[key] for o in objs]
    if not all(isinstance(r, list) and len(r) == width for r in rows):
        raise bad(f"object field {key!r} must be {width} finite numbers per object")
    a = np.asarray(rows, dtype=np.float64)
    if not np.isfinite(a).all():
        raise bad(f"object field {key!r} must be {width} finite numbers per object")
    return a


def _counts(values: Any, what: str, bad) -> np.ndarray:
    """Non-negative whole numbers as int64, else ``bad(...)``."""
    a = np.asarray(values, dtype=np.float64)
    if not (np.isfinite(a).all() and (a >= 0).all() and (a == np.round(a)).all()):
        raise bad(f"'{what}' must hold non-negative whole numbers, found {values!r}"[:200])
    return a.astype(np.int64)


def write_place(path: str | os.PathLike[str], place: ScanDescription) -> None:
    write_json(path, place_to_json(place))


def read_place(path: str | os.PathLike[str]) -> ScanDescription:
    """Read and validate a place file; :class:`FormatError` naming it and the first
    problem (strict UTF-8, nesting, types, ranges: :data:`PLACE_SCHEMA`)."""
    path = Path(path)
    return place_from_json(read_json(path), path)


def place_problems(path: str | os.PathLike[str]) -> list[str]:
    """Every problem with a place file (empty list: it reads), for ``semloc check``."""
    from ..errors import SemlocError

    try:
        doc = read_json(path)
    except SemlocError as exc:
        return [exc.message]
    if isinstance(doc, dict) and doc.get("format") == PLACE_FORMAT:
        found = schema.problems(doc, PLACE_SCHEMA)
        if found:
            return found
    try:
        place_from_json(doc, path)
    except SemlocError as exc:
        return [exc.message]
    return []
