"""The object graph of a place: objects as nodes, links between neighbours as edges.

Nodes are the objects (:class:`semloc.types.Objects`: word, centre, size along the
principal axes, mean Lab colour and hue histogram, point count). Every pair of objects
whose centres lie within ``radius`` metres is linked; a link carries features that do not
change under a rigid motion of the whole scan:

- ``distance`` between the two centres, metres;
- ``elevation``: the angle of the link a -> b above the horizontal plane (the plane
  normal to ``up``), radians in [-pi/2, pi/2];
- ``size_ratio``: log(radius_a / radius_b).

Each node also gets a *neighbourhood signature*: the counts of its neighbours by word
and distance bin (the bins of :mod:`semloc.labels.vocab`), square-rooted and
L2-normalised, so two nodes compare by a cosine. The signature is what tells a chair at
a desk from a chair at a dining table, and one room's layout from its twin's.

``up`` (the direction opposite to gravity) is the cloud's z axis when the scan says so,
else :func:`estimate_up` takes the normal of the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import check_shape
from ..labels import N_WORDS
from ..labels.vocab import DISTANCE_EDGES, MAX_DISTANCE
from ..types import Objects

LINK_RADIUS = MAX_DISTANCE  # metres: objects this close are neighbours
N_SIGNATURE = N_WORDS * (len(DISTANCE_EDGES) + 1)


@dataclass
class ObjectGraph:
    """links: (E, 2) int64 node pairs a < b; distance, elevation, size_ratio: (E,)
    float64 link features (module doc)."""

    links: np.ndarray
    distance: np.ndarray
    elevation: np.ndarray
    size_ratio: np.ndarray

    def __len__(self) -> int:
        return len(self.links)

    def rows(self) -> np.ndarray:
        """(E, 5) rows ``[a, b, distance, elevation, size_ratio]`` (place.json)."""
        return np.column_stack([self.links, self.distance, self.elevation, self.size_ratio])


def _unit(up: np.ndarray | None) -> np.ndarray:
    if up is None:
        return np.array([0.0, 0.0, 1.0])
    up = np.asarray(up, dtype=np.float64).reshape(3)
    return up / np.linalg.norm(up)


def object_graph(
    objects: Objects, up: np.ndarray | None = None, radius: float = LINK_RADIUS
) -> ObjectGraph:
    """The links between objects within ``radius`` of each other (module doc).
    up: (3,) direction opposite to gravity (None: z)."""
    c = np.asarray(objects.centers, dtype=np.float64)
    check_shape("objects.centers", c, (len(objects), 3))
    a, b = np.triu_indices(len(objects), 1)
    v = c[b] - c[a]
    d = np.linalg.norm(v, axis=1)
    keep = d <= radius
    a, b, v, d = a[keep], b[keep], v[keep], d[keep]
    elev = np.arcsin(np.clip((v @ _unit(up)) / np.maximum(d, 1e-12), -1.0, 1.0))
    r = np.maximum(np.asarray(objects.radii, dtype=np.float64), 1e-3)
    return ObjectGraph(
        np.column_stack([a, b]).astype(np.int64), d, elev, np.log(r[a] / r[b])
    )


def node_signatures(objects: Objects, radius: float = LINK_RADIUS) -> np.ndarray:
    """(M, 34 * bins) float64 neighbourhood signature of each object (module doc)."""
    m = len(objects)
    c = np.asarray(objects.centers, dtype=np.float64)
    words = np.asarray(objects.words, dtype=np.int64)
    d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
    i, j = np.nonzero((d <= radius) & ~np.eye(m, dtype=bool))
    bins = np.searchsorted(DISTANCE_EDGES, d[i, j], side="right")
    sig = np.zeros((m, N_SIGNATURE))
    np.add.at(sig, (i, words[j] * (len(DISTANCE_EDGES) + 1) + bins), 1.0)
    sig = np.sqrt(sig)
    norm = np.linalg.norm(sig, axis=1, keepdims=True)
    return np.divide(sig, norm, out=np.zeros_like(sig), where=norm > 0)


def estimate_up(points: np.ndarray, floor: np.ndarray, min_points: int = 50) -> np.ndarray | None:
    """The direction opposite to gravity (3,) from the floor: the normal of the plane
    through the floor points (a least-squares fit, refitted on the points within 5 cm),
    turned towards the side where most of the other points are. None when fewer than
    ``min_points`` floor points.

    points: (N, 3); floor: (N,) bool, the points labelled floor.
    """
    check_shape("points", points, (None, 3))
    check_shape("floor", floor, (len(points),))
    p = np.asarray(points, dtype=np.float64)
    f = p[np.asarray(floor, dtype=bool)]
    if len(f) < min_points:
        return None
    normal = None
    keep = np.ones(len(f), dtype=bool)
    for _ in range(3):
        q = f[keep]
        if len(q) < min_points:
            break
        mean = q.mean(axis=0)
        _, vecs = np.linalg.eigh(np.cov((q - mean).T))
        normal = vecs[:, 0]
        keep = np.abs((f - mean) @ normal) < 0.05
    if normal is None:
        return None
    rest = p[~np.asarray(floor, dtype=bool)]
    side = (rest - f.mean(axis=0)) @ normal if len(rest) else np.ones(1)
    return normal if np.median(side) >= 0 else -normal
