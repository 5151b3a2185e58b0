"""Synthetic place descriptors for benchmarks: many realistic places, fast, vectorised.

A place is a room of some *kind* (bedroom, kitchen, office, ...). Each kind has a
Dirichlet over the 34 words that favours a handful of core words; each room draws its own
word distribution from it, 20-60 objects from that distribution, furniture groups the
objects cluster in (a table with its chairs, a shelf with its books), and per object a
word-dependent size and point count. A *scan* of a room sees each object with
probability ``keep`` (jittered, a different point count) in its own frame (a random yaw
and shift), and its descriptors follow the place file's rules (docs/formats.md)
exactly: ``bosw[w]`` is the sum of the word's object points, ``boswp[i, j]`` counts
ordered object pairs (A, B), B's centre inside A's bounding sphere. Typical scan: 10-20
nonzero words with thousands of points, 20-60 nonzero pairs with small counts, 20-60
objects.

Everything runs on flat arrays over all objects of all scans; 100k places take a few
seconds.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..database import PlaceArrays
from ..labels import N_WORDS, WORDS

KINDS = ("bedroom", "kitchen", "office", "bathroom", "living", "classroom", "corridor", "store")
CONDITIONS = ("day", "dim", "night", "moved")
_PAIR_CHUNK = 256  # scans per block in the pair computation (memory ~ chunk * 60 * 60)

# rough object diameter in metres per word (bed 2 m, books 0.25 m, ...), default 0.6
_SIZE = {
    "cabinet": 0.9, "bed": 2.0, "chair": 0.6, "sofa": 1.8, "table": 1.2, "door": 1.0,
    "window": 1.2, "bookshelf": 1.2, "picture": 0.5, "counter": 1.6, "blinds": 1.2,
    "desk": 1.3, "shelves": 1.0, "curtain": 1.4, "dresser": 1.0, "pillow": 0.5,
    "mirror": 0.6, "floor_mat": 0.8, "clothes": 0.5, "books": 0.25, "refridgerator": 0.9,
    "television": 0.8, "paper": 0.25, "towel": 0.4, "shower_curtain": 1.2, "box": 0.4,
    "whiteboard": 1.5, "person": 0.6, "night_stand": 0.5, "toilet": 0.6, "sink": 0.5,
    "lamp": 0.4, "bathtub": 1.6, "bag": 0.4,
}  # fmt: skip


def _kind_alphas(rng: np.random.Generator, kinds: int) -> np.ndarray:
    """(kinds, 34) Dirichlet parameters: ~10 core words per kind, a faint background."""
    alpha = np.full((kinds, N_WORDS), 0.01)
    for k in range(kinds):
        core = rng.choice(N_WORDS, size=rng.integers(14, 22), replace=False)
        alpha[k, core] = rng.uniform(0.5, 2.0, size=core.size)
    return alpha


def _categorical(rng: np.random.Generator, probs: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """One draw per element from row ``owner[t]`` of probs (R, C): (T,) int64 in 0..C-1."""
    cdf = np.cumsum(probs, axis=1)
    cdf /= cdf[:, -1:]
    cdf[:, -1] = 1.0 + 1e-9
    r = probs.shape[0]
    flat = (cdf + np.arange(r)[:, None] * 2.0).ravel()  # rows shifted apart: one sorted array
    u = rng.random(owner.size) + owner * 2.0
    return np.searchsorted(flat, u, side="right") - owner * probs.shape[1]


def _pairs(centers: np.ndarray, radii: np.ndarray, indptr: np.ndarray) -> tuple[np.ndarray, ...]:
    """All ordered pairs (a, b), a != b, of objects of one scan with |c_b - c_a| <= r_a.

    centers (T, 3), radii (T,), indptr (n+1,). Returns (scan, a, b) with a, b global
    object indices. Scans are processed in blocks of similar object counts, each block
    as dense (scans, k, k) distance arrays.
    """
    n = indptr.size - 1
    k = np.diff(indptr)
    by_size = np.argsort(k, kind="stable")
    out_s, out_a, out_b = [], [], []
    for lo in range(0, n, _PAIR_CHUNK):
        scans = by_size[lo : lo + _PAIR_CHUNK]
        kk = k[scans]
        width = int(kk.max())
        if width < 2:
            continue
        slot = np.arange(width)[None, :]
        valid = slot < kk[:, None]
        gidx = np.where(valid, indptr[scans, None] + slot, 0)
        d2 = np.zeros((scans.size, width, width))
        diff = np.empty_like(d2)
        for axis in range(3):
            c = centers[gidx, axis]
            np.subtract(c[:, None, :], c[:, :, None], out=diff)
            np.multiply(diff, diff, out=diff)
            d2 += diff
        # the same arithmetic as semloc.descriptors.boswp: norm, then <= radius
        r = np.where(valid, radii[gidx], -1.0)
        inside = np.sqrt(d2, out=d2) <= r[:, :, None]
        inside &= valid[:, None, :]
        inside &= ~np.eye(width, dtype=bool)[None]
        s, a, b = np.nonzero(inside)
        out_s.append(scans[s])
        out_a.append(gidx[s, a])
        out_b.append(gidx[s, b])
    if not out_s:
        e = np.empty(0, np.int64)
        return e, e, e
    return np.concatenate(out_s), np.concatenate(out_a), np.concatenate(out_b)


def synthetic_places(
    n: int,
    seed: int = 0,
    *,
    scans_per_place: int = 2,
    kinds: int = len(KINDS),
    keep: float = 0.9,
    prefix: str = "synth",
) -> PlaceArrays:
    """n synthetic scans of ``ceil(n / scans_per_place)`` rooms, scans of a room adjacent.

    Returns a :class:`~semloc.database.PlaceArrays` (scan names ``{prefix}{seed}-r{room}-s{j}``,
    place ``{prefix}{seed}-r{room}``, condition one of :data:`CONDITIONS`). Deterministic
    in ``seed``.
    """
    rng = np.random.default_rng(seed)
    rooms = max(1, -(-n // scans_per_place))
    alpha = _kind_alphas(rng, kinds)
    size = np.array([_SIZE.get(w, 0.6) for w in WORDS])

    # rooms: word distribution, objects, furniture groups
    kind = rng.integers(kinds, size=rooms)
    p_room = rng.gamma(alpha[kind])
    p_room /= p_room.sum(axis=1, keepdims=True)
    n_obj = rng.integers(20, 61, size=rooms)
    obj_room = np.repeat(np.arange(rooms), n_obj)
    word = _categorical(rng, p_room, obj_room)
    extent = rng.uniform(3.0, 9.0, size=(rooms, 2))
    n_groups = np.maximum(1, n_obj // 6)
    g_start = np.concatenate([[0], np.cumsum(n_groups)[:-1]])
    anchors = rng.random((int(n_groups.sum()), 2)) * np.repeat(extent, n_groups, axis=0)
    group = g_start[obj_room] + (rng.random(obj_room.size) * n_groups[obj_room]).astype(int)
    xy = anchors[group] + rng.normal(0.0, 0.45, size=(obj_room.size, 2))
    z = rng.uniform(0.1, 1.9, size=obj_room.size)
    center = np.column_stack([xy, z])
    radius = 0.5 * size[word] * rng.lognormal(0.0, 0.3, size=word.size)
    points = (2500.0 * size[word] ** 1.5 * rng.lognormal(0.0, 0.5, size=word.size)).astype(
        np.int64
    ) + 50
    room_start = np.concatenate([[0], np.cumsum(n_obj)[:-1]])

    # scans: scan s shows room s // scans_per_place
    scan_room = np.arange(n) // scans_per_place
    cand_k = n_obj[scan_room]
    cand_scan = np.repeat(np.arange(n), cand_k)
    cand_obj = np.repeat(room_start[scan_room] - np.concatenate([[0], np.cumsum(cand_k)[:-1]]),
                         cand_k) + np.arange(int(cand_k.sum()))  # fmt: skip
    seen = rng.random(cand_obj.size) < keep
    o_scan, o_obj = cand_scan[seen], cand_obj[seen]
    k = np.bincount(o_scan, minlength=n)
    indptr = np.concatenate([[0], np.cumsum(k)]).astype(np.int64)
    yaw = rng.uniform(0, 2 * np.pi, size=n)
    shift = rng.uniform(-5, 5, size=(n, 3)) * [1, 1, 0.1]
    cs, sn = np.cos(yaw)[o_scan], np.sin(yaw)[o_scan]
    local = center[o_obj] + rng.normal(0.0, 0.02, size=(o_obj.size, 3))
    cen = (
        np.column_stack(
            [cs * local[:, 0] - sn * local[:, 1], sn * local[:, 0] + cs * local[:, 1], local[:, 2]]
        )
        + shift[o_scan]
    )
    rad = radius[o_obj] * rng.lognormal(0.0, 0.05, size=o_obj.size)
    # float32 values, as the database stores them: its objects reproduce boswp exactly
    cen = cen.astype(np.float32).astype(np.float64)
    rad = rad.astype(np.float32).astype(np.float64)
    pts = np.maximum(10, (points[o_obj] * rng.lognormal(0.0, 0.25, size=o_obj.size))).astype(
        np.int64
    )
    wrd = word[o_obj]

    bosw = sp.csr_matrix((pts, (o_scan, wrd)), shape=(n, N_WORDS), dtype=np.int64)
    bosw.sum_duplicates()
    s, a, b = _pairs(cen, rad, indptr)
    boswp = sp.csr_matrix(
        (np.ones(s.size, np.int64), (s, wrd[a] * N_WORDS + wrd[b])),
        shape=(n, N_WORDS * N_WORDS),
        dtype=np.int64,
    )
    boswp.sum_duplicates()
    names = [f"{prefix}{seed}-r{r:06d}" for r in scan_room.tolist()]
    scans = [f"{p}-s{j}" for p, j in zip(names, (np.arange(n) % scans_per_place).tolist())]
    conds = [CONDITIONS[j % len(CONDITIONS)] for j in (np.arange(n) % scans_per_place).tolist()]
    return PlaceArrays(
        scans=scans,
        places=names,
        conditions=conds,
        bosw=bosw,
        boswp=boswp,
        obj_indptr=indptr,
        obj_words=wrd.astype(np.int16),
        obj_centers=cen,
        obj_radii=rad,
        obj_points=pts,
    )
