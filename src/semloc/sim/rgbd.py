"""Rendered simulated scans: RGB-D frames along hand-held trajectories, as a SLAM system
would hand them over (``semloc sim OUT --render``).

The rooms, twins, rescans and their changes are those of :mod:`semloc.sim.dataset`
(same :class:`~semloc.sim.config.SimConfig`, same seeds); instead of sampling points on
the surfaces, each scan is rendered frame by frame (:mod:`~semloc.sim.render`), lit
(:mod:`~semloc.sim.lighting`), given a depth sensor's flaws (:mod:`~semloc.sim.sensor`)
along a trajectory (:mod:`~semloc.sim.trajectory`), and its cloud is built the way a
SLAM system builds one: the depth back-projected with the (optionally drifted) poses
and voxel-downsampled, coloured from the images.

A scan folder holds::

    scan.json           condition = the lighting; intrinsics; depth_scale 1000;
                        "sim": truth (pose of the scan frame vs the room, lighting,
                        viewpoint, twin, changes, ...)
    poses.txt           TUM, camera-to-scan-frame (the recorded, possibly drifted poses)
    rgb/NNNNNN.png      8-bit RGB
    depth/NNNNNN.png    16-bit, millimetres (0 = no reading)
    labels/NNNNNN.png   8-bit ground-truth sunrgbd37 ids (0 = nothing)
    instances/NNNNNN.png 16-bit object uid (stable across frames, rescans and twins;
                        0 = wall, floor, ceiling)
    cloud.ply           x y z red green blue label instance gt_label (label = gt_label
                        = the voxel's most frequent true class, sunrgbd37)
    sim_truth.json      per object: class, centre, size, yaw in the scan frame, points

Rescan ``s`` of room ``i`` is lit by ``conditions[(s + a_i) % n]`` and walked by
``viewpoints[(s + b_i) % m]``, with offsets ``a_i``, ``b_i`` drawn from
``default_rng([seed, i, 0, 1])``. The trajectory (and drift) draws from
``default_rng([seed, i, s + 1, 1])``, the lighting from ``[seed, i, s + 1, 2]``, the
sensor noise from ``[seed, i, s + 1, 3]``, so a scan re-lit differently keeps its path.
Same config, same bytes.
"""

from __future__ import annotations

import logging
import os
import shutil
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry.camera import backproject
from ..geometry.voxels import VoxelGrid
from ..io.atomic import write_json
from ..io.ply import write_ply
from ..io.png import FILTER_NONE, write_png
from ..io.poses import write_tum
from ..io.scan import ScanInfo, write_scan_info
from ..types import Frame
from .config import SimConfig
from .dataset import (
    MANIFEST,
    TRUTH,
    SimScan,
    check_out_dir,
    manifest,
    partial_cut,
    plan_dataset,
    room_scans,
)
from .lighting import make_lighting, shade, tone_lut
from .partial import FloorCut
from .render import Camera, geometry, render
from .scan import ScanParams, random_pose
from .scene import Room, RoomChanges
from .sensor import DepthModel, NoiseBank, sense_depth
from .trajectory import drift, trajectory

log = logging.getLogger(__name__)

FRAME_DIRS = ("rgb", "depth", "labels", "instances")
DERIVED = ("fused.ply", "fused_probs.npy", "place.json")  # removed when re-rendering
FRAME_PERIOD = 0.2  # seconds between recorded frames (keyframes of a hand-held walk)


@dataclass
class RgbdScan:
    """One rendered scan before rendering: which room, changes, lighting, viewpoint.

    ``pose`` (4, 4) float64 takes room coordinates into the scan frame (``p_scan =
    pose @ p_room``), as for point-sampled scans. ``twin`` is True when the room is
    one of a twin pair (either side).
    """

    name: str
    place: str
    kind: str
    room: Room
    changes: RoomChanges
    pose: np.ndarray
    lighting: str
    viewpoint: str
    twin: bool
    twin_of: str | None
    new_place: bool
    room_index: int
    scan_index: int
    seed: int
    cut: FloorCut | None = None  # with ``partial``: only this part of the room reads depth


def plan_rgbd(config: SimConfig) -> Iterator[RgbdScan]:
    """Every scan of ``config``'s dataset, described but not rendered (rooms generated)."""
    config = config.validate()
    plans = plan_dataset(config)
    paired = {p.twin_of for p in plans if p.twin_of} | {p.place for p in plans if p.twin_of}
    for plan, s, name, rng, room, changes in room_scans(config, plans):
        # each room starts the lighting and viewpoint cycles at its own offset
        off = np.random.default_rng([config.seed, plan.index, 0, 1])
        a = int(off.integers(len(config.conditions)))
        b = int(off.integers(len(config.viewpoints)))
        yield RgbdScan(
            name=name,
            place=plan.place,
            kind=plan.kind,
            room=room,
            changes=changes,
            pose=random_pose(rng, config),
            lighting=config.conditions[(s + a) % len(config.conditions)],
            viewpoint=config.viewpoints[(s + b) % len(config.viewpoints)],
            twin=plan.place in paired,
            twin_of=plan.twin_of,
            new_place=plan.once,
            room_index=plan.index,
            scan_index=s,
            seed=config.seed,
            cut=partial_cut(config, plan.index, s, room),
        )


def render_frames(
    scan: RgbdScan,
    config: SimConfig,
    cam: Camera | None = None,
    model: DepthModel | None = None,
) -> tuple[np.ndarray, np.ndarray, Iterator[Frame], dict[str, Any]]:
    """Render ``scan``: true poses (F, 4, 4) camera-to-room, recorded poses (F, 4, 4)
    camera-to-scan-frame (drifted when ``config.drift``), the frames (lazily), and a
    JSON-ready description of the lighting."""
    cam = cam or Camera()
    model = model or DepthModel()
    key = [config.seed, scan.room_index, scan.scan_index + 1]
    geom = geometry(scan.room)
    rng = np.random.default_rng([*key, 1])
    true = trajectory(scan.room, scan.viewpoint, config.frames, rng)
    recorded = scan.pose @ drift(true, rng, config.drift)
    lighting = make_lighting(scan.lighting, geom, np.random.default_rng([*key, 2]))
    bank = NoiseBank(np.random.default_rng([*key, 3]), cam.height, cam.width)
    lut = tone_lut(lighting)

    def frames() -> Iterator[Frame]:
        for pose in true:
            fr = render(geom, pose, cam)
            rgb = shade(fr, lighting, bank.normal(3), lut)
            depth = sense_depth(fr, bank, model)
            if scan.cut is not None:  # a partial scan: nothing beyond the cut reads depth
                depth[~scan.cut.keep(fr.points[..., :2])] = 0
            yield Frame(pose=pose, rgb=rgb, depth=depth, depth_scale=1000.0,
                        labels=fr.labels, instances=fr.instances)  # fmt: skip

    return true, recorded, frames(), lighting.to_json()


def _save_frame(folder: Path, stem: str, fr: Frame) -> None:
    """The four PNGs of a frame: rgb and depth stored uncompressed (sensor noise leaves
    20-50 % to gain for 8-10x the time), labels and instances with the ``up`` filter and
    run-length coding (a few KB each)."""
    write_png(folder / "rgb" / f"{stem}.png", fr.rgb, level=0, filter_type=FILTER_NONE)
    write_png(folder / "depth" / f"{stem}.png", fr.depth, level=0, filter_type=FILTER_NONE)
    write_png(folder / "labels" / f"{stem}.png", fr.labels, level=1, strategy=zlib.Z_RLE)
    write_png(folder / "instances" / f"{stem}.png", fr.instances, level=1, strategy=zlib.Z_RLE)


def write_rgbd_scan(
    scan: RgbdScan,
    config: SimConfig,
    folder: str | os.PathLike[str],
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Render ``scan`` into the scan folder ``folder`` (layout in the module docs).

    Frame folders left from an earlier run are replaced, and what later stages derived
    from them (semantics/, fused.ply, fused_probs.npy, place.json) removed; scan.json is
    written last.
    ``progress(k)`` is called after each frame with the number of frames written.
    """
    folder = Path(folder)
    cam = Camera()
    model = DepthModel()
    intr = cam.intrinsics()
    folder.mkdir(parents=True, exist_ok=True)
    for sub in FRAME_DIRS:
        shutil.rmtree(folder / sub, ignore_errors=True)
        (folder / sub).mkdir()
    # what later stages derived from an earlier rendering no longer matches the frames
    shutil.rmtree(folder / "semantics", ignore_errors=True)
    for name in DERIVED:
        (folder / name).unlink(missing_ok=True)
    _, recorded, frames, light_doc = render_frames(scan, config, cam, model)
    grid = VoxelGrid(config.voxel)
    st = config.cloud_stride
    # every st-th pixel of every st-th row: a camera whose pixel j is the full one's st*j
    sub_intr = {
        "width": len(range(0, cam.width, st)),
        "height": len(range(0, cam.height, st)),
        "fx": cam.fx / st,
        "fy": cam.fy / st,
        "cx": cam.cx / st,
        "cy": cam.cy / st,
    }
    seen = np.zeros(1 << 16, np.int64)
    for k, fr in enumerate(frames):
        stem = f"{k:06d}"
        _save_frame(folder, stem, fr)
        sub = fr.depth[::st, ::st]
        valid = sub > 0
        rgb = np.ascontiguousarray(fr.rgb[::st, ::st])
        pts, cols = backproject(sub, model.depth_scale, sub_intr, recorded[k], rgb)
        code = fr.instances[::st, ::st][valid].astype(np.int64) * 64 + fr.labels[::st, ::st][valid]
        grid.add(pts, cols, code)
        seen += np.bincount(fr.instances.ravel(), minlength=1 << 16)
        if progress is not None:
            progress(k + 1)
    write_tum(
        folder / "poses.txt",
        np.arange(len(recorded)) * FRAME_PERIOD,
        recorded,
        writer="semloc sim --render",
    )
    pts, cols = grid.result()
    code = grid.labels()
    if len(pts) == 0:
        raise InputError(f"scan {scan.name}: no valid depth in any frame")
    labels = (code % 64).astype(np.uint8)
    instance = (code // 64).astype(np.int32)
    write_ply(
        folder / "cloud.ply",
        pts.astype(np.float32),
        cols,
        {"label": labels, "instance": instance, "gt_label": labels},
    )
    uids = [o.uid for o in scan.room.objects]
    min_pixels = 200
    n_seen = sum(1 for u in uids if seen[u] >= min_pixels)
    coverage = n_seen / len(uids) if uids else 1.0
    sim = SimScan(
        name=scan.name,
        place=scan.place,
        condition=scan.lighting,
        kind=scan.kind,
        points=pts.astype(np.float32),
        colors=cols,
        labels=labels,
        instance=instance,
        gt_labels=labels,
        pose=scan.pose,
        room=scan.room,
        changes=scan.changes,
        params=ScanParams(density=0.0, coverage=coverage, pose=scan.pose),
        room_index=scan.room_index,
        scan_index=scan.scan_index,
        seed=scan.seed,
        twin_of=scan.twin_of,
        new_place=scan.new_place,
        extra={
            "cut": "trajectory",
            "density": 0.0,
            "noise": 0.0,
            "lighting": scan.lighting,
            "viewpoint": scan.viewpoint,
            "twin": scan.twin,
            "frames": len(recorded),
            "objects_seen": n_seen,
            "drift": config.drift,
            "voxel": config.voxel,
            **({"partial": scan.cut.to_json()} if scan.cut is not None else {}),
            "render": {
                "lighting": light_doc,
                "depth_model": asdict(model),
                "seen_pixels_min": min_pixels,
            },
        },
    )
    write_json(folder / TRUTH, sim.truth())
    write_scan_info(
        ScanInfo(
            path=folder,
            name=scan.name,
            place=scan.place,
            condition=scan.lighting,
            label_set="sunrgbd37",
            intrinsics=intr,
            depth_scale=model.depth_scale,
            extra={"up": [0.0, 0.0, 1.0], "sim": sim.metadata()},  # rooms are z-up
        )
    )
    return folder


def _write_one(args: tuple[RgbdScan, SimConfig, Path]) -> Path:
    scan, config, folder = args
    return write_rgbd_scan(scan, config, folder)


def generate_rgbd_dataset(
    out_dir: str | os.PathLike[str],
    config: SimConfig,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
) -> list[Path]:
    """Render every scan of ``config``'s dataset into ``out_dir/<scan>`` (and
    ``out_dir/sim.json``). ``progress(done, total)`` counts frames. ``workers > 1``
    renders that many scans at once in worker processes (same bytes). Returns the scan
    folders, in order. Raises :class:`InputError` when ``out_dir`` holds other scans.
    """
    config = config.validate()
    out = Path(out_dir)
    plans = plan_dataset(config)
    names = [n for p in plans for n in p.scans]
    check_out_dir(out, names)
    total = len(names) * config.frames
    written: list[Path] = []
    if workers <= 1:
        done = 0
        for scan in plan_rgbd(config):

            def tick(k: int, base: int = done) -> None:
                if progress is not None:
                    progress(base + k, total)

            written.append(write_rgbd_scan(scan, config, out / scan.name, tick))
            done += config.frames
    else:
        from concurrent.futures import ProcessPoolExecutor

        jobs = [(scan, config, out / scan.name) for scan in plan_rgbd(config)]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for k, path in enumerate(pool.map(_write_one, jobs)):
                written.append(path)
                if progress is not None:
                    progress((k + 1) * config.frames, total)
    write_json(out / MANIFEST, {**manifest(config, plans), "render": True})
    return written
