"""Fixtures of the CLI tests."""

from __future__ import annotations

import pytest

from semloc.bench.synth import synthetic_places
from semloc.io.place import write_place
from semloc.io.scan import ScanInfo, write_scan_info


@pytest.fixture
def place_scans(tmp_path):
    """Scan folders holding only scan.json and place.json (no cloud)."""
    folders = []
    for place in synthetic_places(6, seed=5):
        folder = tmp_path / "ds" / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place=place.place))
        write_place(folder / "place.json", place)
        folders.append(folder)
    return folders
