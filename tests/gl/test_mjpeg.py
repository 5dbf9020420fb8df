"""The MJPEG render worker: JPEG frames from a GL thread, per-size renderers, drop policy."""

from __future__ import annotations

import io
from collections.abc import Iterator

import numpy as np
import pytest
from PIL import Image

from agent_bridge.pytest_plugin import require
from morph_gpu import TARGET_NAMES, default_face
from morph_gpu.errors import RenderError, RenderUnavailable, WeightError
from morph_gpu.mjpeg import MJPEG_CONTENT_TYPE, FrameDropped, RenderWorker, multipart_part

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def worker() -> Iterator[RenderWorker]:
    """A started worker for the default face."""
    w = RenderWorker(default_face())
    try:
        w.start()
    except RenderUnavailable as exc:
        require(str(exc))
    yield w
    w.close()


def test_frames_are_jpegs_of_the_asked_size(worker: RenderWorker) -> None:
    """Two sizes give decodable JPEGs of those sizes; happy differs from neutral."""
    neutral = worker.render_jpeg(None, (96, 80))
    happy = np.zeros(len(TARGET_NAMES), np.float32)
    happy[TARGET_NAMES.index("happy")] = 1.0
    smiling = worker.render_jpeg(happy, (64, 64))
    assert neutral[:2] == b"\xff\xd8"
    assert Image.open(io.BytesIO(neutral)).size == (96, 80)
    assert Image.open(io.BytesIO(smiling)).size == (64, 64)
    again = np.asarray(Image.open(io.BytesIO(worker.render_jpeg(None, (64, 64)))), float)
    assert np.abs(again - np.asarray(Image.open(io.BytesIO(smiling)), float)).mean() > 0.5


def test_bad_requests_fail_their_future_only(worker: RenderWorker) -> None:
    """A NaN weight fails that frame with WeightError; the next frame still renders."""
    bad = np.full(len(TARGET_NAMES), np.nan, np.float32)
    with pytest.raises(WeightError):
        worker.render_jpeg(bad, (64, 64))
    with pytest.raises(RenderError):
        worker.submit(None, (10_000, 64))
    assert worker.render_jpeg(None, (64, 64))[:2] == b"\xff\xd8"


def test_oldest_request_is_dropped_when_full(worker: RenderWorker) -> None:
    """Flooding the queue drops older frames with FrameDropped; the newest always renders."""
    futures = [worker.submit(None, (64, 64)) for _ in range(12)]
    assert futures[-1].result(timeout=30)[:2] == b"\xff\xd8"
    dropped = [f for f in futures if isinstance(f.exception(timeout=30), FrameDropped)]
    assert dropped


def test_multipart_part_framing() -> None:
    """A part carries the boundary, the JPEG type and the exact length."""
    part = multipart_part(b"\xff\xd8abc")
    boundary = MJPEG_CONTENT_TYPE.split("boundary=")[1]
    assert part.startswith(f"--{boundary}\r\n".encode())
    assert b"Content-Length: 5\r\n\r\n\xff\xd8abc\r\n" in part
