"""GL test setup: one standalone EGL context for the whole session."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from agent_bridge.pytest_plugin import require
from morph_gpu.errors import RenderUnavailable
from morph_gpu.render import create_context


@pytest.fixture(scope="session")
def gl_context() -> Iterator[Any]:
    """A shared moderngl context (EGL, llvmpipe is enough); skips or fails (CI) without one."""
    try:
        ctx = create_context()
    except RenderUnavailable as exc:
        require(str(exc))
    yield ctx
    ctx.release()
