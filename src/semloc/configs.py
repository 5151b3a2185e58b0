"""Nested typed configs: frozen dataclasses whose fields are values or further configs.

One code path reads and writes all of them: :func:`to_json` turns a config tree into
plain JSON (tuples become lists), :func:`updated` applies a partial JSON document to a
tree (any field at any depth; an unknown key is an error naming its dotted path; a value
of the wrong type is an error naming its path and the type expected), and the
dataclasses' own ``__post_init__`` checks ranges and choices.

>>> from dataclasses import dataclass, field
>>> @dataclass(frozen=True)
... class Inner:
...     tol: float = 0.1
>>> @dataclass(frozen=True)
... class Outer:
...     top: int = 3
...     inner: Inner = field(default_factory=Inner)
>>> updated(Outer(), {"inner": {"tol": 0.2}})
Outer(top=3, inner=Inner(tol=0.2))
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from pathlib import Path
from typing import Any, TypeVar

from .errors import FormatError, InputError

C = TypeVar("C")

_MAX_DEPTH = 16  # configs nest a few levels; deeper JSON is not a config


def to_json(config: Any) -> dict[str, Any]:
    """The config tree as plain JSON values (nested dicts; tuples as lists), a fresh
    copy on every call. The values of the last few trees are kept, by identity (the
    trees are frozen; every query echoes its config)."""
    kept = _KEPT_JSON.get(id(config))
    if kept is None or kept[0] is not config:
        if len(_KEPT_JSON) >= 64:
            _KEPT_JSON.clear()
        kept = _KEPT_JSON[id(config)] = (config, _tree_to_json(config))
    return _copied(kept[1])


_KEPT_JSON: dict[int, tuple[Any, dict[str, Any]]] = {}


def _copied(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _copied(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copied(x) for x in v]
    return v


def _tree_to_json(config: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        out[f.name] = _value_to_json(getattr(config, f.name))
    return out


def _value_to_json(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _tree_to_json(v)
    if isinstance(v, tuple | list):
        return [_value_to_json(x) for x in v]
    return v


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def updated(config: C, doc: Any, source: str | None = None, *, _path: str = "") -> C:
    """``config`` with the fields ``doc`` (a JSON object, possibly partial) sets.

    Raises :class:`FormatError` (naming ``source`` when given) for an unknown key, a
    value of the wrong type or one the config rejects; the message names the dotted key.
    """
    if len(_path.split(".")) > _MAX_DEPTH:
        raise FormatError(f"config nested deeper than {_MAX_DEPTH} levels", source)
    where = _path or "config"
    if not isinstance(doc, dict):
        raise FormatError(f"{where}: expected an object, found {_json_type(doc)}", source)
    fields = {f.name: f for f in dataclasses.fields(config)}
    hints = _hints(type(config))
    changes: dict[str, Any] = {}
    for key, value in doc.items():
        path = f"{_path}.{key}" if _path else str(key)
        if key not in fields:
            known = ", ".join(fields)
            raise FormatError(f"unknown config key {path!r} (known here: {known})", source)
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            changes[key] = updated(current, value, source, _path=path)
        else:
            changes[key] = _coerce(value, hints[key], path, source)
    try:
        return dataclasses.replace(config, **changes)
    except InputError as exc:
        raise FormatError(f"{where}: {exc.message}", source) from None


def _json_type(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "a number", float: "a number", str: "a string",
            list: "a list", dict: "an object"}.get(type(v), type(v).__name__)  # fmt: skip


def _coerce(value: Any, hint: Any, path: str, source: str | None) -> Any:
    """``value`` (JSON) as the field's type ``hint`` (int, float, str, bool, tuple[X, ...],
    X | None), or a FormatError naming ``path``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _coerce(value, hint, path, source)
    if origin is tuple:
        if not isinstance(value, list):
            raise FormatError(f"{path}: expected a list, found {_json_type(value)}", source)
        item = args[0] if args else Any
        return tuple(_coerce(v, item, f"{path}[{k}]", source) for k, v in enumerate(value))
    if hint is Any:
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise FormatError(f"{path}: expected true or false, found {_json_type(value)}", source)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FormatError(f"{path}: expected an integer, found {_json_type(value)}", source)
        if abs(value) > 2**53:
            raise FormatError(f"{path}: integer {value} out of range", source)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FormatError(f"{path}: expected a number, found {_json_type(value)}", source)
        try:
            out = float(value)
        except OverflowError:
            raise FormatError(f"{path}: number out of range", source) from None
        if not math.isfinite(out):
            raise FormatError(f"{path}: expected a finite number", source)
        return out
    if hint is str:
        if not isinstance(value, str):
            raise FormatError(f"{path}: expected a string, found {_json_type(value)}", source)
        return value
    raise FormatError(f"{path}: cannot be set from JSON", source)  # pragma: no cover


def load_json(path: str | Path) -> Any:
    """A JSON config file's document, or a FormatError naming the file and line."""
    from .io.text import read_json

    return read_json(path)


def check(ok: bool, message: str) -> None:
    """Raise :class:`InputError` with ``message`` unless ``ok`` (for ``__post_init__``)."""
    if not ok:
        raise InputError(message)


def check_choice(name: str, value: Any, allowed: tuple[Any, ...]) -> None:
    check(value in allowed, f"{name}={value!r} not one of {', '.join(map(str, allowed))}")
