"""PLY point clouds: read (binary or ascii, any extra vertex properties) and write atomically."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .atomic import atomic_open

PathLike = str | os.PathLike[str]

#: coordinates beyond this many metres from the origin are not a room: rejected
MAX_COORD = 1e6


@dataclass
class Cloud:
    """A point cloud as read from a PLY file.

    points: (N, 3) float64, colors: (N, 3) uint8 or None, properties: every other vertex
    property by name, each (N,) in its file dtype (e.g. ``label``).
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    properties: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)


_XYZ = ("x", "y", "z")
_RGB = ("red", "green", "blue")


def read_ply(path: PathLike, *, require: tuple[str, ...] = ()) -> Cloud:
    """Read the ``vertex`` element of a PLY file.

    ``require`` names vertex properties that must be present (e.g. ``("label",)``).
    Raises :class:`FormatError` (naming the file) for a missing, malformed or truncated
    file, missing x/y/z or required properties, or non-finite coordinates.
    """
    from plyfile import PlyData

    path = Path(path)
    if not path.is_file():
        raise FormatError("file not found", path)
    try:
        # a value too large for its property's type (1e308 in a float) becomes inf with a
        # RuntimeWarning; the finite-coordinate check below reports it instead
        with open(path, "rb") as fh, np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ply = PlyData.read(fh)
            # a binary body longer than its header says: a wrong vertex count, whose
            # points would be read as garbage or silently dropped (a newline or two of
            # padding some writers add is allowed)
            extra = path.stat().st_size - fh.tell() if not ply.text else 0
        if extra > 16:
            raise FormatError(
                f"{extra} bytes after the elements the header declares (a wrong element count?)",
                path,
            )
        vertex = ply["vertex"]
        data = vertex.data
    except FormatError:
        raise
    except KeyError:
        raise FormatError("PLY file has no 'vertex' element", path) from None
    except Exception as exc:  # plyfile raises many types on malformed input
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FormatError(f"not a readable PLY file ({detail})", path) from None
    names = data.dtype.names or ()
    missing = [n for n in (*_XYZ, *require) if n not in names]
    if missing:
        raise FormatError(
            f"PLY vertex element lacks propert{'y' if len(missing) == 1 else 'ies'} "
            f"{', '.join(missing)} (found: {', '.join(names) or 'none'})",
            path,
        )
    if len(data) == 0:
        raise FormatError("PLY file has no vertices (empty cloud)", path)
    with np.errstate(all="ignore"):  # e.g. float128 -> float64 overflow: caught below
        points = np.column_stack([np.asarray(data[n], dtype=np.float64) for n in _XYZ])
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise FormatError(
            f"{int(bad.sum())} vertices have NaN/inf coordinates (first at vertex "
            f"{int(np.flatnonzero(bad)[0])})",
            path,
        )
    far = np.abs(points).max(axis=1) > MAX_COORD
    if far.any():
        k = int(np.flatnonzero(far)[0])
        raise FormatError(
            f"{int(far.sum())} vertices lie beyond {MAX_COORD:g} m of the origin (first at "
            f"vertex {k}: {', '.join(f'{v:.4g}' for v in points[k])})",
            path,
        )
    colors = None
    if all(n in names for n in _RGB):
        colors = np.column_stack([np.asarray(data[n]) for n in _RGB])
        if colors.dtype != np.uint8:
            if colors.dtype.kind == "f" and not np.isfinite(colors).all():
                raise FormatError("vertex colours hold NaN/inf", path)
            colors = np.clip(colors, 0, 255).astype(np.uint8)
    props = {n: np.ascontiguousarray(data[n]) for n in names if n not in _XYZ and n not in _RGB}
    return Cloud(points, colors, props)


def write_ply(
    path: PathLike,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    properties: dict[str, np.ndarray] | None = None,
    *,
    binary: bool = True,
    point_dtype: str = "f4",
) -> None:
    """Write a vertex-only PLY atomically.

    points: (N, 3); colors: (N, 3) uint8 or None; properties: name -> (N,) array, written
    with its own dtype. ``binary=False`` writes ascii.
    """
    from plyfile import PlyData, PlyElement

    points = np.asarray(points)
    n = len(points)
    fields: list[tuple[str, str]] = [(a, point_dtype) for a in _XYZ]
    if colors is not None:
        fields += [(c, "u1") for c in _RGB]
    properties = dict(properties or {})
    for name, arr in properties.items():
        if len(arr) != n:
            raise ValueError(f"property {name!r} has {len(arr)} values for {n} points")
        fields.append((name, np.asarray(arr).dtype.str.lstrip("<>=|")))
    data = np.empty(n, dtype=fields)
    for k, a in enumerate(_XYZ):
        data[a] = points[:, k]
    if colors is not None:
        for k, c in enumerate(_RGB):
            data[c] = colors[:, k]
    for name, arr in properties.items():
        data[name] = arr
    ply = PlyData([PlyElement.describe(data, "vertex")], text=not binary)
    with atomic_open(path, "wb") as fh:
        ply.write(fh)


def write_cloud(path: PathLike, cloud: Cloud, *, binary: bool = True) -> None:
    """Write a :class:`Cloud` (points, colours and all its properties)."""
    write_ply(path, cloud.points, cloud.colors, cloud.properties, binary=binary)
