"""``semloc segment SCAN --model SPEC``: per-frame class probabilities -> semantics/*.npz."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from .common import err_console, print_json, progress

log = logging.getLogger(__name__)


def register(app: typer.Typer) -> None:
    app.command("segment")(segment)


def _size(text: str | None, what: str) -> tuple[int, int] | None:
    from ..segment.preprocess import parse_size

    if text is None:
        return None
    try:
        return parse_size(text, what)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def segment(
    scan: Annotated[Path, typer.Argument(help="Scan folder with rgb/ (and labels/ for sim).")],
    model: Annotated[
        str,
        typer.Option(
            "--model",
            "-m",
            help="sim | sim:PARAMS.json | onnx:PATH | tflite:PATH (a PATH.json sidecar next "
            "to the model configures it; see docs/segmentation.md).",
        ),
    ],
    labels: Annotated[
        str | None,
        typer.Option(
            help="Label set of the model's outputs: sunrgbd37, nyu40, scannet20, ade20k150 "
            "(default: the sidecar's, else sunrgbd37)."
        ),
    ] = None,
    input_size: Annotated[
        str | None,
        typer.Option(help="WxH fed to the model (default: sidecar, model's fixed size, image)."),
    ] = None,
    output_size: Annotated[
        str | None,
        typer.Option(
            help="WxH of the stored maps, or 'image' (default: the image's size / 4); "
            "fuse samples any resolution."
        ),
    ] = None,
    fit: Annotated[
        str | None,
        typer.Option(
            help="letterbox (keep aspect, pad) or stretch (default: the sidecar's, else letterbox)."
        ),
    ] = None,
    scores: Annotated[
        str | None,
        typer.Option(
            help="softmax, paper (subtract the minimum, normalise) or probs (outputs are "
            "probabilities) (default: the sidecar's, else softmax for logits, probs for "
            "probabilities)."
        ),
    ] = None,
    temperature: Annotated[
        float | None, typer.Option(help="Softmax temperature (default: the sidecar's, else 1).")
    ] = None,
    threads: Annotated[int, typer.Option(help="Runtime threads.")] = 2,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the sim segmenter.")] = 0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Redo frames that already have a .npz.")
    ] = False,
    compress: Annotated[
        bool,
        typer.Option(
            "--compress/--no-compress",
            help="Deflate the .npz files (about 25% smaller, several times slower to write).",
        ),
    ] = False,
    tta: Annotated[
        str | None,
        typer.Option(
            "--tta",
            help="Test-time augmentation, e.g. 'flip,scales=0.75,1.0': average the "
            "probabilities of the mirrored frame and of the frame at each scale (default: "
            "none, one pass).",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Segment every frame of SCAN into semantics/<frame>.npz.

    Each file holds "probs": (h, w, 37) float16 sunrgbd37 probabilities covering the whole
    image (letterbox padding cut off) at --output-size. Frames that already have a file
    are skipped unless --overwrite, so an interrupted run resumes where it stopped.
    """
    from ..io.scan import read_scan_info
    from ..labels import get_label_set
    from ..segment import SegmentOptions, parse_model_spec
    from ..segment.run import frame_files, segment_scan
    from ..segment.tta import parse_tta

    if labels is not None:
        get_label_set(labels)
    if threads < 1:
        raise InputError(f"--threads must be >= 1, found {threads}")
    if temperature is not None and not temperature > 0:
        raise InputError(f"--temperature must be positive, found {temperature}")
    if scores is not None and scores not in ("softmax", "paper", "probs"):
        raise InputError(f"--scores must be softmax, paper or probs, found {scores!r}")
    if fit is not None and fit not in ("letterbox", "stretch"):
        raise InputError(f"--fit must be letterbox or stretch, found {fit!r}")
    out_size = (
        output_size if output_size in (None, "image") else _size(output_size, "--output-size")
    )
    parse_model_spec(model)
    tta_config = parse_tta(tta)
    options = SegmentOptions(
        labels=labels,
        input_size=_size(input_size, "--input-size"),
        fit=fit,
        scores=scores,
        temperature=temperature,
        threads=threads,
        seed=seed,
    )
    read_scan_info(scan)
    sem = scan / "semantics"
    files = frame_files(scan)
    todo = sum(1 for f in files if overwrite or not (sem / f"{f.stem}.npz").is_file())
    with progress(todo, f"segmenting ({model})", disable=json_out) as (bar, task):
        doc = segment_scan(
            scan,
            model,
            options,
            output_size=out_size,
            overwrite=overwrite,
            compress=compress,
            on_frame=lambda: bar.advance(task),
            tta=tta_config,
        )
    n = doc["segmented"]
    if json_out:
        print_json(doc)
    else:
        rate = f", {doc['frames_per_second']} frames/s" if n else ""
        err_console.print(
            f"{scan}: segmented {n} frames ({doc['skipped']} already done){rate} -> {sem}",
            soft_wrap=True,
        )
