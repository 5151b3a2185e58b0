"""Pinhole cameras: depth images back-projected into the world (numpy, no I/O)."""

from __future__ import annotations

import numpy as np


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
