"""Shared test setup: asyncio debug mode, the corpus location, component checks.

Test layers: ``tests/unit`` (pure code, no I/O), ``tests/integration`` (real Mosquitto, real
sockets), ``tests/gl`` (EGL on llvmpipe), ``tests/browser`` (real Chromium).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from agent_bridge.pytest_plugin import require

ROOT = Path(__file__).resolve().parents[1]
#: The RAVDESS corpus beside the checkout (../shared/data/ravdess), or EMOMORPH_DATA.
RAVDESS = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"

# Asyncio debug mode makes a blocking call on the event loop (>100 ms) show up in the log.
os.environ.setdefault("PYTHONASYNCIODEBUG", "1")


@pytest.fixture(scope="session")
def ravdess() -> Path:
    """The RAVDESS folder; skips outside CI when absent, fails under CI."""
    if not (RAVDESS / "labels.csv").exists():
        require(f"RAVDESS corpus not found at {RAVDESS}")
    return RAVDESS
