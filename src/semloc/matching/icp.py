"""Pose refinement by label-aware point-to-plane ICP on two labelled clouds.

The object-centre RANSAC (:mod:`semloc.matching.verify`) gives a pose good to a few
degrees and decimetres: the centre of a partly scanned object moves with the part that
was seen. ICP on the clouds themselves (walls, floor and every object surface) brings it
to about a centimetre. Correspondences are nearest neighbours *of the same label*: the
label is a fourth coordinate scaled far beyond any search radius, so one KD-tree query
finds the nearest point of the same class. Each iteration minimises the point-to-plane
error

    E(dT) = sum_i w_i (n_i . (dT x_i - q_i))^2,

linearised about the current pose (``dT = exp([omega, v])``, Jacobian row
``[x_i x n_i, n_i]``), with Huber weights ``w_i`` and a correspondence radius that
shrinks over the iterations. ``dof=4`` keeps the rotation about the gravity axis only
(gravity-aligned clouds: the rotation has one parameter, about ``up``).

After convergence, ``overlap`` is the share of source points with a same-label target
point within ``inlier_dist``: a true revisit overlaps wherever both scans saw the room;
a look-alike room (same furniture, another layout) does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .._optional import OptionalKernels
from ..configs import check
from ..errors import check_shape
from ..geometry import estimate_normals, rigid, so3_exp, transform, unique_values, voxel_indices
from ..geometry.nearest import RadiusGrid, compiled
from ..labels import STRUCTURE_IDS

_LABEL_SCALE = 1.0e4  # metres per label unit in the 4-D search space


@dataclass(frozen=True)
class IcpConfig:
    """voxel: both clouds are reduced to one point per voxel (metres); samples: source
    points used per iteration (a fixed random subset); overlap_samples: source points
    the final overlap is measured on; radii: correspondence radius per
    stage, metres (each stage runs until the update is below ``tol`` or ``iterations``);
    huber: Huber threshold of the point-to-plane residual, metres; inlier_dist: distance
    that counts a source point as overlapping (scaled up by ``cloud voxel / voxel`` for
    a cloud kept at a coarser voxel than ``voxel``); dof: 6 (full) or 4 (rotation about
    ``up`` plus translation); min_pairs: fewer correspondences than this stop ICP;
    structure: labels of the room's structure (sunrgbd37 wall, floor, ceiling), left out
    of ``object_overlap``; covisible_dist: a source point with any target point this
    close (metres) lies where the target scan saw the room (``covisible_overlap``);
    abandon: after the first stage, a start whose share of sampled object points (labels
    not in ``structure``) with a same-label partner within the last stage's radius is
    below this stops there (a hopeless start is not refined further; its overlap is
    measured where the first stage left it; 0: never); coarse_samples: source points
    used per iteration in every stage but the last (the first ones of the ``samples``
    subset, itself a random subset: coarse stages move the pose by decimetres, which a
    few hundred correspondences fix as well as thousands; 0: ``samples`` throughout)."""

    voxel: float = 0.04
    samples: int = 3000
    overlap_samples: int = 10000
    radii: tuple[float, ...] = (0.4, 0.2, 0.1, 0.05)
    iterations: int = 15
    tol: float = 1e-4
    huber: float = 0.02
    inlier_dist: float = 0.05
    dof: int = 6
    min_pairs: int = 30
    structure: tuple[int, ...] = STRUCTURE_IDS
    covisible_dist: float = 0.25
    abandon: float = 0.0
    coarse_samples: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.voxel >= 0, "icp.voxel must be >= 0")
        check(self.samples >= 1 and self.overlap_samples >= 1, "icp samples must be >= 1")
        check(bool(self.radii) and all(r > 0 for r in self.radii), "icp.radii must be > 0")
        check(self.iterations >= 1, "icp.iterations must be >= 1")
        check(self.dof in (4, 6), f"icp.dof={self.dof!r} not one of 4, 6")
        check(self.inlier_dist > 0 and self.covisible_dist > 0, "icp distances must be > 0")
        check(0 <= self.abandon <= 1, "icp.abandon must lie in [0, 1]")
        check(self.coarse_samples >= 0, "icp.coarse_samples must be >= 0")


@dataclass
class IcpResult:
    """pose: (4, 4) source -> target; rmse: metres over the final inlier pairs;
    overlap: share of (reduced) source points within ``inlier_dist`` of a same-label
    target point (measured on ``overlap_samples`` of them); pairs: that count;
    iterations: total run; converged: the last stage stopped on ``tol``;
    object_overlap: the overlap of the source's object points alone (labels not in
    ``structure``; NaN when it has none): the walls of two rooms of one shape overlap
    whatever stands in them; covisible_overlap: the same share among the object points
    the target saw the surroundings of (a target point of any label within
    ``covisible_dist``): a partial rescan overlaps a true revisit only where both saw
    the room, and this share does not fall with how little of it they share."""

    pose: np.ndarray
    rmse: float
    overlap: float
    pairs: int
    iterations: int
    converged: bool
    object_overlap: float = float("nan")
    covisible_overlap: float = float("nan")


class LabelledCloud:
    """A labelled cloud prepared for ICP: one point per voxel, normals, a 4-D tree.

    points: (N, 3) float64; labels: (N,) integer class ids (any label set, same in both
    clouds). Built once per scan and reused for every match against it. Normals are
    estimated only where a correspondence needs them (:meth:`normals_at`), and kept.
    ``memo``: what other stages derive from this cloud once and keep with it (the
    global registration's target maps, :func:`semloc.matching.register.register_source`).
    """

    def __init__(self, points: np.ndarray, labels: np.ndarray, voxel: float = 0.04) -> None:
        points = np.asarray(points, dtype=np.float64)
        check_shape("points", points, (None, 3))
        labels = np.asarray(labels).ravel()
        check_shape("labels", labels, (len(points),))
        keep = voxel_indices(points, voxel) if voxel > 0 else np.arange(len(points))
        self.points = points[keep]
        self.labels = labels[keep].astype(np.float64)
        self.voxel = voxel
        self._tree = None
        self._normals = np.full((len(self.points), 3), np.nan)
        self._tree3 = None
        self._grids: dict[tuple[float, bool], RadiusGrid] = {}
        self.memo: dict = {}

    @property
    def tree(self):
        """The 4-D KD-tree of (points, label x a scale beyond any radius), built on
        first use (the search without numba)."""
        if self._tree is None:
            self._tree = cKDTree(self._lift(self.points, self.labels))
        return self._tree

    @property
    def tree3(self):
        """A 3-D KD-tree of the points (built on first use)."""
        if self._tree3 is None:
            self._tree3 = cKDTree(self.points)
        return self._tree3

    def normals_at(self, idx: np.ndarray) -> np.ndarray:
        """Unit normals (K, 3) of the points ``idx`` (K,), by PCA of 12 neighbours."""
        todo = unique_values(idx[np.isnan(self._normals[idx, 0])])
        if todo.size:
            self._normals[todo] = estimate_normals(
                self.points, 12, self.tree3, at=self.points[todo]
            )
        return self._normals[idx]

    def __len__(self) -> int:
        return len(self.points)

    @staticmethod
    def _lift(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
        return np.column_stack([points, labels * _LABEL_SCALE])

    def nearest(self, points: np.ndarray, labels: np.ndarray, radius: float):
        """Nearest same-label point of this cloud within ``radius`` for each of
        ``points`` (K, 3): (distances (K,), indices (K,)); inf / len(self) when none.
        With numba, a hash of cubes of that radius per radius met (kept with the
        cloud; :class:`semloc.geometry.nearest.RadiusGrid`, the same answers);
        without, the 4-D KD-tree."""
        if compiled():
            return self._grid(radius, True).query(points, labels)
        workers = -1 if len(points) >= 20000 else 1  # threads cost more than they save
        return self.tree.query(
            self._lift(points, labels), distance_upper_bound=radius, workers=workers
        )

    def near_any(self, points: np.ndarray, radius: float) -> np.ndarray:
        """Distance (K,) from each of ``points`` (K, 3) to the nearest point of this
        cloud of any label, inf beyond ``radius``."""
        if compiled():
            return self._grid(radius, False).query(points)[0]
        return self.tree3.query(points, distance_upper_bound=radius)[0]

    def _grid(self, radius: float, by_label: bool) -> RadiusGrid:
        key = (float(radius), by_label)
        grid = self._grids.get(key)
        if grid is None:
            labels = self.labels.astype(np.int64) if by_label else None
            grid = self._grids[key] = RadiusGrid(self.points, labels, radius)
        return grid


def _build():
    """The compiled normal equations of :func:`_step`, or None without numba."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(nogil=True, cache=True)
    def normal_equations(x, q, n, huber, dof, up):  # pragma: no cover
        """(A (D, D), b (D,)) of :func:`_step` in one pass over the K pairs."""
        d = 6 if dof == 6 else 4
        A = np.zeros((d, d))
        b = np.zeros(d)
        row = np.empty(d)
        for i in range(x.shape[0]):
            r = n[i, 0] * (x[i, 0] - q[i, 0])
            r += n[i, 1] * (x[i, 1] - q[i, 1])
            r += n[i, 2] * (x[i, 2] - q[i, 2])
            w = min(1.0, huber / max(abs(r), 1e-12))
            c0 = x[i, 1] * n[i, 2] - x[i, 2] * n[i, 1]
            c1 = x[i, 2] * n[i, 0] - x[i, 0] * n[i, 2]
            c2 = x[i, 0] * n[i, 1] - x[i, 1] * n[i, 0]
            if d == 6:
                row[0], row[1], row[2] = c0, c1, c2
                row[3], row[4], row[5] = n[i, 0], n[i, 1], n[i, 2]
            else:
                row[0] = c0 * up[0] + c1 * up[1] + c2 * up[2]
                row[1], row[2], row[3] = n[i, 0], n[i, 1], n[i, 2]
            for a in range(d):
                wa = w * row[a]
                b[a] -= wa * r
                for c in range(a, d):
                    A[a, c] += wa * row[c]
        for a in range(d):
            for c in range(a):
                A[a, c] = A[c, a]
        return A, b

    return normal_equations


_KERNELS = OptionalKernels(_build)

#: within the block, the Gauss-Newton step takes the numpy path (tests compare the two)
numpy_step = _KERNELS.off


def _normal_equations(x, q, n, huber: float, dof: int, up: np.ndarray):
    """The weighted point-to-plane normal equations (A (D, D), b (D,)), D = 6 (or 4
    with ``dof`` 4: the rotation about ``up`` only), of K pairs x (K, 3) -> q (K, 3)
    with target normals n (K, 3): residual ``r_i = n_i . (x_i - q_i)``, Huber weight
    ``w_i = min(1, huber / |r_i|)``, Jacobian row ``J_i = [x_i x n_i, n_i]``;
    ``A = sum_i w_i J_i^T J_i``, ``b = -sum_i w_i r_i J_i``."""
    kernel = _KERNELS.get()
    if kernel is not None and not _KERNELS.switched_off:
        return kernel(x, q, n, float(huber), int(dof), up)
    r = np.einsum("ij,ij->i", n, x - q)
    w = np.minimum(1.0, huber / np.maximum(np.abs(r), 1e-12))
    J = np.hstack([np.cross(x, n), n])  # (K, 6)
    if dof == 4:
        J = np.column_stack([J[:, :3] @ up, J[:, 3:]])  # rotation about up only
    A = (J * w[:, None]).T @ J
    b = -(J * w[:, None]).T @ r
    return A, b


def _step(x, q, n, huber: float, dof: int, up: np.ndarray) -> np.ndarray:
    """One Gauss-Newton step (6,) [omega, v] of the weighted point-to-plane error
    (:func:`_normal_equations`)."""
    A, b = _normal_equations(x, q, n, huber, dof, up)
    A += np.eye(len(A)) * 1e-9 * max(np.trace(A), 1.0)
    delta = np.linalg.solve(A, b)
    if dof == 4:
        return np.concatenate([delta[0] * up, delta[1:]])
    return delta


def icp(
    source: LabelledCloud,
    target: LabelledCloud,
    init: np.ndarray,
    config: IcpConfig | None = None,
    *,
    up: np.ndarray | None = None,
) -> IcpResult:
    """Refine ``init`` (4, 4), a pose with ``p_target ~ init @ p_source``.

    up: (3,) gravity direction (opposite to gravity) shared by both clouds, used when
    ``config.dof == 4``; the z axis when None.
    """
    config = config or IcpConfig()
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    T = np.asarray(init, dtype=np.float64).copy()
    check_shape("init", T, (4, 4))
    rng = np.random.default_rng(config.seed)
    n_src = len(source)
    pick = (
        rng.choice(n_src, config.samples, replace=False)
        if n_src > config.samples
        else np.arange(n_src)
    )
    sp, sl = source.points[pick], source.labels[pick]
    total, converged = 0, False
    for stage, radius in enumerate(config.radii):
        converged = False
        last = stage == len(config.radii) - 1
        cut = config.coarse_samples if not last and config.coarse_samples > 0 else len(sp)
        for _ in range(config.iterations):
            total += 1
            x = transform(T, sp[:cut])
            d, j = target.nearest(x, sl[:cut], radius)
            ok = np.isfinite(d)
            if ok.sum() < config.min_pairs:
                break
            x, q, n = x[ok], target.points[j[ok]], target.normals_at(j[ok])
            delta = _step(x, q, n, config.huber, config.dof, up)
            T = rigid(so3_exp(delta[:3]), delta[3:]) @ T
            if np.linalg.norm(delta) < config.tol:
                converged = True
                break
        if stage == 0 and config.abandon > 0 and len(config.radii) > 1:
            if _object_share(source, target, T, sp, sl, config) < config.abandon:
                break  # a hopeless start: measured as it is
    # overlap and residual on a fixed subset (its share estimates the whole cloud's
    # to about half a percent)
    check = (
        rng.choice(n_src, config.overlap_samples, replace=False)
        if n_src > config.overlap_samples
        else np.arange(n_src)
    )
    x = transform(T, source.points[check])
    # a cloud stored at a coarser voxel (a large room, docs/formats.md) has sparser
    # points: the inlier distance grows with it, so the overlap measures the same thing
    coarse = max(source.voxel, target.voxel) / config.voxel if config.voxel > 0 else 1.0
    d, _ = target.nearest(x, source.labels[check], config.inlier_dist * max(1.0, coarse))
    ok = np.isfinite(d)
    pairs = int(ok.sum())
    rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if pairs else float("nan")
    objects = ~np.isin(source.labels[check], config.structure)
    obj_overlap = float(ok[objects].mean()) if objects.any() else float("nan")
    covisible = float("nan")
    if objects.any():
        seen = np.isfinite(target.near_any(x[objects], config.covisible_dist))
        covisible = float(ok[objects][seen].mean()) if seen.any() else 0.0
    return IcpResult(
        T, rmse, pairs / max(len(check), 1), pairs, total, converged, obj_overlap, covisible
    )


def _object_share(
    source: LabelledCloud,
    target: LabelledCloud,
    T: np.ndarray,
    sp: np.ndarray,
    sl: np.ndarray,
    config: IcpConfig,
) -> float:
    """Share of the sampled object points sp (K, 3), sl (K,) (labels not in
    ``config.structure``) with a same-label target point within the last radius (scaled
    by ``cloud voxel / config.voxel`` for a cloud kept at a coarser voxel, whose points
    are sparser), at pose T (4, 4); 1 when the sample holds no object point."""
    objects = ~np.isin(sl, config.structure)
    if not objects.any():
        return 1.0
    coarse = max(source.voxel, target.voxel) / config.voxel if config.voxel > 0 else 1.0
    radius = config.radii[-1] * max(1.0, coarse)
    d, _ = target.nearest(transform(T, sp[objects]), sl[objects], radius)
    return float(np.isfinite(d).mean())
