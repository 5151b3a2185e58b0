"""Read text and JSON files strictly: every decoding problem is a :class:`FormatError`
that names the file and the line.

Every reader of a text format (trajectories, timestamp lists, matrix files, JSON
documents) goes through :func:`read_text` / :func:`read_lines`, so a file holding bytes
that are not UTF-8 gives one line such as ``poses.txt: line 3: not UTF-8 text (byte 0xff
at column 12)`` instead of a ``UnicodeDecodeError``. :func:`read_json` adds a nesting
limit (a document nested 10,000 levels deep is rejected before Python's parser recurses
into it) and turns every parser failure, including integers too long to convert, into
one line naming the file and the line.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from ..errors import FormatError

#: deepest nesting of arrays and objects accepted in a JSON document
MAX_JSON_DEPTH = 64

_STRING = re.compile(r'"(?:[^"\\\n]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")


def read_bytes(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a file; FormatError naming it when it is missing or unreadable."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FormatError("file not found", path) from None
    except IsADirectoryError:
        raise FormatError("is a folder, not a file", path) from None
    except OSError as exc:
        raise FormatError(f"cannot read ({exc.strerror or type(exc).__name__})", path) from None


def decode_text(raw: bytes, path: str | os.PathLike[str] | None) -> str:
    """Decode ``raw`` as UTF-8 (a leading byte-order mark is dropped), strictly.

    Raises :class:`FormatError` naming ``path``, the line and the column of the first
    byte that is not UTF-8, and for a NUL byte (binary data, never text).
    """
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise FormatError(
            f"line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at column {col})", path
        ) from None
    nul = text.find("\x00")
    if nul >= 0:
        line = text.count("\n", 0, nul) + 1
        raise FormatError(f"line {line}: NUL byte (binary data, not text)", path)
    return text[1:] if text.startswith("\ufeff") else text


def read_text(path: str | os.PathLike[str]) -> str:
    """A UTF-8 text file's contents; FormatError naming the file (and line) otherwise."""
    return decode_text(read_bytes(path), path)


def read_lines(path: str | os.PathLike[str]) -> list[tuple[int, str]]:
    """``(line number, line)`` pairs of a text file, numbered from 1, split on newlines
    only (``\\r`` is stripped), so the numbers match what an editor shows."""
    text = read_text(path)
    return [(k, s.rstrip("\r")) for k, s in enumerate(text.split("\n"), start=1)]


def json_depth_problem(text: str, max_depth: int = MAX_JSON_DEPTH) -> str | None:
    """A message when ``text`` nests arrays/objects deeper than ``max_depth``, else None.

    Brackets inside strings do not count. Runs before parsing, so the parser never
    recurses deeply.
    """
    stripped = _STRING.sub('""', text)
    depth = 0
    for m in _BRACKETS.finditer(stripped):
        if m.group() in "[{":
            depth += 1
            if depth > max_depth:
                line = stripped.count("\n", 0, m.start()) + 1
                return f"line {line}: JSON nested more than {max_depth} levels deep"
        else:
            depth -= 1
    return None


def parse_json(text: str, path: str | os.PathLike[str] | None = None) -> Any:
    """Parse a JSON document; FormatError naming ``path`` and the line when it is not one.

    ``NaN`` and ``Infinity`` (not JSON, though Python writes them) are read as floats;
    the schemas (:mod:`semloc.io.schema`) reject them wherever a number is expected.
    """
    problem = json_depth_problem(text)
    if problem:
        raise FormatError(problem, path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"not valid JSON (line {exc.lineno}: {exc.msg})", path) from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FormatError(f"not valid JSON ({msg[:120]})", path) from None


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read and parse a JSON file (strict UTF-8, nesting limit); FormatError naming it."""
    return parse_json(read_text(path), path)
