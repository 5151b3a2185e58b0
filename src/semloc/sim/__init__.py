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

Names are imported on first use (the command line reads only the configs).
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "SimConfig": "semloc.sim.config",
    "RoomPlan": "semloc.sim.dataset",
    "SimScan": "semloc.sim.dataset",
    "generate_dataset": "semloc.sim.dataset",
    "plan_dataset": "semloc.sim.dataset",
    "simulate": "semloc.sim.dataset",
    "RgbdScan": "semloc.sim.rgbd",
    "generate_rgbd_dataset": "semloc.sim.rgbd",
    "plan_rgbd": "semloc.sim.rgbd",
    "ScanArrays": "semloc.sim.scan",
    "ScanParams": "semloc.sim.scan",
    "draw_scan_params": "semloc.sim.scan",
    "render_scan": "semloc.sim.scan",
    "scan_room": "semloc.sim.scan",
    "Room": "semloc.sim.scene",
    "RoomChanges": "semloc.sim.scene",
    "SceneObject": "semloc.sim.scene",
    "make_room": "semloc.sim.scene",
    "make_twin": "semloc.sim.scene",
    "perturb_room": "semloc.sim.scene",
    "DriftConfig": "semloc.sim.config",
    "SequenceConfig": "semloc.sim.config",
    "generate_sequence": "semloc.sim.sequence",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
