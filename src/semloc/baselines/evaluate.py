"""The baselines leave-one-out, as per-query outcomes of the semantic methods' protocol.

Each baseline answers every scan of a dataset against all the others and its answers
become :class:`semloc.evaluate.protocol.QueryOutcome` records (the same fields, the same
``correct``), so :func:`semloc.evaluate.protocol.summarise` tabulates them with the
semantic methods: overall, by condition, by facet, recall@1.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..evaluate.protocol import Evaluation, QueryOutcome, summarise
from . import BASELINES


@dataclass
class BaselineResult:
    """A baseline's outcomes (one per scan, in order), its parameters (``to_json()``)
    and what it measured on the way (vocabulary size, bytes per place, ...)."""

    outcomes: list[QueryOutcome]
    config: Any
    info: dict[str, Any] = field(default_factory=dict)


def parse_baselines(text: str | None) -> list[str]:
    """``"appearance,geometry"`` -> the names, checked; ``None`` or ``""`` -> []."""
    if not text:
        return []
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in BASELINES]
    if bad:
        raise InputError(f"unknown baseline {bad[0]!r} (choose from {', '.join(BASELINES)})",
                         "--baselines")  # fmt: skip
    return list(dict.fromkeys(names))


def check_inputs(names: Sequence[str], scan_dirs: Sequence[Path]) -> None:
    """Fail before any work when a baseline cannot run: appearance needs OpenCV and every
    scan's rgb/ images."""
    if "appearance" in names:
        from .appearance import _cv2

        _cv2()
        for s in scan_dirs:
            rgb = Path(s) / "rgb"
            if not rgb.is_dir() or not any(rgb.glob("*.png")):
                raise InputError("the appearance baseline needs the scan's rgb/ images", rgb)


def outcome_from_ranking(
    scan: str,
    place: str,
    condition: str | None,
    case: str,
    ranked: Sequence[tuple[str, float]],
    accepted: bool,
    *,
    fraction: float = 0.0,
    facets: dict[str, str] | None = None,
) -> QueryOutcome:
    """A :class:`QueryOutcome` from a ranking of distinct places ``(place, score)``, best
    first (higher scores better), and the decision on its first."""
    if not ranked:
        return QueryOutcome(scan, place, condition, case, None, None, None, False, 1.0, 0.0,
                            0.0, facets=dict(facets or {}))  # fmt: skip
    names = [p for p, _ in ranked]
    s1 = float(ranked[0][1])
    s2 = float(ranked[1][1]) if len(ranked) > 1 else 0.0
    return QueryOutcome(
        scan=scan,
        place=place,
        condition=condition,
        case=case,
        predicted=names[0] if accepted else None,
        best_place=names[0],
        rank=names.index(place) + 1 if place in names else None,
        accepted=bool(accepted),
        ratio=s2 / s1 if s1 > 0 else 1.0,
        margin=s1 - s2,
        best_score=s1,
        fraction=fraction,
        facets=dict(facets or {}),
    )


def _cases(places: Sequence[str]) -> list[str]:
    n = Counter(places)
    return ["revisit" if n[p] > 1 else "new" for p in places]


# -- appearance -------------------------------------------------------------------------


def map_scans(
    fn: Callable[..., Any],
    scan_dirs: Sequence[Path],
    *args: Any,
    client=None,
    on_done: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """``[fn(s, *args) for s in scan_dirs]``: here, one after the other, or with a
    ``distributed.Client`` as one Dask task per scan (whose workers must see the folders
    at the same paths; a task that raised is retried as the batch's are). on_done(done,
    n) reports progress as results arrive. fn must be importable by the workers (a
    module-level function)."""
    n = len(scan_dirs)
    if client is None:
        out = []
        for k, s in enumerate(scan_dirs):
            out.append(fn(s, *args))
            if on_done:
                on_done(k + 1, n)
        return out
    from ..batch.client import DEFAULT_RETRIES, require_dask

    distributed = require_dask()
    futures = {client.submit(fn, s, *args, retries=DEFAULT_RETRIES, pure=False): k
               for k, s in enumerate(scan_dirs)}  # fmt: skip
    results: list[Any] = [None] * n
    for done, f in enumerate(distributed.as_completed(list(futures)), 1):
        results[futures[f]] = f.result()
        f.release()
        if on_done:
            on_done(done, n)
    return results


def run_appearance(
    scan_dirs: Sequence[Path],
    facets: Sequence[dict[str, str]],
    config=None,
    on_step: Callable[[str, int, int], None] | None = None,
    client=None,
) -> BaselineResult:
    """ORB bag-of-words retrieval (:mod:`semloc.baselines.appearance`) leave-one-out.
    client: a ``distributed.Client`` that extracts each scan's features as a Dask task
    (the vocabularies and queries then run here)."""
    from .appearance import AppearanceConfig, _cv2, leave_one_out, scan_features

    config = config or AppearanceConfig()
    _cv2()  # fail early, naming the extra
    feats = map_scans(
        scan_features, scan_dirs, config, client=client,
        on_done=(lambda k, n: on_step("appearance: features", k, n)) if on_step else None,
    )  # fmt: skip
    decisions, info = leave_one_out(
        feats, config,
        on_query=(lambda i: on_step("appearance: queries", i + 1, len(feats))) if on_step
        else None,
    )  # fmt: skip
    cases = _cases([f.place for f in feats])
    outs = []
    for i, (f, d) in enumerate(zip(feats, decisions)):
        frac = d.inliers / d.matches if d.matches > 0 and d.inliers >= 0 else 0.0
        outs.append(
            outcome_from_ranking(
                f.name,
                f.place,
                f.condition,
                cases[i],
                d.place_scores,
                d.accepted,
                fraction=frac,
                facets=facets[i],
            )
        )
    info["keyframes_per_scan"] = round(float(np.mean([len(f.keyframes) for f in feats])), 2)
    info["features_per_keyframe"] = round(
        float(np.mean([len(k.descriptors) for f in feats for k in f.keyframes] or [0])), 1
    )
    info["bytes_per_place"] = info.pop("bytes_per_scan")
    return BaselineResult(outs, config, info)


# -- geometry (scan context) ------------------------------------------------------------


def geometry_descriptor(scan_dir: str | os.PathLike[str], config):
    """(scan info, (rings, sectors) Scan Context of the scan's cloud.ply): one scan's
    work of the geometry baseline."""
    from ..io.ply import read_ply
    from ..io.scan import read_scan_info
    from .scancontext import scan_context

    info = read_scan_info(scan_dir)
    cloud = read_ply(Path(scan_dir) / "cloud.ply")
    return info, scan_context(cloud.points, info.up, config)


def run_geometry(
    scan_dirs: Sequence[Path], facets: Sequence[dict[str, str]], config=None, client=None
) -> BaselineResult:
    """Scan Context of each scan's registered cloud (cloud.ply), leave-one-out.
    client: a ``distributed.Client`` that computes each scan's descriptor as a Dask task
    (the ranking then runs here)."""
    from .scancontext import ScanContextConfig, rank

    config = config or ScanContextConfig()
    pairs = map_scans(geometry_descriptor, scan_dirs, config, client=client)
    infos = [info for info, _ in pairs]
    descs = [desc for _, desc in pairs]
    places = [i.place or i.name for i in infos]
    cases = _cases(places)
    outs = []
    for i, info in enumerate(infos):
        others = [j for j in range(len(descs)) if j != i]
        d = rank(descs[i], [descs[j] for j in others], config)
        best: dict[str, float] = {}
        for k in np.argsort(d, kind="stable"):
            p = places[others[k]]
            best.setdefault(p, float(d[k]))
        ranked = sorted(best.items(), key=lambda kv: kv[1])
        accepted = False
        if ranked:
            d1 = ranked[0][1]
            d2 = ranked[1][1] if len(ranked) > 1 else 1.0
            accepted = d1 <= config.max_distance and d1 <= config.ratio * d2
        scores = [(p, 1.0 - v) for p, v in ranked]
        outs.append(outcome_from_ranking(info.name, places[i], info.condition, cases[i],
                                         scores, accepted, facets=facets[i]))  # fmt: skip
    nbytes = config.rings * config.sectors * 4 + config.rings * 4
    return BaselineResult(outs, config, {"bytes_per_place": nbytes})


# -- oracle -----------------------------------------------------------------------------


class TruthClouds:
    """clouds(i): the ICP-ready cloud of ``scan_dirs[i]`` with its ground-truth labels
    (picklable: a worker reads what it needs)."""

    def __init__(self, scan_dirs: Sequence[Path]) -> None:
        self.scan_dirs = [Path(s) for s in scan_dirs]
        self._cache: dict[int, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {"scan_dirs": self.scan_dirs, "_cache": {}}

    def __call__(self, i: int):
        if i not in self._cache:
            from ..matching.icp import IcpConfig, LabelledCloud

            pts, labels, _, _ = truth_cloud(self.scan_dirs[i])
            self._cache[i] = LabelledCloud(pts, labels, IcpConfig().voxel)
        return self._cache[i]


def truth_cloud(scan_dir: str | os.PathLike[str]):
    """(points (N, 3), sunrgbd37 labels (N,), colours (N, 3) or None, label set) of a
    scan's cloud.ply with its ground-truth labels: the ``gt_label`` property (rendered
    scans), else ``label`` when the scan is simulated (its labels are the truth). None
    when it has none."""
    from ..io.ply import read_ply
    from ..io.scan import read_scan_info
    from ..labels import get_label_set

    scan = Path(scan_dir)
    info = read_scan_info(scan)
    cloud = read_ply(scan / "cloud.ply")
    if "gt_label" in cloud.properties:
        raw = cloud.properties["gt_label"]
    elif "label" in cloud.properties and isinstance(info.extra.get("sim"), dict):
        raw = cloud.properties["label"]
    else:
        raise InputError("no ground-truth labels (gt_label) for the oracle", scan / "cloud.ply")
    table = get_label_set(info.label_set).to_sunrgbd37
    raw = raw.astype(np.int64)
    labels = table[np.where((raw >= 0) & (raw < len(table)), raw, 0)]
    return cloud.points, labels, cloud.colors, info


def truth_place(scan_dir: str | os.PathLike[str]):
    """The place described from a scan's ground-truth labels (:func:`truth_cloud`): one
    scan's work of the oracle baseline before its queries."""
    from ..describe import describe_cloud

    pts, labels, colors, info = truth_cloud(scan_dir)
    place, _ = describe_cloud(pts, labels, "sunrgbd37", scan=info.name, place=info.place,
                              condition=info.condition, colors=colors, up=info.up)  # fmt: skip
    return place


def run_oracle(
    scan_dirs: Sequence[Path],
    facets: Sequence[dict[str, str]],
    truth_poses: Sequence[np.ndarray | None] | None = None,
    workers: int = 1,
    on_step: Callable[[str, int, int], None] | None = None,
    client=None,
) -> BaselineResult:
    """The default decision on places described from the ground-truth labels, with the
    truth-labelled clouds for registration. client: a ``distributed.Client`` that runs
    each scan's description and each leave-one-out query as Dask tasks (as ``evaluate
    --scheduler`` runs the semantic methods' queries)."""
    from ..evaluate.protocol import evaluate_places
    from ..matching.config import DEFAULT

    places = map_scans(
        truth_place, scan_dirs, client=client,
        on_done=(lambda k, n: on_step("oracle: describe", k, n)) if on_step else None,
    )  # fmt: skip
    ev = evaluate_places(
        places,
        {"oracle": DEFAULT},
        clouds=TruthClouds(scan_dirs),
        truth_poses=truth_poses,
        facets=facets,
        workers=workers,
        client=client,
        on_query=(lambda i: on_step("oracle: queries", i + 1, len(places))) if on_step else None,
    )
    return BaselineResult(ev.outcomes["oracle"], DEFAULT, {})


# -- all of them ------------------------------------------------------------------------


def run_baselines(
    names: Sequence[str],
    scan_dirs: Sequence[Path],
    *,
    workers: int = 1,
    on_step: Callable[[str, int, int], None] | None = None,
    client=None,
) -> dict[str, BaselineResult]:
    """The named baselines (``appearance``, ``geometry``, ``oracle``) on ``scan_dirs``.
    client: a ``distributed.Client`` (``evaluate --scheduler``) that runs the per-scan
    work and the oracle's queries as Dask tasks; the results are the same."""
    from ..evaluate.run import scan_facets, truth_poses

    facets = scan_facets(scan_dirs)
    out: dict[str, BaselineResult] = {}
    for name in names:
        if name == "appearance":
            out[name] = run_appearance(scan_dirs, facets, on_step=on_step, client=client)
        elif name == "geometry":
            out[name] = run_geometry(scan_dirs, facets, client=client)
        elif name == "oracle":
            out[name] = run_oracle(scan_dirs, facets, truth_poses(scan_dirs), workers, on_step,
                                   client=client)  # fmt: skip
        else:
            raise InputError(f"unknown baseline {name!r}", "--baselines")
    return out


def add_to_summary(summary: dict[str, Any], results: dict[str, BaselineResult]) -> None:
    """Add each baseline's entry to ``summary["descriptors"]`` (the keys
    :func:`~semloc.evaluate.protocol.summarise` gives a method, plus ``baseline``: what
    it measured on the way)."""
    for name, r in results.items():
        entry = summarise(Evaluation(outcomes={name: r.outcomes}, configs={name: r.config}))
        e = entry["descriptors"][name]
        e["baseline"] = r.info
        summary["descriptors"][name] = e
