"""``LoopCloser``: frames (or whole submaps) in, loop constraints out, incrementally.

Each frame is handed over as it comes (:meth:`LoopCloser.add_frame`: odometry pose,
depth, class probabilities); when the cut (:class:`semloc.loop.submaps.SubmapCutter`)
closes a submap, the submap is built (:func:`semloc.loop.build.build_submap`), queried
against the earlier submaps that are not its recent neighbours in time
(:func:`semloc.loop.recognise.recognise`), and then stored for later queries. An accepted
match becomes a :class:`LoopConstraint`: the relative pose of the two anchors and an
information matrix from the alignment (:mod:`semloc.loop.constraints`). A live system
calls the same methods frame by frame; ``semloc loop`` calls them over a recorded
sequence.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..types import Frame
from .build import BuildConfig, BuiltSubmap, build_submap
from .constraints import InformationConfig, alignment_information
from .posegraph import Edge, GraphConfig, OdometryNoise, PoseGraph, odometry_graph
from .recognise import LoopMatch, RecogniseConfig, SubmapStore, recognise
from .submaps import Submap, SubmapConfig, SubmapCutter


@dataclass(frozen=True)
class GateConfig:
    """How far a loop's pose may be from what the odometry says, given the path walked
    between the two anchors (``L`` metres): heading ``deg0 + deg_per_m * L`` degrees
    (5 + 0.6/m) and position ``m0 + m_per_m * L`` metres (0.5 + 6%). About 1.5 times the
    simulator's odometry drift (0.4 degrees of heading per metre, 2% of scale): a match
    further off is a look-alike (a corridor seen the other way round, a twin room), not a
    revisit. ``enabled`` False accepts every match the decision accepts."""

    enabled: bool = True
    deg0: float = 5.0
    deg_per_m: float = 0.6
    m0: float = 0.5
    m_per_m: float = 0.06


@dataclass(frozen=True)
class LoopConfig:
    """Every setting of loop closure, by stage (each has documented defaults)."""

    submap: SubmapConfig = field(default_factory=SubmapConfig)
    build: BuildConfig = field(default_factory=BuildConfig)
    recognise: RecogniseConfig = field(default_factory=RecogniseConfig)
    information: InformationConfig = field(default_factory=InformationConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)


@dataclass
class LoopConstraint:
    """A loop between the anchors of submap ``query`` (later) and ``target`` (earlier).

    frames: (query anchor frame, target anchor frame); pose: (4, 4) query anchor ->
    target anchor (``p_target = pose @ p_query``, i.e. ``inv(X_target) @ X_query``);
    information: (6, 6), rotation then translation (:mod:`semloc.loop.constraints`);
    inliers: alignment pairs the information rests on; score: object overlap of the
    alignment; covisible, rival, rmse, shared: from the decision; odometry: the path walked
    between the anchors (``path_m``) and how far ``pose`` is from the odometry's
    (``odometry_deg``, ``odometry_m``).
    """

    query: str
    target: str
    frames: tuple[int, int]
    pose: np.ndarray
    information: np.ndarray
    inliers: int
    score: float
    covisible: float = float("nan")
    rival: float = 0.0
    rmse: float = float("nan")
    odometry: dict[str, float] = field(default_factory=dict)
    shared: float = float("nan")

    def edge(self) -> Edge:
        """The pose-graph edge ``target anchor -> query anchor``."""
        return Edge(self.frames[1], self.frames[0], self.pose, self.information, "loop")

    def to_json(self) -> dict[str, Any]:
        def num(x: float, d: int = 4) -> float | None:
            return round(float(x), d) if np.isfinite(x) else None

        return {
            "from": self.query,
            "to": self.target,
            "frames": [int(self.frames[0]), int(self.frames[1])],
            "pose": np.round(self.pose, 6).tolist(),
            "inliers": int(self.inliers),
            "score": num(self.score),
            "covisible": num(self.covisible),
            "rival": num(self.rival),
            "rmse": num(self.rmse, 5),
            "shared": num(self.shared),
            "information": np.round(self.information, 3).tolist(),
            "odometry": dict(self.odometry),
        }


@dataclass
class SubmapRecord:
    """What the closer keeps of a processed submap: its cut, name, anchor pose, time
    span, place group, the loop found for it (if any) and timings (seconds: wall clock,
    and ``_cpu_s`` the process's CPU time, which a loaded machine does not inflate)."""

    submap: Submap
    name: str
    anchor_pose: np.ndarray
    stamps: tuple[float, float]
    group: str
    objects: int
    loop: LoopConstraint | None = None
    build_s: float = 0.0
    query_s: float = 0.0
    build_cpu_s: float = 0.0
    query_cpu_s: float = 0.0


class LoopCloser:
    """Incremental loop closure over one trajectory.

    intrinsics: the colour camera's ``width height fx fy cx cy`` (scan.json's);
    up: (3,) up in the odometry's world frame, when known (gravity-aligned odometry:
    ``[0, 0, 1]``); config: :class:`LoopConfig`; name: prefix of the submap names
    (``NAME-0000``, ...); on_submap(built): called with each
    :class:`~semloc.loop.build.BuiltSubmap` once processed. ``constraints`` lists every
    loop found so far, ``records`` every processed submap.
    """

    def __init__(
        self,
        intrinsics: dict[str, float],
        config: LoopConfig | None = None,
        *,
        up: np.ndarray | None = None,
        name: str = "submap",
        on_submap=None,
    ) -> None:
        self.config = config or LoopConfig()
        self.intrinsics = dict(intrinsics)
        self.up = None if up is None else np.asarray(up, dtype=np.float64)
        self.prefix = name
        self.on_submap = on_submap
        self.cutter = SubmapCutter(self.config.submap)
        self.store = SubmapStore()
        self.records: list[SubmapRecord] = []
        self.constraints: list[LoopConstraint] = []
        self._frames: dict[int, Frame] = {}
        self._pending: deque[tuple[SubmapRecord, Any, Any]] = deque()
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._path: list[float] = []  # odometry path length up to each frame, metres
        #: matches the decision accepted but the odometry gate refused
        self.gated: list[dict[str, Any]] = []

    # -- input

    def add_frame(self, frame: Frame) -> list[LoopConstraint]:
        """Add the next frame (its ``stamp``, odometry ``pose``, ``depth`` and ``probs`` are
        needed); returns the loops found when it closes a submap."""
        missing = [k for k in ("stamp", "pose", "depth", "probs") if getattr(frame, k) is None]
        if missing:
            raise InputError(f"frame {frame.index}: the loop closer needs {', '.join(missing)}")
        if self._stamps and not frame.stamp > self._stamps[-1]:
            raise InputError(
                f"frame {frame.index}: time {frame.stamp:g} is not after {self._stamps[-1]:g} "
                "(timestamps must be strictly increasing)"
            )
        pose = np.asarray(frame.pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise InputError(f"frame {frame.index}: no finite odometry pose")
        self._frames[frame.index] = frame
        self._stamps.append(float(frame.stamp))
        self._append_pose(pose)
        found: list[LoopConstraint] = []
        for sub in self.cutter.push(frame.index, pose, frame.stamp):
            found += self._process(sub)
        # frames a later submap can still hold (the last one may reach back min_frames)
        keep_from = min(self.cutter.open_first, frame.index - self.config.submap.min_frames + 1)
        for old in [i for i in self._frames if i < keep_from]:
            del self._frames[old]
        return found

    def finish(self) -> list[LoopConstraint]:
        """Close the frames not yet in a submap (end of the trajectory)."""
        found: list[LoopConstraint] = []
        for sub in self.cutter.finish():
            found += self._process(sub)
        return found

    def add_submap(self, frames: list[Frame]) -> list[LoopConstraint]:
        """Add one whole submap (frames in time order; the first is the anchor), cut by
        the caller; returns the loop found for it ([] or one constraint). Do not mix
        with :meth:`add_frame` in one closer."""
        if not frames:
            raise InputError("add_submap: no frames")
        for f in frames:
            if self._stamps and not f.stamp > self._stamps[-1]:
                raise InputError(
                    f"frame {f.index}: time {f.stamp:g} is not after {self._stamps[-1]:g}"
                )
            self._frames[f.index] = f
            self._stamps.append(float(f.stamp))
            self._append_pose(np.asarray(f.pose, dtype=np.float64))
        sub = Submap(len(self.records), frames[0].index, frames[-1].index)
        return self._process(sub, frames)

    def _append_pose(self, pose: np.ndarray) -> None:
        step = (
            0.0 if not self._poses else float(np.linalg.norm(pose[:3, 3] - self._poses[-1][:3, 3]))
        )
        self._path.append((self._path[-1] if self._path else 0.0) + step)
        self._poses.append(pose)

    def _deviation(self, built: BuiltSubmap, match: LoopMatch) -> dict[str, float]:
        """How far the match's pose is from the odometry's relative pose of the two
        anchors, and the path walked between them."""
        from ..geometry import pose_error

        target = next(r for r in self.records if r.name == match.target)
        odo = np.linalg.inv(target.anchor_pose) @ built.anchor_pose
        deg, metres = pose_error(match.pose, odo)
        length = self._path[built.first] - self._path[target.submap.first]
        return {"path_m": round(length, 2), "odometry_deg": round(deg, 2),
                "odometry_m": round(metres, 3)}  # fmt: skip

    def _gate(self, built: BuiltSubmap, match: LoopMatch) -> dict[str, Any] | None:
        """None when the match agrees with the odometry (GateConfig), else why not."""
        g = self.config.gate
        if not g.enabled:
            return None
        dev = self._deviation(built, match)
        length = dev["path_m"]
        deg_ok = dev["odometry_deg"] <= g.deg0 + g.deg_per_m * length
        if deg_ok and dev["odometry_m"] <= g.m0 + g.m_per_m * length:
            return None
        return {"from": built.name, "to": match.target, **dev, "score": round(match.score, 4)}

    # -- the work per submap

    def _process(self, sub: Submap, frames: list[Frame] | None = None) -> list[LoopConstraint]:
        cfg = self.config
        name = f"{self.prefix}-{sub.index:04d}"
        if frames is None:
            frames = [self._frames[i] for i in sub.frames]
        else:
            self._frames.clear()
        built = build_submap(name, frames, self.intrinsics, cfg.build, up_world=self.up)
        t0, c0 = time.perf_counter(), time.process_time()
        cloud = self.store.labelled_cloud(built.points, built.labels)
        self._release(built)
        match = recognise(built.place, cloud, self.store, cfg.recognise)
        if match is not None:
            why = self._gate(built, match)
            if why is not None:
                self.gated.append(why)
                match = None
        group = name
        constraint = None
        if match is not None:
            constraint = self._constraint(built, cloud, match)
            constraint.odometry = self._deviation(built, match)
            group = self.store.group(match.target)
        query_s, query_cpu = time.perf_counter() - t0, time.process_time() - c0
        rec = SubmapRecord(
            sub, name, built.anchor_pose, built.stamps, group, len(built.place.objects),
            constraint, built.seconds, query_s, built.cpu_seconds, query_cpu,
        )  # fmt: skip
        self.records.append(rec)
        self._pending.append((rec, built.place, cloud))
        if self.on_submap is not None:
            self.on_submap(built)
        if constraint is None:
            return []
        self.constraints.append(constraint)
        return [constraint]

    def _release(self, built: BuiltSubmap) -> None:
        """Move the pending submaps that are no longer recent neighbours of ``built``
        into the store (their time order makes this a queue)."""
        limit = built.stamps[0] - self.config.submap.exclude_seconds
        ready = []
        while self._pending:
            rec, place, cloud = self._pending[0]
            if rec.submap.last >= built.first or rec.stamps[1] > limit:
                break
            self._pending.popleft()
            ready.append((rec.name, place, cloud, rec.anchor_pose, rec.group))
        self.store.add_many(ready)

    def _constraint(self, built: BuiltSubmap, cloud, match: LoopMatch) -> LoopConstraint:
        row = self.store.names.index(match.target)
        target_rec = next(r for r in self.records if r.name == match.target)
        info, pairs, rms = alignment_information(
            cloud, self.store.clouds[row], match.pose, self.config.information
        )
        return LoopConstraint(
            query=built.name,
            target=match.target,
            frames=(built.first, target_rec.submap.first),
            pose=match.pose,
            information=info,
            inliers=pairs,
            score=match.score,
            covisible=match.covisible,
            rival=match.rival,
            rmse=rms,
            shared=match.shared,
        )

    # -- output

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) odometry of every frame added so far."""
        return np.stack(self._poses) if self._poses else np.zeros((0, 4, 4))

    @property
    def stamps(self) -> np.ndarray:
        return np.asarray(self._stamps, dtype=np.float64)

    def pose_graph(self, noise: OdometryNoise | None = None) -> PoseGraph:
        """Every frame a node (its odometry pose), odometry edges between consecutive
        frames and one loop edge per constraint."""
        graph = odometry_graph(self.poses, noise or self.config.graph.odometry)
        graph.edges.extend(c.edge() for c in self.constraints)
        return graph

    def optimise(self, config: GraphConfig | None = None):
        """Optimise :meth:`pose_graph` (:func:`semloc.loop.posegraph.optimise`)."""
        from .posegraph import optimise

        cfg = config or self.config.graph
        return optimise(self.pose_graph(cfg.odometry), cfg)
