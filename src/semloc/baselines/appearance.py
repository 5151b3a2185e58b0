"""Appearance-based place recognition, DBoW-style: the baseline semloc's thesis is about.

A scan is its keyframes' ORB features. A vocabulary of binary visual words is trained by
hierarchical k-means (k-means++ seeding, Hamming distance, bitwise-majority centres; a
tree of branching ``k`` and depth ``L``, so at most ``k^L`` words) on scans that are not of
the query's place. Each keyframe becomes a tf-idf bag of words (L1-normalised), stored in
an inverted index (word -> keyframes holding it); two bags score
``s(a, b) = 1 - |a - b|_1 / 2 = sum_w min(a_w, b_w)`` (DBoW2's L1 score; 1 = same words).
A database scan scores the mean, over the query's keyframes, of each one's best match among
its keyframes; a place scores its best scan. The decision: accept the best place when the
second-best other place scores at most ``ratio`` times as much, and (``ransac``) when the
best keyframe pair of the two scans holds a geometrically consistent set of at least
``min_inliers`` ORB matches: a PnP RANSAC against the database keyframe's depth, as
RTAB-Map's loop closure checks a hypothesis, or a fundamental-matrix RANSAC when it has no
depth.

OpenCV (``pip install 'semloc[appearance]'``) extracts the ORB features and runs the
RANSAC; the vocabulary, the index and the decision are numpy.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DependencyError, InputError

POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


@dataclass(frozen=True)
class AppearanceConfig:
    """features: ORB keypoints per keyframe (FAST threshold 20, 8 levels, scale 1.2:
    OpenCV's defaults, as ORB-SLAM's); keyframes: a new keyframe when the camera moved
    ``keyframe_move`` metres or turned ``keyframe_turn`` radians since the last one
    (RTAB-Map's RGBD/LinearUpdate and AngularUpdate), at most ``max_keyframes`` per
    scan (evenly subsampled); branching, depth: the vocabulary tree (``k^L`` words at
    most); folds: the places are split into this many groups and a query's vocabulary is
    trained on the scans of the other groups; train_features: descriptors the vocabulary
    is trained on at most (randomly subsampled); ratio: the place-score ratio test;
    ransac: the geometric check of the best keyframe pair; nndr: Lowe's ratio of the
    descriptor matches it uses; min_inliers, reproj_px, iterations: its RANSAC."""

    features: int = 1000
    keyframe_move: float = 0.1
    keyframe_turn: float = 0.1
    max_keyframes: int = 15
    branching: int = 10
    depth: int = 4
    folds: int = 2
    train_features: int = 200_000
    ratio: float = 0.9
    ransac: bool = True
    nndr: float = 0.8
    min_inliers: int = 20
    reproj_px: float = 2.0
    iterations: int = 300
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"method": "appearance", **asdict(self)}


def _cv2():
    try:
        import cv2
    except ImportError:
        raise DependencyError(
            "the appearance baseline needs OpenCV: pip install 'semloc[appearance]'"
        ) from None
    return cv2


# -- features ---------------------------------------------------------------------------


@dataclass
class Keyframe:
    """One keyframe's ORB features: keypoints (n, 2) float32 pixels, descriptors (n, 32)
    uint8, depth (n,) float32 metres at the keypoints (0: none)."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    depth: np.ndarray

    @property
    def nbytes(self) -> int:
        """What storing it takes: descriptors, keypoints and their depth."""
        return int(self.descriptors.nbytes + self.keypoints.nbytes + self.depth.nbytes)


@dataclass
class ScanFeatures:
    """A scan's keyframes, with the colour camera's K (3, 3) float64."""

    name: str
    place: str
    condition: str | None
    keyframes: list[Keyframe]
    K: np.ndarray
    frames: list[int] = field(default_factory=list)


def orb_features(
    gray: np.ndarray, n_features: int = 1000, depth: np.ndarray | None = None
) -> Keyframe:
    """ORB keypoints and descriptors of ``gray`` (H, W) uint8, with the depth (H, W)
    metres at each keypoint when given."""
    cv2 = _cv2()
    orb = cv2.ORB_create(nfeatures=n_features)
    kps, desc = orb.detectAndCompute(np.ascontiguousarray(gray), None)
    if desc is None or not kps:
        return Keyframe(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8),
                        np.zeros(0, np.float32))  # fmt: skip
    pts = np.array([k.pt for k in kps], dtype=np.float32)
    z = np.zeros(len(pts), np.float32)
    if depth is not None:
        u = np.clip(np.rint(pts[:, 0]).astype(int), 0, depth.shape[1] - 1)
        v = np.clip(np.rint(pts[:, 1]).astype(int), 0, depth.shape[0] - 1)
        z = depth[v, u].astype(np.float32)
    return Keyframe(pts, desc.astype(np.uint8), z)


def select_keyframes(poses: Sequence[np.ndarray], config: AppearanceConfig) -> list[int]:
    """Indices of the keyframes among ``poses`` (camera-to-world (4, 4)): the first, then
    each frame that moved or turned enough since the last keyframe; at most
    ``max_keyframes``, evenly subsampled."""
    from scipy.spatial.transform import Rotation

    if not poses:
        return []
    keep = [0]
    for i in range(1, len(poses)):
        last = poses[keep[-1]]
        move = float(np.linalg.norm(poses[i][:3, 3] - last[:3, 3]))
        rel = last[:3, :3].T @ poses[i][:3, :3]
        turn = float(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec()))
        if move >= config.keyframe_move or turn >= config.keyframe_turn:
            keep.append(i)
    if len(keep) > config.max_keyframes:
        pick = np.linspace(0, len(keep) - 1, config.max_keyframes).round().astype(int)
        keep = [keep[i] for i in pick]
    return keep


def scan_features(scan_dir: str | os.PathLike[str], config: AppearanceConfig) -> ScanFeatures:
    """The keyframes of a scan folder with rgb/ images (and poses.txt, depth/ when there)."""
    from ..io.images import read_depth, read_rgb
    from ..io.poses import read_tum_poses
    from ..io.scan import read_scan_info

    scan = Path(scan_dir)
    info = read_scan_info(scan)
    rgbs = sorted((scan / "rgb").glob("*.png")) if (scan / "rgb").is_dir() else []
    if not rgbs:
        raise InputError("the appearance baseline needs the scan's rgb/ images", scan / "rgb")
    intr = info.intrinsics
    if intr is None:
        raise InputError("intrinsics missing (the appearance baseline needs them)",
                         scan / "scan.json")  # fmt: skip
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1.0]])
    poses = read_tum_poses(scan / "poses.txt") if (scan / "poses.txt").exists() else []
    if len(poses) == len(rgbs):
        frames = select_keyframes(poses, config)
    else:
        step = max(1, len(rgbs) // config.max_keyframes)
        frames = list(range(0, len(rgbs), step))[: config.max_keyframes]
    depths = sorted((scan / "depth").glob("*.png")) if (scan / "depth").is_dir() else []
    kfs = []
    for i in frames:
        rgb = read_rgb(rgbs[i])
        gray = (rgb[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)
        depth = read_depth(depths[i], info.depth_scale) if len(depths) == len(rgbs) else None
        kfs.append(orb_features(gray, config.features, depth))
    return ScanFeatures(info.name, info.place or info.name, info.condition, kfs, K, frames)


# -- the vocabulary ---------------------------------------------------------------------


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances (n, m) int32 between binary descriptors a (n, B) and b (m, B)
    uint8."""
    return POPCOUNT[a[:, None, :] ^ b[None, :, :]].sum(axis=2, dtype=np.int32)


def _kmeans_bits(
    bits: np.ndarray, k: int, rng: np.random.Generator, iters: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """k-means under the Hamming distance of unpacked bits (n, 8B) float32: k-means++
    seeds, bitwise-majority centres. Returns labels (n,) and centres (k', 8B) bool."""
    n = len(bits)
    pc = bits.sum(axis=1)

    def dist(c: np.ndarray) -> np.ndarray:  # (n, len(c))
        cf = c.astype(np.float32)
        return pc[:, None] + cf.sum(axis=1)[None, :] - 2.0 * (bits @ cf.T)

    first = int(rng.integers(n))
    centres = [bits[first] > 0.5]
    d = dist(centres[0][None])[:, 0]
    for _ in range(1, k):
        w = np.maximum(d, 0.0) ** 2
        if w.sum() <= 0:
            break
        j = int(rng.choice(n, p=w / w.sum()))
        centres.append(bits[j] > 0.5)
        d = np.minimum(d, dist(centres[-1][None])[:, 0])
    c = np.array(centres)
    labels = np.argmin(dist(c), axis=1)
    for _ in range(iters):
        new = np.array(
            [bits[labels == j].mean(axis=0) > 0.5 if (labels == j).any() else c[j]
             for j in range(len(c))]
        )  # fmt: skip
        c = new
        nl = np.argmin(dist(c), axis=1)
        if np.array_equal(nl, labels):
            break
        labels = nl
    return labels, c


@dataclass
class Vocabulary:
    """A vocabulary tree. centres (T, 32) uint8 per node (node 0 the root); children
    (T, k) int32 (-1: none); word (T,) int32 leaf word id (-1: inner node); idf (W,)
    float32 ``log(N / n_w)`` over the training images."""

    centres: np.ndarray
    children: np.ndarray
    word: np.ndarray
    idf: np.ndarray
    branching: int
    depth: int

    @property
    def n_words(self) -> int:
        return len(self.idf)

    @classmethod
    def train(
        cls,
        images: Sequence[np.ndarray],
        branching: int = 10,
        depth: int = 4,
        *,
        max_features: int = 200_000,
        seed: int = 0,
    ) -> Vocabulary:
        """Train on the descriptors of ``images`` (each (n_i, 32) uint8)."""
        rng = np.random.default_rng(seed)
        all_desc = np.concatenate([d for d in images if len(d)] or [np.zeros((0, 32), np.uint8)])
        if len(all_desc) < branching:
            raise InputError(f"{len(all_desc)} descriptors are too few to train a vocabulary")
        if len(all_desc) > max_features:
            all_desc = all_desc[rng.choice(len(all_desc), max_features, replace=False)]
        bits = np.unpackbits(all_desc, axis=1).astype(np.float32)
        centres = [np.zeros(all_desc.shape[1], np.uint8)]
        children = [[-1] * branching]
        level = [0]
        stack = [(0, np.arange(len(all_desc)), 0)]
        while stack:
            node, idx, lev = stack.pop()
            if lev >= depth or len(idx) <= branching:
                continue
            labels, cb = _kmeans_bits(bits[idx], branching, rng)
            for j in range(len(cb)):
                members = idx[labels == j]
                if len(members) == 0:
                    continue
                child = len(centres)
                centres.append(np.packbits(cb[j]))
                children.append([-1] * branching)
                level.append(lev + 1)
                children[node][j] = child
                stack.append((child, members, lev + 1))
        children_a = np.array(children, dtype=np.int32)
        leaf = (children_a < 0).all(axis=1)
        leaf[0] = False
        word = np.full(len(centres), -1, np.int32)
        word[leaf] = np.arange(int(leaf.sum()), dtype=np.int32)
        voc = cls(np.array(centres, np.uint8), children_a, word,
                  np.zeros(int(leaf.sum()), np.float32), branching, depth)  # fmt: skip
        # idf over the training images
        df = np.zeros(voc.n_words, np.int64)
        n_img = 0
        for d in images:
            if len(d):
                df[np.unique(voc.quantize(d))] += 1
                n_img += 1
        voc.idf = np.where(df > 0, np.log(max(n_img, 1) / np.maximum(df, 1)), 0.0).astype(
            np.float32
        )
        return voc

    def quantize(self, desc: np.ndarray) -> np.ndarray:
        """Word id (n,) int32 of each descriptor (n, 32) uint8: down the tree to a leaf."""
        node = np.zeros(len(desc), np.int64)
        for _ in range(self.depth):
            ch = self.children[node]  # (n, k)
            active = (ch >= 0).any(axis=1)
            if not active.any():
                break
            a = np.flatnonzero(active)
            cha = ch[a]
            cent = self.centres[np.maximum(cha, 0)]  # (na, k, 32)
            d = POPCOUNT[desc[a][:, None, :] ^ cent].sum(axis=2, dtype=np.int32)
            d[cha < 0] = np.iinfo(np.int32).max
            node[a] = cha[np.arange(len(a)), np.argmin(d, axis=1)]
        return self.word[node]

    def bow(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """tf-idf bag of words of one image: words (u,) int32 ascending, weights (u,)
        float32 summing to 1 (empty when no descriptor has a word of weight > 0)."""
        if len(desc) == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.float32)
        w = self.quantize(desc)
        words, counts = np.unique(w[w >= 0], return_counts=True)
        weights = counts / max(len(desc), 1) * self.idf[words]
        keep = weights > 0
        words, weights = words[keep], weights[keep]
        total = weights.sum()
        return words.astype(np.int32), (weights / total if total > 0 else weights).astype(
            np.float32
        )


class InvertedIndex:
    """word -> (image, weight) postings of L1-normalised bags; :meth:`scores` gives the
    L1 score ``sum_w min(q_w, d_w)`` of a query bag against every image, visiting only the
    postings of the query's words."""

    def __init__(self, n_words: int, bags: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        self.n_images = len(bags)
        words = np.concatenate([b[0] for b in bags] or [np.zeros(0, np.int32)])
        weights = np.concatenate([b[1] for b in bags] or [np.zeros(0, np.float32)])
        images = np.repeat(np.arange(len(bags)), [len(b[0]) for b in bags])
        order = np.argsort(words, kind="stable")
        self.image = images[order].astype(np.int32)
        self.weight = weights[order]
        self.indptr = np.searchsorted(words[order], np.arange(n_words + 1)).astype(np.int64)

    @property
    def nbytes(self) -> int:
        return int(self.image.nbytes + self.weight.nbytes + self.indptr.nbytes)

    def scores(self, words: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(n_images,) float32 L1 scores of the query bag (words (u,), weights (u,))."""
        start, stop = self.indptr[words], self.indptr[words + 1]
        lens = stop - start
        total = int(lens.sum())
        if total == 0:
            return np.zeros(self.n_images, np.float32)
        offs = np.repeat(start - np.cumsum(lens) + lens, lens) + np.arange(total)
        q = np.repeat(weights, lens)
        out = np.bincount(
            self.image[offs], weights=np.minimum(q, self.weight[offs]), minlength=self.n_images
        )
        return out.astype(np.float32)


# -- the database and the decision ------------------------------------------------------


@dataclass
class AppearanceDecision:
    """best: index of the best database scan (None: empty); place_scores: per distinct
    place (best first) ``(place, score)``; ratio: second / best place score; inliers of
    the geometric check (-1: not run); accepted."""

    best: int | None
    place_scores: list[tuple[str, float]]
    ratio: float
    inliers: int
    matches: int
    accepted: bool


class AppearanceDatabase:
    """Scans (their keyframes' bags under one vocabulary) with an inverted index."""

    def __init__(self, vocab: Vocabulary, scans: Sequence[ScanFeatures]) -> None:
        self.vocab = vocab
        self.scans = list(scans)
        bags, owner = [], []
        for i, s in enumerate(self.scans):
            for kf in s.keyframes:
                bags.append(vocab.bow(kf.descriptors))
                owner.append(i)
        self.bags = bags
        self.owner = np.array(owner, dtype=np.int64)
        self.index = InvertedIndex(vocab.n_words, bags)

    def bytes_per_scan(self) -> float:
        """Mean storage of a scan: its keyframes (descriptors, keypoints, depth) and their
        bags (word id + weight each)."""
        n = max(len(self.scans), 1)
        kf = sum(k.nbytes for s in self.scans for k in s.keyframes)
        bag = sum(8 * len(b[0]) for b in self.bags)
        return (kf + bag) / n

    def scan_scores(
        self, query: ScanFeatures, exclude: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per database scan (n_scans,) the mean over the query's keyframes of the best
        keyframe score, and (n_scans, 2) the best keyframe pair (query kf, db kf index)."""
        n = len(self.scans)
        qbags = [self.vocab.bow(kf.descriptors) for kf in query.keyframes]
        if not qbags or n == 0:
            return np.zeros(n), np.zeros((n, 2), np.int64)
        S = np.stack([self.index.scores(w, v) for w, v in qbags])  # (Kq, n_kf)
        best = np.zeros((len(qbags), n), np.float32)
        arg = np.zeros((len(qbags), n), np.int64)
        for j in range(n):
            cols = np.flatnonzero(self.owner == j)
            if len(cols) == 0:
                continue
            sub = S[:, cols]
            a = np.argmax(sub, axis=1)
            arg[:, j] = cols[a]
            best[:, j] = sub[np.arange(len(qbags)), a]
        score = best.mean(axis=0).astype(np.float64)
        qk = np.argmax(best, axis=0)
        pairs = np.stack([qk, arg[qk, np.arange(n)]], axis=1)
        if exclude is not None:
            score[exclude] = -np.inf
        return score, pairs

    def decide(
        self, query: ScanFeatures, config: AppearanceConfig, exclude: int | None = None
    ) -> AppearanceDecision:
        score, pairs = self.scan_scores(query, exclude)
        by_place: dict[str, tuple[float, int]] = {}
        for i in np.argsort(-score, kind="stable"):
            if not np.isfinite(score[i]):
                continue
            p = self.scans[i].place
            if p not in by_place:
                by_place[p] = (float(score[i]), int(i))
        ranked = sorted(by_place.items(), key=lambda kv: -kv[1][0])
        if not ranked:
            return AppearanceDecision(None, [], 1.0, -1, 0, False)
        s1, best = ranked[0][1]
        s2 = ranked[1][1][0] if len(ranked) > 1 else 0.0
        ratio = s2 / s1 if s1 > 0 else 1.0
        accepted = s1 > 0 and ratio <= config.ratio
        inliers, matches = -1, 0
        if accepted and config.ransac:
            qk, dk = pairs[best]
            db_kf = self.scans[best].keyframes[dk - _first_kf(self.owner, best)]
            inliers, matches = geometric_check(
                query.keyframes[qk], db_kf, self.scans[best].K, config
            )
            accepted = inliers >= config.min_inliers
        return AppearanceDecision(
            best, [(p, v[0]) for p, v in ranked], ratio, inliers, matches, accepted
        )


def _first_kf(owner: np.ndarray, scan: int) -> int:
    return int(np.flatnonzero(owner == scan)[0])


def geometric_check(
    query: Keyframe, match: Keyframe, K: np.ndarray, config: AppearanceConfig
) -> tuple[int, int]:
    """(inliers, matches): ORB matches of two keyframes (nearest neighbours under the
    Hamming distance, Lowe's ratio ``nndr``), then RANSAC: PnP of the matched keyframe's
    3-D points (from its depth) onto the query's pixels when at least 6 have depth, else
    a fundamental matrix."""
    cv2 = _cv2()
    if len(query.descriptors) < 2 or len(match.descriptors) < 2:
        return 0, 0
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = bf.knnMatch(query.descriptors, match.descriptors, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < config.nndr * p[1].distance]
    if len(good) < 6:
        return 0, len(good)
    qi = np.array([m.queryIdx for m in good])
    mi = np.array([m.trainIdx for m in good])
    z = match.depth[mi]
    has = z > 0
    if has.sum() >= 6:
        uv = match.keypoints[mi[has]].astype(np.float64)
        x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z[has]
        y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z[has]
        obj = np.stack([x, y, z[has]], axis=1).astype(np.float64)
        img = query.keypoints[qi[has]].astype(np.float64)
        ok, _, _, inl = cv2.solvePnPRansac(
            obj, img, K, None, iterationsCount=config.iterations,
            reprojectionError=config.reproj_px, flags=cv2.SOLVEPNP_EPNP,
        )  # fmt: skip
        return (len(inl) if ok and inl is not None else 0), len(good)
    _, mask = cv2.findFundamentalMat(
        query.keypoints[qi], match.keypoints[mi], cv2.FM_RANSAC, 3.0, 0.99
    )
    return (int(mask.sum()) if mask is not None else 0), len(good)


# -- leave-one-out ----------------------------------------------------------------------


def place_folds(places: Sequence[str], folds: int) -> dict[str, int]:
    """Each distinct place's fold (0..folds-1), round robin over the sorted places."""
    distinct = sorted(set(places))
    return {p: i % max(folds, 2) for i, p in enumerate(distinct)}


def leave_one_out(
    features: Sequence[ScanFeatures],
    config: AppearanceConfig | None = None,
    on_query: Callable[[int], None] | None = None,
) -> tuple[list[AppearanceDecision], dict[str, Any]]:
    """Every scan against all the others. A query of fold f is answered by a database of
    every scan quantised by the vocabulary trained on the scans of the other folds.
    Returns one decision per scan and what was used (vocabulary sizes, bytes per scan)."""
    config = config or AppearanceConfig()
    fold_of = place_folds([f.place for f in features], config.folds)
    n_folds = max(fold_of.values(), default=0) + 1
    decisions: list[AppearanceDecision | None] = [None] * len(features)
    info: dict[str, Any] = {"vocabulary_words": [], "training_descriptors": []}
    nbytes = []
    for f in range(n_folds):
        train = [kf.descriptors for s in features if fold_of[s.place] != f for kf in s.keyframes]
        queries = [i for i, s in enumerate(features) if fold_of[s.place] == f]
        if not queries:
            continue
        voc = Vocabulary.train(
            train, config.branching, config.depth, max_features=config.train_features,
            seed=config.seed + f,
        )  # fmt: skip
        info["vocabulary_words"].append(voc.n_words)
        info["training_descriptors"].append(int(min(sum(map(len, train)),
                                                    config.train_features)))  # fmt: skip
        db = AppearanceDatabase(voc, features)
        nbytes.append(db.bytes_per_scan())
        for i in queries:
            decisions[i] = db.decide(features[i], config, exclude=i)
            if on_query is not None:
                on_query(i)
    info["bytes_per_scan"] = round(float(np.mean(nbytes)), 1) if nbytes else None
    return [d for d in decisions if d is not None], info
