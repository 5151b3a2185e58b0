"""Shared fixtures: small factories for labelled point boxes, places and scan folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from semloc.labels import N_WORDS
from semloc.types import Objects, Place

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


def _make_place(bosw=None, boswp=None, *, scan="s", place=None, condition=None, objects=None):
    b = np.zeros(N_WORDS, np.int64) if bosw is None else np.asarray(bosw, np.int64)
    p = np.zeros((N_WORDS, N_WORDS), np.int64) if boswp is None else np.asarray(boswp, np.int64)
    return Place(scan, place, b, p, objects or Objects.empty(), condition=condition)


@pytest.fixture(scope="session")
def make_place():
    """``make_place(bosw, boswp, scan=, place=, condition=, objects=)``: a :class:`Place`."""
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
    """A valid scan.json document (DESIGN.md's example); a fresh copy per test."""
    return json.loads(json.dumps(GOOD_SCAN))
