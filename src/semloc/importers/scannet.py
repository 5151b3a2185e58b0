"""ScanNet importer: a scene folder with the mesh and the exported frames.

Reads ``<scene>_vh_clean_2.ply`` (its vertices, with colours, become cloud.ply),
optional ``<scene>_vh_clean_2.labels.ply`` (vertex ``label``, nyu40 ids -> cloud.ply
``label``, label_set "nyu40"), ``<scene>.txt`` (``axisAlignment = 16 numbers``),
``color/<i>.jpg``, ``depth/<i>.png``, ``pose/<i>.txt`` (4x4 camera-to-world),
``intrinsic/intrinsic_color.txt`` and, when present, ``intrinsic/intrinsic_depth.txt``
(the depth camera's own calibration, scan.json ``depth_intrinsics``; depth is registered
to colour and shares its pose). Frames are ordered by the integer in their name;
frames whose pose holds inf/nan (ScanNet's marker for a lost track) are skipped.

Axis alignment: the 4x4 ``A`` from ``<scene>.txt`` is applied to the cloud points
(``p' = A p``) AND to every pose (``T' = A T``), so the scan is gravity-aligned and the
poses still take camera coordinates to the (now aligned) cloud's coordinates. A scene
without an axisAlignment line (ScanNet's test scenes) is imported unaligned; scan.json
records the matrix used under ``source.axis_alignment``. Depth scale is 1000 (mm).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..io.images import image_size, read_depth_raw
from ..io.ply import read_ply
from ..io.poses import check_pose, read_matrix_text
from ..io.text import read_lines
from ..labels import LABEL_SETS
from .base import FrameFiles, Importer, ImportSummary, register_importer, write_scan


def _by_index(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes:
            m = re.search(r"(\d+)$", p.stem)
            if m:
                out[int(m.group(1))] = p
    return out


def read_axis_alignment(path: Path) -> np.ndarray | None:
    """The axisAlignment matrix of a ScanNet ``<scene>.txt``, or None when absent.

    FormatError naming the file and line for bytes that are not UTF-8, a non-number,
    another count than 16, or a matrix that is not a rigid motion."""
    for lineno, line in read_lines(path):
        key, sep, value = line.partition("=")
        if sep and key.strip() == "axisAlignment":
            try:
                vals = [float(v) for v in value.split()]
            except ValueError:
                raise FormatError(
                    f"line {lineno}: axisAlignment holds a non-number", path
                ) from None
            if len(vals) != 16:
                raise FormatError(
                    f"line {lineno}: axisAlignment needs 16 numbers, found {len(vals)}", path
                )
            return check_pose(np.reshape(vals, (4, 4)), path, f"line {lineno}")
    return None


def _check_intrinsics(intr: dict[str, Any], path: Path) -> None:
    """FormatError naming ``path`` unless fx, fy, cx, cy are positive, finite and in range."""
    from ..io.scan import _intrinsics_problems

    found = _intrinsics_problems("intrinsics", {k: float(v) for k, v in intr.items()})
    if found:
        raise FormatError(found[0].replace("'intrinsics.", "'") + " (read from K)", path)


@register_importer
class ScanNetImporter(Importer):
    name = "scannet"
    options = frozenset()

    def build(self, src: Path, tmp: Path, *, name: str, **opts: Any) -> ImportSummary:
        scene = src.name
        mesh = src / f"{scene}_vh_clean_2.ply"
        if not mesh.is_file():
            found = sorted(src.glob("*_vh_clean_2.ply"))
            if len(found) != 1:
                raise FormatError("ScanNet mesh <scene>_vh_clean_2.ply not found", mesh)
            mesh = found[0]
            scene = mesh.name[: -len("_vh_clean_2.ply")]
        cloud = read_ply(mesh)
        pts = cloud.points
        props: dict[str, np.ndarray] = {}
        label_set = "sunrgbd37"
        lab_path = src / f"{scene}_vh_clean_2.labels.ply"
        if lab_path.is_file():
            lab = read_ply(lab_path, require=("label",))
            if len(lab) != len(cloud):
                raise FormatError(
                    f"{len(lab)} labelled vertices for {len(cloud)} mesh vertices in {mesh.name}",
                    lab_path,
                )
            labels = np.asarray(lab.properties["label"])
            n = LABEL_SETS["nyu40"].n_classes
            if not np.issubdtype(labels.dtype, np.integer) or labels.min() < 0 or labels.max() > n:
                raise FormatError(f"'label' must hold nyu40 ids 0..{n}", lab_path)
            props["label"] = labels.astype(np.int32)
            label_set = "nyu40"
        meta = src / f"{scene}.txt"
        align = read_axis_alignment(meta) if meta.is_file() else None
        A = np.eye(4) if align is None else align
        pts = pts @ A[:3, :3].T + A[:3, 3]

        K = read_matrix_text(src / "intrinsic" / "intrinsic_color.txt", (4, 4))
        colors = _by_index(src / "color", (".jpg", ".jpeg", ".png"))
        depths = _by_index(src / "depth", (".png",))
        pose_files = _by_index(src / "pose", (".txt",))
        if not colors:
            raise FormatError("no colour frames (color/<i>.jpg)", src / "color")
        skipped = {"no_pose": 0, "invalid_pose": 0, "no_depth": 0}
        frames = []
        for i in sorted(colors):
            if i not in pose_files:
                skipped["no_pose"] += 1
                continue
            T = read_matrix_text(pose_files[i], (4, 4))
            if not np.isfinite(T).all():
                skipped["invalid_pose"] += 1
                continue
            T = check_pose(T, pose_files[i])
            if depths and i not in depths:
                skipped["no_depth"] += 1
                continue
            frames.append(
                FrameFiles(stamp=float(i), pose=A @ T, rgb=colors[i], depth=depths.get(i))
            )
        frames = frames[:: opts["stride"]]
        if not frames:
            raise InputError("no frame with a valid pose", src / "pose")
        w, h = image_size(frames[0].rgb)
        intr = {"width": w, "height": h, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
        _check_intrinsics(intr, src / "intrinsic" / "intrinsic_color.txt")
        depth_intr = None
        kd_path = src / "intrinsic" / "intrinsic_depth.txt"
        if frames[0].depth is not None and kd_path.is_file():
            Kd = read_matrix_text(kd_path, (4, 4))
            dh, dw = read_depth_raw(frames[0].depth).shape
            depth_intr = {"width": dw, "height": dh, "fx": Kd[0, 0], "fy": Kd[1, 1],
                          "cx": Kd[0, 2], "cy": Kd[1, 2]}  # fmt: skip
            _check_intrinsics(depth_intr, kd_path)
        return write_scan(
            tmp,
            name=name,
            kind=self.name,
            frames=frames,
            intrinsics={
                k: float(v) if k not in ("width", "height") else int(v) for k, v in intr.items()
            },
            depth_scale=float(opts.get("depth_scale") or 1000.0),
            cloud=(pts, cloud.colors, props),
            voxel=opts["voxel"],
            link=opts["link"],
            skipped=skipped,
            label_set=label_set,
            extra={"scene": scene, "axis_alignment": A.tolist(), "axis_aligned": align is not None},
            up=[0.0, 0.0, 1.0],  # ScanNet reconstructions are gravity-aligned, z up
            depth_intrinsics=depth_intr,
        )
