"""``semloc fuse SCAN``: fuse the per-frame class probabilities into the scan's cloud."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from .common import err_console, print_json, progress

log = logging.getLogger(__name__)

N_CLASSES = 37  # semantics/*.npz channels are in sunrgbd37 order (docs/formats.md)


def register(app: typer.Typer) -> None:
    app.command("fuse")(fuse)


def fuse(
    scan: Annotated[
        Path, typer.Argument(help="Scan folder with cloud.ply, poses.txt, semantics/.")
    ],
    floor: Annotated[
        float, typer.Option(help="Smallest pixel probability used in the update.")
    ] = 1e-4,
    splat: Annotated[
        int | None,
        typer.Option(help="Z-buffer splat size in pixels (default: from the cloud's density)."),
    ] = None,
    use_depth: Annotated[
        bool, typer.Option("--depth/--no-depth", help="Use depth/ images for visibility.")
    ] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Fuse semantics/*.npz into the cloud by a Bayesian multi-view update.

    Writes fused.ply (x y z red green blue label confidence; label = sunrgbd37 id, 0 and
    confidence 0 for points never observed) and fused_probs.npy ((N, 37) float16).
    """
    from ..fusion import FusionConfig
    from ..pipeline import fuse_scan

    total = len(list((scan / "semantics").glob("*.npz")))
    with progress(total or None, "fusing frames", disable=json_out) as (bar, task):
        doc = fuse_scan(
            scan,
            FusionConfig(floor=floor, splat=splat),
            use_depth=use_depth,
            on_frame=lambda: bar.advance(task),
        )
    used, skipped = doc["frames_used"], doc["frames_skipped"]
    if json_out:
        print_json(doc)
    else:
        err_console.print(
            f"{scan}: fused {used} frames ({skipped} skipped) into {doc['points_observed']:,} "
            f"of {doc['points']:,} points, mean confidence {doc['mean_confidence']:.3f}"
        )
