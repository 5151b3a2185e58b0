"""The per-scan task of ``semloc batch``: a scan folder in, the row the database adds out.

:func:`run_scan` is pure with respect to the scan folder: it reads the folder and writes
nothing (no place.json, semantics/ or fused.ply), so that a task Dask retries on another
worker, or runs twice after a client was killed, gives the same row. It never opens the
database: the client adds the rows (:mod:`semloc.batch.client`).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..database.rows import ScanRow, content_hash, file_digest, row_of
from ..errors import InputError, SemlocError

STAGE_NAMES = ("hash", "segment", "fuse", "describe", "cloud")


@dataclass(frozen=True)
class BatchConfig:
    """What each scan goes through. segment: a model spec (``sim``, ``sim:PARAMS.json``,
    ``onnx:PATH``, ``tflite:PATH``) whose per-frame probabilities are fused (needs
    ``fuse``), None: no segmentation; fuse: fuse the probabilities into the scan's cloud
    (those of semantics/*.npz without ``segment``) and describe the fused cloud, False:
    describe the scan's labelled cloud (or read its place.json) as ``db add`` does;
    clouds: store each scan's labelled cloud (the dense decision's); seed: of the sim
    segmenter; model_digest: sha256 of the model file (part of the content hash: another
    model is other content; :func:`model_digest` computes it)."""

    segment: str | None = None
    fuse: bool = False
    clouds: bool = True
    seed: int = 0
    model_digest: str = ""

    def __post_init__(self) -> None:
        if self.segment is not None and not self.fuse:
            raise InputError(
                "--segment needs --fuse: the probabilities reach the row through the fused cloud"
            )

    @property
    def stages(self) -> str:
        """The stages as the content hash records them, e.g. ``segment:sim@...+fuse+describe``."""
        parts = []
        if self.segment is not None:
            parts.append(f"segment:{self.segment}@{self.model_digest}#seed={self.seed}")
        if self.fuse:
            parts.append("fuse")
        parts.append("describe")
        if not self.clouds:
            parts.append("no-clouds")
        return "+".join(parts)


def model_digest(spec: str) -> str:
    """sha256 of the files a model spec names (the model and its .json sidecar, or the
    sim segmenter's parameter file; empty for plain ``sim``). Validates the spec."""
    from ..segment import parse_model_spec

    _, arg = parse_model_spec(spec)
    if not arg:
        return ""
    path = Path(arg)
    parts = [file_digest(path)]
    sidecar = Path(f"{path}.json")
    if sidecar.is_file():
        parts.append(file_digest(sidecar))
    return "+".join(p[:16] for p in parts)


@dataclass
class TaskResult:
    """What a worker sends back: the row, the seconds each stage took
    (:data:`STAGE_NAMES`), the worker's process id, the task's wall and CPU seconds
    (``time.process_time`` of the worker process over the task: below the wall
    seconds when the worker waited for a core) and the worker (``host:pid``); of the
    CPU seconds, those in the kernel (system_seconds), and the page faults the task
    caused (both 0 where ``resource`` is missing, on Windows)."""

    row: ScanRow
    seconds: dict[str, float] = field(default_factory=dict)
    pid: int = 0
    wall_seconds: float = 0.0
    cpu_seconds: float = 0.0
    worker: str = ""
    system_seconds: float = 0.0
    page_faults: int = 0


@dataclass(frozen=True)
class TaskFailure:
    """A scan whose input is bad (a :class:`semloc.errors.SemlocError`): returned, not
    raised, so that the scheduler does not retry what would fail the same way again.
    error: the one line the CLI prints."""

    error: str


def one_line(exc: BaseException) -> str:
    """An error as one line: a SemlocError's own message, else ``Type: first line``."""
    if isinstance(exc, SemlocError):
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def scan_task(scan_dir: str | os.PathLike[str], config: BatchConfig) -> TaskResult | TaskFailure:
    """The Dask task: :func:`run_scan`, with a bad input returned as a
    :class:`TaskFailure`. Anything else raises, and the scheduler retries it (a file
    system hiccup, a dying worker)."""
    try:
        return run_scan(scan_dir, config)
    except SemlocError as exc:
        return TaskFailure(one_line(exc))


def run_scan(scan_dir: str | os.PathLike[str], config: BatchConfig) -> TaskResult:
    """Build one scan's row (what :func:`semloc.database.rows.add_rows` adds).

    Without ``config.fuse`` the row is exactly ``semloc db add``'s
    (:func:`semloc.database.rows.scan_row`, writing nothing). With it, the fused cloud
    is computed in memory as ``semloc fuse`` would write it (float32 points, labels and
    confidences as fused.ply holds them) and described as ``semloc describe`` would
    read it; with ``config.segment`` the frames are segmented as ``semloc segment``
    would store them (float16) and fused as they come. The cloud comes back encoded
    as the database stores it (:meth:`semloc.database.rows.ScanRow.encoded`). Raises
    what the stages raise.
    """
    from ..database.rows import scan_row

    wall0, cpu0, usage0 = time.perf_counter(), time.process_time(), _usage()
    scan = Path(scan_dir)
    seconds = dict.fromkeys(STAGE_NAMES, 0.0)
    t = time.perf_counter()
    digest = content_hash(scan, config.stages)
    seconds["hash"] = time.perf_counter() - t
    if not config.fuse:
        t = time.perf_counter()
        row = scan_row(scan, clouds=config.clouds, write=False)
        seconds["describe"] = time.perf_counter() - t
        row = _with_hash(row, digest)
    else:
        row = _fused_row(scan, config, seconds, digest)
    t = time.perf_counter()
    row = row.encoded()  # here, not by the database's one writer
    seconds["cloud"] += time.perf_counter() - t
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    usage = _usage()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    return TaskResult(row, seconds, os.getpid(), wall, cpu, worker,
                      usage[0] - usage0[0], int(usage[1] - usage0[1]))  # fmt: skip


def _usage() -> tuple[float, int]:
    """(kernel CPU seconds, minor + major page faults) of this process so far."""
    try:
        import resource
    except ImportError:  # Windows
        return 0.0, 0
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_stime, r.ru_minflt + r.ru_majflt


def _with_hash(row: ScanRow, digest: str) -> ScanRow:
    return ScanRow(row.place, row.cloud, row.map_pose, digest)


def _fused_row(scan: Path, config: BatchConfig, seconds: dict[str, float], digest: str):
    from ..describe import describe_labelled
    from ..fusion import labels_from_probs
    from ..io.scan import read_scan_info
    from ..pipeline import fuse_scan_arrays, sunrgbd37_labels

    frames = None
    if config.segment is not None:
        frames = _timed(segment_frames(scan, config.segment, config.seed), seconds, "segment")
    t = time.perf_counter()
    fused = fuse_scan_arrays(scan, frames=frames)
    labels, conf = labels_from_probs(fused.probs, fused.counts)
    seconds["fuse"] = time.perf_counter() - t - seconds["segment"]
    t = time.perf_counter()
    # what fused.ply holds once written and read back: float32 points, grey when the
    # cloud has no colours
    cloud = fused.cloud
    points = cloud.points.astype(np.float32).astype(np.float64)
    colors = cloud.colors
    if colors is None:
        colors = np.full((len(points), 3), 128, dtype=np.uint8)
    place = describe_labelled(
        read_scan_info(scan),
        points,
        labels,
        "sunrgbd37",
        colors=colors,
        confidence=conf,
        source=scan / "fused.ply",
    )
    seconds["describe"] = time.perf_counter() - t
    t = time.perf_counter()
    stored = (points, sunrgbd37_labels(labels, "sunrgbd37")) if config.clouds else None
    row = row_of(scan, place, stored, digest)
    seconds["cloud"] = time.perf_counter() - t
    return row


def segment_frames(scan: Path, spec: str, seed: int = 0) -> Iterator[np.ndarray]:
    """(H, W, 37) float16 probabilities of every rgb/ frame in pose order, as ``semloc
    segment --model SPEC --seed SEED`` stores them (default output size), one at a time."""
    from ..io.scan import read_scan_info
    from ..segment import SegmentOptions
    from ..segment.base import create_segmenter
    from ..segment.run import default_output_size, frame_files, load_frame

    info = read_scan_info(scan)
    files = frame_files(scan)
    segmenter = create_segmenter(spec, SegmentOptions(seed=seed, threads=1))
    for i, f in enumerate(files):
        frame = load_frame(scan, info.name, i, f, segmenter.needs, info.place)
        probs = segmenter.segment(frame, default_output_size(frame.size))
        yield probs.astype(np.float16)


def _timed(frames: Iterator[np.ndarray], seconds: dict[str, float], key: str):
    """``frames`` with the time spent producing them added to ``seconds[key]``."""
    while True:
        t = time.perf_counter()
        try:
            item = next(frames)
        except StopIteration:
            seconds[key] += time.perf_counter() - t
            return
        seconds[key] += time.perf_counter() - t
        yield item
