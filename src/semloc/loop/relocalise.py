"""``semloc relocalise DB SCAN``: a scan, or a short sequence fused into one submap,
against a database of a mapped building.

The answer is the ``db query --json`` document (the default decision; the labelled
clouds decide when the database's scan folders are at hand). When the matched scan's
scan.json records where it sits in the map (``map_pose``: its frame -> the map, as
``semloc loop --export-submaps`` writes for every submap), ``map_pose`` is added: the
pose of the query in the map's frame, ``map_pose(match) @ pose``. A sequence query is
expressed in its first frame (the submap's anchor).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def relocalise_scan(
    db: str | Path,
    scan: str | Path,
    *,
    model: str = "sim",
    seed: int = 0,
    top_k: int = 5,
    threads: int | None = None,
) -> dict[str, Any]:
    """The ``db query`` document of ``scan`` (a scan or a sequence folder) against ``db``,
    plus ``frames`` (frames fused, for a sequence) and ``map_pose`` (module docstring).
    threads: the align stage's (None: :func:`semloc.matching.matcher.default_threads`)."""
    from ..database import PlaceDatabase
    from ..io.scan import read_scan_info
    from ..matching import Matcher
    from ..matching.config import DEFAULT
    from ..pipeline import CloudCache, load_or_describe

    scan = Path(scan)
    info = read_scan_info(scan)
    db = Path(db)
    if not db.is_file():
        from ..errors import DatabaseError

        raise DatabaseError("no such database file", db)
    frames = None
    if isinstance(info.extra.get("sequence"), dict):
        place, cloud, frames = _sequence_submap(scan, model, seed)
    else:
        place = load_or_describe(scan)
        cloud = CloudCache().get(scan)
    with PlaceDatabase.open(db) as database:
        matcher = Matcher(DEFAULT, threads=threads)
        doc = database.query(place, matcher, top_k=top_k, query_cloud=cloud)
        mp = database.map_pose(doc["match_scan"]) if doc.get("match_scan") else None
    doc["frames"] = frames
    doc["map_pose"] = None
    if doc.get("pose") is not None and mp is not None:
        T = mp @ np.asarray(doc["pose"], dtype=np.float64)
        doc["map_pose"] = np.round(T, 9).tolist()
    return doc


def _sequence_submap(scan: Path, model: str, seed: int):
    """(place, labelled cloud as the database stores clouds, frames) of a sequence fused
    into one submap."""
    from ..database import prepared_cloud
    from .build import build_submap
    from .run import FrameReader
    from .sequence import read_sequence

    seq = read_sequence(scan)
    reader = FrameReader(seq, model, seed)
    frames = [reader.frame(i) for i in range(len(seq))]
    built = build_submap(seq.info.name, frames, seq.info.intrinsics or {}, up_world=seq.up)
    built.place.place = None
    return built.place, prepared_cloud(built.points, built.labels), len(frames)
