"""What the database adds for one scan folder: its row payload and its content hash.

``semloc db add`` (all scans in one transaction) and ``semloc batch`` (one transaction
per finished scan, the rows built on Dask workers) both build a scan's payload with
:func:`scan_row` / :func:`row_of` and add it with :func:`add_rows`, so that a row is the
same whichever command added it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError
from ..io.poses import check_pose
from ..types import ScanDescription

HASH_FORMAT = "semloc-content/1"
STAGES = ("describe", "fuse", "segment")
_CHUNK = 1 << 20


@dataclass(frozen=True)
class ScanRow:
    """One scan's row payload: its :class:`ScanDescription` (descriptors, objects), its labelled
    cloud (points (N, 3), labels (N,) sunrgbd37 ids, or those encoded as the database
    stores them, see :meth:`encoded`; None: not stored), its pose in a map's frame
    ((4, 4) or None) and the content hash it was built from (None: none)."""

    place: ScanDescription
    cloud: tuple[np.ndarray, np.ndarray] | bytes | None = None
    map_pose: np.ndarray | None = None
    content_hash: str | None = None

    @property
    def scan(self) -> str:
        return self.place.scan

    def encoded(self) -> ScanRow:
        """This row with its cloud reduced and encoded as the database stores it
        (:func:`semloc.database.store.cloud_record`, what the database does with a cloud
        given as arrays): where the row is built (a worker), not by the database's one
        writer, and ~20 KB to send instead of the whole cloud."""
        if self.cloud is None or isinstance(self.cloud, bytes):
            return self
        from .store import cloud_record

        points, labels = self.cloud
        try:
            blob = cloud_record(points, labels)
        except ValueError as exc:
            raise FormatError(f"cannot store its cloud: {exc}", self.scan) from None
        return ScanRow(self.place, blob, self.map_pose, self.content_hash)


def is_rigid(T: Any) -> bool:
    """Whether ``T`` is a (4, 4) rigid pose as :func:`semloc.io.poses.check_pose` has it
    (finite, a rotation with det +1, the last row 0 0 0 1, a translation within 1e6 m),
    orthonormal to 1e-5 (a stored map pose is written by semloc, not typed in)."""
    if not (isinstance(T, np.ndarray) and T.shape == (4, 4)):
        return False
    try:
        check_pose(T, Path("map_pose"), tol=1e-5)
    except FormatError:
        return False
    return True


def map_pose_of(value: Any, scan: str | os.PathLike[str]) -> np.ndarray:
    """scan.json's ``map_pose`` as a rigid (4, 4) pose (:func:`is_rigid`), or a
    FormatError naming it."""
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        T = None
    if not is_rigid(T):
        raise FormatError(
            "map_pose must be a rigid 4x4 pose (a rotation, not a reflection; a translation "
            "within 1e6 m)",
            Path(scan) / "scan.json",
        )
    return T  # type: ignore[return-value]


def input_files(scan_dir: str | os.PathLike[str], stages: str = "describe") -> list[Path]:
    """The files of a scan folder that a row built by ``stages`` depends on, sorted.

    ``describe``: scan.json and the labelled cloud (fused.ply, else cloud.ply; place.json
    when the folder has neither); ``fuse``: scan.json, cloud.ply, poses.txt,
    semantics/*.npz and depth/*; ``segment``: scan.json, cloud.ply, poses.txt, depth/*,
    rgb/*, labels/* and instances/* (what the segmenters read). Files that stages write
    (place.json next to a cloud, fused.ply when fusing, semantics/ when segmenting) are
    not inputs, so running a stage by hand does not change the hash of what it read.
    """
    scan = Path(scan_dir)
    kind = stages.split("+")[0].split(":")[0]
    if kind not in STAGES:
        raise ValueError(f"unknown stages {stages!r}")
    names = ["scan.json"]
    folders: list[str] = []
    if kind == "describe":
        if (scan / "fused.ply").exists():
            names.append("fused.ply")
        elif (scan / "cloud.ply").exists():
            names.append("cloud.ply")
        else:
            names.append("place.json")
    else:
        names += ["cloud.ply", "poses.txt"]
        folders = ["depth"] + (["semantics"] if kind == "fuse" else ["rgb", "labels", "instances"])
    files = [scan / n for n in names if (scan / n).is_file()]
    for f in folders:
        d = scan / f
        if d.is_dir():
            files += [p for p in d.iterdir() if p.is_file() and not p.name.startswith(".")]
    return sorted(files, key=lambda p: p.relative_to(scan).as_posix())


def content_hash(scan_dir: str | os.PathLike[str], stages: str = "describe") -> str:
    """sha256 (hex) of what a scan's row is built from: ``stages`` (e.g. ``describe``,
    ``fuse+describe``, ``segment:MODEL@DIGEST+fuse+describe``) and every file of
    :func:`input_files`, by path relative to the folder, size and bytes. The same
    folder content with the same stages gives the same hash on any machine."""
    scan = Path(scan_dir)
    h = hashlib.sha256(f"{HASH_FORMAT}\0{stages}\0".encode())
    for p in input_files(scan, stages):
        try:
            with open(p, "rb") as fh:
                size = os.fstat(fh.fileno()).st_size
                h.update(f"{p.relative_to(scan).as_posix()}\0{size}\0".encode())
                while block := fh.read(_CHUNK):
                    h.update(block)
        except OSError as exc:
            raise FormatError(f"cannot read ({exc.strerror})", p) from None
    return h.hexdigest()


def file_digest(path: str | os.PathLike[str]) -> str:
    """sha256 (hex) of one file's bytes (a model's, for the hash of a segmented scan)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            while block := fh.read(_CHUNK):
                h.update(block)
    except OSError as exc:
        raise FormatError(f"cannot read ({exc.strerror})", path) from None
    return h.hexdigest()


def row_of(
    scan_dir: str | os.PathLike[str],
    place: ScanDescription,
    cloud: tuple[np.ndarray, np.ndarray] | None,
    content: str | None,
) -> ScanRow:
    """The row of a scan from its place and labelled cloud, with scan.json's map_pose."""
    from ..io.scan import read_scan_info

    pose = read_scan_info(scan_dir).extra.get("map_pose")
    map_pose = None if pose is None else map_pose_of(pose, scan_dir)
    return ScanRow(place, cloud, map_pose, content)


def scan_row(
    scan_dir: str | os.PathLike[str], *, clouds: bool = True, write: bool = True
) -> ScanRow:
    """The row ``semloc db add`` adds for a scan folder: its place (place.json when newer
    than its inputs, else described now, and written back when ``write``), its labelled
    cloud unless not ``clouds``, its map_pose, and its content hash (stages
    ``describe``), hashed before anything is described."""
    from ..pipeline import load_or_describe, scan_cloud

    content = content_hash(scan_dir, "describe")
    place = load_or_describe(scan_dir, write=write)
    cloud = scan_cloud(scan_dir) if clouds else None
    return row_of(scan_dir, place, cloud, content)


def add_rows(database, rows: Sequence[ScanRow], replace: bool = False) -> int:
    """Add ``rows`` to an open :class:`semloc.database.PlaceDatabase` in one transaction
    (places, clouds, map poses, content hashes); returns how many."""
    clouds = {r.scan: r.cloud for r in rows if r.cloud is not None}
    poses = {r.scan: r.map_pose for r in rows if r.map_pose is not None}
    hashes = {r.scan: r.content_hash for r in rows if r.content_hash is not None}
    return database.add(
        [r.place for r in rows], replace=replace, clouds=clouds, map_poses=poses, hashes=hashes
    )
