"""The simulator's one config object (:class:`SimConfig`) with its documented defaults."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from ..errors import InputError
from .catalog import KINDS


@dataclass(frozen=True)
class SimConfig:
    """Everything that shapes a simulated dataset. Same config (and seed) => same bytes.

    Dataset
        ``rooms`` (12): number of rooms, i.e. places, twins included. ``scans`` (3): scans
        per room (rooms scanned once get one). ``seed`` (0): the only source of
        randomness; room ``i`` draws from ``default_rng([seed, i, 0])`` and its scan ``s``
        from ``default_rng([seed, i, s + 1])``, so adding rooms or scans leaves the others
        unchanged. ``kinds``: room kinds cycled through (in an order shuffled by
        ``seed``). ``twins`` (0.2): share of rooms that belong to a twin pair (room
        ``i`` holds the same furniture as room ``i - 1``, arranged differently).
        ``once`` (0.15): share of rooms scanned exactly once ("new places").

    Geometry
        ``density`` (1000): points per square metre of surface (walls, floor, ceiling,
        object faces) before the per-scan ``density_range`` factor (0.6, 1.0).
        ``occlude_floor`` (True): drop floor points under furniture.

    Per scan
        ``coverage_range`` (0.6, 0.95): share of the room's points a scan keeps (the
        rest is cut off by a random half-space or view wedge). ``full_coverage`` (0.85):
        condition is ``"full"`` at or above it, else ``"partial"``. ``noise_range``
        (0.005, 0.01): std of the gaussian point noise, metres. ``moved_max`` (2),
        ``added_max`` (1), ``removed_max`` (1): most objects moved / added / removed
        between scans of a room (the first scan sees the room as generated).
        ``mislabel_range`` (0, 3): objects whose points all get a confused class.
        ``label_noise`` (0.03): share of points given a random or confusable label.
        ``unknown_rate`` (0.01): share of points labelled 0 (unknown).
        ``rotate`` (True): rotate each scan by a uniform random angle about z.
        ``translation`` (5.0) / ``translation_z`` (0.5): bound of the uniform random
        translation in x, y and in z, metres.

    Placement
        ``clearance`` (0.06): gap kept between objects of the same class (more than the
        usual 5 cm clustering distance, so neighbours stay separate objects).
        ``overlap_tolerance`` (0.05): allowed overlap between two objects' boxes, as a
        share of the smaller volume. ``placement_tries`` (40): attempts per object before
        the least overlapping one is taken.

    Rendering (``render=True``: RGB-D frames instead of point-sampled clouds; see
    :mod:`semloc.sim.rgbd`)
        ``frames`` (30): frames per scan along its hand-held trajectory. ``conditions``
        (all of :data:`~semloc.sim.lighting.LIGHTINGS`): the lightings rescans cycle
        through, ``viewpoints`` (all of :data:`~semloc.sim.trajectory.VIEWPOINTS`): the
        trajectories they cycle through (each room starts at a seed-drawn offset).
        ``voxel`` (0.02): voxel size of the cloud built from the depth, metres.
        ``cloud_stride`` (2): every ``cloud_stride``-th pixel (in rows and columns) is
        back-projected into the cloud. ``drift`` (0.0): SLAM-like random-walk drift of
        the recorded poses, metres (and radians of yaw) per frame. These fields are left
        out of :meth:`to_json` when ``render`` is False, so point-sampled datasets keep
        their manifest.

    Partial views
        ``partial`` (None): ``(lo, hi)`` makes every scan keep only the part of its room
        on one side of a vertical plane, a share of the floor area drawn per scan in
        ``[lo, hi]`` (:mod:`semloc.sim.partial`), in place of the ``coverage_range``
        cut (point-sampled) or on top of the trajectory (rendered: depth beyond the
        plane reads 0). Left out of :meth:`to_json` when None.
    """

    rooms: int = 12
    scans: int = 3
    seed: int = 0
    kinds: tuple[str, ...] = KINDS
    twins: float = 0.2
    once: float = 0.15
    density: float = 1000.0
    density_range: tuple[float, float] = (0.6, 1.0)
    occlude_floor: bool = True
    coverage_range: tuple[float, float] = (0.6, 0.95)
    full_coverage: float = 0.85
    noise_range: tuple[float, float] = (0.005, 0.01)
    moved_max: int = 2
    added_max: int = 1
    removed_max: int = 1
    mislabel_range: tuple[int, int] = (0, 3)
    label_noise: float = 0.03
    unknown_rate: float = 0.01
    rotate: bool = True
    translation: float = 5.0
    translation_z: float = 0.5
    clearance: float = 0.06
    overlap_tolerance: float = 0.05
    placement_tries: int = 40
    render: bool = False
    frames: int = 30
    conditions: tuple[str, ...] = ("daylight", "dim", "warm", "directional")
    viewpoints: tuple[str, ...] = ("side", "door", "loop")
    voxel: float = 0.02
    cloud_stride: int = 2
    drift: float = 0.0
    partial: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        # Accept lists (e.g. from JSON) for the tuple fields; keep the object hashable.
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))

    def validate(self) -> SimConfig:
        """Return ``self`` if every value is usable, else raise :class:`InputError`."""
        problems = []

        def whole(name: str, lo: int) -> None:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                problems.append(f"{name} must be an integer >= {lo}, found {v!r}")

        def share(name: str) -> None:
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                problems.append(f"{name} must be a fraction in [0, 1], found {v!r}")

        def span(name: str, lo: float, hi: float) -> None:
            v = getattr(self, name)
            ok = (
                isinstance(v, tuple)
                and len(v) == 2
                and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
                and lo <= v[0] <= v[1] <= hi
            )
            if not ok:
                problems.append(
                    f"{name} must be a range (lo, hi) with {lo} <= lo <= hi <= {hi}, found {v!r}"
                )

        whole("rooms", 1)
        whole("scans", 1)
        whole("seed", 0)
        whole("moved_max", 0)
        whole("added_max", 0)
        whole("removed_max", 0)
        whole("placement_tries", 1)
        whole("frames", 1)
        whole("cloud_stride", 1)
        for name, known in (
            ("conditions", ("daylight", "dim", "warm", "directional")),
            ("viewpoints", ("side", "door", "loop")),
        ):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not v:
                problems.append(f"{name} must name at least one of {', '.join(known)}")
            elif any(x not in known for x in v):
                bad = ", ".join(repr(x) for x in v if x not in known)
                problems.append(f"unknown {name[:-1]}(s) {bad} (known: {', '.join(known)})")
        for name in ("voxel", "drift"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                problems.append(f"{name} must be a number >= 0, found {v!r}")
        for name in (
            "twins",
            "once",
            "full_coverage",
            "label_noise",
            "unknown_rate",
            "overlap_tolerance",
        ):
            share(name)
        if self.label_noise + self.unknown_rate > 1.0:
            problems.append("label_noise + unknown_rate must not exceed 1")
        d = self.density
        if not isinstance(d, int | float) or not math.isfinite(d) or not d >= 10:
            # sparser, a room's objects get a handful of points, or none at all
            problems.append(f"density must be a number >= 10 (points per m²), found {d!r}")
        span("density_range", 1e-6, 1.0)
        span("coverage_range", 1e-6, 1.0)
        span("noise_range", 0.0, 1.0)
        span("mislabel_range", 0, 1000)
        if self.partial is not None:
            v = self.partial
            ok = (
                isinstance(v, tuple)
                and len(v) == 2
                and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
                and 0.0 < v[0] <= v[1] <= 1.0
            )
            if not ok:
                problems.append(
                    f"partial must be a range (lo, hi) of floor shares with 0 < lo <= hi <= 1, "
                    f"found {v!r}"
                )
        for name in ("translation", "translation_z", "clearance"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                problems.append(f"{name} must be a number >= 0, found {v!r}")
        if not isinstance(self.kinds, tuple) or not self.kinds:
            problems.append("kinds must name at least one room kind")
        else:
            unknown = [k for k in self.kinds if k not in KINDS]
            if unknown:
                problems.append(
                    f"unknown room kind(s) {', '.join(map(repr, unknown))} "
                    f"(known: {', '.join(KINDS)})"
                )
        if problems:
            raise InputError("; ".join(problems))
        return self

    def to_json(self) -> dict[str, Any]:
        """The config as a JSON-ready dict (tuples become lists); without the rendering
        fields when ``render`` is False."""
        doc = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        if not self.render:
            for k in RENDER_FIELDS:
                doc.pop(k)
        if self.partial is None:
            doc.pop("partial")
        return doc


RENDER_FIELDS = ("render", "frames", "conditions", "viewpoints", "voxel", "cloud_stride", "drift")


# -- one long trajectory (semloc.sim.sequence) ------------------------------------------

LIGHTINGS: tuple[str, ...] = ("daylight", "dim", "warm", "directional")
SEQUENCE_KINDS = ("office", "kitchen", "bedroom", "living_room", "bathroom")
INSTANCE_BASE = 1000  # instance id = INSTANCE_BASE * (room index + 1) + uid


@dataclass(frozen=True)
class DriftConfig:
    """Odometry drift (module docs): ``translation`` (0.02) scale error of each step
    (fraction; noise std half of it per metre), ``yaw`` (0.4) heading bias, degrees per
    metre travelled (noise std half of it per square-root metre)."""

    translation: float = 0.02
    yaw: float = 0.4


@dataclass(frozen=True)
class SequenceConfig:
    """Everything that shapes a simulated trajectory. Same config, same bytes.

    ``rooms`` (6) rooms along the corridor, ``twins`` (1) twin pairs among them (rooms
    ``3k + 1`` and ``3k + 2``, 0-based: pair ``k``), ``revisits`` (3) rooms visited a
    second time (one of them a twin when there are twins; the others are drawn), ``seed``
    (0), ``kinds`` (office, kitchen, bedroom, living room, bathroom: classrooms make long
    walks) cycled in a seed-shuffled order. Walk: ``speed`` (0.5 m/s), ``fps`` (2.5
    frames per second: 5 frames per metre), ``turn_rate`` (60 degrees/s at most),
    ``corridor_width`` (2.0 m), ``conditions`` (the lightings visits cycle through;
    each room starts at a seed-drawn offset, a revisit takes the next),
    ``corridor_lighting`` (daylight). ``drift``: :class:`DriftConfig`. ``scene``: the
    room generator's settings (:class:`SimConfig`: placement, rescan changes; its seed
    is not used).
    """

    rooms: int = 6
    twins: int = 1
    revisits: int = 3
    seed: int = 0
    kinds: tuple[str, ...] = SEQUENCE_KINDS
    speed: float = 0.5
    fps: float = 2.5
    turn_rate: float = 60.0
    corridor_width: float = 2.0
    conditions: tuple[str, ...] = LIGHTINGS
    corridor_lighting: str = "daylight"
    drift: DriftConfig = field(default_factory=DriftConfig)
    scene: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))

    def validate(self) -> SequenceConfig:
        """Return ``self`` if every value is usable, else raise :class:`InputError`."""
        problems = []
        for name, lo in (("rooms", 1), ("twins", 0), ("revisits", 0), ("seed", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                problems.append(f"{name} must be an integer >= {lo}, found {v!r}")
        if not problems:
            if self.twins and 3 * self.twins > self.rooms:
                problems.append(
                    f"twins: {self.twins} twin pairs need at least {3 * self.twins} rooms, "
                    f"found {self.rooms}"
                )
            if self.revisits > self.rooms:
                problems.append(
                    f"revisits must be at most rooms ({self.rooms}), found {self.revisits}"
                )
            if self.rooms + 1 > 65535 // INSTANCE_BASE:
                problems.append(f"rooms must be at most {65535 // INSTANCE_BASE - 1}")
        for name, lo in (("speed", 0.0), ("fps", 0.0), ("turn_rate", 0.0)):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or not v > lo:
                problems.append(f"{name} must be a positive number, found {v!r}")
        w = self.corridor_width
        if not isinstance(w, int | float) or not math.isfinite(w) or not 1.2 <= w <= 5.0:
            problems.append(f"corridor_width must be in [1.2, 5] metres, found {w!r}")
        for name in ("translation", "yaw"):
            v = getattr(self.drift, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                problems.append(f"drift {name} must be a number >= 0, found {v!r}")
        if not self.conditions or any(c not in LIGHTINGS for c in self.conditions):
            problems.append(
                f"conditions must name lightings among {', '.join(LIGHTINGS)}, "
                f"found {','.join(self.conditions)!r}"
            )
        if self.corridor_lighting not in LIGHTINGS:
            problems.append(f"unknown corridor lighting {self.corridor_lighting!r}")
        try:
            self.scene.validate()
            SimConfig(kinds=tuple(self.kinds)).validate()
        except InputError as exc:
            problems.append(str(exc))
        if problems:
            raise InputError("; ".join(problems))
        return self

    def to_json(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["kinds"] = list(self.kinds)
        doc["conditions"] = list(self.conditions)
        doc["scene"] = self.scene.to_json()
        doc["scene"].pop("seed", None)
        return doc
