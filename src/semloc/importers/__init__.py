"""Importers: other RGB-D layouts (TUM RGB-D, ScanNet, 3RScan, RTAB-Map exports) -> scan folders.

``get_importer("tum").run(src, out, voxel=0.02, stride=1)`` returns an
:class:`ImportSummary`. New importers subclass :class:`Importer` and register with
:func:`register_importer`; the CLI lists whatever is registered.
"""

from __future__ import annotations

from .base import Importer, ImportSummary, get_importer, importer_names, register_importer

__all__ = [
    "ImportSummary",
    "Importer",
    "get_importer",
    "importer_names",
    "register_importer",
]


def _load_builtin() -> None:
    """Import the built-in importer modules so they register themselves."""
    from . import rosbag, rscan, rtabmap, rtabmap_db, scannet, tum  # noqa: F401
