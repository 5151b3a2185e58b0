"""Write files so that a reader never sees half of one: temp file in the same folder, rename."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from ..errors import InputError


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success rename it over ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was. A
    folder that cannot be made or written, or a ``path`` that is a folder, is an
    :class:`~semloc.errors.InputError` naming ``path``.
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise InputError("is a folder, not a file that can be written", path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise InputError(f"cannot be written: {exc.strerror or exc}", path) from None
    try:
        try:
            os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600: the usual mode instead
            fh = os.fdopen(fd, mode)
        except BaseException:
            os.close(fd)
            raise
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise InputError(f"cannot be written: {exc.strerror or exc}", path) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def finite_json(o: Any) -> Any:
    """``o`` with every non-finite float (numpy's too) replaced by None: standard JSON
    has no NaN or Infinity, and a reader in another language would refuse them."""
    import math

    import numpy as np

    if isinstance(o, float | np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: finite_json(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [finite_json(v) for v in o]
    if isinstance(o, np.ndarray) and o.dtype.kind == "f":
        return finite_json(o.tolist())
    return o


def write_json(path: str | os.PathLike[str], doc: Any) -> None:
    """Write ``doc`` as standard JSON to ``path`` atomically (a non-finite number as
    null, :func:`finite_json`)."""
    with atomic_open(path, "w") as fh:
        json.dump(finite_json(doc), fh, indent=1, allow_nan=False)
        fh.write("\n")


def check_writable(*paths: str | os.PathLike[str], folder: bool = False) -> None:
    """Fail early, before any work, when a file (``folder``: a folder) could not be
    written at each of ``paths``: one is a folder where a file goes (a file where a
    folder goes, or a dangling link), or a file cannot be made in its nearest existing
    parent (tried with a temporary file, removed at once: permission bits alone do not
    tell, e.g. for root or on a read-only mount). Raises
    :class:`~semloc.errors.InputError` naming the path."""
    for p in map(Path, paths):
        try:
            _check_writable(p, folder)
        except OSError as exc:  # a parent that cannot be searched, a full disk, ...
            raise InputError(f"cannot be written: {exc.strerror or exc}", p) from None


def _check_writable(p: Path, folder: bool) -> None:
    if p.is_symlink() and not p.exists():
        raise InputError("is a link to nothing", p)
    if folder and p.exists() and not p.is_dir():
        raise InputError("is a file, not a folder to write into", p)
    if not folder and p.is_dir():
        raise InputError("is a folder, not a file that can be written", p)
    parent = p if folder and p.exists() else p.parent
    while not parent.exists() and not parent.is_symlink():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"cannot be written: {parent} is not a folder", p)
    with tempfile.TemporaryFile(dir=parent):
        pass
