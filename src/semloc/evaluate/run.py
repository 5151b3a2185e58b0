"""Evaluation of a dataset folder: describe every scan, leave-one-out, write outputs."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_open, write_json
from ..io.scan import find_scans
from ..matching.config import MatchConfig
from ..pipeline import load_or_describe
from ..types import ScanDescription
from .protocol import METHODS, Evaluation, evaluate_places, summarise


def load_places(
    scan_dirs: Sequence[Path], on_scan: Callable[[int], None] | None = None
) -> list[ScanDescription]:
    """The place of every scan folder (place.json, or described now)."""
    places = []
    seen: dict[str, Path] = {}
    for i, s in enumerate(scan_dirs):
        place = load_or_describe(s)
        if place.scan in seen:  # a query would be compared with itself under another name
            raise InputError(f"scan name {place.scan!r} is also the name of {seen[place.scan]}", s)
        seen[place.scan] = Path(s)
        places.append(place)
        if on_scan:
            on_scan(i)
    return places


def truth_poses(scan_dirs: Sequence[Path]) -> list[np.ndarray | None]:
    """The true pose of each scan when scan.json records one, else None: ``truth.pose``
    (an importer's ground truth, e.g. 3RScan's alignment of a rescan to its reference)
    or ``sim.pose`` (simulated scans), each mapping a frame shared by the scans of one
    place into the scan's frame (``p_scan = pose @ p_shared``)."""
    from ..io.scan import read_scan_info

    out: list[np.ndarray | None] = []
    for s in scan_dirs:
        extra = read_scan_info(s).extra
        pose = None
        for key in ("truth", "sim"):
            block = extra.get(key)
            if isinstance(block, dict) and "pose" in block:
                pose = block["pose"]
                break
        try:
            T = np.asarray(pose, dtype=np.float64)
        except (TypeError, ValueError):
            T = None
        out.append(T if T is not None and T.shape == (4, 4) and np.isfinite(T).all() else None)
    return out


def scan_facets(scan_dirs: Sequence[Path]) -> list[dict[str, str]]:
    """What each scan's conditions were, by facet, for the ``by_<facet>`` tables: from a
    simulated scan's ``sim`` block, ``lighting`` and ``viewpoint`` when recorded, and
    ``twins``: ``aliased`` for the scans of a room that has a twin, else ``unique``;
    and, in a dataset of partial scans (``sim --partial``), ``shared_floor``: of the
    floor a revisit saw, the most that another scan of its place saw too
    (:func:`shared_floors`), binned ``0.0-0.3``, ``0.3-0.5``, ``0.5-1.0`` (``no other
    scan`` for a new place). Scans without a ``sim`` block have no facets."""
    from ..io.scan import read_scan_info

    infos = [read_scan_info(s) for s in scan_dirs]
    sims = [i.extra.get("sim") if isinstance(i.extra.get("sim"), dict) else None for i in infos]
    twinned = {s["twin_of"] for s in sims if s and s.get("twin_of")}
    out: list[dict[str, str]] = []
    for info, sim in zip(infos, sims):
        if sim is None:
            out.append({})
            continue
        f = {k: str(sim[k]) for k in ("lighting", "viewpoint") if sim.get(k) is not None}
        place = info.place or info.name
        aliased = bool(sim.get("twin")) or bool(sim.get("twin_of")) or place in twinned
        f["twins"] = "aliased" if aliased else "unique"
        out.append(f)
    shares = shared_floors(infos, sims)
    if any(s is not None for s in shares):
        for f, share, sim in zip(out, shares, sims, strict=True):
            if share is None:
                if sim is not None:
                    f["shared_floor"] = "no other scan"
            elif math.isfinite(share):  # a damaged room_size gives none
                f["shared_floor"] = next(b for lo, b in _SHARED_BINS if share >= lo)
    return out


# the bins of the shared_floor facet, highest first: (least share, name)
_SHARED_BINS = ((0.5, "0.5-1.0"), (0.3, "0.3-0.5"), (0.0, "0.0-0.3"))


def shared_floors(infos: Sequence[Any], sims: Sequence[dict | None]) -> list[float | None]:
    """For each simulated scan of a place scanned more than once, in a dataset where
    some scan is partial: the largest share of the floor it saw that another scan of
    its place saw too (:func:`semloc.sim.partial.shared_floor`; a scan without a cut
    saw all of it), else None. infos: the scans' :class:`~semloc.io.scan.ScanInfo`;
    sims: their ``sim`` blocks (None: not simulated)."""
    from ..sim.partial import FloorCut, shared_floor

    def cut(sim: dict | None) -> FloorCut | None:
        block = sim.get("partial") if sim else None
        if not isinstance(block, dict):
            return None
        try:
            return FloorCut(float(block["angle"]), float(block["offset"]), float(block["share"]))
        except (KeyError, TypeError, ValueError):
            return None

    cuts = [cut(s) for s in sims]
    out: list[float | None] = [None] * len(infos)
    if not any(c is not None for c in cuts):
        return out
    by_place: dict[str, list[int]] = {}
    for i, info in enumerate(infos):
        by_place.setdefault(info.place or info.name, []).append(i)
    for rows in by_place.values():
        for i in rows:
            try:
                size = [float(v) for v in sims[i]["room_size"][:2]]  # type: ignore[index]
            except (KeyError, TypeError, ValueError, IndexError):
                continue
            others = [j for j in rows if j != i and sims[j] is not None]
            if len(size) < 2 or not others:
                continue
            mine = cuts[i] or FloorCut(0.0, float("inf"), 1.0)
            out[i] = max(
                1.0 if cuts[j] is None else shared_floor(size, mine, cuts[j]) for j in others
            )
    return out


class ScanClouds:
    """clouds(i): the ICP-ready labelled cloud of ``scan_dirs[i]`` (read once), or None.
    Picklable: a worker process reads the clouds it needs itself."""

    def __init__(self, scan_dirs: Sequence[Path]) -> None:
        self.scan_dirs = [Path(s) for s in scan_dirs]
        self._cache: Any = None

    def __call__(self, i: int) -> Any:
        if self._cache is None:
            from ..pipeline import CloudCache

            self._cache = CloudCache()
        return self._cache.get(self.scan_dirs[i])

    def __getstate__(self) -> dict[str, Any]:
        return {"scan_dirs": self.scan_dirs, "_cache": None}


def cloud_source(scan_dirs: Sequence[Path]) -> ScanClouds:
    """The labelled clouds of ``scan_dirs`` for ICP, read on first use (:class:`ScanClouds`)."""
    return ScanClouds(scan_dirs)


def dataset_scans(dataset: str | os.PathLike[str]) -> list[Path]:
    scans = find_scans(dataset)
    if len(scans) < 2:
        raise InputError(f"needs at least 2 scan folders, found {len(scans)}", dataset)
    return scans


def write_outputs(
    ev: Evaluation,
    summary: dict[str, Any],
    out_dir: Path,
    places: Sequence[ScanDescription],
    scan_dirs: Sequence[Path],
    *,
    html_title: str = "semloc evaluation",
    notes: Sequence[str] = (),
    extra_images: Sequence[tuple[str, bytes]] = (),
) -> dict[str, str]:
    """evaluation.json, pr_curve.png, report.html in ``out_dir``; returns their paths.
    extra_images: (caption, PNG bytes) shown in the report after the built-in ones."""
    from .report import html_report, pr_curve_png

    # everything is computed before the first file is written
    pr = pr_curve_png(ev)
    images = [("Precision-recall of acceptance", pr)]
    top = _topdown_of(places, scan_dirs)
    if top is not None:
        images.append(top)
    images.extend(extra_images)
    page = html_report(summary, images, title=html_title, notes=notes)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    write_json(out_dir / "evaluation.json", summary)
    files["json"] = str(out_dir / "evaluation.json")
    with atomic_open(out_dir / "pr_curve.png", "wb") as fh:
        fh.write(pr)
    files["pr_curve"] = str(out_dir / "pr_curve.png")
    with atomic_open(out_dir / "report.html", "w") as fh:
        fh.write(page)
    files["report"] = str(out_dir / "report.html")
    return files


def _topdown_of(
    places: Sequence[ScanDescription], scan_dirs: Sequence[Path]
) -> tuple[str, bytes] | None:
    """Top-down plot of the scan with the most word pairs (None when its labelled cloud
    is not there: places can be evaluated from place.json alone)."""
    from ..describe import labelled_cloud
    from ..io.ply import read_ply
    from ..labels import labels_to_words
    from .report import topdown_png

    if not places:
        return None
    k = int(np.argmax([p.boswp.sum() for p in places]))
    path, label_set = labelled_cloud(scan_dirs[k])
    if not path.exists():
        return None
    cloud = read_ply(path, require=("label",))
    words = labels_to_words(cloud.properties["label"], label_set)
    p = places[k]
    png = topdown_png(cloud.points, words, p.objects, p.edges, title=f"{p.scan}: objects and pairs")
    return f"Top-down view of {p.scan}", png


def evaluate_dataset(
    dataset: str | os.PathLike[str],
    methods: dict[str, MatchConfig] | None = None,
    on_scan: Callable[[int], None] | None = None,
    on_query: Callable[[int], None] | None = None,
    baselines: Sequence[str] = (),
) -> tuple[Evaluation, dict[str, Any], list[ScanDescription], list[Path]]:
    """Leave-one-out over a dataset folder; ``baselines`` (:data:`semloc.baselines.
    BASELINES`) add their entries to the summary's ``descriptors``."""
    scans = dataset_scans(dataset)
    places = load_places(scans, on_scan)
    ev = evaluate_places(
        places,
        methods or METHODS,
        on_query=on_query,
        clouds=cloud_source(scans),
        truth_poses=truth_poses(scans),
        facets=scan_facets(scans),
    )
    summary = summarise(ev)
    if baselines:
        from ..baselines.evaluate import add_to_summary, run_baselines

        add_to_summary(summary, run_baselines(baselines, scans))
    return ev, summary, places, scans
