"""Glue that runs stages on scan folders (used by the CLI, evaluation and the demo)."""

from __future__ import annotations

import os
from pathlib import Path

from .io.place import read_place
from .io.scan import read_scan_info
from .types import Place


def load_or_describe(scan_dir: str | os.PathLike[str], *, write: bool = True) -> Place:
    """The place of a scan folder: its place.json when newer than its inputs, else
    ``describe`` runs on the labelled cloud (and writes place.json when ``write``)."""
    scan_dir = Path(scan_dir)
    info = read_scan_info(scan_dir)
    place_path = info.place_path
    sources = [scan_dir / "cloud.ply", scan_dir / "fused.ply", scan_dir / "scan.json"]
    newest = max((p.stat().st_mtime for p in sources if p.exists()), default=0.0)
    if place_path.exists() and place_path.stat().st_mtime >= newest:
        place = read_place(place_path)
        # scan.json is the authority on the place id and condition
        place.place, place.condition = info.place, info.condition
        return place
    from .describe import describe_scan

    return describe_scan(scan_dir, write=write)
