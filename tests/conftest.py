"""Suite-wide fixtures."""

from __future__ import annotations

import procs
import pytest


@pytest.fixture(autouse=True)
def _no_child_left_running():
    """A child a test started (tests/procs.py) never outlives the test, also when the test fails."""
    yield
    procs.end_leftovers()
