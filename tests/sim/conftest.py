"""Fixtures for the simulator tests: small, fast configs and one shared small dataset."""

from __future__ import annotations

import pytest

from semloc.sim import SimConfig, simulate


@pytest.fixture(scope="session")
def small_config() -> SimConfig:
    """4 rooms x 2 scans at a low density: twins and a once-scanned room included."""
    return SimConfig(
        rooms=4,
        scans=2,
        seed=7,
        density=150.0,
        twins=1.0,
        once=0.3,
        kinds=("office", "bedroom", "bathroom"),
    )


@pytest.fixture(scope="session")
def small_scans(small_config):
    """Every scan of ``small_config``, in memory (generated once per session)."""
    return list(simulate(small_config))
