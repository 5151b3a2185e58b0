"""Objects: per-class Euclidean clustering of labelled points.

Points of each word are linked when they lie within ``distance`` of each other; the
connected components with at least ``min_points`` points are objects, smaller ones are
noise. Each object gets its word, a geometric centre (the centre of its extent along its
principal axes), a bounding sphere whose diameter is its largest dimension along those
axes, and its point count. Every quantity is equivariant under a rigid motion of the
cloud, so the descriptors built on them are invariant.

Linking (``method="voxel"``, the default): points of one word are binned into voxels of
side ``distance`` and two points are linked when their voxels touch (26-neighbourhood).
Every pair closer than ``distance`` is linked, as in KD-tree Euclidean clustering, and no
pair further than ``2 sqrt(3) distance`` is linked directly; it costs one sort per word.
``method="kdtree"`` links exactly the pairs within ``distance`` (``cKDTree.query_pairs``)
and is the reference the benchmark compares against. The voxel grid follows the cloud's
axes, so under a rotation the result is the same except for objects of one word whose
gap lies between ``distance`` and ``2 sqrt(3) distance``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import ConfigError, ExtentError, check_shape
from .types import Objects

_SPACING_CELL = 0.25  # metres, cube side for the spacing estimate


@dataclass(frozen=True)
class ObjectConfig:
    """Clustering parameters. ``None`` means: derive from the cloud's point spacing.

    distance: link distance in metres; default ``distance_factor`` x the median
      nearest-neighbour spacing, clamped to [``min_distance``, ``max_distance``].
    min_points: smallest object; default the points that cover ``min_area`` m^2 of
      surface at the cloud's spacing, at least ``min_points_floor``.
    """

    distance: float | None = None
    min_points: int | None = None
    distance_factor: float = 2.5
    min_distance: float = 0.02
    max_distance: float = 0.10
    min_area: float = 0.01
    min_points_floor: int = 10
    method: str = "voxel"
    spacing_sample: int = 20000

    def __post_init__(self) -> None:
        d = self.distance
        real = isinstance(d, numbers.Real) and not isinstance(d, bool)
        if d is not None and not (real and math.isfinite(d) and d > 0):
            raise ConfigError(f"--distance (the cluster link distance) must be a finite "
                              f"number of metres > 0, found {d!r}")  # fmt: skip
        m = self.min_points
        whole = isinstance(m, numbers.Integral) and not isinstance(m, bool)
        if m is not None and (not whole or m < 1):
            raise ConfigError(f"--min-points must be a whole number >= 1, found {m!r}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def median_spacing(points: np.ndarray, sample: int = 20000, seed: int = 0) -> float:
    """Median distance from a point to its nearest neighbour. points: (N, 3).

    Estimated without a KD-tree over the whole cloud: the cloud is cut into cubes of
    ``_SPACING_CELL`` metres, cubes are drawn at random (in proportion to their points)
    until about ``sample`` points are gathered, and each gathered point's nearest
    neighbour is searched among the gathered points (whole cubes, so neighbours inside
    a cube are all present). Exact when ``sample >= N``.
    """
    from scipy.spatial import cKDTree

    check_shape("points", points, (None, 3))
    n = len(points)
    if n < 2:
        return 0.0
    if n > sample:
        keys = np.floor(points / _SPACING_CELL).astype(np.int64)
        keys -= keys.min(axis=0)
        dims = keys.max(axis=0) + 1
        flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(counts))
        upto = np.searchsorted(np.cumsum(counts[order]), sample) + 1
        chosen = np.zeros(len(counts), dtype=bool)
        chosen[order[:upto]] = True
        points = points[chosen[inverse]]
    if len(points) < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


def resolve_params(points: np.ndarray, config: ObjectConfig) -> tuple[float, int, float]:
    """(distance, min_points, spacing) for a cloud under ``config``."""
    spacing = median_spacing(points, config.spacing_sample)
    if config.distance is not None:
        distance = float(config.distance)
    else:
        distance = float(
            np.clip(config.distance_factor * spacing, config.min_distance, config.max_distance)
        )
    if config.min_points is not None:
        min_points = int(config.min_points)
    else:
        area_per_point = max(spacing, 1e-4) ** 2
        min_points = max(config.min_points_floor, round(config.min_area / area_per_point))
    return distance, min_points, spacing


def _components(points: np.ndarray, distance: float) -> np.ndarray:
    """Reference linking: points within ``distance`` (all-pairs KD-tree), components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    pairs = cKDTree(points).query_pairs(distance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


# the 13 voxel offsets of a 26-neighbourhood that are lexicographically positive
_OFFSETS = np.array(
    [np.subtract(o, 1) for o in np.ndindex(3, 3, 3) if tuple(np.subtract(o, 1)) > (0, 0, 0)],
    dtype=np.int64,
)


def _voxel_components(points: np.ndarray, distance: float) -> np.ndarray:
    """Components of points linked when their voxels of side ``distance`` touch.

    Two points within ``distance`` always share or touch voxels, so every link of the
    reference is kept; points further than ``2 * sqrt(3) * distance`` are never linked
    directly. Cost: one sort of the voxel keys and 13 binary searches.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    keys = np.floor(points / distance).astype(np.int64)
    keys -= keys.min(axis=0) - 1  # a margin of one voxel so neighbours stay in range
    dims = keys.max(axis=0) + 2
    if int(dims[0]) * int(dims[1]) * int(dims[2]) >= 2**62:  # flat keys would overflow
        raise ExtentError(
            f"the points span more voxels of {distance:g} m than a 64-bit key holds: "
            "the coordinates are too large for the cluster distance"
        )
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    voxels, inverse = np.unique(flat, return_inverse=True)
    v = len(voxels)
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    src, dst = [np.arange(v)], [np.arange(v)]
    for off in _OFFSETS @ strides:
        target = voxels + off
        pos = np.searchsorted(voxels, target)
        pos[pos == v] = v - 1
        hit = voxels[pos] == target
        src.append(np.flatnonzero(hit))
        dst.append(pos[hit])
    a, b = np.concatenate(src), np.concatenate(dst)
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(v, v))
    return connected_components(graph, directed=False)[1][inverse]


def cluster_objects(
    points: np.ndarray,
    words: np.ndarray,
    distance: float,
    min_points: int,
    *,
    method: str = "voxel",
) -> tuple[Objects, np.ndarray]:
    """Cluster labelled points into objects.

    points: (N, 3) float; words: (N,) int word index in 0..33, -1 = no word.
    method: ``voxel`` or ``kdtree`` (module docstring).
    Returns the :class:`Objects` (M objects, ordered by word then by first point) and
    (N,) int64 object id per point (-1 for points in no object).
    """
    check_shape("points", points, (None, 3))
    check_shape("words", words, (len(points),))
    points = np.asarray(points, dtype=np.float64)
    words = np.asarray(words)
    point_object = np.full(len(points), -1, dtype=np.int64)
    members: list[np.ndarray] = []
    obj_words: list[int] = []
    for w in np.unique(words[words >= 0]):
        idx = np.flatnonzero(words == w)
        if len(idx) < min_points:
            continue
        sub = points[idx]
        comp = _voxel_components(sub, distance) if method == "voxel" else _components(sub, distance)
        sizes = np.bincount(comp)
        keep = np.flatnonzero(sizes >= min_points)
        first = np.unique(comp, return_index=True)[1]  # first point of each component
        for c in keep[np.argsort(first[keep], kind="stable")]:
            members.append(idx[comp == c])
            obj_words.append(int(w))
    if not members:
        return Objects.empty(), point_object
    for k, m in enumerate(members):
        point_object[m] = k
    return object_geometry(points, point_object, np.asarray(obj_words, np.int16)), point_object


def object_geometry(points: np.ndarray, point_object: np.ndarray, words: np.ndarray) -> Objects:
    """Centre, bounding radius and count of each object, vectorised over all objects.

    points: (N, 3); point_object: (N,) object id or -1; words: (M,) word per object.
    The centre is the middle of the object's extent along its principal axes and the
    radius half its largest extent, so both move rigidly with the cloud; ``extents`` are
    the three sizes along those axes, largest first.
    """
    m = len(words)
    sel = point_object >= 0
    p = points[sel]
    o = point_object[sel]
    counts = np.bincount(o, minlength=m)
    mean = np.column_stack([np.bincount(o, p[:, k], minlength=m) for k in range(3)])
    mean /= counts[:, None]
    d = p - mean[o]
    cov = np.empty((m, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            v = np.bincount(o, d[:, a] * d[:, b], minlength=m) / counts
            cov[:, a, b] = v
            cov[:, b, a] = v
    _, axes = np.linalg.eigh(cov)  # (M, 3, 3), columns are axes
    proj = np.einsum("nk,nkj->nj", d, axes[o])  # coordinates along each object's axes
    order = np.argsort(o, kind="stable")
    starts = np.searchsorted(o[order], np.arange(m))
    lo = np.minimum.reduceat(proj[order], starts, axis=0)
    hi = np.maximum.reduceat(proj[order], starts, axis=0)
    mid = (lo + hi) / 2
    centers = mean + np.einsum("mkj,mj->mk", axes, mid)
    extents = -np.sort(-(hi - lo), axis=1)  # size along the principal axes, largest first
    radii = extents[:, 0] / 2
    return Objects(
        np.asarray(words, np.int16), centers, radii, counts.astype(np.int64), extents=extents
    )
