"""Fixtures of the hostile-input tests: the seeds, built once per session."""

from __future__ import annotations

import pytest
from fuzz_support import Seeds


@pytest.fixture(scope="session")
def seeds(tmp_path_factory) -> Seeds:
    """Every reader's smallest valid input (see fuzz_support.Seeds)."""
    return Seeds(tmp_path_factory.mktemp("fuzz"))
