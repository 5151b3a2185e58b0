"""A small trajectory sequence stitched from rendered room visits (for tests, the bench
and the demo when no trajectory simulator output is at hand).

The rooms are those of :mod:`semloc.sim` (same :class:`~semloc.sim.SimConfig` rooms,
rescans with moved objects, other lightings and viewpoints). Room ``i`` stands at
``x = i * spacing`` in the world; a visit is one rendered scan of a room (its hand-held
trajectory, camera-to-room, placed in the world), and consecutive visits are joined by
a jump (the walk between rooms, unseen: ``gap`` seconds, no frames). The odometry
integrates the true frame-to-frame motion with a yaw bias and random noise per step,
so it drifts as a visual odometry does. The folder is a ``semloc-sequence/1`` with
``groundtruth.txt`` and a ``sim.json`` (docs/loop.md).
"""

from __future__ import annotations

import os
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import rigid, so3_exp


@dataclass(frozen=True)
class StitchConfig:
    """rooms: rooms simulated (3); visits: (room, rescan) pairs in walking order
    (default: rooms 0, 1, 2 once, then 0 and 1 again); frames: frames per visit (30);
    seed: of the rooms and the drift (0); twins: share of twin rooms (0); spacing: metres
    between rooms (15); period: seconds between frames (0.2); gap: seconds between
    visits (10); drift_m: std of the per-step translation noise, metres, plus
    ``drift_rel`` of the step (0.003 + 2%); yaw_bias, yaw_noise: degrees per step
    (0.15, 0.1)."""

    rooms: int = 3
    visits: tuple[tuple[int, int], ...] = ((0, 0), (1, 0), (2, 0), (0, 1), (1, 1))
    frames: int = 30
    seed: int = 0
    twins: float = 0.0
    spacing: float = 15.0
    period: float = 0.2
    gap: float = 10.0
    drift_m: float = 0.003
    drift_rel: float = 0.02
    yaw_bias: float = 0.15
    yaw_noise: float = 0.1


def drifting_odometry(truth: np.ndarray, rng: np.random.Generator, cfg: StitchConfig) -> np.ndarray:
    """(N, 4, 4) odometry from true camera-to-world poses (N, 4, 4): each true step with
    a yaw error about the world's z (bias + noise) and a translation error, integrated
    (the first pose is the true one). Gravity stays aligned."""
    out = [truth[0].copy()]
    for i in range(1, len(truth)):
        step = np.linalg.inv(truth[i - 1]) @ truth[i]
        new = out[-1] @ step
        yaw = np.radians(cfg.yaw_bias + rng.normal(0.0, cfg.yaw_noise))
        Rz = so3_exp(np.array([0.0, 0.0, yaw]))
        sigma = cfg.drift_m + cfg.drift_rel * float(np.linalg.norm(step[:3, 3]))
        # the error turns the step about the previous camera centre, then shifts it
        prev = out[-1][:3, 3]
        new[:3, :3] = Rz @ new[:3, :3]
        new[:3, 3] = prev + Rz @ (new[:3, 3] - prev) + rng.normal(0.0, sigma, 3) * [1, 1, 0.3]
        out.append(new)
    return np.stack(out)


def write_stitched_sequence(
    out: str | os.PathLike[str], config: StitchConfig | None = None, progress=None
) -> Path:
    """Render the visits into the sequence folder ``out`` (module docstring); returns it.
    ``progress(done, total)`` counts frames."""
    from ..io.atomic import write_json
    from ..io.png import FILTER_NONE, write_png
    from ..io.poses import write_tum
    from ..sim import SimConfig
    from ..sim.rgbd import plan_rgbd, render_frames

    cfg = config or StitchConfig()
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError("output folder exists and is not empty", out)
    scans_needed = 1 + max(s for _, s in cfg.visits)
    sim_cfg = SimConfig(
        rooms=cfg.rooms, scans=scans_needed, seed=cfg.seed, twins=cfg.twins, once=0.0,
        render=True, frames=cfg.frames,
    )  # fmt: skip
    plans = {(s.room_index, s.scan_index): s for s in plan_rgbd(sim_cfg)}
    for v in cfg.visits:
        if v not in plans:
            raise InputError(f"visit {v}: no such (room, rescan) in {cfg.rooms} rooms")
    for sub in ("rgb", "depth", "labels", "instances"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    truth, stamps, frame_room, visits = [], [], [], []
    t = 0.0
    k = 0
    total = len(cfg.visits) * cfg.frames
    rooms_doc = {}
    for key in cfg.visits:
        scan = plans[key]
        placement = rigid(np.eye(3), np.array([scan.room_index * cfg.spacing, 0.0, 0.0]))
        true, _, frames, _ = render_frames(scan, sim_cfg)
        first = k
        for pose, fr in zip(true, frames, strict=True):
            stem = f"{k:06d}"
            write_png(out / "rgb" / f"{stem}.png", fr.rgb, level=0, filter_type=FILTER_NONE)
            write_png(out / "depth" / f"{stem}.png", fr.depth, level=0, filter_type=FILTER_NONE)
            write_png(out / "labels" / f"{stem}.png", fr.labels, level=1, strategy=zlib.Z_RLE)
            write_png(out / "instances" / f"{stem}.png", fr.instances, level=1,
                      strategy=zlib.Z_RLE)  # fmt: skip
            truth.append(placement @ pose)
            stamps.append(t)
            frame_room.append(scan.place)
            t += cfg.period
            k += 1
            if progress is not None:
                progress(k, total)
        t += cfg.gap
        rooms_doc[scan.place] = {"id": scan.place, "kind": scan.kind, "twin_of": scan.twin_of}
        visits.append({"room": scan.place, "first": first, "last": k - 1,
                       "lighting": scan.lighting, "direction": scan.viewpoint})  # fmt: skip
    truth_arr = np.stack(truth)
    odo = drifting_odometry(truth_arr, np.random.default_rng([cfg.seed, 99]), cfg)
    stamps_arr = np.asarray(stamps)
    write_tum(out / "poses.txt", stamps_arr, odo, writer="semloc loop (stitched sequence)")
    write_tum(out / "groundtruth.txt", stamps_arr, truth_arr, writer="semloc loop (truth)")
    (out / "timestamps.txt").write_text("".join(f"{s:.6f}\n" for s in stamps_arr))
    revisits = []
    for vi, v in enumerate(visits):
        earlier = [j for j in range(vi) if visits[j]["room"] == v["room"]]
        if earlier:
            revisits.append({"room": v["room"], "visit": vi, "earlier": earlier[-1]})
    doc = asdict(cfg)
    doc["visits"] = [list(v) for v in cfg.visits]
    write_json(
        out / "sim.json",
        {
            "format": "semloc-sim-sequence/1",
            "rooms": list(rooms_doc.values()),
            "frame_room": frame_room,
            "visits": visits,
            "revisits": revisits,
            "config": {"stitched": doc},
        },
    )
    from ..sim.render import Camera

    write_json(
        out / "scan.json",
        {
            "format": "semloc-scan/1",
            "name": out.name or "sequence",
            "label_set": "sunrgbd37",
            "intrinsics": Camera().intrinsics(),
            "depth_scale": 1000.0,
            "up": [0.0, 0.0, 1.0],
            "sequence": {"format": "semloc-sequence/1", "frames": k},
        },
    )
    return out
