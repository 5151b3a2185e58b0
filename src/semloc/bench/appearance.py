"""``bench query``'s appearance part: the ORB bag-of-words baseline's query at the same
database sizes, and what a place takes for each method.

A synthetic inverted index stands for the baseline's database
(:class:`semloc.baselines.appearance.InvertedIndex`): n places of ``keyframes`` keyframes,
each a bag of about ``words`` distinct visual words of a ``vocabulary``-word vocabulary
whose word frequencies fall off as 1 / (rank + 10) (visual words are Zipf-distributed),
L1-normalised weights. A query is a scan of ``query_keyframes`` keyframes: each keyframe
is scored through the index, each place keeps its best keyframe, the scan's score per
place is the mean over its keyframes, then the two best places (the ratio test). The
RANSAC check of the best pair (one per query) is not included. The reference, timed in
the same run on the first ``reference_images`` images and scaled to the whole database,
scores a query keyframe against every image in turn (the words both bags hold, by
``np.intersect1d``); its scores are compared with the index's.

Bytes per place: the appearance baseline keeps per keyframe ``features`` ORB
descriptors (32 bytes), their keypoints (2 x float32) and depth (float32), and its bag
(word id + weight, 8 bytes a word); Scan Context keeps rings x sectors float32 plus its
ring key; semloc's own figure is the SQLite database's size on disk per place.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..baselines.appearance import AppearanceConfig, InvertedIndex
from ..baselines.scancontext import ScanContextConfig


def _word_probabilities(vocabulary: int, words: int) -> np.ndarray:
    """(V,) probability that a bag holds each word: 1 / (rank + 10) scaled so a bag holds
    ``words`` words on average (clipped at 0.5)."""
    p = 1.0 / (np.arange(vocabulary) + 10.0)
    q = p * words / p.sum()
    for _ in range(20):  # clip the head and give the excess to the tail
        q = np.minimum(q, 0.5)
        q *= words / q.sum()
    return np.minimum(q, 0.5)


def _distinct(rng: np.random.Generator, n: int, c: int) -> np.ndarray:
    """About ``c`` distinct sorted integers in 0..n-1: each kept with probability c / n
    when that is large, else ``c`` draws without their repeats."""
    if c > n // 50:
        return np.flatnonzero(rng.random(n) < c / n).astype(np.int32)
    return np.unique(rng.integers(0, n, c)).astype(np.int32)


def synthetic_index(
    images: int, vocabulary: int, words: int, rng: np.random.Generator
) -> InvertedIndex:
    """An inverted index of ``images`` random bags, built word by word (no transpose)."""
    q = _word_probabilities(vocabulary, words)
    counts = rng.binomial(images, q)
    lists = [_distinct(rng, images, int(c)) for c in counts]
    indptr = np.zeros(vocabulary + 1, np.int64)
    np.cumsum([len(x) for x in lists], out=indptr[1:])
    image = np.concatenate(lists) if lists else np.zeros(0, np.int32)
    del lists
    weight = rng.uniform(0.5, 1.5, len(image)).astype(np.float32) / np.float32(words)
    idx = InvertedIndex.__new__(InvertedIndex)
    idx.n_images, idx.image, idx.weight, idx.indptr = images, image, weight, indptr
    return idx


def _query_bag(vocabulary: int, words: int, rng: np.random.Generator):
    q = _word_probabilities(vocabulary, words)
    w = np.flatnonzero(rng.random(vocabulary) < q).astype(np.int64)
    v = rng.uniform(0.5, 1.5, len(w)).astype(np.float32)
    return w, v / v.sum()


def scan_query(
    index: InvertedIndex, bags: Sequence[tuple[np.ndarray, np.ndarray]], keyframes: int
) -> tuple[int, float]:
    """The baseline's query: (best place, second / best score) of a scan of ``bags``
    against places of ``keyframes`` consecutive images each."""
    starts = np.arange(0, index.n_images, keyframes)
    total = np.zeros(len(starts), np.float64)
    for w, v in bags:
        s = index.scores(w, v)
        total += np.maximum.reduceat(s, starts) if keyframes > 1 else s
    total /= max(len(bags), 1)
    top = np.argpartition(-total, 1)[:2] if len(total) > 1 else np.array([0])
    top = top[np.argsort(-total[top])]
    ratio = float(total[top[1]] / total[top[0]]) if len(top) > 1 and total[top[0]] > 0 else 1.0
    return int(top[0]), ratio


def _reference_scores(
    index: InvertedIndex, n: int, w: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, float]:
    """L1 scores (n,) of one query bag against images 0..n-1, image by image, and the
    seconds the loop took."""
    parts_img, parts_word, parts_wt = [], [], []
    for word in range(len(index.indptr) - 1):
        a, b = index.indptr[word], index.indptr[word + 1]
        k = a + int(np.searchsorted(index.image[a:b], n))  # posting lists are sorted
        parts_img.append(index.image[a:k])
        parts_word.append(np.full(k - a, word, np.int64))
        parts_wt.append(index.weight[a:k])
    img, word, wt = (np.concatenate(p) for p in (parts_img, parts_word, parts_wt))
    order = np.argsort(img, kind="stable")
    img, word, wt = img[order], word[order], wt[order]
    bounds = np.searchsorted(img, np.arange(n + 1))
    t = time.perf_counter()
    out = np.zeros(n, np.float32)
    for i in range(n):
        a, b = bounds[i], bounds[i + 1]
        common, ia, ib = np.intersect1d(w, word[a:b], assume_unique=True, return_indices=True)
        out[i] = np.minimum(v[ia], wt[a:b][ib]).sum() if len(common) else 0.0
    return out, time.perf_counter() - t


def add_to_query_doc(
    doc: dict[str, Any],
    sizes: Sequence[int],
    seed: int = 0,
    report: Callable[[str], None] | None = None,
) -> None:
    """``bench query``'s hook: the appearance baseline's timings under
    ``doc["appearance"]`` and bytes per place per method under ``doc["bytes_per_place"]``
    (semloc's from the databases just measured)."""
    doc["appearance"] = run_appearance_bench(sizes, seed=seed, report=report)
    per = {"semloc": [r.get("bytes_per_place") for r in doc.get("results", [])]}
    kf = AppearanceConfig().max_keyframes
    one, scan = bytes_per_place(1), bytes_per_place(kf)
    per["appearance_1_keyframe"] = one["appearance"]
    per[f"appearance_{kf}_keyframes"] = scan["appearance"]
    per["geometry"] = one["geometry"]
    doc["bytes_per_place"] = per


def bytes_per_place(
    keyframes: float, config: AppearanceConfig | None = None, words: int = 500
) -> dict[str, float]:
    """Storage of a place for the appearance baseline (``keyframes`` per place) and for
    Scan Context."""
    config = config or AppearanceConfig()
    per_kf = config.features * (32 + 8 + 4) + words * 8
    sc = ScanContextConfig()
    return {
        "appearance": round(keyframes * per_kf, 1),
        "geometry": float(sc.rings * sc.sectors * 4 + sc.rings * 4),
    }


def run_appearance_bench(
    sizes: Sequence[int],
    queries: int = 50,
    seed: int = 0,
    *,
    keyframes: int = 1,
    query_keyframes: int = 10,
    vocabulary: int = 10_000,
    words: int = 500,
    reference_images: int = 2000,
    report: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Time the appearance baseline's query per database size. Returns
    ``{"keyframes_per_place", "words_per_keyframe", "vocabulary", "results": [...]}``."""
    rows = []
    for n in sizes:
        rng = np.random.default_rng([seed, int(n)])
        if report:
            report(f"{n} places: appearance index ({n * keyframes:,} keyframes)")
        t = time.perf_counter()
        index = synthetic_index(int(n) * keyframes, vocabulary, words, rng)
        build_s = time.perf_counter() - t
        scans = [[_query_bag(vocabulary, words, rng) for _ in range(query_keyframes)]
                 for _ in range(queries)]  # fmt: skip
        scan_query(index, scans[0], keyframes)  # warm up
        times = []
        for bags in scans:
            t = time.perf_counter()
            scan_query(index, bags, keyframes)
            times.append(time.perf_counter() - t)
        row: dict[str, Any] = {
            "places": int(n),
            "postings": len(index.image),
            "index_bytes": index.nbytes,
            "build_s": round(build_s, 3),
            "p50_ms": round(float(np.percentile(times, 50)) * 1e3, 3),
            "p99_ms": round(float(np.percentile(times, 99)) * 1e3, 3),
        }
        m = min(reference_images, index.n_images)
        if m:
            w, v = scans[0][0]
            ref, ref_s = _reference_scores(index, m, w, v)
            fast = index.scores(w, v)[:m]
            # the whole query: every keyframe against every image
            ref_query_s = ref_s * (index.n_images / m) * query_keyframes
            row["reference_p50_ms"] = round(ref_query_s * 1e3, 1)
            row["reference_max_abs_diff"] = float(np.max(np.abs(ref - fast), initial=0.0))
            row["speedup_vs_reference"] = round(ref_query_s * 1e3 / max(row["p50_ms"], 1e-9), 1)
        rows.append(row)
        del index
    return {
        "keyframes_per_place": keyframes,
        "query_keyframes": query_keyframes,
        "vocabulary": vocabulary,
        "words_per_keyframe": words,
        "results": rows,
    }
