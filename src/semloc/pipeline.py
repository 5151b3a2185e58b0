"""Glue that runs stages on scan folders (used by the CLI, evaluation and the demo)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io.place import read_place
from .io.scan import read_scan_info
from .types import ScanDescription


def load_or_describe(scan_dir: str | os.PathLike[str], *, write: bool = True) -> ScanDescription:
    """The place of a scan folder: its place.json when newer than its inputs, else
    ``describe`` runs on the labelled cloud (and writes place.json when ``write``)."""
    scan_dir = Path(scan_dir)
    info = read_scan_info(scan_dir)
    place_path = info.place_path
    sources = [scan_dir / "cloud.ply", scan_dir / "fused.ply", scan_dir / "scan.json"]
    newest = max((p.stat().st_mtime for p in sources if p.exists()), default=0.0)
    if place_path.exists() and place_path.stat().st_mtime >= newest:
        place = read_place(place_path)
        # scan.json is the authority on the scan's name, place id and condition (a copied
        # folder renamed in its scan.json keeps the place.json of the original)
        place.scan, place.place, place.condition = info.name, info.place, info.condition
        return place
    from .describe import describe_scan

    return describe_scan(scan_dir, write=write)


def scan_cloud(scan_dir: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """The labelled cloud of a scan folder (fused.ply, else cloud.ply) as (points (N, 3),
    labels (N,) sunrgbd37 ids), or None when the folder has no labelled cloud (a place
    known from place.json alone)."""
    from .describe import labelled_cloud
    from .io.ply import read_ply

    scan_dir = Path(scan_dir)
    if not (scan_dir / "scan.json").exists():
        return None
    path, label_set = labelled_cloud(scan_dir)
    if not path.exists():
        return None
    cloud = read_ply(path)
    if "label" not in cloud.properties:
        return None
    return cloud.points, sunrgbd37_labels(cloud.properties["label"], label_set)


def sunrgbd37_labels(raw: np.ndarray, label_set: str) -> np.ndarray:
    """(N,) label ids of ``label_set`` as sunrgbd37 ids (ids outside the set: 0)."""
    from .labels import get_label_set

    table = get_label_set(label_set).to_sunrgbd37
    raw = np.asarray(raw).astype(np.int64)
    return table[np.where((raw >= 0) & (raw < len(table)), raw, 0)]


class CloudCache:
    """Labelled clouds of scan folders prepared for ICP, each read once and kept.

    ``get(scan_dir)`` returns the :class:`semloc.matching.icp.LabelledCloud` of
    :func:`scan_cloud`, reduced as the database stores it
    (:func:`semloc.database.prepared_cloud`: a query from a folder sees what a stored
    scan does), or None when the folder has no labelled cloud.
    """

    def __init__(self) -> None:
        self._clouds: dict[Path, object] = {}

    def get(self, scan_dir: str | os.PathLike[str] | None):
        if scan_dir is None:
            return None
        key = Path(scan_dir).resolve()
        if key not in self._clouds:
            from .database import prepared_cloud

            arrays = scan_cloud(key)
            self._clouds[key] = None if arrays is None else prepared_cloud(*arrays)
        return self._clouds[key]


def fuse_scan(
    scan_dir: str | os.PathLike[str],
    config=None,
    *,
    use_depth: bool = True,
    on_frame=None,
    regularise: str | None = None,
    size_prior: bool = False,
    crf_config=None,
    size_config=None,
) -> dict:
    """Fuse a scan folder's semantics/*.npz into its cloud (``semloc fuse``).

    Reads cloud.ply, poses.txt, the intrinsics (and, when given, depth_intrinsics: the
    depth camera's own, used to find each point's depth pixel) of scan.json, semantics/
    (one .npz per pose, in order) and, with ``use_depth``, depth/; writes fused.ply (x y z
    red green blue label confidence) and fused_probs.npy ((N, 37) float16), each
    atomically. config: a :class:`semloc.fusion.FusionConfig`; on_frame(): called after
    each frame. regularise: None or ``"crf"`` (:func:`semloc.regularise.crf_regularise`
    with ``crf_config``); size_prior: then :func:`semloc.regularise.size_prior_weighting`
    with ``size_config``. When either runs, fused_probs.npy and fused.ply hold the
    regularised labels and fused_probs_raw.npy the fusion's own probabilities (else a
    stale fused_probs_raw.npy is removed). Every output is computed before the first is
    written. Returns the summary ``semloc fuse --json`` prints.
    """
    from .errors import InputError

    if regularise not in (None, "none", "crf"):
        raise InputError(f"--regularise must be none or crf, found {regularise!r}")
    from .io.atomic import check_writable

    check_writable(*(Path(scan_dir) / n for n in FUSED_OUTPUTS))  # before the fusion
    fused = fuse_scan_arrays(scan_dir, config, use_depth=use_depth, on_frame=on_frame)
    probs, reg_doc = regularise_fused(
        fused, regularise == "crf", size_prior, crf_config=crf_config, size_config=size_config
    )
    doc = write_fused(fused, probs)
    if reg_doc:
        doc["regularise"] = reg_doc
    return doc


class FusedScan:
    """What :func:`fuse_scan_arrays` returns: ``scan`` (folder), ``cloud`` (the
    :class:`semloc.io.ply.PlyCloud` read), ``probs`` (N, 37) float32 and ``counts`` (N,)
    int32 of the fusion, and ``facts`` (frames used, skipped, depth) for the summary."""

    def __init__(self, scan: Path, cloud, probs, counts, facts: dict) -> None:
        self.scan, self.cloud, self.probs, self.counts, self.facts = (
            scan, cloud, probs, counts, facts
        )  # fmt: skip


def fuse_scan_arrays(
    scan_dir: str | os.PathLike[str],
    config=None,
    *,
    use_depth: bool = True,
    on_frame=None,
    frames=None,
) -> FusedScan:
    """The fusion of :func:`fuse_scan` without writing anything. frames: the per-pose
    (H, W, 37) probabilities in pose order (an iterable, e.g. a segmenter's output as it
    comes, what ``semloc batch --segment`` fuses without writing semantics/), read from
    semantics/*.npz when None."""
    from .errors import FormatError, InputError
    from .fusion import Fuser, FusionConfig
    from .io.images import read_depth
    from .io.ply import read_ply
    from .io.poses import read_tum_poses
    from .io.scan import INTRINSIC_KEYS
    from .io.semantics import read_probs
    from .labels import N_CLASSES

    scan = Path(scan_dir)
    info = read_scan_info(scan)
    intr = info.intrinsics
    if intr is None or any(k not in intr for k in INTRINSIC_KEYS):
        raise FormatError(
            f"intrinsics missing (fuse needs {', '.join(INTRINSIC_KEYS)})", scan / "scan.json"
        )
    width, height = int(intr["width"]), int(intr["height"])
    K = (intr["fx"], intr["fy"], intr["cx"], intr["cy"])
    cloud = read_ply(scan / "cloud.ply")
    poses = read_tum_poses(scan / "poses.txt")
    sem_dir = scan / "semantics"
    if frames is None:
        files = sorted(sem_dir.glob("*.npz")) if sem_dir.is_dir() else []
        if not files:
            raise InputError("no .npz files (run `semloc segment` first)", sem_dir)
        if len(files) != len(poses):
            raise InputError(
                f"{len(files)} .npz files for {len(poses)} poses in poses.txt", sem_dir
            )
        frames = (read_probs(f) for f in files)
    depth_files: list[Path | None] = [None] * len(poses)
    depth_dir = scan / "depth"
    if use_depth and depth_dir.is_dir():
        found = sorted(depth_dir.glob("*.png"))
        if len(found) != len(poses):
            raise InputError(f"{len(found)} .png files for {len(poses)} poses", depth_dir)
        depth_files = list(found)
    dintr = info.depth_intrinsics
    depth_K = None if dintr is None else (dintr["fx"], dintr["fy"], dintr["cx"], dintr["cy"])
    config = config or FusionConfig()
    fuser = Fuser(cloud.points, K, width, height, N_CLASSES, config, depth_K=depth_K)
    n_frames = 0
    for T, probs, d in zip(poses, frames, depth_files):
        n_frames += 1
        depth = None if d is None else read_depth(d, info.depth_scale)
        if depth is not None and dintr is not None:
            size = (int(dintr["width"]), int(dintr["height"]))
            if depth.shape[::-1] != size:
                raise FormatError(
                    f"depth image is {depth.shape[1]}x{depth.shape[0]}, scan.json "
                    f"depth_intrinsics say {size[0]}x{size[1]}",
                    d,
                )
        fuser.add_frame(T, probs, depth)
        if on_frame is not None:
            on_frame()
    if n_frames != len(poses):
        raise InputError(f"{n_frames} segmented frames for {len(poses)} poses in poses.txt", scan)
    probs, counts = fuser.result()
    used_depth = depth_files[0] is not None if depth_files else False
    facts = {
        "scan": info.name,
        "frames_used": fuser.frames_used,
        "frames_skipped": fuser.frames_skipped,
        "depth": used_depth,
        "depth_intrinsics": used_depth and depth_K is not None,
    }
    return FusedScan(scan, cloud, probs, counts, facts)


def regularise_fused(
    fused: FusedScan,
    crf: bool = False,
    size_prior: bool = False,
    *,
    crf_config=None,
    size_config=None,
) -> tuple[np.ndarray, dict]:
    """The fused probabilities after the size prior (``size_prior``) and then the CRF
    (``crf``): ((N, 37) float32, {"crf": facts, "size_prior": facts} of the steps that
    ran, each with its seconds). Neither: ``fused.probs`` itself and {}. The size prior
    goes first: the CRF's output is sharper than fusion's per observation, so the
    dimension weighting applied after it rarely changes a label (measured: +0.08 mIoU
    points over the CRF alone, docs/benchmarks.md), while applied before, the CRF
    spreads it over the segment."""
    import time

    from .regularise import crf_regularise, size_prior_weighting

    probs, doc = fused.probs, {}
    cloud = fused.cloud
    if size_prior:
        t = time.perf_counter()
        probs, facts = size_prior_weighting(cloud.points, probs, fused.counts, size_config)
        doc["size_prior"] = {**facts, "seconds": round(time.perf_counter() - t, 3)}
    if crf:
        t = time.perf_counter()
        normals = None
        if all(k in cloud.properties for k in ("nx", "ny", "nz")):
            normals = np.column_stack([cloud.properties[k] for k in ("nx", "ny", "nz")])
        probs, facts = crf_regularise(
            cloud.points, probs, fused.counts, cloud.colors, normals, crf_config
        )
        doc["crf"] = {**facts, "seconds": round(time.perf_counter() - t, 3)}
    return probs, doc


#: the files ``fuse`` writes into a scan folder
FUSED_OUTPUTS = ("fused_probs_raw.npy", "fused_probs.npy", "fused.ply")


def write_fused(fused: FusedScan, probs: np.ndarray | None = None) -> dict:
    """Write fused.ply and fused_probs.npy from ``probs`` (default: the fusion's own) and,
    when ``probs`` is not the fusion's, fused_probs_raw.npy (else a stale one is removed);
    every file atomically. Returns the summary of :func:`fuse_scan`."""
    from .fusion import labels_from_probs
    from .io.atomic import atomic_open, check_writable
    from .io.ply import write_ply

    scan, cloud, counts = fused.scan, fused.cloud, fused.counts
    # every output writable before the first is written: never one new and one old
    check_writable(*(scan / n for n in FUSED_OUTPUTS))
    probs = fused.probs if probs is None else probs
    labels, conf = labels_from_probs(probs, counts)
    colors = cloud.colors
    if colors is None:
        colors = np.full((len(cloud), 3), 128, dtype=np.uint8)
    raw_path = scan / "fused_probs_raw.npy"
    if probs is not fused.probs:
        with atomic_open(raw_path, "wb") as fh:
            np.save(fh, fused.probs.astype(np.float16))
    elif raw_path.exists():
        raw_path.unlink()
    with atomic_open(scan / "fused_probs.npy", "wb") as fh:
        np.save(fh, probs.astype(np.float16))
    write_ply(scan / "fused.ply", cloud.points, colors, {"label": labels, "confidence": conf})
    seen = counts > 0
    f = fused.facts
    return {
        "scan": f["scan"],
        "points": len(cloud),
        "frames_used": f["frames_used"],
        "frames_skipped": f["frames_skipped"],
        "points_observed": int(seen.sum()),
        "mean_confidence": float(conf[seen].mean()) if seen.any() else 0.0,
        "mean_observations": float(counts[seen].mean()) if seen.any() else 0.0,
        "depth": f["depth"],
        "depth_intrinsics": f["depth_intrinsics"],
    }
