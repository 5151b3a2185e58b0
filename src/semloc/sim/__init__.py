"""Simulated labelled indoor rooms, each rescanned several times, as scan folders.

Pure core (arrays in, arrays out): :mod:`~semloc.sim.catalog` (what rooms hold),
:mod:`~semloc.sim.scene` (placing objects: :func:`make_room`, :func:`make_twin`,
:func:`perturb_room`), :mod:`~semloc.sim.scan` (points on surfaces with a real scan's
flaws: :func:`scan_room`). :mod:`~semloc.sim.dataset` ties them together
(:func:`simulate` in memory, :func:`generate_dataset` to disk) from one
:class:`SimConfig`. Rendered RGB-D scans: :mod:`~semloc.sim.render` (the renderer),
:mod:`~semloc.sim.lighting`, :mod:`~semloc.sim.sensor` (depth noise and holes),
:mod:`~semloc.sim.trajectory` (hand-held camera paths), tied together by
:mod:`~semloc.sim.rgbd` (:func:`generate_rgbd_dataset`). One long trajectory through
connected rooms with drifting odometry: :mod:`~semloc.sim.sequence`
(:func:`generate_sequence`, :class:`SequenceConfig`); partial scans:
:mod:`~semloc.sim.partial`.
"""

from .config import SimConfig
from .dataset import RoomPlan, SimScan, generate_dataset, plan_dataset, simulate
from .rgbd import RgbdScan, generate_rgbd_dataset, plan_rgbd
from .scan import ScanArrays, ScanParams, draw_scan_params, render_scan, scan_room
from .scene import Room, RoomChanges, SceneObject, make_room, make_twin, perturb_room
from .sequence import DriftConfig, SequenceConfig, generate_sequence

__all__ = [
    "DriftConfig",
    "RgbdScan",
    "Room",
    "RoomChanges",
    "RoomPlan",
    "ScanArrays",
    "ScanParams",
    "SceneObject",
    "SequenceConfig",
    "SimConfig",
    "SimScan",
    "draw_scan_params",
    "generate_dataset",
    "generate_rgbd_dataset",
    "generate_sequence",
    "make_room",
    "make_twin",
    "perturb_room",
    "plan_dataset",
    "plan_rgbd",
    "render_scan",
    "scan_room",
    "simulate",
]
