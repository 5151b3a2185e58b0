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
from ..io.ply import write_ply
from ..io.scan import ScanInfo, write_scan_info
from ..io.text import read_lines

#: pose translations beyond this many metres are not a room's camera path: rejected
MAX_TRANSLATION = 1e6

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
            if out.exists():
                out.rmdir()
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        held.release()
        summary.out = out
        return summary

    def build(self, src: Path, tmp: Path, *, name: str, **options: Any) -> ImportSummary:
        raise NotImplementedError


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

    def release(self) -> None:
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


# ----------------------------------------------------------------- rotations and poses


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in ``qx qy qz qw`` order from rotations ``(..., 3, 3)``.

    Shepperd's method: for each matrix take the branch with the largest of
    (trace, R00, R11, R22), so no division by a small number. The sign is fixed so that
    ``qw >= 0``. Inverse of :func:`semloc.io.poses.quat_to_matrix`.
    """
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    branch = np.argmax(diag, axis=1)
    q = np.empty((len(m), 4))
    for b in range(4):
        sel = branch == b
        if not sel.any():
            continue
        r = m[sel]
        if b == 0:
            s = np.sqrt(np.maximum(tr[sel] + 1.0, 1e-300)) * 2  # s = 4 qw
            q[sel] = np.stack(
                [(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                 (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s], axis=1)  # fmt: skip
        else:
            i = b - 1
            j, k = (i + 1) % 3, (i + 2) % 3
            s = np.sqrt(np.maximum(1.0 + r[:, i, i] - r[:, j, j] - r[:, k, k], 1e-300)) * 2
            qq = np.empty((len(r), 4))
            qq[:, i] = 0.25 * s
            qq[:, j] = (r[:, j, i] + r[:, i, j]) / s
            qq[:, k] = (r[:, k, i] + r[:, i, k]) / s
            qq[:, 3] = (r[:, k, j] - r[:, j, k]) / s
            q[sel] = qq
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.reshape(*shape, 4)


def check_pose(T: np.ndarray, path: Path, where: str = "", tol: float = 1e-3) -> np.ndarray:
    """Validate a 4x4 (or 3x4) camera-to-world matrix; FormatError naming the file."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    prefix = f"{where}: " if where else ""
    if T.shape != (4, 4):
        raise FormatError(f"{prefix}expected a 4x4 matrix, found shape {T.shape}", path)
    if not np.isfinite(T).all():
        raise FormatError(f"{prefix}non-finite value in pose", path)
    if np.abs(T[:3, 3]).max() > MAX_TRANSLATION:
        raise FormatError(
            f"{prefix}pose translation lies beyond {MAX_TRANSLATION:g} m "
            f"({', '.join(f'{v:.4g}' for v in T[:3, 3])})",
            path,
        )
    R = T[:3, :3]
    if np.abs(R).max() > 1 + tol:  # no rotation has such an entry (and R^T R may overflow)
        raise FormatError(
            f"{prefix}pose rotation is not a rotation matrix (entry "
            f"{float(R.flat[np.abs(R).argmax()]):.4g} beyond +-1)",
            path,
        )
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) <= 0:
        raise FormatError(
            f"{prefix}pose rotation is not a rotation matrix (|R^T R - I| = {err:.3g}, "
            f"det = {np.linalg.det(R):.3g})",
            path,
        )
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise FormatError(f"{prefix}last row of a pose must be 0 0 0 1", path)
    return T


def write_tum(
    path: Path, stamps: np.ndarray, poses: np.ndarray, writer: str = "semloc import"
) -> None:
    """Write (P, 4, 4) camera-to-world poses as TUM lines ``t tx ty tz qx qy qz qw``."""
    q = matrix_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    lines = [f"# timestamp tx ty tz qx qy qz qw (camera-to-world), written by {writer}"]
    for t, T, qq in zip(stamps, poses, q):
        vals = [*T[:3, 3], *qq]
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9g}" for v in vals))
    path.write_text("\n".join(lines) + "\n")


def read_matrix_text(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix file (ScanNet pose/intrinsic .txt); FormatError on junk."""
    if not path.is_file():
        raise FormatError("file not found", path)
    vals: list[float] = []
    for lineno, line in read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            row = [float(v) for v in s.split()]
        except ValueError:
            raise FormatError(f"line {lineno}: not a number in {s[:80]!r}", path) from None
        if len(vals) + len(row) > shape[0] * shape[1]:
            raise FormatError(
                f"line {lineno}: more than {shape[0] * shape[1]} numbers "
                f"({shape[0]}x{shape[1]} expected)",
                path,
            )
        vals += row
    if len(vals) != shape[0] * shape[1]:
        raise FormatError(
            f"expected {shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), found {len(vals)}",
            path,
        )
    return np.asarray(vals, dtype=np.float64).reshape(shape)


# ------------------------------------------------------------------------------ images


def load_rgb(path: Path) -> np.ndarray:
    """Decode a colour image to (H, W, 3) uint8; FormatError naming the file."""
    from ..io.images import read_rgb

    return read_rgb(path)


def load_depth(path: Path) -> np.ndarray:
    """Decode a 16-bit depth PNG to (H, W) raw integer values; FormatError naming the file."""
    from ..io.images import open_image

    with open_image(path) as im:
        arr = np.asarray(im)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise FormatError(
            f"expected a single-channel 16-bit depth image, found {arr.dtype} {arr.shape}", path
        )
    return arr


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, decoding it fully so a corrupt file is caught."""
    from ..io.images import open_image

    with open_image(path) as im:
        return im.size


def place_file(src: Path, dst: Path, link: bool) -> None:
    """Copy ``src`` to ``dst`` (or hard-link it when ``link``, falling back to a copy)."""
    if link:
        with contextlib.suppress(OSError):
            os.link(src, dst)
            return
    shutil.copyfile(src, dst)


# ----------------------------------------------------------------- clouds from depth


def backproject(
    depth: np.ndarray,
    depth_scale: float,
    intrinsics: dict[str, float],
    pose: np.ndarray,
    rgb: np.ndarray | None = None,
    depth_intrinsics: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """World points (N, 3) and colours (N, 3) uint8 of every valid depth pixel.

    depth: (H, W) raw values; ``intrinsics`` are those of the colour image (width/height);
    ``depth_intrinsics`` (same keys) those of the depth image when it has its own, else a
    depth image of another size is handled by scaling the colour intrinsics to it. Depth
    and colour share the camera-to-world ``pose``. rgb: (H', W', 3) uint8, sampled at the
    scaled pixel.
    """
    h, w = depth.shape
    if depth_intrinsics is not None:
        fx, fy = float(depth_intrinsics["fx"]), float(depth_intrinsics["fy"])
        cx, cy = float(depth_intrinsics["cx"]), float(depth_intrinsics["cy"])
    else:
        sx = w / float(intrinsics["width"])
        sy = h / float(intrinsics["height"])
        fx, fy = intrinsics["fx"] * sx, intrinsics["fy"] * sy
        cx, cy = (intrinsics["cx"] + 0.5) * sx - 0.5, (intrinsics["cy"] + 0.5) * sy - 0.5
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64) / depth_scale
    pc = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    pw = pc @ pose[:3, :3].T + pose[:3, 3]
    colors = None
    if rgb is not None:
        rh, rw = rgb.shape[:2]
        ru = np.minimum(((u + 0.5) * rw / w).astype(np.int64), rw - 1)
        rv = np.minimum(((v + 0.5) * rh / h).astype(np.int64), rh - 1)
        colors = rgb[rv, ru]
    return pw, colors


_PACK_BITS = 21
_PACK_OFF = 1 << (_PACK_BITS - 1)


def _pack(keys: np.ndarray) -> np.ndarray | None:
    """(N,) int64 keys that sort like the (N, 3) int64 voxel indices ``keys`` sort
    lexicographically, or None when an index is beyond +-2^20 voxels."""
    if len(keys) and (keys.min() < -_PACK_OFF or keys.max() >= _PACK_OFF):
        return None
    k = keys + _PACK_OFF
    return (k[:, 0] << (2 * _PACK_BITS)) | (k[:, 1] << _PACK_BITS) | k[:, 2]


class VoxelGrid:
    """Accumulates points into voxels; :meth:`result` gives one centroid per voxel.

    Colours are averaged the same way; integer ``labels`` given with the points are
    voted on (:meth:`labels`: the most frequent per voxel, ties to the smaller value).
    Vectorised: each batch is reduced with ``np.unique`` on voxel keys (packed into one
    int64 when they fit, which sorts the same way and is much faster), and batches are
    merged when they pile up. ``voxel == 0`` keeps every point.
    """

    def __init__(self, voxel: float, merge_every: int = 2_000_000) -> None:
        self.voxel = voxel
        self.merge_every = merge_every
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._votes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending = 0
        self._packed: bool | None = None

    @staticmethod
    def _reduce(keys, sums, csums, counts):
        if keys.ndim == 1:
            uk, inv = np.unique(keys, return_inverse=True)
        else:
            uk, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        n = len(uk)
        s = np.stack([np.bincount(inv, sums[:, d], n) for d in range(3)], axis=1)
        c = np.stack([np.bincount(inv, csums[:, d], n) for d in range(3)], axis=1)
        k = np.bincount(inv, counts, n)
        return uk, s, c, k

    @staticmethod
    def _reduce_votes(keys, labels, counts):
        """Sum ``counts`` per distinct (key, label), sorted by key then label."""
        order = np.lexsort((labels, keys))
        keys, labels, counts = keys[order], labels[order], counts[order]
        new = np.ones(len(keys), dtype=bool)
        new[1:] = (keys[1:] != keys[:-1]) | (labels[1:] != labels[:-1])
        start = np.flatnonzero(new)
        return keys[start], labels[start], np.add.reduceat(counts, start)

    def _keys(self, points: np.ndarray) -> np.ndarray:
        keys = np.floor(points / self.voxel).astype(np.int64)
        if self._packed is not False:
            packed = _pack(keys)
            if packed is not None:
                self._packed = True
                return packed
            if self._packed:  # earlier batches were packed: unpack them
                self._chunks = [(_unpack(c[0]), *c[1:]) for c in self._chunks]
                self._votes = [(_unpack(v[0]), *v[1:]) for v in self._votes]
            self._packed = False
        return keys

    def add(
        self, points: np.ndarray, colors: np.ndarray | None, labels: np.ndarray | None = None
    ) -> None:
        """Add (N, 3) points with (N, 3) colours (or None) and (N,) integer labels (or
        None; give them with every batch or with none)."""
        if len(points) == 0:
            return
        cols = np.zeros_like(points) if colors is None else colors.astype(np.float64)
        ones = np.ones(len(points))
        if self.voxel > 0:
            keys = self._keys(points)
            self._chunks.append(self._reduce(keys, points, cols, ones))
            if labels is not None:
                if keys.ndim == 2:
                    raise InputError("label voting needs voxel indices within +-2^20")
                lab = np.asarray(labels, dtype=np.int64)
                self._votes.append(self._reduce_votes(keys, lab, np.ones(len(lab), np.int64)))
        else:
            self._chunks.append((np.zeros((len(points), 3), np.int64), points, cols, ones))
            if labels is not None:
                lab = np.asarray(labels, dtype=np.int64)
                self._votes.append((np.zeros(len(lab), np.int64), lab, np.ones(len(lab))))
        self._pending += len(self._chunks[-1][0])
        if self.voxel > 0 and self._pending > self.merge_every:
            self._merge()

    def _merge(self) -> None:
        if len(self._chunks) > 1:
            parts = [np.concatenate(x) for x in zip(*self._chunks)]
            self._chunks = [self._reduce(*parts)]
        if len(self._votes) > 1:
            parts = [np.concatenate(x) for x in zip(*self._votes)]
            self._votes = [self._reduce_votes(*parts)]
        self._pending = len(self._chunks[0][0]) if self._chunks else 0

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._chunks:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        if self.voxel > 0:
            self._merge()
            _, s, c, k = self._chunks[0]
        else:
            s, c, k = (np.concatenate([ch[i] for ch in self._chunks]) for i in (1, 2, 3))
        pts = s / k[:, None]
        cols = np.clip(np.rint(c / k[:, None]), 0, 255).astype(np.uint8)
        return pts, cols

    def labels(self) -> np.ndarray:
        """(M,) int64: per voxel of :meth:`result` (same order), its most voted label."""
        if not self._votes:
            return np.zeros(0, np.int64)
        if self.voxel <= 0:
            return np.concatenate([v[1] for v in self._votes])
        self._merge()
        keys, labels, counts = self._votes[0]
        # per key, the label with the most votes: sort by key, then count descending
        order = np.lexsort((labels, -counts, keys))
        keys, labels = keys[order], labels[order]
        first = np.ones(len(keys), dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        return labels[first]


def _unpack(packed: np.ndarray) -> np.ndarray:
    mask = (1 << _PACK_BITS) - 1
    return (
        np.stack([packed >> (2 * _PACK_BITS), (packed >> _PACK_BITS) & mask, packed & mask], axis=1)
        - _PACK_OFF
    )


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
class Frame:
    """One frame to write: its timestamp, camera-to-world pose, and image files.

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
    frames: list[Frame],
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
            rgb = load_rgb(f.rgb)
            depth = load_depth(f.depth)
            own = f.intrinsics or intrinsics
            grid.add(*backproject(depth, depth_scale, own, f.pose, rgb, depth_intrinsics))
        else:
            image_size(f.rgb)
            if f.depth is not None:
                load_depth(f.depth)
        place_file(f.rgb, rgb_dir / (stem + f.rgb.suffix.lower()), link)
        if have_depth:
            assert f.depth is not None
            dst = tmp / "depth" / (stem + ".png")
            if f.depth.suffix.lower() == ".png":
                place_file(f.depth, dst, link)
            else:
                _write_depth_png(load_depth(f.depth), f.depth, dst)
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
