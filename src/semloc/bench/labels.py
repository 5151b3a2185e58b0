"""``semloc bench labels``: how much the CRF and the size prior improve fused labels.

On rendered scans (``semloc sim --render``) segmented by the simulated segmenter, each
scan is fused once; then for each variant -- fusion alone, the CRF, the size prior, both
-- the regularised labels are written (fused.ply) and measured as ``semloc demo`` measures
the segmentation gain (:func:`semloc.evaluate.endtoend.scan_segmentation`: fused labels
rendered back into every third frame against the ground-truth label image), and the
dataset is evaluated leave-one-out with the default decision
(:func:`semloc.evaluate.run.evaluate_dataset`). The scans are left with the fusion-alone
outputs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

VARIANTS: dict[str, tuple[bool, bool]] = {
    "fusion": (False, False),
    "crf": (True, False),
    "size_prior": (False, True),
    "crf+size_prior": (True, True),
}


def prepare(
    data: Path,
    *,
    rooms: int,
    scans: int,
    frames: int,
    seed: int,
    report: Callable[[str], None],
) -> list[Path]:
    """The scan folders of ``data``: rendered there first when it holds none, segmented
    by the simulated segmenter where semantics/ is missing."""
    from ..io.scan import find_scans
    from ..segment.base import SegmentOptions
    from ..segment.run import segment_scan

    found = find_scans(data) if data.is_dir() else []
    if not found:
        from ..sim.config import SimConfig
        from ..sim.rgbd import generate_rgbd_dataset

        report(f"rendering {rooms} rooms x {scans} scans x {frames} frames into {data}")
        config = SimConfig(rooms=rooms, scans=scans, seed=seed, render=True, frames=frames)
        generate_rgbd_dataset(data, config.validate())
        found = find_scans(data)
    for s in found:
        segment_scan(s, "sim", SegmentOptions(seed=seed))
    return list(found)


def run(
    data: Path | None = None,
    *,
    rooms: int = 4,
    scans: int = 2,
    frames: int = 30,
    seed: int = 7,
    variants: tuple[str, ...] = tuple(VARIANTS),
    downstream: bool = True,
    crf_config=None,
    size_config=None,
    report: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """The benchmark document (module docstring). data: a folder of rendered scans (or
    where to render them; None: a temporary folder)."""
    import tempfile

    from ..evaluate.endtoend import scan_segmentation, segmentation_summary
    from ..evaluate.protocol import METHODS
    from ..evaluate.run import evaluate_dataset
    from ..pipeline import fuse_scan_arrays, regularise_fused, write_fused
    from ..regularise import SizePriorConfig

    tmp = None
    if data is None:
        tmp = tempfile.TemporaryDirectory(prefix="semloc-bench-labels-")
        data = Path(tmp.name)
    try:
        dirs = prepare(data, rooms=rooms, scans=scans, frames=frames, seed=seed, report=report)
        t = time.perf_counter()
        fused = [fuse_scan_arrays(s) for s in dirs]
        fusion_s = time.perf_counter() - t
        report(f"fused {len(dirs)} scans in {fusion_s:.1f} s")
        out: dict[str, Any] = {
            "data": str(data) if tmp is None else "(temporary)",
            "scans": len(dirs),
            "points": int(sum(len(f.cloud) for f in fused)),
            "fusion_seconds": round(fusion_s, 3),
            "size_prior_config": (size_config or SizePriorConfig()).to_json(),
            "variants": {},
        }
        for name in variants:
            crf, size = VARIANTS[name]
            t = time.perf_counter()
            results = [
                regularise_fused(f, crf, size, crf_config=crf_config, size_config=size_config)
                for f in fused
            ]
            seconds = time.perf_counter() - t
            n = 38
            cm_s, cm_f = np.zeros((n, n), np.int64), np.zeros((n, n), np.int64)
            changed = 0
            for f, (probs, _) in zip(fused, results):
                write_fused(f, probs)
                a, b = scan_segmentation(f.scan)
                cm_s += a
                cm_f += b
                seen = f.counts > 0
                changed += int((probs[seen].argmax(1) != f.probs[seen].argmax(1)).sum())
            seg = segmentation_summary(cm_s, cm_f)
            entry: dict[str, Any] = {
                "fused_miou": seg["fused_miou"],
                "fused_accuracy": seg["fused_accuracy"],
                "seconds": round(seconds, 3),
                "points_relabelled": changed,
            }
            out.setdefault("single_frame_miou", seg["single_frame_miou"])
            if downstream:
                _, summary, _, _ = evaluate_dataset(data, {"default": METHODS["default"]})
                d = summary["descriptors"]["default"]
                entry["default_correct"] = d["correct"]
                entry["default_accuracy"] = d["accuracy"]
                entry["queries"] = summary["queries"]
            out["variants"][name] = entry
            report(f"{name}: {entry}")
        base = out["variants"].get("fusion")
        if base is not None:
            for entry in out["variants"].values():
                gain = entry["fused_miou"] - base["fused_miou"]
                entry["miou_gain_points"] = round(100 * gain, 2)
        for f in fused:
            write_fused(f)
        return out
    finally:
        if tmp is not None:
            tmp.cleanup()


def cross_view_agreement(scan_dir: Path, frame_step: int = 3) -> dict[str, Any]:
    """How often a frame's own label agrees with the fused one, for a scan without ground
    truth: the fused labels (fused.ply) are rendered into every ``frame_step``-th frame
    (:func:`semloc.evaluate.endtoend.fused_label_image`, depth-confirmed when depth/ is
    there) and compared with the argmax of the frame's map on the pixels a fused label
    lands on. Returns {"agreement", "pixels", "histogram": share of the observed points
    per label name, largest first}."""
    from ..evaluate.endtoend import fused_label_image
    from ..io.images import read_depth
    from ..io.ply import read_ply
    from ..io.poses import read_tum_poses
    from ..io.scan import read_scan_info
    from ..io.semantics import read_probs
    from ..labels import SUNRGBD37

    scan = Path(scan_dir)
    info = read_scan_info(scan)
    intr = info.intrinsics or {}
    K = (intr["fx"], intr["fy"], intr["cx"], intr["cy"])
    image_size = (int(intr["width"]), int(intr["height"]))
    poses = read_tum_poses(scan / "poses.txt")
    sems = sorted((scan / "semantics").glob("*.npz"))
    depths = sorted((scan / "depth").glob("*.png")) if (scan / "depth").is_dir() else []
    fused = read_ply(scan / "fused.ply")
    labels = fused.properties["label"].astype(np.int64)
    agree = total = 0
    for k in range(0, min(len(poses), len(sems)), frame_step):
        probs = read_probs(sems[k])
        h, w = probs.shape[:2]
        single = probs.argmax(axis=2).astype(np.int64) + 1
        depth = read_depth(depths[k], info.depth_scale) if len(depths) == len(poses) else None
        mine = fused_label_image(fused.points, labels, poses[k], K, image_size, (w, h), depth)
        where = mine > 0
        agree += int((single[where] == mine[where]).sum())
        total += int(where.sum())
    seen = labels[labels > 0]
    counts = np.bincount(seen, minlength=len(SUNRGBD37) + 1)
    order = np.argsort(-counts[1:], kind="stable")
    hist = {SUNRGBD37[i]: round(counts[i + 1] / max(1, len(seen)), 4) for i in order
            if counts[i + 1] > 0}  # fmt: skip
    return {"agreement": round(agree / total, 4) if total else None, "pixels": total,
            "histogram": hist}  # fmt: skip


def run_real(
    scan_dir: Path,
    *,
    variants: tuple[str, ...] = tuple(VARIANTS),
    crf_config=None,
    size_config=None,
    report: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """The variants on a segmented scan without ground truth (a real model's semantics/):
    seconds, cross-view agreement and label histogram of each
    (:func:`cross_view_agreement`). The scan is left with the fusion-alone outputs."""
    from ..pipeline import fuse_scan_arrays, regularise_fused, write_fused

    t = time.perf_counter()
    fused = fuse_scan_arrays(scan_dir)
    out: dict[str, Any] = {
        "scan": fused.facts["scan"],
        "points": len(fused.cloud),
        "points_observed": int((fused.counts > 0).sum()),
        "fusion_seconds": round(time.perf_counter() - t, 3),
        "variants": {},
    }
    for name in variants:
        crf, size = VARIANTS[name]
        t = time.perf_counter()
        probs, _ = regularise_fused(
            fused, crf, size, crf_config=crf_config, size_config=size_config
        )
        seconds = time.perf_counter() - t
        write_fused(fused, probs)
        entry = {"seconds": round(seconds, 3), **cross_view_agreement(fused.scan)}
        seen = fused.counts > 0
        entry["points_relabelled"] = int(
            (probs[seen].argmax(1) != fused.probs[seen].argmax(1)).sum()
        )
        out["variants"][name] = entry
        report(f"{name}: agreement {entry['agreement']}, {seconds:.1f} s")
    write_fused(fused)
    return out
