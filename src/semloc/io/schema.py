"""Validate parsed JSON documents against a schema: types, ranges, lengths.

Every JSON document semloc reads (scan.json, place.json, model sidecars) is described
once by a schema built from the node types below, and :func:`problems` lists *every*
place where a document departs from it (``semloc check`` prints them all; a reader
raises :func:`check` 's :class:`FormatError`, which names the first and counts the
rest). A number must be a JSON number (not a boolean), finite, and inside its range:
an integer too large for a float, ``NaN`` or ``1e308`` where a coordinate is expected
is reported, never converted. Nesting depth is bounded when the text is parsed
(:func:`semloc.io.text.parse_json`); a schema only descends where it expects containers.

Paths name the field: ``up[2]``, ``intrinsics.fx``, ``objects[4].center``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import FormatError

#: problems listed per document at most (a million wrong numbers give 20 lines, and a count)
MAX_PROBLEMS = 20
#: physical bound on coordinates and lengths in metres
MAX_COORD = 1e6


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _where(path: str) -> str:
    return f"'{path}'" if path else "the document"


class Node:
    """A schema node. ``validate`` appends ``(path, message)`` problems to ``out``."""

    def validate(self, value: Any, path: str, out: list[str]) -> None:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover
        raise NotImplementedError


@dataclass(frozen=True)
class Anything(Node):
    """Any JSON value."""

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        return None

    def describe(self) -> str:
        return "any value"


def _number_problem(value: Any, node: Num) -> str | None:
    """Why ``value`` is not a number ``node`` accepts, or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"found {_kind(value)}"
    try:
        f = float(value)
    except OverflowError:
        return "found a number too large"
    if not math.isfinite(f):
        return f"found {_show(value)}"
    if node.integer and f != math.floor(f):
        return f"found {_show(value)}"
    if node.lo is not None and (value < node.lo or (node.lo_open and value == node.lo)):
        return f"found {_show(value)}"
    if node.hi is not None and value > node.hi:
        return f"found {_show(value)}"
    if node.min_abs is not None and abs(value) < node.min_abs:
        return f"found {_show(value)}"
    return None


@dataclass(frozen=True)
class Num(Node):
    """A finite number in ``[lo, hi]`` (``(lo, hi]`` when ``lo_open``); ``integer``: whole."""

    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    lo_open: bool = False
    what: str | None = None
    min_abs: float | None = None

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        why = _number_problem(value, self)
        if why:
            out.append(f"{_where(path)} must be {self.describe()}, {why}")

    def describe(self) -> str:
        if self.what is not None:
            return self.what
        if self.min_abs is not None:
            return f"a number with {self.min_abs:g} <= |x| <= {self.hi:g}"
        noun = "a whole number" if self.integer else "a number"
        if self.lo == 0 and self.lo_open and self.hi is None:
            return f"a positive {noun[2:]}" if not self.integer else "a positive whole number"
        if self.lo is not None and self.hi is not None:
            left = "(" if self.lo_open else "["
            return f"{noun} in {left}{self.lo:g}, {self.hi:g}]"
        if self.lo is not None:
            return f"{noun} {'>' if self.lo_open else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{noun} <= {self.hi:g}"
        return f"a finite {noun[2:]}"


@dataclass(frozen=True)
class Str(Node):
    """A string; ``choices``: one of them; ``nonempty``; at most ``max_len`` characters."""

    choices: tuple[str, ...] | None = None
    nonempty: bool = False
    max_len: int = 10_000
    what: str | None = None

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        if not isinstance(value, str):
            out.append(f"{_where(path)} must be {self.describe()}, found {_kind(value)}")
        elif self.choices is not None and value not in self.choices:
            out.append(f"{_where(path)} must be {self.describe()}, found {_show(value)}")
        elif self.nonempty and not value:
            out.append(f"{_where(path)} must be a non-empty string, found ''")
        elif len(value) > self.max_len:
            out.append(f"{_where(path)} must be at most {self.max_len} characters long")

    def describe(self) -> str:
        if self.what is not None:
            return self.what
        if self.choices is not None:
            if len(self.choices) == 1:
                return repr(self.choices[0])
            return "one of " + ", ".join(self.choices)
        return "a non-empty string" if self.nonempty else "a string"


@dataclass(frozen=True)
class Bool(Node):
    def validate(self, value: Any, path: str, out: list[str]) -> None:
        if not isinstance(value, bool):
            out.append(f"{_where(path)} must be true or false, found {_kind(value)}")

    def describe(self) -> str:
        return "true or false"


@dataclass(frozen=True)
class Optional(Node):
    """``null`` or what ``node`` accepts."""

    node: Node

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        if value is not None:
            self.node.validate(value, path, out)

    def describe(self) -> str:
        return f"{self.node.describe()} or null"


@dataclass(frozen=True)
class Either(Node):
    """What any of ``options`` accepts (the problems of the last one are reported)."""

    options: tuple[Node, ...]

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        last: list[str] = []
        for node in self.options:
            last = []
            node.validate(value, path, last)
            if not last:
                return
        out.append(f"{_where(path)} must be {self.describe()}, found {_show(value)}")

    def describe(self) -> str:
        return " or ".join(n.describe() for n in self.options)


@dataclass(frozen=True)
class Arr(Node):
    """An array of ``item``; ``length`` exact, else ``min_len``..``max_len`` items."""

    item: Node = field(default_factory=Anything)
    length: int | None = None
    min_len: int = 0
    max_len: int = 10_000_000

    def _length_problem(self, n: int) -> str | None:
        if self.length is not None and n != self.length:
            return f"must hold {self.length} items, found {n}"
        if n < self.min_len:
            return f"must hold at least {self.min_len} items, found {n}"
        if n > self.max_len:
            return f"must hold at most {self.max_len} items, found {n}"
        return None

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        if not isinstance(value, list):
            out.append(f"{_where(path)} must be {self.describe()}, found {_kind(value)}")
            return
        why = self._length_problem(len(value))
        if why:
            out.append(f"{_where(path)} {why}")
            return
        for k, v in enumerate(value):
            self.item.validate(v, _join(path, k), out)
            if len(out) > MAX_PROBLEMS:
                return

    def describe(self) -> str:
        n = f"{self.length} " if self.length is not None else ""
        return f"an array of {n}{_plural(self.item.describe())}"


def _plural(text: str) -> str:
    for a in ("a ", "an "):
        if text.startswith(a):
            text = text[len(a) :]
            head, _, tail = text.partition(" ")
            return (head + "s " + tail).strip() if not head.endswith("s") else text
    return text


def _holds_bool(value: list, ndim: int) -> bool:
    """Whether a nested list of ``ndim`` levels holds a JSON ``true`` or ``false``."""
    if ndim <= 1:
        return any(type(v) is bool for v in value)
    return any(_holds_bool(v, ndim - 1) for v in value)


@dataclass(frozen=True)
class NumArray(Node):
    """A (nested) array of numbers of ``shape`` (``None``: any length), each a
    :class:`Num` ``element`` accepts; ``check(a)``, run on a valid (float64) array,
    returns an extra problem or None (e.g. "not all zero").

    Valid documents take a vectorised path; an invalid one is walked element by element
    to name the first wrong entries.
    """

    shape: tuple[int | None, ...]
    element: Num = field(default_factory=Num)
    check: Callable[[np.ndarray], str | None] | None = None
    what: str | None = None

    def _fast(self, value: Any) -> np.ndarray | None:
        """The float64 array when ``value`` is valid (vectorised check), else None."""
        if not isinstance(value, list):
            return None
        try:
            a = np.asarray(value)
        except (ValueError, TypeError, OverflowError):
            return None
        if a.size == 0:
            if len(self.shape) >= 1 and self.shape[0] is None and a.shape[0] == 0:
                return np.zeros([0 if s is None else s for s in self.shape])
            return None
        # booleans give dtype bool, strings "U", ints beyond int64 "O": the slow path
        if a.dtype.kind not in "iuf" or a.ndim != len(self.shape):
            return None
        if any(s is not None and s != f for s, f in zip(self.shape, a.shape)):
            return None
        if _holds_bool(value, a.ndim):  # numpy reads true/false as 1/0
            return None
        with np.errstate(all="ignore"):
            f = a.astype(np.float64)
        e = self.element
        if not np.isfinite(f).all():
            return None
        if e.lo is not None and ((f <= e.lo).any() if e.lo_open else (f < e.lo).any()):
            return None
        if e.hi is not None and (f > e.hi).any():
            return None
        if e.integer and (f != np.floor(f)).any():
            return None
        if e.min_abs is not None and (np.abs(f) < e.min_abs).any():
            return None
        return f

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        a = self._fast(value)
        if a is None:
            before = len(out)
            self._walk(value, self.shape, path, out)
            if len(out) == before:  # e.g. ints too large for float64 exactly
                out.append(f"{_where(path)} must be {self.describe()}")
            return
        if self.check is not None:
            why = self.check(a)
            if why:
                out.append(f"{_where(path)} {why}")

    def _walk(self, value: Any, shape: tuple[int | None, ...], path: str, out: list[str]) -> None:
        if not shape:
            self.element.validate(value, path, out)
            return
        n = shape[0]
        if not isinstance(value, list):
            out.append(f"{_where(path)} must be {self.describe(shape)}, found {_kind(value)}")
            return
        if n is not None and len(value) != n:
            out.append(f"{_where(path)} must hold {n} items, found {len(value)}")
            return
        for k, v in enumerate(value):
            self._walk(v, shape[1:], _join(path, k), out)
            if len(out) > MAX_PROBLEMS:
                return

    def describe(self, shape: tuple[int | None, ...] | None = None) -> str:
        if self.what is not None and shape is None:
            return self.what
        shape = self.shape if shape is None else shape
        el = _plural(self.element.describe())
        if len(shape) == 1:
            n = "" if shape[0] is None else f"{shape[0]} "
            return f"an array of {n}{el}"
        dims = "x".join("N" if s is None else str(s) for s in shape)
        return f"a {dims} array of {el}"


@dataclass(frozen=True)
class Obj(Node):
    """An object with ``required`` and ``optional`` keys; other keys are accepted when
    ``extra`` is a node (validated by it), rejected when ``extra`` is None."""

    required: Mapping[str, Node] = field(default_factory=dict)
    optional: Mapping[str, Node] = field(default_factory=dict)
    extra: Node | None = field(default_factory=Anything)

    def validate(self, value: Any, path: str, out: list[str]) -> None:
        if not isinstance(value, dict):
            out.append(f"{_where(path)} must be an object, found {_kind(value)}")
            return
        for key, node in self.required.items():
            if key not in value:
                out.append(f"missing field '{_join(path, key)}'")
            else:
                node.validate(value[key], _join(path, key), out)
        for key, node in self.optional.items():
            if key in value:
                node.validate(value[key], _join(path, key), out)
        known = set(self.required) | set(self.optional)
        unknown = [k for k in value if k not in known]
        if self.extra is None and unknown:
            shown = ", ".join(sorted(unknown)[:10])
            where = f" in {_where(path)}" if path else ""
            out.append(f"unknown key{'s' if len(unknown) > 1 else ''}{where}: {shown}")
        elif self.extra is not None and not isinstance(self.extra, Anything):
            for key in unknown:
                self.extra.validate(value[key], _join(path, key), out)

    def describe(self) -> str:
        return "an object"


def problems(doc: Any, schema: Node) -> list[str]:
    """Every way ``doc`` departs from ``schema`` (at most :data:`MAX_PROBLEMS`, then a
    count line); an empty list when it conforms."""
    out: list[str] = []
    schema.validate(doc, "", out)
    if len(out) > MAX_PROBLEMS:
        out = [*out[:MAX_PROBLEMS], "(more problems not listed)"]
    return out


def summary(found: Sequence[str]) -> str:
    """One line for a list of problems: the first, and how many more there are."""
    more = len(found) - 1
    return found[0] + (f" (and {more} more problem{'s' if more > 1 else ''})" if more else "")


def check(doc: Any, schema: Node, path: str | os.PathLike[str] | None) -> None:
    """Raise :class:`FormatError` naming ``path`` and the first problem (and how many
    others there are) unless ``doc`` conforms to ``schema``."""
    found = problems(doc, schema)
    if found:
        raise FormatError(summary(found), path)


def coord(hi: float = MAX_COORD) -> Num:
    """A coordinate or signed length in metres, within ``±hi``."""
    return Num(-hi, hi)


def not_all_zero(a: np.ndarray) -> str | None:
    """A direction: not all zero, and long enough to be made a unit vector (a length
    that underflows, e.g. [1e-300, 0, 0], would normalise to NaN)."""
    if not np.any(a != 0):
        return "must not be all zero"
    with np.errstate(all="ignore"):
        n = float(np.sqrt(np.sum(np.square(a, dtype=np.float64))))
    return None if n >= 1e-9 else "must be a direction (a length of at least 1e-9)"
