"""Test setup: the repo-level warp kernel cache and quiet warp output."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parent.parent / ".warpcache"))

import pytest  # noqa: E402
import warp as wp  # noqa: E402

if hasattr(wp.config, "log_level"):
    wp.config.log_level = 40  # errors only
wp.config.verbose = False


@pytest.fixture(scope="session", autouse=True)
def warp_init():
    """Initialise warp once per test session."""
    wp.init()
    yield
