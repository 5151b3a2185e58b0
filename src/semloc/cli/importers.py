"""``semloc import KIND SRC OUT``: bring another RGB-D layout into a scan folder."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from ..io.atomic import check_writable
from .common import err_console, print_json


def register(app: typer.Typer) -> None:
    app.command("import")(import_)


def import_(
    kind: Annotated[
        str,
        typer.Argument(
            help="Source layout: tum, scannet, 3rscan, rtabmap (an export folder), "
            "rtabmap-db (an rtabmap.db file), rosbag (a ROS 1 .bag, a ROS 2 bag folder, "
            ".db3 or .mcap)."
        ),
    ],
    src: Annotated[Path, typer.Argument(help="Source folder (or file: rtabmap-db, rosbag).")],
    out: Annotated[
        Path | None,
        typer.Argument(
            help="Scan folder to create (must not exist or be empty); rosbag without "
            "--rgb lists the bag's topics instead."
        ),
    ] = None,
    voxel: Annotated[
        float, typer.Option(help="Voxel size (m) for a cloud built from depth; 0 keeps all.")
    ] = 0.02,
    stride: Annotated[int, typer.Option(help="Keep every N-th frame.")] = 1,
    intrinsics: Annotated[
        str | None,
        typer.Option(help="tum: fx,fy,cx,cy (default: 525,525,319.5,239.5, TUM's ROS default)."),
    ] = None,
    cloud: Annotated[
        Path | None,
        typer.Option(
            help="tum/rtabmap: registered cloud .ply (default: for rtabmap the folder's one "
            ".ply; else, and for tum, back-projected from the depth images)."
        ),
    ] = None,
    poses: Annotated[
        Path | None,
        typer.Option(help="rtabmap: poses file (default: the folder's one poses*.txt)."),
    ] = None,
    calibration: Annotated[
        Path | None,
        typer.Option(
            help="rtabmap: one OpenCV calibration YAML for every image (default: calib/<id>.yaml "
            "per image, else the single *.yaml)."
        ),
    ] = None,
    pose_format: Annotated[
        str | None,
        typer.Option(
            help="rtabmap: how the poses file was exported: auto (by values per line: 12 raw, "
            "8 or 9 ros), raw, kitti, ros (RGB-D SLAM in ROS frame, formats 10/11), "
            "rgbdslam (RGB-D SLAM in motion-capture frame, format 1). Default: auto."
        ),
    ] = None,
    pose_frame: Annotated[
        str | None,
        typer.Option(
            help="rtabmap: frame the poses were exported in: camera (optical frame, "
            "--poses_camera) or base (robot base frame, --poses). Default: camera."
        ),
    ] = None,
    meta: Annotated[
        Path | None,
        typer.Option(help="3rscan: the dataset's 3RScan.json (adds place and truth.pose)."),
    ] = None,
    links: Annotated[
        bool,
        typer.Option(
            help="rtabmap-db: also write the graph's links (loop closures) to links.json."
        ),
    ] = False,
    rgb: Annotated[
        str | None,
        typer.Option(help="rosbag: colour topic (sensor_msgs/Image or CompressedImage)."),
    ] = None,
    depth: Annotated[
        str | None,
        typer.Option(help="rosbag: depth topic (Image 16UC1 in mm or 32FC1 in m, or compressed)."),
    ] = None,
    camera_info: Annotated[
        str | None, typer.Option(help="rosbag: sensor_msgs/CameraInfo topic of the colour camera.")
    ] = None,
    odom: Annotated[
        str | None,
        typer.Option(help="rosbag: nav_msgs/Odometry (or PoseStamped) topic of the camera pose."),
    ] = None,
    tf: Annotated[
        str | None,
        typer.Option(help="rosbag: PARENT:CHILD, the camera pose from /tf (and /tf_static)."),
    ] = None,
    max_dt: Annotated[
        float | None,
        typer.Option(help="rosbag: largest rgb-depth stamp difference (s) paired; default 0.02."),
    ] = None,
    depth_scale: Annotated[
        float | None,
        typer.Option(
            help="Depth image units per metre (default: 5000 for tum, 1000 for scannet, "
            "rtabmap, rtabmap-db and rosbag, 3RScan's depth_shift for 3rscan)."
        ),
    ] = None,
    link: Annotated[bool, typer.Option(help="Hard-link images instead of copying them.")] = False,
    json_: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Import a TUM RGB-D, ScanNet, 3RScan or RTAB-Map folder, an RTAB-Map database or a
    ROS bag as a semloc scan folder."""
    from ..importers import get_importer, importer_names

    if kind not in importer_names():
        raise typer.BadParameter(
            f"unknown importer {kind!r} (known: {', '.join(importer_names())})", param_hint="KIND"
        )
    if kind == "rosbag" and rgb is None:
        from ..importers.rosbag import list_topics

        topics = list_topics(src)
        if json_:
            print_json({"bag": str(src), "topics": topics})
        else:
            for t in topics:
                print(f"{t['topic']}\t{t['type']}\t{t['count']}")
        return
    if out is None:
        raise typer.BadParameter("missing the scan folder to create", param_hint="OUT")
    # the values scan.json may hold (docs/formats.md): a scan check would reject others
    if depth_scale is not None and not (math.isfinite(depth_scale) and 0 < depth_scale <= 1e9):
        raise InputError(f"--depth-scale must lie in (0, 1e9], found {depth_scale:g}")
    if not (math.isfinite(voxel) and voxel >= 0):
        raise InputError(f"--voxel must be a finite number >= 0, found {voxel:g}")
    check_writable(out, folder=True)
    options = {
        "voxel": voxel,
        "stride": stride,
        "link": link,
        "depth_scale": depth_scale,
        "intrinsics": intrinsics,
        "cloud": cloud,
        "poses": poses,
        "calibration": calibration,
        "pose_format": pose_format,
        "pose_frame": pose_frame,
        "meta": meta,
        "links": links or None,
        "rgb": rgb,
        "depth": depth,
        "camera_info": camera_info,
        "odom": odom,
        "tf": tf,
        "max_dt": max_dt,
    }
    imp = get_importer(kind)
    from ..importers.base import COMMON_OPTIONS

    accepted = COMMON_OPTIONS | imp.options
    for key, value in options.items():
        if key not in accepted and value is not None:
            raise typer.BadParameter(f"--{key.replace('_', '-')} does not apply to {kind!r}")
    summary = imp.run(src, out, **{k: v for k, v in options.items() if k in accepted})
    doc = summary.to_json()
    if json_:
        print_json(doc)
    else:
        err_console.print(
            f"imported {doc['frames']} frames, {doc['points']} points into {out} "
            f"({doc['skipped']} frames skipped)"
        )
