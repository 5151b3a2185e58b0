"""Simulated datasets: rooms, each rescanned a few times, as scan folders (``semloc-scan/1``).

:func:`plan_dataset` says which rooms there are (kinds, twins, rooms scanned once) without
generating anything; :func:`simulate` yields every scan in memory; :func:`generate_dataset`
writes them as scan folders. Everything is a function of :class:`SimConfig` alone.

Which rooms are twins or scanned once follows a fixed stratified pattern, so a share ``f``
marks about every ``1/f``-th room: room ``i`` (0-based) is the twin of room ``i - 1``
when ``floor((i + 1) * twins / 2) > floor(i * twins / 2)`` and room ``i - 1`` is no twin
itself; room ``i`` is scanned once when ``floor((i + 1) * once + 0.25) > floor(i * once
+ 0.25)``. With the defaults (12 rooms, twins 0.2, once 0.15) rooms 9 and 10 (1-based)
are twins and rooms 5 and 12 new places.

Scan ``s`` of room ``i`` is named ``<kind>-<i+1:02d>-<letter s>`` (``office-03-a``), its
place is ``<kind>-<i+1:02d>``. Its ``condition`` is ``"full"`` when it keeps at least
``full_coverage`` of the room's points, else ``"partial"``; the rest of what was done to
it is in scan.json under ``"sim"`` and, per object, in ``sim_truth.json``.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io.atomic import write_json
from ..io.ply import write_ply
from ..io.scan import ScanInfo, find_scans, write_scan_info
from .config import SimConfig
from .partial import FloorCut, draw_floor_cut
from .scan import ScanParams, draw_scan_params, render_scan
from .scene import Room, RoomChanges, make_room, make_twin, perturb_room

__all__ = [
    "RoomPlan",
    "SimConfig",
    "SimScan",
    "generate_dataset",
    "plan_dataset",
    "room_of",
    "simulate",
]

log = logging.getLogger(__name__)

GENERATOR = "semloc-sim/1"
MANIFEST = "sim.json"
TRUTH = "sim_truth.json"
_EPS = 1e-9


@dataclass(frozen=True)
class RoomPlan:
    """One room of a dataset: index, kind, place id, the place it is a twin of (or None),
    whether it is scanned only once, and its scan names."""

    index: int
    kind: str
    place: str
    twin_of: str | None
    once: bool
    scans: tuple[str, ...]


def _letters(s: int) -> str:
    out = ""
    s += 1
    while s:
        s, r = divmod(s - 1, 26)
        out = chr(ord("a") + r) + out
    return out


def _marked(i: int, share: float, offset: float) -> bool:
    return math.floor((i + 1) * share + offset + _EPS) > math.floor(i * share + offset + _EPS)


def plan_dataset(config: SimConfig) -> list[RoomPlan]:
    """The rooms ``config`` describes (cheap: nothing is generated). Validates ``config``."""
    config.validate()
    order = np.random.default_rng(config.seed).permutation(len(config.kinds))
    plans: list[RoomPlan] = []
    for i in range(config.rooms):
        prev = plans[-1] if plans else None
        twin = prev is not None and prev.twin_of is None and _marked(i, config.twins / 2, 0.0)
        kind = prev.kind if twin and prev else config.kinds[int(order[i % len(order)])]
        place = f"{kind}-{i + 1:02d}"
        once = _marked(i, config.once, 0.25)
        n = 1 if once else config.scans
        plans.append(
            RoomPlan(
                i,
                kind,
                place,
                prev.place if twin and prev else None,
                once,
                tuple(f"{place}-{_letters(s)}" for s in range(n)),
            )
        )
    return plans


@dataclass
class SimScan:
    """One simulated scan, in memory.

    points (N, 3) float32 in the scan frame; colors (N, 3) uint8; labels (N,) uint8
    observed sunrgbd37 ids (0 unknown); instance (N,) int32 object uid (0: wall, floor,
    ceiling); gt_labels (N,) uint8 true classes; pose (4, 4) float64 room frame -> scan
    frame (``p_scan = pose @ p_room``). ``room`` is the room as scanned (room frame),
    ``changes`` what differs from the room as generated, ``params`` the scan's random
    choices.
    """

    name: str
    place: str
    condition: str
    kind: str
    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    instance: np.ndarray
    gt_labels: np.ndarray
    pose: np.ndarray
    room: Room
    changes: RoomChanges
    params: ScanParams
    room_index: int
    scan_index: int
    seed: int
    twin_of: str | None = None
    new_place: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def coverage(self) -> float:
        """Share of the room's points this scan kept."""
        return self.params.coverage

    def metadata(self) -> dict[str, Any]:
        """What scan.json records under ``"sim"`` (JSON-ready)."""
        from .catalog import name_of

        p = self.params
        return {
            "generator": GENERATOR,
            "kind": self.kind,
            "seed": self.seed,
            "room": self.room_index,
            "scan": self.scan_index,
            "twin_of": self.twin_of,
            "new_place": self.new_place,
            "room_size": [round(float(v), 4) for v in self.room.size],
            "coverage": round(p.coverage, 4),
            "cut": p.cut,
            "density": round(p.density, 2),
            "noise": round(p.noise, 5),
            "pose": [[round(float(v), 9) for v in row] for row in self.pose],
            "moved": list(self.changes.moved),
            "added": list(self.changes.added),
            "removed": list(self.changes.removed),
            "mislabelled": [
                {
                    "instance": uid,
                    "class": name_of(self.room.object(uid).label),
                    "label": name_of(wrong) if wrong else "unknown",
                }
                for uid, wrong in p.mislabels.items()
            ],
            **self.extra,
        }

    def truth(self) -> dict[str, Any]:
        """Ground truth per object, in the scan frame (JSON-ready, for ``sim_truth.json``).

        Each object: uid (= ``instance`` in the cloud), class, centre, size (width,
        depth, height), yaw, points in the cloud, and the label it was given if
        mislabelled.
        """
        from .catalog import name_of

        counts = np.bincount(self.instance, minlength=max(self.room.uids.max(initial=0), 0) + 1)
        rot = self.pose[:3, :3]
        dyaw = math.atan2(rot[1, 0], rot[0, 0])
        objects = []
        for o in self.room.objects:
            c = rot @ o.center + self.pose[:3, 3]
            yaw = math.remainder(o.yaw + dyaw, 2 * math.pi)
            doc: dict[str, Any] = {
                "instance": o.uid,
                "class": o.name,
                "center": [round(float(v), 5) for v in c],
                "size": [round(float(v), 5) for v in o.size],
                "yaw": round(yaw, 6),
                "points": int(counts[o.uid]) if o.uid < len(counts) else 0,
            }
            if o.uid in self.params.mislabels:
                wrong = self.params.mislabels[o.uid]
                doc["label"] = name_of(wrong) if wrong else "unknown"
            objects.append(doc)
        return {
            "format": "semloc-sim-truth/1",
            "scan": self.name,
            "place": self.place,
            "pose": [[round(float(v), 9) for v in row] for row in self.pose],
            "objects": objects,
        }

    def scan_info(self, path: str | os.PathLike[str]) -> ScanInfo:
        """The :class:`ScanInfo` of this scan as a folder at ``path``."""
        return ScanInfo(
            path=Path(path),
            name=self.name,
            place=self.place,
            condition=self.condition,
            label_set="sunrgbd37",
            depth_scale=1000.0,
            extra={"up": [0.0, 0.0, 1.0], "sim": self.metadata()},  # rooms are z-up
        )


def room_of(config: SimConfig, plan: RoomPlan, previous: Room | None = None) -> Room:
    """The room ``plan`` describes, as generated (before any rescan changes).

    A twin is built from its original, room ``plan.index - 1``: pass it as ``previous``
    to save regenerating it.
    """
    rng = np.random.default_rng([config.seed, plan.index, 0])
    if plan.twin_of is None:
        return make_room(rng, plan.kind, config)
    if previous is None:
        prev_rng = np.random.default_rng([config.seed, plan.index - 1, 0])
        previous = make_room(prev_rng, plan.kind, config)
    return make_twin(rng, previous, config)


def _condition(coverage: float, config: SimConfig) -> str:
    return "full" if coverage >= config.full_coverage else "partial"


def room_scans(
    config: SimConfig, plans: list[RoomPlan] | None = None
) -> Iterator[tuple[RoomPlan, int, str, np.random.Generator, Room, RoomChanges]]:
    """(plan, scan index, scan name, the scan's generator, room as scanned, changes) for
    every scan, room by room: room ``i`` from ``default_rng([seed, i, 0])``, its scan
    ``s`` from ``default_rng([seed, i, s + 1])`` (the first sees the room as generated,
    later ones after :func:`~semloc.sim.scene.perturb_room`). Point-sampled and rendered
    datasets of one config hold the same rooms and rescans."""
    previous: Room | None = None
    for plan in plans if plans is not None else plan_dataset(config):
        base = room_of(config, plan, previous)
        previous = base
        for s, name in enumerate(plan.scans):
            rng = np.random.default_rng([config.seed, plan.index, s + 1])
            if s == 0:
                room, changes = base, RoomChanges()
            else:
                room, changes = perturb_room(rng, base, config)
            yield plan, s, name, rng, room, changes


def simulate(config: SimConfig | None = None) -> Iterator[SimScan]:
    """Every scan of the dataset ``config`` describes, room by room, in memory.

    Deterministic, as :func:`room_scans` says.
    """
    config = (config or SimConfig()).validate()
    for plan, s, name, rng, room, changes in room_scans(config):
        params = draw_scan_params(rng, room, config)
        extra: dict[str, Any] = {}
        cut = partial_cut(config, plan.index, s, room)
        if cut is not None:  # a share of the floor in place of the coverage cut
            params = replace(
                params, coverage=cut.share, cut="floor", cut_angle=cut.angle, cut_offset=cut.offset
            )
            extra["partial"] = cut.to_json()
        arrays = render_scan(room, params, rng, occlude_floor=config.occlude_floor)
        yield SimScan(
            name=name,
            place=plan.place,
            condition=_condition(params.coverage, config),
            kind=plan.kind,
            points=arrays.points,
            colors=arrays.colors,
            labels=arrays.labels,
            instance=arrays.instance,
            gt_labels=arrays.gt_labels,
            pose=params.pose,
            room=room,
            changes=changes,
            params=params,
            room_index=plan.index,
            scan_index=s,
            seed=config.seed,
            twin_of=plan.twin_of,
            new_place=plan.once,
            extra=extra,
        )


def partial_cut(config: SimConfig, room_index: int, scan_index: int, room: Room) -> FloorCut | None:
    """The floor cut of scan ``scan_index`` of room ``room_index`` when ``config.partial``
    is set (else None), drawn from ``default_rng([seed, room, scan + 1, 4])`` so the
    scan's other random choices are those of the same dataset without ``partial``."""
    if config.partial is None:
        return None
    rng = np.random.default_rng([config.seed, room_index, scan_index + 1, 4])
    return draw_floor_cut(rng, room.size, config.partial)


def write_sim_scan(scan: SimScan, folder: str | os.PathLike[str]) -> Path:
    """Write ``scan`` as a scan folder: cloud.ply, sim_truth.json, then scan.json."""
    folder = Path(folder)
    write_ply(
        folder / "cloud.ply",
        scan.points,
        scan.colors,
        {"label": scan.labels, "instance": scan.instance, "gt_label": scan.gt_labels},
    )
    write_json(folder / TRUTH, scan.truth())
    write_scan_info(scan.scan_info(folder))
    return folder


def manifest(config: SimConfig, plans: list[RoomPlan]) -> dict[str, Any]:
    """The dataset summary written to ``OUT/sim.json`` (and printed by ``semloc sim``)."""
    return {
        "format": GENERATOR,
        "rooms": len(plans),
        "scans": sum(len(p.scans) for p in plans),
        "places": {p.place: list(p.scans) for p in plans},
        "kinds": {p.place: p.kind for p in plans},
        "twins": [[p.twin_of, p.place] for p in plans if p.twin_of is not None],
        "new_places": [p.place for p in plans if p.once],
        "config": config.to_json(),
    }


def check_out_dir(out: Path, names: list[str]) -> None:
    """Raise :class:`InputError` unless ``out`` is absent, or a folder whose scan folders
    are all among ``names`` (other scans would mix into the dataset)."""
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", out)
    if out.is_dir():
        foreign = [p for p in find_scans(out) if p.parent != out or p.name not in set(names)]
        if foreign:
            shown = ", ".join(str(p.relative_to(out)) for p in foreign[:3])
            more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            raise InputError(
                f"already holds scan folders that this dataset would not write ({shown}"
                f"{more}); use an empty or new folder",
                out,
            )


def generate_dataset(
    out_dir: str | os.PathLike[str],
    config: SimConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Write every scan of ``config``'s dataset as a folder ``out_dir/<scan>``.

    Also writes ``out_dir/sim.json`` (see :func:`manifest`). Scan folders already in
    ``out_dir`` with the same names are overwritten; if ``out_dir`` holds other scan
    folders, :class:`InputError` is raised before anything is written (they would mix
    into the dataset). ``progress(done, total)`` is called after each scan.
    Returns the scan folders written, in order.
    """
    config = (config or SimConfig()).validate()
    out = Path(out_dir)
    plans = plan_dataset(config)
    names = [n for p in plans for n in p.scans]
    check_out_dir(out, names)
    written = []
    for k, scan in enumerate(simulate(config)):
        written.append(write_sim_scan(scan, out / scan.name))
        log.debug("wrote %s (%d points)", scan.name, len(scan.points))
        if progress is not None:
            progress(k + 1, len(names))
    write_json(out / MANIFEST, manifest(config, plans))
    return written


def bench_room_cloud(
    n_points: int, seed: int = 0, kind: str = "classroom"
) -> tuple[np.ndarray, np.ndarray]:
    """A densely sampled room of about ``n_points`` points, for benchmarks.

    Samples the surfaces of one room of ``kind`` at the density that yields ``n_points``
    points, with 5 mm noise and 3% label noise. Returns points (N, 3) float64 and labels
    (N,) uint8 sunrgbd37 ids.
    """
    from .scan import sample_surfaces

    rng = np.random.default_rng([seed, 9999])
    room = make_room(rng, kind)
    probe = sample_surfaces(room, np.random.default_rng([seed, 1]), 100.0)
    density = 100.0 * n_points / max(len(probe.points), 1)
    arr = sample_surfaces(room, np.random.default_rng([seed, 2]), density)
    points = arr.points.astype(np.float64) + rng.normal(0, 0.005, arr.points.shape)
    labels = arr.labels.copy()
    flip = rng.random(len(labels)) < 0.03
    labels[flip] = rng.integers(1, 38, int(flip.sum()))
    return points, labels
