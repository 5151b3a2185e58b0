"""Scan folders, format ``semloc-scan/1``: read ``scan.json`` and validate a whole folder."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, SemlocError
from ..labels import LABEL_SETS
from . import schema
from .atomic import write_json
from .text import read_json, read_lines

SCAN_FORMAT = "semloc-scan/1"
INTRINSIC_KEYS = ("width", "height", "fx", "fy", "cx", "cy")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class ScanInfo:
    """The contents of ``scan.json`` plus the folder it came from."""

    path: Path
    name: str
    place: str | None = None
    condition: str | None = None
    label_set: str = "sunrgbd37"
    intrinsics: dict[str, float] | None = None
    depth_scale: float = 1000.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def cloud_path(self) -> Path:
        return self.path / "cloud.ply"

    @property
    def place_path(self) -> Path:
        return self.path / "place.json"

    @property
    def up(self):
        """(3,) unit vector opposite to gravity in the cloud's frame when scan.json's
        optional ``up`` says so (a gravity-aligned cloud: ``[0, 0, 1]``), else None."""
        import numpy as np

        if "up" not in self.extra:
            return None
        v = np.asarray(self.extra["up"], dtype=np.float64)
        return v / np.linalg.norm(v)

    @property
    def depth_intrinsics(self) -> dict[str, float] | None:
        """The depth camera's ``width height fx fy cx cy`` when scan.json's optional
        ``depth_intrinsics`` gives them (a depth image that is not a scaled copy of the
        colour camera), else None: the colour intrinsics scaled to the depth image."""
        d = self.extra.get("depth_intrinsics")
        return dict(d) if isinstance(d, dict) else None

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"format": SCAN_FORMAT, "name": self.name}
        if self.place is not None:
            doc["place"] = self.place
        if self.condition is not None:
            doc["condition"] = self.condition
        doc["label_set"] = self.label_set
        if self.intrinsics is not None:
            doc["intrinsics"] = self.intrinsics
        doc["depth_scale"] = self.depth_scale
        doc.update(self.extra)
        return doc


def _intrinsics_schema() -> schema.Obj:
    """``width height fx fy cx cy``: a pinhole camera (pixels)."""
    size = schema.Num(1, 100_000, integer=True)
    focal = schema.Num(0, 1e7, lo_open=True)
    centre = schema.Num(0, 1e6, lo_open=True)
    return schema.Obj(
        required={
            "width": size,
            "height": size,
            "fx": focal,
            "fy": focal,
            "cx": centre,
            "cy": centre,
        }
    )


#: scan.json (``semloc-scan/1``); other keys (``sim``, ``source``, ``truth``) are kept
SCAN_SCHEMA = schema.Obj(
    required={"format": schema.Str(choices=(SCAN_FORMAT,)), "name": schema.Str(nonempty=True)},
    optional={
        "place": schema.Optional(schema.Str()),
        "condition": schema.Optional(schema.Str()),
        "label_set": schema.Str(choices=tuple(sorted(LABEL_SETS))),
        "intrinsics": _intrinsics_schema(),
        "depth_intrinsics": _intrinsics_schema(),
        "depth_scale": schema.Num(0, 1e9, lo_open=True),
        "up": schema.NumArray(
            (3,),
            schema.coord(),
            check=schema.not_all_zero,
            what="3 finite numbers, not all zero",
        ),
    },
)


def _intrinsics_problems(field_name: str, intr: Any) -> list[str]:
    """Problems with an ``intrinsics``-like object (empty list if none)."""
    node = schema.Obj(required={field_name: _intrinsics_schema()})
    return schema.problems({field_name: intr}, node)


def _truth_problems(truth: Any) -> list[str]:
    """Problems with scan.json's optional ``truth``: ``{"pose": 4x4 rows, "frame": str}``
    (``p_scan = pose @ p_frame``: the ground-truth pose of the named frame, e.g. a 3RScan
    reference scan, in this scan's coordinates)."""
    if not isinstance(truth, dict):
        return ["field 'truth' must be an object"]
    out = []
    pose = truth.get("pose")
    try:
        T = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        out.append(f"truth.pose must be a 4x4 matrix of finite numbers, found {pose!r}")
    elif not np.allclose(T[3], [0, 0, 0, 1]):
        out.append("truth.pose: last row must be 0 0 0 1")
    if "frame" in truth and not isinstance(truth["frame"], str):
        out.append(f"truth.frame must be a string, found {truth['frame']!r}")
    return out


def _meta_problems(doc: Any) -> list[str]:
    """Every problem with a parsed scan.json document (empty list if none)."""
    return schema.problems(doc, SCAN_SCHEMA)


def _load_json(path: Path) -> Any:
    if not path.exists():
        raise FormatError("scan.json not found (not a scan folder)", path)
    return read_json(path)


def read_scan_info(scan_dir: str | os.PathLike[str]) -> ScanInfo:
    """Read and validate ``scan_dir/scan.json``; :class:`FormatError` on the first problem."""
    scan_dir = Path(scan_dir)
    path = scan_dir / "scan.json"
    if not scan_dir.is_dir():
        raise FormatError("not a folder", scan_dir)
    doc = _load_json(path)
    problems = _meta_problems(doc)
    if problems:
        raise FormatError(schema.summary(problems), path)
    known = {"format", "name", "place", "condition", "label_set", "intrinsics", "depth_scale"}
    return ScanInfo(
        path=scan_dir,
        name=doc["name"],
        place=doc.get("place"),
        condition=doc.get("condition"),
        label_set=doc.get("label_set", "sunrgbd37"),
        intrinsics=doc.get("intrinsics"),
        depth_scale=float(doc.get("depth_scale", 1000.0)),
        extra={k: v for k, v in doc.items() if k not in known},
    )


def write_scan_info(info: ScanInfo) -> None:
    info.path.mkdir(parents=True, exist_ok=True)
    write_json(info.path / "scan.json", info.to_json())


def is_scan_dir(path: Path) -> bool:
    return (path / "scan.json").is_file()


def find_scans(root: str | os.PathLike[str]) -> list[Path]:
    """Every scan folder at or under ``root`` (folders holding scan.json), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FormatError("not a folder", root)
    return sorted(p.parent for p in root.rglob("scan.json"))


@dataclass
class Problem:
    """One problem found by :func:`check_scan`: the file and what is wrong."""

    path: Path
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _depth_size_problems(files: list[Path], intr: dict[str, Any]) -> list[Problem]:
    """Depth images whose size (read from the header only) is not depth_intrinsics'."""
    from .images import open_image

    want = (int(intr["width"]), int(intr["height"]))
    out = []
    for f in files:
        try:
            with open_image(f, load=False) as im:
                size = im.size
        except SemlocError as exc:
            out.append(Problem(f, f"not a readable image ({exc.message})"))
            continue
        if size != want:
            msg = f"depth image is {size[0]}x{size[1]}, depth_intrinsics say {want[0]}x{want[1]}"
            out.append(Problem(f, msg))
    return out


def check_scan(scan_dir: str | os.PathLike[str]) -> list[Problem]:
    """Validate a scan folder and return every problem found (empty list: valid).

    Checks scan.json's fields, that cloud.ply reads with finite coordinates and (when
    present) labels in the label set's range, that poses.txt parses, that rgb/, depth/,
    semantics/ and the simulator's ground-truth labels/ and instances/ hold one file per
    pose, and that place.json (if any) parses.
    """
    from .place import place_problems
    from .ply import read_ply

    scan_dir = Path(scan_dir)
    if not scan_dir.is_dir():
        return [Problem(scan_dir, "not a folder")]
    problems: list[Problem] = []
    meta_path = scan_dir / "scan.json"
    label_set = "sunrgbd37"
    doc: Any = None
    try:
        doc = _load_json(meta_path)
        problems += [Problem(meta_path, m) for m in _meta_problems(doc)]
        if isinstance(doc, dict) and "truth" in doc:
            # reported by check only: readers skip a malformed truth (evaluation has none)
            problems += [Problem(meta_path, m) for m in _truth_problems(doc["truth"])]
        ls = doc.get("label_set", "sunrgbd37") if isinstance(doc, dict) else None
        if isinstance(ls, str) and ls in LABEL_SETS:
            label_set = ls
    except SemlocError as exc:
        problems.append(Problem(meta_path, exc.message))
    depth_intr = doc.get("depth_intrinsics") if isinstance(doc, dict) else None
    if not (isinstance(depth_intr, dict) and not _intrinsics_problems("d", depth_intr)):
        depth_intr = None
    cloud_path = scan_dir / "cloud.ply"
    has_frames = (scan_dir / "rgb").is_dir()
    if cloud_path.exists():
        try:
            cloud = read_ply(cloud_path)
            if "label" in cloud.properties:
                lab = cloud.properties["label"]
                n_cls = LABEL_SETS[label_set].n_classes
                if not np.issubdtype(lab.dtype, np.integer):
                    problems.append(Problem(cloud_path, f"'label' must be integer, is {lab.dtype}"))
                elif lab.min() < 0 or lab.max() > n_cls:
                    problems.append(
                        Problem(
                            cloud_path,
                            f"labels must lie in 0..{n_cls} for {label_set}, "
                            f"found {int(lab.min())}..{int(lab.max())}",
                        )
                    )
            elif not has_frames:
                problems.append(
                    Problem(cloud_path, "no 'label' vertex property and no rgb/ frames to label")
                )
        except SemlocError as exc:
            problems.append(Problem(cloud_path, exc.message))
    elif not has_frames:
        problems.append(Problem(cloud_path, "missing (and no rgb/ frames either)"))
    n_poses = None
    poses_path = scan_dir / "poses.txt"
    if poses_path.exists():
        from .poses import read_tum

        try:
            n_poses = len(read_tum(poses_path))
        except SemlocError as exc:
            problems.append(Problem(poses_path, exc.message))
            # still check the frame counts against the pose lines (bad ones included)
            with contextlib.suppress(SemlocError):
                lines = read_lines(poses_path)
                n_poses = sum(1 for _, s in lines if s.strip() and not s.strip().startswith("#"))
    frame_dirs = (("rgb", None), ("depth", None), ("labels", None), ("instances", None),
                  ("semantics", ".npz"))  # fmt: skip
    for sub, pattern in frame_dirs:
        folder = scan_dir / sub
        if not folder.is_dir():
            continue
        files = sorted(folder.glob("*" + pattern)) if pattern else _images(folder)
        if n_poses is None and not poses_path.exists():
            problems.append(Problem(poses_path, f"missing, but {sub}/ holds frames"))
        elif n_poses is not None and len(files) != n_poses:
            problems.append(Problem(folder, f"{len(files)} files for {n_poses} poses in poses.txt"))
        if sub == "depth" and files and isinstance(depth_intr, dict):
            problems += _depth_size_problems(files, depth_intr)
    place_path = scan_dir / "place.json"
    if place_path.exists():
        problems += [Problem(place_path, m) for m in place_problems(place_path)]
    return problems
