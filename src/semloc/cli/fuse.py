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
    regularise: Annotated[
        str,
        typer.Option(
            "--regularise",
            help="none, or crf: a k-NN CRF over the cloud (position, colour, normal kernels; "
            "docs/segmentation.md) after fusion; fused_probs_raw.npy keeps the fusion's own.",
        ),
    ] = "none",
    size_prior: Annotated[
        bool,
        typer.Option(
            "--size-prior/--no-size-prior",
            help="Re-weight each segment's two most likely classes by how well its "
            "dimensions (length, width, height, height above the floor) fit real-world "
            "object sizes (the table in docs/segmentation.md), then cluster again (off).",
        ),
    ] = False,
    size_prior_weight: Annotated[
        float | None,
        typer.Option(
            "--size-prior-weight",
            help="Weight of the size prior: nats of per-observation log-probability per "
            "nat of dimension log-likelihood (default 0.3; only with --size-prior).",
            show_default=False,
        ),
    ] = None,
    crf_k: Annotated[
        int | None,
        typer.Option(
            "--crf-k",
            help="CRF neighbours per point (default 8; only with --regularise crf).",
            show_default=False,
        ),
    ] = None,
    crf_iterations: Annotated[
        int | None,
        typer.Option(
            "--crf-iterations",
            help="CRF mean-field iterations, at most (default 8; only with --regularise crf).",
            show_default=False,
        ),
    ] = None,
    crf_segment_weight: Annotated[
        float | None,
        typer.Option(
            "--crf-segment-weight",
            help="Weight of the CRF's segment term: points of one geometric segment (one "
            "colour, one surface) pull towards its mean label (default 6; 0: off; only "
            "with --regularise crf).",
            show_default=False,
        ),
    ] = None,
    confidence_temperature: Annotated[
        float | None,
        typer.Option(
            "--confidence-temperature",
            help="Weight each frame by exp(-(1 - mean confidence) / T) (default: off, "
            "every frame weighs 1).",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Fuse semantics/*.npz into the cloud by a Bayesian multi-view update.

    Writes fused.ply (x y z red green blue label confidence; label = sunrgbd37 id, 0 and
    confidence 0 for points never observed) and fused_probs.npy ((N, 37) float16); with
    --regularise crf or --size-prior these hold the regularised labels and
    fused_probs_raw.npy the fusion's own probabilities.
    """
    from ..errors import InputError
    from ..fusion import FusionConfig
    from ..pipeline import fuse_scan
    from ..regularise import CrfConfig, SizePriorConfig

    if regularise not in ("none", "crf"):
        raise InputError(f"--regularise must be none or crf, found {regularise!r}")
    if confidence_temperature is not None and not confidence_temperature > 0:
        raise InputError(
            f"--confidence-temperature must be positive, found {confidence_temperature}"
        )
    if not 0 < floor < 1:
        raise InputError(f"--floor must lie in (0, 1), found {floor}")
    # an option of a stage that does not run is a mistake, not a no-op
    if size_prior_weight is not None and not size_prior:
        raise typer.BadParameter("--size-prior-weight applies only with --size-prior")
    given = {"k": crf_k, "iterations": crf_iterations, "w_segment": crf_segment_weight}
    given = {key: v for key, v in given.items() if v is not None}
    if given and regularise != "crf":
        names = {
            "k": "--crf-k",
            "iterations": "--crf-iterations",
            "w_segment": "--crf-segment-weight",
        }
        raise typer.BadParameter(f"{names[next(iter(given))]} applies only with --regularise crf")
    crf = CrfConfig(**given)
    size = (
        SizePriorConfig()
        if size_prior_weight is None
        else SizePriorConfig(weight=size_prior_weight)
    )
    total = len(list((scan / "semantics").glob("*.npz")))
    with progress(total or None, "fusing frames", disable=json_out) as (bar, task):
        doc = fuse_scan(
            scan,
            FusionConfig(floor=floor, splat=splat, confidence_temperature=confidence_temperature),
            use_depth=use_depth,
            on_frame=lambda: bar.advance(task),
            regularise=None if regularise == "none" else regularise,
            size_prior=size_prior,
            crf_config=crf,
            size_config=size,
        )
    used, skipped = doc["frames_used"], doc["frames_skipped"]
    if json_out:
        print_json(doc)
    else:
        err_console.print(
            f"{scan}: fused {used} frames ({skipped} skipped) into {doc['points_observed']:,} "
            f"of {doc['points']:,} points, mean confidence {doc['mean_confidence']:.3f}"
        )
