"""The MJPEG render worker: JPEG frames from a GL thread, per-size renderers, drop policy."""

from __future__ import annotations

import contextlib
import io
import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest
from PIL import Image

from agent_bridge.pytest_plugin import require
from morph_gpu import TARGET_NAMES, default_face
from morph_gpu.errors import RenderError, RenderUnavailable, WeightError
from morph_gpu.mjpeg import MJPEG_CONTENT_TYPE, FrameDropped, RenderWorker, multipart_part
from morph_gpu.pose import quat_about
from schemas.channels import Pose

pytestmark = pytest.mark.gl


def decode(jpeg: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), float)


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


@pytest.fixture(scope="module")
def process_worker() -> Iterator[RenderWorker]:
    """A started worker whose frames are rendered in a child process."""
    w = RenderWorker(isolation="process")
    try:
        w.start()
    except RenderUnavailable as exc:
        require(str(exc))
    yield w
    w.close()


def test_process_worker_draws_what_the_thread_draws(
    worker: RenderWorker, process_worker: RenderWorker
) -> None:
    """The render process and the in-thread renderer give the same frame for the same weights;
    a bad weight vector fails that frame only."""
    assert process_worker.target_names == TARGET_NAMES
    assert process_worker.gl_renderer  # the child reported its GL_RENDERER
    happy = np.zeros(len(TARGET_NAMES), np.float32)
    happy[TARGET_NAMES.index("happy")] = 1.0
    a = np.asarray(Image.open(io.BytesIO(process_worker.render_jpeg(happy, (96, 96)))), float)
    b = np.asarray(Image.open(io.BytesIO(worker.render_jpeg(happy, (96, 96)))), float)
    assert a.shape == b.shape == (96, 96, 3)
    assert np.abs(a - b).mean() < 0.5
    with pytest.raises(WeightError):
        process_worker.render_jpeg(happy[:3], (96, 96))
    assert process_worker.render_jpeg(None, (64, 64))[:2] == b"\xff\xd8"


def test_a_killed_render_process_is_replaced(process_worker: RenderWorker) -> None:
    """Killing the render process fails the frame in flight (RenderError) or none; the next
    frame comes from a fresh process."""
    pid = process_worker.child_pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(RenderError):
        process_worker.render_jpeg(None, (64, 64))
    assert process_worker.render_jpeg(None, (64, 64))[:2] == b"\xff\xd8"
    assert process_worker.child_pid not in (None, pid)


def test_antialias_and_samples_reach_the_render_process() -> None:
    """antialias="none" and MSAA with samples=0 draw the same frame in the child; 4x MSAA and
    the edge filter draw the same face with other edges."""
    frames = {}
    for mode, samples in (("none", 4), ("msaa", 0), ("msaa", 4), ("fxaa", 4)):
        with RenderWorker(isolation="process", antialias=mode, samples=samples) as worker:
            frames[mode, samples] = worker.render_jpeg(None, (96, 96))
    assert frames["none", 4] == frames["msaa", 0]
    aliased = np.asarray(Image.open(io.BytesIO(frames["none", 4])), float)
    for key in (("msaa", 4), ("fxaa", 4)):
        smooth = np.asarray(Image.open(io.BytesIO(frames[key])), float)
        assert 0.05 < np.abs(aliased - smooth).mean() < 3.0, key
    with pytest.raises(ValueError, match="antialias"):
        RenderWorker(antialias="smaa")


def test_the_pose_reaches_the_render_process(
    worker: RenderWorker, process_worker: RenderWorker
) -> None:
    """A head turn and a gaze sent with the weights turn the face in the child as in the
    thread; the same weights without a pose draw the rest frame."""
    turn = Pose(head=quat_about((0.0, 1.0, 0.0), 12.0), eyes=quat_about((0.0, 1.0, 0.0), 10.0))
    rest = decode(process_worker.render_jpeg(None, (96, 96)))
    posed = decode(process_worker.render_jpeg(None, (96, 96), pose=turn))
    in_thread = decode(worker.render_jpeg(None, (96, 96), pose=turn))
    assert np.abs(posed - in_thread).mean() < 0.5
    assert np.abs(posed - rest).mean() > 2.0
    head_only = decode(process_worker.render_jpeg(None, (96, 96), pose=Pose(head=turn.head)))
    assert 0.0 < np.abs(head_only - posed).mean() < np.abs(posed - rest).mean()
    assert decode(process_worker.render_jpeg(None, (96, 96), pose=Pose())).tolist() == rest.tolist()
    with pytest.raises(RenderError, match="quaternion"):
        process_worker.render_jpeg(None, (64, 64), pose=Pose(head=(0.0, 0.0, 0.0, 0.0)))
    assert process_worker.render_jpeg(None, (64, 64))[:2] == b"\xff\xd8"


def test_the_eyes_turn_once_when_the_pose_turns_them(worker: RenderWorker) -> None:
    """The eyeLook shapes and pose.eyes carry the same gaze: with both, the worker draws the
    eyes turned by the pose alone (the shapes left out), not twice as far."""
    look = np.zeros(len(TARGET_NAMES), np.float32)
    look[TARGET_NAMES.index("eyeLookOutLeft")] = look[TARGET_NAMES.index("eyeLookInRight")] = 0.4
    gaze = Pose(eyes=quat_about((0.0, 1.0, 0.0), 12.0))
    both = decode(worker.render_jpeg(look, (128, 128), pose=gaze))
    pose_only = decode(worker.render_jpeg(None, (128, 128), pose=gaze))
    shapes_only = decode(worker.render_jpeg(look, (128, 128)))
    assert np.abs(both - pose_only).mean() < 1e-9
    assert np.abs(shapes_only - decode(worker.render_jpeg(None, (128, 128)))).mean() > 0.05
