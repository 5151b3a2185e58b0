"""One exception family. The CLI turns any :class:`SemlocError` into one line and exit 1."""

from __future__ import annotations

from os import PathLike


class SemlocError(Exception):
    """Root of every error semloc raises on purpose.

    ``str(err)`` is the one line the CLI prints: ``"<path>: <message>"`` when a file is
    involved, else just the message.
    """

    def __init__(self, message: str, path: str | PathLike[str] | None = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class InputError(SemlocError):
    """A file or value given to semloc is malformed, missing or inconsistent."""


class ConfigError(InputError, ValueError):
    """An option or config value out of its range or choices (a ValueError too, for
    callers of the stage cores): the CLI prints its one line, naming the option."""


class ExtentError(InputError, ValueError):
    """Coordinates too far apart for the grid a stage puts them on (a cloud kilometres
    wide at centimetre voxels, a depth scale that puts points at 1e12 m): a ValueError
    too, for callers of the stage cores."""


class FormatError(InputError):
    """A file is not in the format it claims to be (PLY, scan.json, place.json, ...)."""


class LabelSetError(InputError):
    """An unknown label set, or labels outside the label set's range."""


class DatabaseError(SemlocError):
    """The place database is not one, has another version, or is locked."""


class DependencyError(SemlocError):
    """An optional dependency (a model runtime) is not installed; the message names the
    extra that provides it, e.g. ``pip install 'semloc[onnx]'``."""


class ShapeError(SemlocError, ValueError):
    """An array passed to a stage core has the wrong shape or dtype."""


def check_shape(name: str, array, shape: tuple[int | None, ...]) -> None:
    """Raise :class:`ShapeError` unless ``array.shape`` matches ``shape`` (``None`` = any).

    >>> import numpy as np
    >>> check_shape("points", np.zeros((5, 3)), (None, 3))
    """
    found = tuple(getattr(array, "shape", ()))
    ok = len(found) == len(shape) and all(s is None or s == f for s, f in zip(shape, found))
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name}: expected shape {want}, found {found}")
