"""One submap, from its frames: cloud -> fused labels -> place description.

:func:`build_submap` is the core (arrays in, a :class:`BuiltSubmap` out): the depth
frames are back-projected with the odometry poses expressed in the submap's anchor frame
(its first frame: ``inv(P_anchor) @ P_i``) and voxel-downsampled, the per-frame class
probabilities (any segmenter's, see :mod:`semloc.segment`) are fused into that cloud
with :class:`semloc.fusion.Fuser` (depth images as the visibility test, as ``semloc
fuse`` does), and the labelled cloud is described with
:func:`semloc.describe.describe_cloud` (points whose fused probability is below
``DescribeConfig.min_confidence`` count as unlabelled, as in ``semloc describe``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..describe import DescribeConfig, describe_cloud
from ..errors import InputError, check_shape
from ..fusion import FusionConfig
from ..types import Frame, ScanDescription


@dataclass(frozen=True)
class BuildConfig:
    """voxel: voxel of the submap's cloud, metres (0.03); stride: every ``stride``-th
    depth pixel in rows and columns is back-projected (4). Both trade the cloud's density
    for fusion time: the simulator's scan clouds use 0.02 m and every 2nd pixel (about
    230k points for 30 frames, 3x the fusion time), while ICP reduces every cloud to
    0.04 m voxels anyway. fusion, describe: the stages' own configs."""

    voxel: float = 0.03
    stride: int = 4
    fusion: FusionConfig = field(default_factory=FusionConfig)
    describe: DescribeConfig = field(default_factory=DescribeConfig)

    def __post_init__(self) -> None:
        if not self.voxel > 0 or self.stride < 1:
            raise InputError("submap voxel must be > 0 and stride >= 1")


@dataclass
class BuiltSubmap:
    """A described submap. points: (M, 3) in the anchor frame; labels: (M,) sunrgbd37
    ids (argmax of the fused probabilities, 0 unseen); place: its description;
    anchor_pose: (4, 4) odometry pose of the anchor frame; seconds, cpu_seconds: build
    time (wall clock, and CPU time of the process, all threads)."""

    name: str
    first: int
    last: int
    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    confidence: np.ndarray
    place: ScanDescription
    anchor_pose: np.ndarray
    stamps: tuple[float, float]
    seconds: float = 0.0
    cpu_seconds: float = 0.0


def anchor_frame_poses(poses: np.ndarray) -> np.ndarray:
    """(F, 4, 4) poses relative to the first: ``inv(P_0) @ P_i``."""
    poses = np.asarray(poses, dtype=np.float64)
    check_shape("poses", poses, (None, 4, 4))
    return np.linalg.inv(poses[0]) @ poses


def submap_cloud(
    frames: list[Frame], rel: np.ndarray, intrinsics: dict, config: BuildConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) and colours (M, 3) uint8 of the frames' depth back-projected with
    ``rel`` (F, 4, 4), voxel-averaged."""
    from ..geometry.camera import backproject
    from ..geometry.voxels import VoxelGrid

    st = config.stride
    grid = VoxelGrid(config.voxel)
    for fr, T in zip(frames, rel, strict=True):
        depth = fr.depth_metres()
        sub = depth[::st, ::st]
        h, w = depth.shape
        sub_intr = {
            "width": len(range(0, w, st)),
            "height": len(range(0, h, st)),
            "fx": intrinsics["fx"] * w / intrinsics["width"] / st,
            "fy": intrinsics["fy"] * h / intrinsics["height"] / st,
            "cx": ((intrinsics["cx"] + 0.5) * w / intrinsics["width"] - 0.5) / st,
            "cy": ((intrinsics["cy"] + 0.5) * h / intrinsics["height"] - 0.5) / st,
        }
        rgb = None if fr.rgb is None else np.ascontiguousarray(fr.rgb[::st, ::st])
        pts, cols = backproject(sub, 1.0, sub_intr, T, rgb)
        grid.add(pts, cols)
    return grid.result()


def build_submap(
    name: str,
    frames: list[Frame],
    intrinsics: dict,
    config: BuildConfig | None = None,
    *,
    up_world: np.ndarray | None = None,
) -> BuiltSubmap:
    """Cloud, fused labels and description of one submap (module docstring).

    frames: in time order, the first is the anchor; intrinsics: scan.json's (width,
    height, fx, fy, cx, cy) of the colour camera; up_world: (3,) up in the odometry's
    world frame (None: estimated from the floor by describe).
    """
    from ..fusion import Fuser, labels_from_probs
    from ..labels import N_CLASSES

    if not frames:
        raise InputError(f"submap {name}: no frames")
    cfg = config or BuildConfig()
    t0, c0 = time.perf_counter(), time.process_time()
    poses = np.stack([np.asarray(f.pose, dtype=np.float64) for f in frames])
    rel = anchor_frame_poses(poses)
    points, colors = submap_cloud(frames, rel, intrinsics, cfg)
    if len(points) == 0:
        raise InputError(
            f"submap {name}: the depth of its {len(frames)} frame(s) gives no point to fuse "
            "(no valid depth; a longer submap, --submap, gathers more frames)"
        )
    K = (intrinsics["fx"], intrinsics["fy"], intrinsics["cx"], intrinsics["cy"])
    width, height = int(intrinsics["width"]), int(intrinsics["height"])
    fuser = Fuser(points, K, width, height, N_CLASSES, cfg.fusion)
    for fr, T in zip(frames, rel, strict=True):
        fuser.add_frame(T, fr.probs, fr.depth_metres())
    probs, counts = fuser.result()
    labels, conf = labels_from_probs(probs, counts)
    described = labels
    if cfg.describe.min_confidence > 0:
        described = np.where(conf < cfg.describe.min_confidence, 0, labels)
    up = None
    if up_world is not None:
        up = poses[0, :3, :3].T @ np.asarray(up_world, dtype=np.float64)
    place, _ = describe_cloud(
        points,
        described,
        "sunrgbd37",
        cfg.describe,
        scan=name,
        place=name,
        colors=colors,
        up=up,
    )
    return BuiltSubmap(
        name=name,
        first=frames[0].index,
        last=frames[-1].index,
        points=points,
        colors=colors,
        labels=labels.astype(np.int64),
        confidence=conf,
        place=place,
        anchor_pose=poses[0],
        stamps=(float(frames[0].stamp), float(frames[-1].stamp)),
        seconds=time.perf_counter() - t0,
        cpu_seconds=time.process_time() - c0,
    )
