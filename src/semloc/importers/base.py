"""The importer plug-in base, its registry, and the helpers every importer shares.

An importer turns another layout (TUM RGB-D, ScanNet, an RTAB-Map export, ...) into a
``semloc-scan/1`` folder. Subclass :class:`Importer`, set ``name`` and ``options``,
implement :meth:`Importer.build` (it writes into a fresh temporary folder), and decorate
the class with :func:`register_importer`; ``semloc import NAME SRC OUT`` then finds it.
:meth:`Importer.run` builds in a temporary sibling of OUT and renames it to OUT only when
everything succeeded, so a failed import leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..errors import FormatError, InputError
from ..geometry.camera import backproject
from ..geometry.voxels import VoxelGrid
from ..io.images import image_size, read_depth_raw, read_rgb
from ..io.ply import write_ply
from ..io.poses import write_tum
from ..io.scan import ScanInfo, write_scan_info

log = logging.getLogger(__name__)

#: options every importer accepts (the CLI's shared flags)
COMMON_OPTIONS = frozenset({"voxel", "stride", "link", "depth_scale"})


@dataclass
class ImportSummary:
    """What an import wrote: frame and point counts, and the frames it skipped and why."""

    kind: str
    out: Path
    frames: int
    points: int
    skipped: dict[str, int] = field(default_factory=dict)
    label_set: str = "sunrgbd37"
    cloud_source: str = "given"  # "given" or "depth" (back-projected)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "out": str(self.out),
            "frames": self.frames,
            "points": self.points,
            "skipped": int(sum(self.skipped.values())),
            "skipped_by_reason": dict(self.skipped),
            "label_set": self.label_set,
            "cloud": self.cloud_source,
        }


class Importer:
    """Base of every importer. Subclasses implement :meth:`build`."""

    name: ClassVar[str] = ""
    #: importer-specific option names accepted by :meth:`run` besides COMMON_OPTIONS
    options: ClassVar[frozenset[str]] = frozenset()
    #: what SRC is: ``folder``, ``file`` or ``path`` (either)
    source_kind: ClassVar[str] = "folder"

    def run(self, src: Path, out: Path, **options: Any) -> ImportSummary:
        """Import ``src`` into a new scan folder ``out`` (which must not exist or be empty)."""
        src, out = Path(src), Path(out)
        unknown = set(options) - COMMON_OPTIONS - self.options
        if unknown:
            raise InputError(
                f"importer {self.name!r} has no option(s) {', '.join(sorted(unknown))}"
            )
        opts = {k: v for k, v in options.items() if v is not None}
        opts.setdefault("voxel", 0.02)
        opts.setdefault("stride", 1)
        opts.setdefault("link", False)
        if opts["voxel"] < 0:
            raise InputError(f"--voxel must be >= 0, found {opts['voxel']}")
        if opts["stride"] < 1:
            raise InputError(f"--stride must be >= 1, found {opts['stride']}")
        if self.source_kind == "folder" and not src.is_dir():
            raise FormatError("source folder not found", src)
        if self.source_kind == "file" and not src.is_file():
            raise FormatError("source file not found", src)
        if self.source_kind == "path" and not src.exists():
            raise FormatError("source not found", src)
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise InputError("output exists and is not an empty folder", out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".importing", dir=out.parent))
        held = _HeldWarnings()
        try:
            with held:
                summary = self.build(src, tmp, name=out.name, **opts)
            _check_result(tmp, src)
            if out.exists():
                out.rmdir()
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        held.pass_on()
        summary.out = out
        return summary

    def build(self, src: Path, tmp: Path, *, name: str, **options: Any) -> ImportSummary:
        raise NotImplementedError


def _check_result(tmp: Path, src: Path) -> None:
    """The imported scan.json and poses.txt must hold what ``semloc check`` accepts (the
    source's intrinsics, depth scale or poses may be absurd): a FormatError naming the
    source otherwise, and nothing is written."""
    from ..io.poses import read_tum_poses
    from ..io.scan import _load_json, _meta_problems

    problems = _meta_problems(_load_json(tmp / "scan.json"))
    if problems:
        raise FormatError(f"the import would write an invalid scan.json: {problems[0]}", src)
    if (tmp / "poses.txt").is_file():
        try:
            read_tum_poses(tmp / "poses.txt")
        except FormatError as exc:
            raise FormatError(f"the import would write invalid poses: {exc.message}", src) from None


class _HeldWarnings(logging.Handler):
    """Holds the importers' log records while an import runs: they are passed on when
    it succeeds and dropped when it fails, so a failed import says one line (its error)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []
        self.logger = logging.getLogger("semloc.importers")

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> _HeldWarnings:
        self._propagate = self.logger.propagate
        self.logger.addHandler(self)
        self.logger.propagate = False
        return self

    def __exit__(self, *exc: object) -> None:
        self.logger.removeHandler(self)
        self.logger.propagate = self._propagate

    def pass_on(self) -> None:
        """Hand the held records to the logger's parent (not ``release``: that name is
        ``logging.Handler``'s lock release, which ``handle`` calls after every record,
        and overriding it passed each warning on at once)."""
        for record in self.records:
            if self.logger.parent is not None:
                self.logger.parent.handle(record)
        self.records = []


_REGISTRY: dict[str, type[Importer]] = {}


def register_importer(cls: type[Importer]) -> type[Importer]:
    """Class decorator: make ``cls`` available as ``get_importer(cls.name)``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    _REGISTRY[cls.name] = cls
    return cls


def importer_names() -> list[str]:
    from . import _load_builtin

    _load_builtin()
    return sorted(_REGISTRY)


def get_importer(name: str) -> Importer:
    """A fresh importer by name; :class:`InputError` for an unknown name."""
    from . import _load_builtin

    _load_builtin()
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise InputError(
            f"unknown importer {name!r} (known: {', '.join(sorted(_REGISTRY))})"
        ) from None


def place_file(src: Path, dst: Path, link: bool) -> None:
    """Copy ``src`` to ``dst`` (or hard-link it when ``link``, falling back to a copy)."""
    if link:
        with contextlib.suppress(OSError):
            os.link(src, dst)
            return
    shutil.copyfile(src, dst)


# ------------------------------------------------------------------- writing a scan


def _write_depth_png(depth: np.ndarray, src: Path, dst: Path) -> None:
    """Write raw depth values (H, W) as a 16-bit PNG; FormatError if they do not fit."""
    from PIL import Image

    if depth.size and (int(depth.min()) < 0 or int(depth.max()) > 65535):
        raise FormatError("depth values do not fit 16 bits", src)
    Image.fromarray(depth.astype(np.uint16)).save(dst)


def _intr_doc(intr: dict[str, float]) -> dict[str, float]:
    return {
        k: int(intr[k]) if k in ("width", "height") else float(intr[k])
        for k in ("width", "height", "fx", "fy", "cx", "cy")
    }


@dataclass
class FrameFiles:
    """One frame an importer writes: its timestamp, camera-to-world pose and image files
    (paths; a frame in memory is :class:`semloc.types.Frame`).

    intrinsics: this frame's own ``width height fx fy cx cy`` when the source gives
    per-frame calibration (None: the scan's).
    """

    stamp: float
    pose: np.ndarray
    rgb: Path
    depth: Path | None = None
    intrinsics: dict[str, float] | None = None


def write_scan(
    tmp: Path,
    *,
    name: str,
    kind: str,
    frames: list[FrameFiles],
    intrinsics: dict[str, float],
    depth_scale: float,
    cloud: tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]] | None,
    voxel: float,
    link: bool,
    skipped: dict[str, int],
    label_set: str = "sunrgbd37",
    extra: dict[str, Any] | None = None,
    up: list[float] | None = None,
    depth_intrinsics: dict[str, float] | None = None,
    meta: dict[str, Any] | None = None,
) -> ImportSummary:
    """Write frames, poses, cloud and scan.json into ``tmp``.

    up: the cloud's direction opposite to gravity when the source format guarantees one
    (scan.json's ``up``; otherwise describe estimates it from the floor).
    depth_intrinsics: the depth camera's own intrinsics (scan.json ``depth_intrinsics``)
    when the depth image is not a scaled copy of the colour camera.
    meta: further top-level scan.json keys (``place``, ``truth``, ...).

    Depth images that are not PNG (3RScan's 16-bit PGM) are decoded and written as
    16-bit PNG, as the scan folder requires.

    When ``cloud`` is None the cloud is back-projected from the frames' depth images and
    voxel-downsampled (``voxel`` metres; 0 keeps every point).
    """
    if not frames:
        raise InputError("no frames left to import (none matched, or all were skipped)")
    rgb_dir = tmp / "rgb"
    rgb_dir.mkdir()
    have_depth = all(f.depth is not None for f in frames)
    if have_depth:
        (tmp / "depth").mkdir()
    grid = VoxelGrid(voxel) if cloud is None else None
    if grid is not None and not have_depth:
        raise InputError("no cloud given and no depth images to build one from")
    for i, f in enumerate(frames):
        stem = f"{i:06d}"
        if grid is not None:
            assert f.depth is not None
            rgb = read_rgb(f.rgb)
            depth = read_depth_raw(f.depth)
            own = f.intrinsics or intrinsics
            grid.add(*backproject(depth, depth_scale, own, f.pose, rgb, depth_intrinsics))
        else:
            image_size(f.rgb)
            if f.depth is not None:
                read_depth_raw(f.depth)
        place_file(f.rgb, rgb_dir / (stem + f.rgb.suffix.lower()), link)
        if have_depth:
            assert f.depth is not None
            dst = tmp / "depth" / (stem + ".png")
            if f.depth.suffix.lower() == ".png":
                place_file(f.depth, dst, link)
            else:
                _write_depth_png(read_depth_raw(f.depth), f.depth, dst)
    write_tum(
        tmp / "poses.txt",
        np.array([f.stamp for f in frames]),
        np.stack([f.pose for f in frames]),
    )
    if grid is not None:
        pts, cols = grid.result()
        props: dict[str, np.ndarray] = {}
        source = "depth"
        if len(pts) == 0:
            raise InputError("the depth images hold no valid depth: cannot build a cloud")
    else:
        assert cloud is not None
        pts, cols, props = cloud
        source = "given"
    write_ply(tmp / "cloud.ply", pts, cols, props)
    info = ScanInfo(
        path=tmp,
        name=name,
        label_set=label_set,
        intrinsics=intrinsics,
        depth_scale=float(depth_scale),
        extra={"source": {"importer": kind, **(extra or {})}},
    )
    if up is not None:
        info.extra["up"] = [float(v) for v in up]
    if depth_intrinsics is not None:
        info.extra["depth_intrinsics"] = {
            k: int(depth_intrinsics[k]) if k in ("width", "height") else float(depth_intrinsics[k])
            for k in ("width", "height", "fx", "fy", "cx", "cy")
        }
    per_frame = [_intr_doc(f.intrinsics or intrinsics) for f in frames]
    if any(d != _intr_doc(intrinsics) for d in per_frame):
        info.extra["frame_intrinsics"] = per_frame
        log.warning(
            "frames have different intrinsics: scan.json keeps each in frame_intrinsics; "
            "'intrinsics' holds the first frame's"
        )
    for key, value in (meta or {}).items():
        if key in ("place", "condition"):
            setattr(info, key, value)
        else:
            info.extra[key] = value
    write_scan_info(info)
    return ImportSummary(
        kind=kind,
        out=tmp,
        frames=len(frames),
        points=len(pts),
        skipped=skipped,
        label_set=label_set,
        cloud_source=source,
    )
