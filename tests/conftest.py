"""Shared fixtures: small factories for labelled point boxes, places and scan folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from semloc.labels import N_WORDS
from semloc.types import Objects, ScanDescription

# CI runs on a shared 2-core machine: a property test may not fail for being slow, and
# every run draws the same examples (derandomize) so a result can be reproduced.
settings.register_profile("semloc", deadline=None, derandomize=True)
settings.load_profile("semloc")


def _grid_box(center, size, spacing: float) -> np.ndarray:
    """(N, 3) points on a regular grid filling an axis-aligned box (ends included)."""
    axes = [np.arange(round(s / spacing) + 1) * spacing - s / 2 for s in size]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(center, dtype=np.float64)


@pytest.fixture(scope="session")
def grid_box():
    """``grid_box(center, size, spacing)``: points filling a box on a regular grid."""
    return _grid_box


def _box_room(seed: int = 0, spacing: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """A box room 4 x 3 x 2.5 m (floor label 2, walls 1) with two labelled boxes inside."""
    rng = np.random.default_rng(seed)
    pts, labs = [], []

    def face(origin, u, v, label):
        nu, nv = int(np.linalg.norm(u) / spacing), int(np.linalg.norm(v) / spacing)
        a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
        p = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        pts.append(p + rng.normal(0, 0.002, p.shape))
        labs.append(np.full(len(p), label))

    W, L, H = 4.0, 3.0, 2.5
    ex, ey, ez = np.eye(3)
    face(np.zeros(3), W * ex, L * ey, 2)  # floor
    face(np.zeros(3), W * ex, H * ez, 1)
    face(np.zeros(3), L * ey, H * ez, 1)
    face(W * ex, L * ey, H * ez, 1)
    for lo, size, label in (
        ((0.5, 0.5, 0.0), (0.8, 0.6, 0.75), 7),
        ((2.5, 1.8, 0.0), (0.5, 0.5, 1.0), 5),
    ):
        lo, size = np.array(lo), np.array(size)
        face(lo + size * ez, size[0] * ex, size[1] * ey, label)  # top
        face(lo, size[0] * ex, size[2] * ez, label)  # front
        face(lo, size[1] * ey, size[2] * ez, label)  # side
        face(lo + size[0] * ex, size[1] * ey, size[2] * ez, label)
    return np.vstack(pts), np.concatenate(labs)


@pytest.fixture(scope="session")
def box_room():
    """``box_room(seed=0, spacing=0.03)``: (points, labels) of a 4 x 3 x 2.5 m room,
    floor 2 and three walls 1, with a table (7) and a box (5) inside."""
    return _box_room


def _make_place(bosw=None, boswp=None, *, scan="s", place=None, condition=None, objects=None):
    b = np.zeros(N_WORDS, np.int64) if bosw is None else np.asarray(bosw, np.int64)
    p = np.zeros((N_WORDS, N_WORDS), np.int64) if boswp is None else np.asarray(boswp, np.int64)
    return ScanDescription(scan, place, b, p, objects or Objects.empty(), condition=condition)


@pytest.fixture(scope="session")
def make_place():
    """``make_place(bosw, boswp, scan=, place=, condition=, objects=)``: a
    :class:`ScanDescription`."""
    return _make_place


@pytest.fixture
def write_scan_json(tmp_path: Path):
    """``write_scan_json(doc, name="scan")``: a folder under tmp_path holding scan.json."""

    def make(doc, name: str = "scan") -> Path:
        folder = tmp_path / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scan.json").write_text(json.dumps(doc))
        return folder

    return make


GOOD_SCAN = {
    "format": "semloc-scan/1",
    "name": "office-2-dim",
    "place": "office-2",
    "condition": "dim",
    "label_set": "sunrgbd37",
    "intrinsics": {"width": 640, "height": 480, "fx": 570.3, "fy": 570.3, "cx": 319.5, "cy": 239.5},
    "depth_scale": 1000.0,
}


@pytest.fixture
def good_scan_doc() -> dict:
    """A valid scan.json document (the example in docs/formats.md); a fresh copy per test."""
    return json.loads(json.dumps(GOOD_SCAN))


# ------------------------------------------------------------- order under xdist

#: the longest test files, longest first (per-file sums of `--durations=0` on the shared
#: 2-core machine, whole suite). `make test` runs `-n auto --dist loadfile`: each file runs
#: whole on one worker, and a worker takes the next file in the queue when it is almost
#: done. A long file taken last keeps one worker busy while the other has nothing left,
#: so these start first and the many short files fill in the end. The list only orders;
#: a file missing from it (or a stale entry) changes no result.
LONGEST_FIRST = (
    "baselines/test_baseline_evaluate.py",
    "fuzz/test_crash_safety.py",
    "cli/test_refine_cli.py",
    "batch/test_batch.py",
    "sim/test_sim_sequence.py",
    "evaluate/test_endtoend.py",
    "cli/test_pipeline_nyu40.py",
    "importers/test_realdata.py",
    "bench/test_bench_dense.py",
    "loop/test_loop_end_to_end.py",
    "bench/test_bench_icp.py",
    "fuzz/test_fuzz_readers.py",
    "matching/test_register.py",
    "sim/test_sim_rgbd.py",
    "matching/test_index_incremental.py",
    "evaluate/test_misses.py",
    "bench/test_bench_query.py",
    "segment/test_segment_tflite.py",
    "fuzz/test_fuzz_importers.py",
    "sim/test_sim_trajectory.py",
    "bench/test_bench_batch.py",
    "cli/test_sim_render_cli.py",
    "test_database.py",
    "loop/test_submaps.py",
    "fuzz/test_fuzz_database.py",
    "test_fusion_engines.py",
    "matching/test_match.py",
    "sim/test_sim_render.py",
)
_TESTS = Path(__file__).resolve().parent


def pytest_configure(config):
    # pytest-xdist queues the files by their number of tests unless told not to, which
    # puts the few-test, long end-to-end files last: keep the order made below instead
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """The files of LONGEST_FIRST first, in its order; the others after them in
    collection order. Tests keep their order within a file (a stable sort by file)."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}

    def key(item) -> int:
        try:
            rel = item.path.resolve().relative_to(_TESTS).as_posix()
        except ValueError:
            return len(rank)
        return rank.get(rel, len(rank))

    items.sort(key=key)
