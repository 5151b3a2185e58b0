"""The pose graph: odometry edges between consecutive frames, loop edges between submap
anchors, optimised with GTSAM (the optional ``semloc[loop]`` extra).

Conventions. Nodes are camera-to-world poses ``X_i`` (4, 4). An edge ``(i, j, T, Λ)``
measures ``T = inv(X_i) @ X_j`` (GTSAM's ``BetweenFactorPose3``: a point in frame j is
``T @ p`` in frame i). Its information ``Λ`` (6, 6) is in GTSAM's tangent order, rotation
then translation, for the error ``ξ = Log(inv(T) @ inv(X_i) @ X_j)`` (a perturbation on
the right of the measurement). The g2o file (:func:`write_g2o`) uses g2o's order,
translation then rotation, as GTSAM's own ``readG2o`` / ``writeG2o`` do.

Robustness. Loop edges carry a robust kernel on their whitened error (Cauchy by default,
or Huber) so that a wrong loop cannot pull the map apart; odometry edges are plain
Gaussian. Because a true loop also looks large against a drifted start, the kernel's
width is lowered in stages (:attr:`GraphConfig.schedule`: wide first, so true loops
pull the map straight, then narrow, so a loop that disagrees with all else loses its
weight), each stage starting from the last one's result. After the last stage a loop
whose whitened squared error exceeds ``reject_chi2`` is reported as rejected (and, with
``drop_rejected``, the graph is solved once more without it).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DependencyError, FormatError, InputError, check_shape
from ..io.text import read_lines

KINDS = ("odometry", "loop")
KERNELS = ("cauchy", "huber", "none")


def _gtsam():
    try:
        import gtsam
    except ImportError:
        raise DependencyError(
            "pose-graph optimisation needs GTSAM: pip install 'semloc[loop]'"
        ) from None
    return gtsam


@dataclass
class Edge:
    """``T = inv(X_i) @ X_j`` with information (6, 6) (rotation, translation order);
    kind: ``odometry`` or ``loop``."""

    i: int
    j: int
    pose: np.ndarray
    information: np.ndarray
    kind: str = "loop"

    def __post_init__(self) -> None:
        self.pose = np.asarray(self.pose, dtype=np.float64)
        self.information = np.asarray(self.information, dtype=np.float64)
        check_shape("edge pose", self.pose, (4, 4))
        check_shape("edge information", self.information, (6, 6))
        if self.kind not in KINDS:
            raise InputError(f"edge kind must be one of {', '.join(KINDS)}, found {self.kind!r}")


@dataclass
class PoseGraph:
    """nodes: (M, 4, 4) initial camera-to-world poses; edges: odometry and loops."""

    nodes: np.ndarray
    edges: list[Edge] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.nodes = np.asarray(self.nodes, dtype=np.float64)
        check_shape("nodes", self.nodes, (None, 4, 4))

    @property
    def loops(self) -> list[Edge]:
        return [e for e in self.edges if e.kind == "loop"]


@dataclass(frozen=True)
class OdometryNoise:
    """Standard deviation of one odometry step of length ``l`` metres, per axis:
    ``sigma_t = t0 + t1 * l`` metres and ``sigma_r = r0 + r1 * l`` degrees (defaults 5 mm
    + 5% of the step, 0.5 degrees + 2 degrees per metre). Wider than the simulator's
    odometry error per step (2% scale, 0.4 degrees of heading per metre, both biased):
    a bias adds up along the path while white noise adds up as its square root, and the
    graph must find a true loop plausible after a hundred metres of biased drift. Set
    them to your front end's."""

    t0: float = 0.005
    t1: float = 0.05
    r0: float = 0.5
    r1: float = 2.0

    def __post_init__(self) -> None:
        values = (self.t0, self.t1, self.r0, self.r1)
        if not all(math.isfinite(v) and v >= 0 for v in values) or not (
            self.t0 > 0 and self.r0 > 0
        ):
            raise InputError(
                f"odometry noise: t0 and r0 must be > 0, t1 and r1 >= 0, all finite, found {values}"
            )

    def information(self, step: np.ndarray) -> np.ndarray:
        """(6, 6) information of the relative pose ``step`` (4, 4)."""
        length = float(np.linalg.norm(step[:3, 3]))
        st = self.t0 + self.t1 * length
        sr = np.radians(self.r0 + self.r1 * length)
        return np.diag([1 / sr**2] * 3 + [1 / st**2] * 3)


@dataclass(frozen=True)
class GraphConfig:
    """kernel: robust kernel of loop edges, ``cauchy``, ``huber`` or ``none``;
    schedule: kernel widths (whitened units) used in turn (64, 16, 4, 2): see the
    module docstring; reject_chi2: a loop whose final whitened squared error exceeds
    this is rejected (22.5: chi-square of 6 degrees of freedom at p = 0.999);
    drop_rejected: solve once more without the rejected loops (True); odometry: the
    noise model of odometry edges; iterations: Levenberg-Marquardt iterations per
    stage (100)."""

    kernel: str = "cauchy"
    schedule: tuple[float, ...] = (64.0, 16.0, 4.0, 2.0)
    reject_chi2: float = 22.5
    drop_rejected: bool = True
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    iterations: int = 100

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise InputError(f"kernel must be one of {', '.join(KERNELS)}, found {self.kernel!r}")
        if not self.schedule or any(not k > 0 for k in self.schedule):
            raise InputError("kernel schedule must be positive widths")


@dataclass
class Optimised:
    """poses: (M, 4, 4) optimised; loop_chi2: (L,) final whitened squared error of each
    loop edge (graph.loops order); rejected: (L,) bool; error_before / error_after: the
    graph's total error (GTSAM's, 0.5 * sum of whitened squared errors, kernels applied)
    at the start and at the end."""

    poses: np.ndarray
    loop_chi2: np.ndarray
    rejected: np.ndarray
    error_before: float
    error_after: float


def odometry_graph(poses: np.ndarray, noise: OdometryNoise | None = None) -> PoseGraph:
    """A chain of odometry edges between consecutive poses (N, 4, 4)."""
    noise = noise or OdometryNoise()
    poses = np.asarray(poses, dtype=np.float64)
    check_shape("poses", poses, (None, 4, 4))
    g = PoseGraph(poses.copy())
    for i in range(len(poses) - 1):
        step = np.linalg.inv(poses[i]) @ poses[i + 1]
        g.edges.append(Edge(i, i + 1, step, noise.information(step), "odometry"))
    return g


def _pose3(gtsam, T: np.ndarray):
    return gtsam.Pose3(gtsam.Rot3(np.asarray(T[:3, :3])), np.asarray(T[:3, 3], dtype=float))


def _matrix(p) -> np.ndarray:
    return np.asarray(p.matrix(), dtype=np.float64)


def _noise(gtsam, info: np.ndarray, kernel: str, width: float):
    base = gtsam.noiseModel.Gaussian.Information(0.5 * (info + info.T))
    if kernel == "none":
        return base
    est = gtsam.noiseModel.mEstimator
    m = est.Cauchy.Create(width) if kernel == "cauchy" else est.Huber.Create(width)
    return gtsam.noiseModel.Robust.Create(m, base)


def whitened_chi2(edge: Edge, Xi: np.ndarray, Xj: np.ndarray) -> float:
    """``ξᵀ Λ ξ`` of an edge at node poses Xi, Xj (4, 4), ξ = Log(inv(T) inv(Xi) Xj)."""
    gtsam = _gtsam()
    err = _pose3(gtsam, edge.pose).between(_pose3(gtsam, np.linalg.inv(Xi) @ Xj))
    xi = gtsam.Pose3.Logmap(err)
    return float(xi @ edge.information @ xi)


def optimise(graph: PoseGraph, config: GraphConfig | None = None) -> Optimised:
    """Optimise ``graph`` (module docstring); node 0 is held fixed."""
    gtsam = _gtsam()
    cfg = config or GraphConfig()
    n = len(graph.nodes)
    for e in graph.edges:
        if not (0 <= e.i < n and 0 <= e.j < n) or e.i == e.j:
            raise InputError(f"edge {e.i} -> {e.j}: nodes must be distinct, in 0..{n - 1}")
    loops = graph.loops
    values = gtsam.Values()
    for k, T in enumerate(graph.nodes):
        values.insert(k, _pose3(gtsam, T))
    keep = np.ones(len(loops), dtype=bool)
    anchor = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)

    def solve(start, kernel: str, widths, use) -> tuple[object, float, float]:
        cur = start
        first = last = None
        for width in widths:
            fg = gtsam.NonlinearFactorGraph()
            fg.add(gtsam.PriorFactorPose3(0, _pose3(gtsam, graph.nodes[0]), anchor))
            for e in graph.edges:
                if e.kind == "odometry":
                    model = _noise(gtsam, e.information, "none", 1.0)
                else:
                    if not use[loops.index(e)]:
                        continue
                    model = _noise(gtsam, e.information, kernel, width)
                fg.add(gtsam.BetweenFactorPose3(e.i, e.j, _pose3(gtsam, e.pose), model))
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(cfg.iterations)
            if first is None:
                first = fg.error(cur)
            cur = gtsam.LevenbergMarquardtOptimizer(fg, cur, params).optimize()
            last = fg.error(cur)
        return cur, float(first or 0.0), float(last or 0.0)

    widths = cfg.schedule if cfg.kernel != "none" else (1.0,)
    result, before, after = solve(values, cfg.kernel, widths, keep)
    poses = np.stack([_matrix(result.atPose3(k)) for k in range(n)]) if n else graph.nodes
    chi2 = np.array([whitened_chi2(e, poses[e.i], poses[e.j]) for e in loops])
    rejected = chi2 > cfg.reject_chi2 if len(loops) else np.zeros(0, bool)
    if cfg.drop_rejected and rejected.any():
        result, _, after = solve(result, cfg.kernel, widths[-1:], ~rejected)
        poses = np.stack([_matrix(result.atPose3(k)) for k in range(n)])
        chi2 = np.array([whitened_chi2(e, poses[e.i], poses[e.j]) for e in loops])
    return Optimised(poses, chi2, rejected, before, after)


# ------------------------------------------------------------------------- g2o files


def _info_g2o(info: np.ndarray) -> np.ndarray:
    """(rotation, translation) order -> g2o's (translation, rotation)."""
    p = [3, 4, 5, 0, 1, 2]
    return info[np.ix_(p, p)]


def _upper(m: np.ndarray) -> list[float]:
    return [float(m[r, c]) for r in range(6) for c in range(r, 6)]


def write_g2o(path: str | os.PathLike[str], graph: PoseGraph) -> None:
    """The graph as a g2o file: ``VERTEX_SE3:QUAT id x y z qx qy qz qw`` per node, then
    ``EDGE_SE3:QUAT i j x y z qx qy qz qw`` + the upper triangle of the information
    (21 numbers, g2o's order: translation, then rotation) per edge (odometry first, then
    loops, each in graph order). Written atomically."""
    from ..geometry import matrix_to_quat
    from ..io.atomic import atomic_open

    def fmt(T: np.ndarray) -> str:
        q = matrix_to_quat(T[:3, :3])
        return " ".join(f"{v:.9g}" for v in (*T[:3, 3], *q))

    with atomic_open(path, "w") as fh:
        for k, T in enumerate(graph.nodes):
            fh.write(f"VERTEX_SE3:QUAT {k} {fmt(T)}\n")
        for e in sorted(graph.edges, key=lambda e: KINDS.index(e.kind)):
            info = " ".join(f"{v:.9g}" for v in _upper(_info_g2o(e.information)))
            fh.write(f"EDGE_SE3:QUAT {e.i} {e.j} {fmt(e.pose)} {info}\n")


def read_g2o(path: str | os.PathLike[str]) -> PoseGraph:
    """Read a g2o file of ``VERTEX_SE3:QUAT`` and ``EDGE_SE3:QUAT`` lines (other lines
    are skipped). An edge between consecutive vertex ids is taken as odometry, any other
    as a loop. Vertex ids must be 0..M-1 (in any order). FormatError naming the line."""
    from ..io.poses import quat_to_matrix

    path = Path(path)
    if not path.is_file():
        raise FormatError("file not found", path)
    vertices: dict[int, np.ndarray] = {}
    edges: list[Edge] = []

    def pose(vals: list[float]) -> np.ndarray:
        T = np.eye(4)
        q = np.asarray(vals[3:7])
        if not abs(np.linalg.norm(q) - 1) < 1e-3:
            raise ValueError("quaternion is not unit")
        T[:3, :3] = quat_to_matrix(q)
        T[:3, 3] = vals[:3]
        return T

    p = [3, 4, 5, 0, 1, 2]
    for lineno, line in read_lines(path):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "VERTEX_SE3:QUAT":
                if len(parts) != 9:
                    raise ValueError(f"expected 9 fields, found {len(parts)}")
                vertices[int(parts[1])] = pose([float(v) for v in parts[2:9]])
            elif parts[0] == "EDGE_SE3:QUAT":
                if len(parts) != 31:
                    raise ValueError(f"expected 31 fields, found {len(parts)}")
                i, j = int(parts[1]), int(parts[2])
                vals = [float(v) for v in parts[3:]]
                up = iter(vals[7:])
                m = np.zeros((6, 6))
                for r in range(6):
                    for c in range(r, 6):
                        m[r, c] = m[c, r] = next(up)
                info = np.empty((6, 6))
                info[np.ix_(p, p)] = m
                kind = "odometry" if j == i + 1 else "loop"
                edges.append(Edge(i, j, pose(vals[:7]), info, kind))
        except (ValueError, InputError) as exc:
            raise FormatError(f"line {lineno}: {exc}", path) from None
    n = len(vertices)
    if sorted(vertices) != list(range(n)):
        raise FormatError(f"vertex ids must be 0..{n - 1}", path)
    for e in edges:
        if e.i not in vertices or e.j not in vertices:
            raise FormatError(f"edge {e.i} -> {e.j} names a vertex not in the file", path)
    nodes = np.stack([vertices[k] for k in range(n)]) if n else np.zeros((0, 4, 4))
    return PoseGraph(nodes, edges)


def write_tum_trajectory(
    path: str | os.PathLike[str], stamps: np.ndarray, poses: np.ndarray
) -> None:
    """(N, 4, 4) camera-to-world poses as TUM ``t tx ty tz qx qy qz qw`` lines (atomic)."""
    from ..geometry import matrix_to_quat
    from ..io.atomic import atomic_open

    poses = np.asarray(poses, dtype=np.float64)
    q = matrix_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    with atomic_open(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw (camera-to-world), written by semloc loop\n")
        for t, T, qq in zip(np.asarray(stamps, float), poses, q, strict=True):
            vals = " ".join(f"{v:.9g}" for v in (*T[:3, 3], *qq))
            fh.write(f"{t:.6f} {vals}\n")
