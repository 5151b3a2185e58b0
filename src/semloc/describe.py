"""describe: labelled cloud -> objects -> BoSW, BoSWP and object graph (a scan's
:class:`ScanDescription`)."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .color import object_colors
from .descriptors import bosw, boswp, pair_edges
from .descriptors.graph import estimate_up
from .errors import FormatError, check_shape
from .labels import SUNRGBD37, get_label_set, labels_to_words
from .objects import ObjectConfig, cluster_objects, resolve_params
from .types import ScanDescription

log = logging.getLogger(__name__)
FLOOR_ID = SUNRGBD37.index("floor") + 1


@dataclass(frozen=True)
class DescribeConfig:
    """objects: clustering parameters; bosw_points: ``objects`` counts only points that
    belong to an object (clusters below ``min_points`` are noise and count for nothing),
    ``all`` counts every labelled point as the paper's histogram of labels does;
    min_confidence: points of a fused cloud whose fused probability is below this count as
    unlabelled (a label a few frames disagree on is noise at object boundaries)."""

    objects: ObjectConfig = field(default_factory=ObjectConfig)
    bosw_points: str = "objects"
    min_confidence: float = 0.9


def describe_cloud(
    points: np.ndarray,
    labels: np.ndarray,
    label_set: str = "sunrgbd37",
    config: DescribeConfig | None = None,
    *,
    scan: str = "",
    place: str | None = None,
    condition: str | None = None,
    colors: np.ndarray | None = None,
    up: np.ndarray | None = None,
) -> tuple[ScanDescription, np.ndarray]:
    """Describe one labelled cloud.

    points: (N, 3) float; labels: (N,) integer ids in ``label_set``; colors: (N, 3)
    uint8 RGB, optional (objects then get their mean Lab colour and hue histogram); up:
    (3,) direction opposite to gravity when known, else estimated from the floor
    (:func:`semloc.descriptors.graph.estimate_up`; None when the cloud has no floor).
    Returns the :class:`ScanDescription` and (N,) int64 object id per point (-1: none).
    """
    config = config or DescribeConfig()
    check_shape("points", points, (None, 3))
    check_shape("labels", labels, (len(points),))
    words = labels_to_words(labels, label_set)
    labelled = words >= 0
    distance, min_points, spacing = resolve_params(points, config.objects)
    objects, point_object = cluster_objects(
        points,
        words,
        distance,
        min_points,
        method=config.objects.method,
    )
    if colors is not None and len(objects):
        check_shape("colors", colors, (len(points), 3))
        objects.colors, objects.hists = object_colors(colors, point_object, len(objects))
    if up is None:
        floor = get_label_set(label_set).to_sunrgbd37[np.clip(labels, 0, None)] == FLOOR_ID
        up = estimate_up(points, floor)
    counted = words[point_object >= 0] if config.bosw_points == "objects" else words[labelled]
    params: dict[str, Any] = {
        "cluster_distance": round(distance, 5),
        "min_points": min_points,
        "point_spacing": round(spacing, 5),
        "bosw_points": config.bosw_points,
        "label_set": label_set,
        "points": len(points),
    }
    result = ScanDescription(
        scan=scan,
        place=place,
        condition=condition,
        bosw=bosw(counted),
        boswp=boswp(objects),
        objects=objects,
        edges=pair_edges(objects),
        params=params,
        up=up,
    )
    return result, point_object


def labelled_cloud(scan_dir: Path) -> tuple[Path, str]:
    """The cloud ``describe`` reads and its label set: fused.ply (from ``fuse``, labels in
    sunrgbd37) if present, else cloud.ply (labels in scan.json's label set)."""
    from .io.scan import read_scan_info

    fused = scan_dir / "fused.ply"
    if fused.exists():
        return fused, "sunrgbd37"
    return scan_dir / "cloud.ply", read_scan_info(scan_dir).label_set


def describe_labelled(
    info,
    points: np.ndarray,
    labels: np.ndarray,
    label_set: str,
    *,
    colors: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    config: DescribeConfig | None = None,
    source: Path | None = None,
) -> ScanDescription:
    """What :func:`describe_scan` makes of a scan's labelled cloud, given as arrays: the
    :class:`ScanDescription` of scan ``info`` (a :class:`semloc.io.scan.ScanInfo`: name, place,
    condition, up). points: (N, 3); labels: (N,) integer ids in ``label_set``; colors:
    (N, 3) uint8 or None; confidence: (N,) float (a fused cloud's), points below
    ``config.min_confidence`` count as unlabelled. source: the file the arrays came from,
    named by a FormatError."""
    cfg = config or DescribeConfig()
    where = source if source is not None else info.path
    if cfg.min_confidence > 0 and confidence is not None:
        low = confidence < cfg.min_confidence
        labels = np.where(low, 0, labels).astype(labels.dtype)
    if not np.issubdtype(labels.dtype, np.integer):
        raise FormatError(f"vertex property 'label' must be integer, found {labels.dtype}", where)
    try:
        place, _ = describe_cloud(
            points,
            labels,
            label_set,
            config,
            scan=info.name,
            place=info.place,
            condition=info.condition,
            colors=colors,
            up=info.up,
        )
    except FormatError:
        raise
    except Exception as exc:
        from .errors import LabelSetError

        if isinstance(exc, LabelSetError):
            raise FormatError(exc.message, where) from None
        raise
    return place


def describe_scan(
    scan_dir: str | os.PathLike[str],
    config: DescribeConfig | None = None,
    *,
    write: bool = True,
) -> ScanDescription:
    """Read a scan folder's labelled cloud, describe it, write place.json (atomically)."""
    from .io.place import write_place
    from .io.ply import read_ply
    from .io.scan import read_scan_info

    scan_dir = Path(scan_dir)
    info = read_scan_info(scan_dir)
    path, label_set = labelled_cloud(scan_dir)
    if not path.exists():
        raise FormatError("missing: describe needs a labelled cloud.ply or fused.ply", path)
    cloud = read_ply(path, require=("label",))
    place = describe_labelled(
        info,
        cloud.points,
        cloud.properties["label"],
        label_set,
        colors=cloud.colors,
        confidence=cloud.properties.get("confidence"),
        config=config,
        source=path,
    )
    if write:
        write_place(info.place_path, place)
    return place
