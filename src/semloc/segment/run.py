"""Segment a whole scan folder: ``rgb/*`` (and ``labels/``, ``instances/``) -> ``semantics/*.npz``.

:func:`segment_scan` is what ``semloc segment`` runs, callable from Python (the demo,
notebooks). Like the importers it reads and writes files; the segmenters themselves stay
array in, array out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, InputError
from ..types import Frame
from .base import Segmenter, SegmentOptions, create_segmenter, parse_model_spec

OUTPUT_DIVISOR = 4  # default map resolution: the image's size / 4 (160x120 for 640x480)


def default_output_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """The default stored map size for an image of ``(width, height)``: a quarter."""
    w, h = image_size
    return max(1, round(w / OUTPUT_DIVISOR)), max(1, round(h / OUTPUT_DIVISOR))


def frame_files(scan: Path) -> list[Path]:
    """The scan's rgb/ images in pose order (sorted names)."""
    from ..io.scan import IMAGE_SUFFIXES

    rgb = scan / "rgb"
    if not rgb.is_dir():
        raise InputError("no rgb/ folder", scan)
    files = sorted(p for p in rgb.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError("no images (.png, .jpg)", rgb)
    return files


def write_probs(path: Path, probs: np.ndarray, compress: bool = False) -> int:
    """Write ``probs`` (H, W, 37) as float16 under key ``probs``, atomically; bytes written."""
    from ..io.atomic import atomic_open

    with atomic_open(path, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, probs=probs.astype(np.float16))
    return path.stat().st_size


def load_frame(
    scan: Path, name: str, index: int, rgb_path: Path, needs, place: str | None = None
) -> Frame:
    """Read the images of one frame that a segmenter ``needs``; FormatError naming a file."""
    from ..io.images import read_index_image, read_rgb
    from ..labels import N_CLASSES

    frame = Frame(scan=name, index=index, name=rgb_path.stem, place=place)
    if "rgb" in needs:
        frame.rgb = read_rgb(rgb_path)
    for kind in ("labels", "instances"):
        if kind in needs:
            p = scan / kind / f"{rgb_path.stem}.png"
            if kind == "instances" and not p.is_file():
                continue  # no instances: the sim makes no region confusions
            image = read_index_image(p)
            if kind == "labels" and image.size and int(image.max()) > N_CLASSES:
                raise FormatError(
                    f"holds label {int(image.max())}, beyond the sunrgbd37 ids (0-{N_CLASSES})",
                    p,
                )
            setattr(frame, kind, image)
    shapes = {a.shape[:2] for a in (frame.rgb, frame.labels, frame.instances) if a is not None}
    if len(shapes) > 1:
        raise FormatError(f"images of frame {rgb_path.stem} differ in size: {sorted(shapes)}", scan)
    return frame


def segment_scan(
    scan: str | Path,
    model: str | Segmenter,
    options: SegmentOptions | None = None,
    *,
    output_size: tuple[int, int] | str | None = None,
    overwrite: bool = False,
    compress: bool = False,
    on_frame: Callable[[], None] | None = None,
    tta=None,
) -> dict[str, Any]:
    """Segment every frame of ``scan`` that has no ``semantics/<frame>.npz`` yet (all with
    ``overwrite``) and return the summary ``semloc segment --json`` prints.

    model: a spec (``sim``, ``onnx:PATH``, ``tflite:PATH``) or a ready segmenter;
    output_size: (width, height), ``"image"``, or None for :func:`default_output_size`;
    on_frame: called after each frame is written (progress); tta: a
    :class:`semloc.segment.tta.TtaConfig` (test-time augmentation) or None.
    Frame k + 1 is read and frame k - 1 written by worker threads while frame k is
    segmented (image decoding, file writes and the runtimes release the GIL); the
    summary's ``timing_seconds`` are the times the loop waited for each.
    """
    from ..io.scan import read_scan_info

    scan = Path(scan)
    info = read_scan_info(scan)
    spec = model if isinstance(model, str) else model.name
    if isinstance(model, str):
        parse_model_spec(model)
    files = frame_files(scan)
    if (scan / "poses.txt").is_file():  # one image per pose: fuse pairs them by order
        from ..io.poses import read_tum_poses

        n_poses = len(read_tum_poses(scan / "poses.txt"))
        if n_poses != len(files):
            raise InputError(f"{len(files)} images for {n_poses} poses in poses.txt", scan / "rgb")
    sem = scan / "semantics"
    todo = [
        (i, f) for i, f in enumerate(files) if overwrite or not (sem / f"{f.stem}.npz").is_file()
    ]
    t0 = time.perf_counter()
    segmenter: Segmenter | None
    if isinstance(model, Segmenter):
        segmenter = model
    else:
        # made even when every frame is done: a bad model or parameter file is an error
        segmenter = create_segmenter(model, options or SegmentOptions())
    if segmenter is not None and tta is not None:
        from .tta import with_tta

        segmenter = with_tta(segmenter, tta)
    load_s = time.perf_counter() - t0
    needs = segmenter.needs if segmenter is not None else frozenset()

    def size_for(frame: Frame) -> tuple[int, int]:
        if output_size is None:
            return default_output_size(frame.size)
        if output_size == "image":
            return frame.size
        return tuple(output_size)  # type: ignore[return-value]

    t_read = t_seg = t_write = 0.0
    written = 0
    out_wh: tuple[int, int] | None = None
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="segment-io") as pool:

        def read(k: int):
            i, f = todo[k]
            return pool.submit(load_frame, scan, info.name, i, f, needs, info.place)

        reading = read(0) if todo else None
        writing = None
        for k, (_, f) in enumerate(todo):
            t = time.perf_counter()
            assert reading is not None
            frame = reading.result()
            reading = read(k + 1) if k + 1 < len(todo) else None
            t_read += time.perf_counter() - t
            t = time.perf_counter()
            out_wh = size_for(frame)
            assert segmenter is not None
            probs = segmenter.segment(frame, out_wh)
            t_seg += time.perf_counter() - t
            t = time.perf_counter()
            if writing is not None:
                written += writing.result()
                if on_frame:
                    on_frame()
            writing = pool.submit(write_probs, sem / f"{f.stem}.npz", probs, compress)
            t_write += time.perf_counter() - t
        if writing is not None:
            t = time.perf_counter()
            written += writing.result()
            if on_frame:
                on_frame()
            t_write += time.perf_counter() - t
    seconds = time.perf_counter() - start
    n = len(todo)
    return {
        "scan": info.name,
        "model": spec,
        **(segmenter.describe() if segmenter is not None else {}),
        "frames": len(files),
        "segmented": n,
        "skipped": len(files) - n,
        "output_size": list(out_wh) if out_wh else None,
        "compressed": compress,
        "bytes_written": written,
        "bytes_per_frame": round(written / n) if n else 0,
        "load_seconds": round(load_s, 4),
        "seconds": round(seconds, 4),
        "frames_per_second": round(n / seconds, 3) if n and seconds > 0 else None,
        "segment_frames_per_second": round(n / t_seg, 3) if n and t_seg > 0 else None,
        "timing_seconds": {
            "read": round(t_read, 4),
            "segment": round(t_seg, 4),
            "write": round(t_write, 4),
        },
    }
