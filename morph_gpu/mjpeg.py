"""Server-side rendering for ``GET /render/{agent}.mjpeg``: a GL worker thread that makes JPEGs.

OpenGL contexts belong to one thread, so one :class:`RenderWorker` thread owns the EGL context
and every renderer; other threads (or the asyncio loop, through :meth:`RenderWorker.submit` and
``asyncio.wrap_future``) hand it weight vectors (and a head and eye pose,
:class:`schemas.channels.Pose`) and get JPEG bytes back.

Drop policy: at most ``max_pending`` requests wait. When a new one arrives and the queue is full,
the OLDEST waiting request is dropped and its future fails with :class:`FrameDropped`; for a live
stream the newest weights are the ones worth drawing. Renderers are kept per frame size, at most
:data:`MAX_SIZES` of them (least recently used closed first).

The HTTP side sends ``MJPEG_CONTENT_TYPE`` and then :func:`multipart_part` for each frame.
"""

from __future__ import annotations

import collections
import contextlib
import io
import json
import os
import queue
import signal
import struct
import subprocess
import sys
import threading
from concurrent.futures import Future
from typing import IO, Any, Protocol

import numpy as np
import numpy.typing as npt

from morph_gpu.errors import MorphError, RenderError, RenderUnavailable, WeightError
from morph_gpu.model import MorphModel
from schemas.channels import Pose

#: Boundary and content type of the multipart stream (RFC 2046 section 5.1, as browsers expect).
BOUNDARY = "emomorphframe"
MJPEG_CONTENT_TYPE = f"multipart/x-mixed-replace; boundary={BOUNDARY}"
#: Renderers kept alive at once, one per distinct frame size.
MAX_SIZES = 4
#: Values of ``RenderWorker(antialias=...)``.
ANTIALIAS_CHOICES = ("auto", "msaa", "fxaa", "none")
#: Largest side a caller may ask for (a security limit: sizes may come from a URL).
MAX_STREAM_SIDE = 1024


class FrameDropped(RenderError):  # noqa: N818 - it names an event, not a failure of the caller
    """The request was dropped unrendered because newer requests filled the queue."""


def multipart_part(jpeg: bytes) -> bytes:
    """One part of a ``multipart/x-mixed-replace`` stream holding one JPEG frame."""
    head = (
        f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
    ).encode("ascii")
    return head + jpeg + b"\r\n"


def encode_jpeg(image: npt.NDArray[np.uint8], quality: int = 80) -> bytes:
    """Encode an (H, W, 3 or 4) frame as baseline JPEG (alpha dropped)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image[..., :3]), "RGB").save(
        buf, format="JPEG", quality=quality
    )
    return buf.getvalue()


_Request = tuple[npt.NDArray[np.float32] | None, tuple[int, int], Pose | None, "Future[bytes]"]


class RenderWorker:
    """A thread that renders weight vectors to JPEG, owning the GL context itself or driving a
    render process that does.

    Args:
        model: the face to draw (default: :func:`morph_gpu.default_face`, loaded after the GL
            context exists, so a machine without EGL fails fast). Only the default face with
            ``isolation="process"``.
        quality: JPEG quality 1..95.
        antialias: the renderer's antialiasing (:class:`morph_gpu.render.Renderer`):
            ``"auto"`` (the post-process edge filter on a software rasteriser, MSAA on a GPU),
            ``"msaa"``, ``"fxaa"`` or ``"none"``.
        samples: MSAA samples per pixel when the mode is msaa (0 or 1: none). On llvmpipe 4x
            MSAA makes a frame of the default face 3 to 4 times as expensive
            (docs/benchmarks/render.md).
        max_pending: requests that may wait (see the module's drop policy).
        isolation: ``"thread"``: the worker thread renders (simple; but moderngl holds the GIL
            while the driver draws, so on a software rasteriser other threads, an event loop
            included, stall for each frame); ``"process"``: a child process renders and the
            thread only waits on its pipe (what the bridge uses).

    Call :meth:`start` (raises :class:`~morph_gpu.errors.RenderUnavailable` when there is no GL),
    then :meth:`submit` or :meth:`render_jpeg`; call :meth:`close` when done.
    """

    def __init__(
        self,
        model: MorphModel | None = None,
        *,
        quality: int = 80,
        antialias: str = "auto",
        samples: int = 4,
        max_pending: int = 2,
        isolation: str = "thread",
    ) -> None:
        if isolation not in ("thread", "process"):
            raise ValueError(f"isolation must be thread or process, not {isolation!r}")
        if isolation == "process" and model is not None:
            raise ValueError("a render process draws the default face only")
        if antialias not in ANTIALIAS_CHOICES:
            raise ValueError(f"antialias must be one of {', '.join(ANTIALIAS_CHOICES)}")
        self.antialias = antialias
        self.isolation = isolation
        self.model = model
        #: Target names of the face, the order of weight vectors (known once started).
        self.target_names: tuple[str, ...] = () if model is None else model.target_names
        #: The GL_RENDERER string of the worker's context (known once started).
        self.gl_renderer = ""
        self.quality = min(max(int(quality), 1), 95)
        self.samples = min(max(int(samples), 0), 16)
        self._queue: queue.Queue[_Request | None] = queue.Queue(maxsize=max(1, max_pending))
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._start_error: BaseException | None = None
        self._backend: _Backend | None = None

    def start(self) -> None:
        """Start the thread and wait until its GL context (and the face) exist.

        Raises:
            RenderUnavailable: no GL context could be created (the thread has exited).
        """
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="morph-gpu-render", daemon=True)
        self._thread.start()
        self._started.wait()
        if self._start_error is not None:
            self._thread.join()
            self._thread = None
            raise self._start_error

    @property
    def child_pid(self) -> int | None:
        """The render process's id (``isolation="process"``, while one runs), else ``None``."""
        backend = self._backend
        proc = getattr(backend, "proc", None)
        return None if proc is None else int(proc.pid)

    def submit(
        self,
        weights: npt.ArrayLike | None,
        size: tuple[int, int] = (320, 320),
        pose: Pose | None = None,
    ) -> Future[bytes]:
        """Queue one frame, the head and eyes turned by ``pose`` (``None``: the rest pose); the
        future resolves to JPEG bytes.

        Raises:
            RenderError: the worker is not running or the size is out of range.
        """
        if self._thread is None:
            raise RenderError("RenderWorker is not started")
        w, h = int(size[0]), int(size[1])
        if not (16 <= w <= MAX_STREAM_SIDE and 16 <= h <= MAX_STREAM_SIDE):
            raise RenderError(f"frame size {w}x{h} outside 16..{MAX_STREAM_SIDE}")
        vec = None if weights is None else np.asarray(weights, dtype=np.float32)
        future: Future[bytes] = Future()
        with self._lock:
            while True:
                try:
                    self._queue.put_nowait((vec, (w, h), pose, future))
                    break
                except queue.Full:
                    try:
                        oldest = self._queue.get_nowait()
                    except queue.Empty:
                        continue
                    if oldest is not None:
                        oldest[3].set_exception(FrameDropped("dropped: a newer frame replaced it"))
        return future

    def render_jpeg(
        self,
        weights: npt.ArrayLike | None,
        size: tuple[int, int] = (320, 320),
        timeout: float = 10.0,
        pose: Pose | None = None,
    ) -> bytes:
        """Render one frame and wait for its JPEG bytes (from any thread but the worker's)."""
        return self.submit(weights, size, pose).result(timeout=timeout)

    def close(self) -> None:
        """Stop the thread after the queued frames; release the GL context."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join()
        self._thread = None

    def __enter__(self) -> RenderWorker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        try:
            backend: _Backend = (
                _ProcessBackend(self.quality, self.samples, self.antialias)
                if self.isolation == "process"
                else _ThreadBackend(self.model, self.quality, self.samples, self.antialias)
            )
        except Exception as exc:  # re-raised by start() in the caller's thread
            self._start_error = exc
            self._started.set()
            return
        self.target_names, self.gl_renderer = backend.target_names, backend.gl_renderer
        self._backend = backend
        self._started.set()
        try:
            while (request := self._queue.get()) is not None:
                weights, size, pose, future = request
                if not future.set_running_or_notify_cancel():
                    continue
                try:
                    future.set_result(backend.render(weights, size, pose))
                except MorphError as exc:
                    future.set_exception(exc)
        finally:
            backend.close()
            self._backend = None


class _Backend(Protocol):
    target_names: tuple[str, ...]
    gl_renderer: str

    def render(
        self,
        weights: npt.NDArray[np.float32] | None,
        size: tuple[int, int],
        pose: Pose | None = None,
    ) -> bytes: ...

    def close(self) -> None: ...


class _ThreadBackend:
    """Renders in the calling thread (the worker's): one renderer per size, LRU."""

    def __init__(
        self, model: MorphModel | None, quality: int, samples: int = 4, antialias: str = "auto"
    ) -> None:
        from morph_gpu.render import create_context

        self.quality = quality
        self.samples = samples
        self.antialias = antialias
        self.ctx = create_context()
        try:
            self.gl_renderer = str(self.ctx.info.get("GL_RENDERER", ""))
            if model is None:
                from morph_gpu.face import default_face

                model = default_face()
        except Exception:
            self.ctx.release()
            raise
        self.model = model
        self.target_names = model.target_names
        self.renderers: collections.OrderedDict[tuple[int, int], Any] = collections.OrderedDict()

    def render(
        self,
        weights: npt.NDArray[np.float32] | None,
        size: tuple[int, int],
        pose: Pose | None = None,
    ) -> bytes:
        from morph_gpu.render import Renderer

        if size not in self.renderers:
            if len(self.renderers) >= MAX_SIZES:
                self.renderers.popitem(last=False)[1].close()
            self.renderers[size] = Renderer(
                self.model,
                *size,
                antialias=self.antialias,
                samples=self.samples,
                context=self.ctx,
            )
        from morph_gpu.pose import gaze_once

        self.renderers.move_to_end(size)
        renderer = self.renderers[size]
        image = renderer.render(gaze_once(renderer.pose_rig, weights, pose), pose)
        return encode_jpeg(image, self.quality)

    def close(self) -> None:
        for renderer in self.renderers.values():
            renderer.close()
        self.renderers.clear()
        self.ctx.release()


# The render process's pipe protocol. Requests (parent to child): "<HHIB" width, height, weight
# count, the pose's parts (bit 1 head, bit 2 eyes), then that many little-endian float32 weights
# and four float32 (x, y, z, w) per part given, head first; width 0 asks the child to exit.
# Replies (child to parent): one kind byte and a "<I" length, then the payload: H hello (JSON:
# targets, renderer), U unavailable (text), J a JPEG, E an error (JSON: kind, message).
_REQUEST = struct.Struct("<HHIB")
_HEAD, _EYES = 1, 2
_REPLY = struct.Struct("<cI")
#: Longest reply accepted from the child (a JPEG of the largest frame is far smaller).
_MAX_REPLY_BYTES = 64 << 20


def _read_exact(stream: IO[bytes], n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = stream.read(n - len(data))
        if not chunk:
            raise EOFError("render process closed its pipe")
        data += chunk
    return data


def _read_reply(stream: IO[bytes]) -> tuple[bytes, bytes]:
    kind, length = _REPLY.unpack(_read_exact(stream, _REPLY.size))
    if length > _MAX_REPLY_BYTES:
        raise EOFError(f"render process sent a {length}-byte reply")
    return kind, _read_exact(stream, length)


def _write_reply(stream: IO[bytes], kind: bytes, payload: bytes) -> None:
    stream.write(_REPLY.pack(kind, len(payload)) + payload)
    stream.flush()


class _ProcessBackend:
    """Renders in a child process (``python -m morph_gpu.mjpeg``) that owns the GL context.

    moderngl holds the GIL while the driver works (a llvmpipe frame is tens of milliseconds of
    CPU), so a render thread would stall the caller's event loop for as long; a process does
    not. The worker thread that drives it waits on the pipe, which releases the GIL. A child
    that dies fails the frame in flight with :class:`RenderError` and is started again for the
    next one.
    """

    def __init__(self, quality: int, samples: int = 4, antialias: str = "auto") -> None:
        self.quality = quality
        self.samples = samples
        self.antialias = antialias
        self.proc: subprocess.Popen[bytes] | None = None
        self.target_names: tuple[str, ...] = ()
        self.gl_renderer = ""
        self._spawn()

    def _spawn(self) -> None:
        proc = subprocess.Popen(  # noqa: S603 - our own module, run by our interpreter
            [
                sys.executable,
                "-m",
                "morph_gpu.mjpeg",
                str(self.quality),
                str(self.samples),
                self.antialias,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        assert proc.stdout is not None  # asked for a pipe
        try:
            kind, payload = _read_reply(proc.stdout)
        except EOFError:
            kind, payload = b"U", f"render process exited with {proc.wait()}".encode()
        if kind != b"H":
            self._stop(proc)
            raise RenderUnavailable(payload.decode("utf-8", "replace"))
        hello = json.loads(payload)
        self.target_names = tuple(str(t) for t in hello["targets"])
        self.gl_renderer = str(hello["renderer"])
        self.proc = proc

    def render(
        self,
        weights: npt.NDArray[np.float32] | None,
        size: tuple[int, int],
        pose: Pose | None = None,
    ) -> bytes:
        if self.proc is None or self.proc.poll() is not None:
            self._spawn()
        proc = self.proc
        assert proc is not None  # spawned above
        assert proc.stdin is not None
        assert proc.stdout is not None
        vec = np.zeros(0, "<f4") if weights is None else np.asarray(weights, "<f4").ravel()
        parts, rotations = _pose_fields(pose)
        try:
            proc.stdin.write(
                _REQUEST.pack(size[0], size[1], vec.size, parts) + vec.tobytes() + rotations
            )
            proc.stdin.flush()
            kind, payload = _read_reply(proc.stdout)
        except (EOFError, OSError) as exc:
            self._stop(proc)
            self.proc = None
            raise RenderError(f"the render process died: {exc}") from None
        if kind == b"J":
            return payload
        error = json.loads(payload)
        cls = WeightError if error.get("kind") == "WeightError" else RenderError
        raise cls(str(error.get("message", "render failed")))

    @staticmethod
    def _stop(proc: subprocess.Popen[bytes]) -> None:
        with contextlib.suppress(OSError, ValueError):
            if proc.stdin is not None:
                proc.stdin.write(_REQUEST.pack(0, 0, 0, 0))
                proc.stdin.close()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()

    def close(self) -> None:
        if self.proc is not None:
            self._stop(self.proc)
            self.proc = None


def _pose_fields(pose: Pose | None) -> tuple[int, bytes]:
    """A pose as the request's part bits and its quaternions' bytes."""
    if pose is None:
        return 0, b""
    parts = 0
    values: list[float] = []
    for bit, q in ((_HEAD, pose.head), (_EYES, pose.eyes)):
        if q is not None:
            parts |= bit
            values.extend(q)
    return parts, np.asarray(values, "<f4").tobytes()


def _read_pose(stream: IO[bytes], parts: int) -> Pose | None:
    """The pose that follows a request's weights (``None`` when no part is given)."""
    if not parts:
        return None
    quats: list[tuple[float, float, float, float] | None] = []
    for bit in (_HEAD, _EYES):
        if parts & bit:
            x, y, z, w = (float(v) for v in np.frombuffer(_read_exact(stream, 16), "<f4"))
            quats.append((x, y, z, w))
        else:
            quats.append(None)
    return Pose(head=quats[0], eyes=quats[1])


def _child(quality: int, samples: int, antialias: str = "auto") -> int:
    """The render process: hello, then one reply per request until width 0 or EOF."""
    # Frames go out on the original stdout; anything else printing to fd 1 lands on stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when this process ends
    stdin = sys.stdin.buffer
    try:
        backend = _ThreadBackend(None, quality, samples, antialias)
    except RenderUnavailable as exc:
        _write_reply(out, b"U", str(exc).encode())
        return 1
    hello = {"targets": list(backend.target_names), "renderer": backend.gl_renderer}
    _write_reply(out, b"H", json.dumps(hello).encode())
    try:
        while True:
            try:
                width, height, count, parts = _REQUEST.unpack(_read_exact(stdin, _REQUEST.size))
            except EOFError:
                return 0
            if width == 0:
                return 0
            raw = _read_exact(stdin, 4 * count)
            weights = np.frombuffer(raw, "<f4").astype(np.float32) if count else None
            pose = _read_pose(stdin, parts)
            try:
                _write_reply(out, b"J", backend.render(weights, (width, height), pose))
            except MorphError as exc:
                error = {"kind": type(exc).__name__, "message": str(exc)[:500]}
                _write_reply(out, b"E", json.dumps(error).encode())
    finally:
        backend.close()


if __name__ == "__main__":
    # argv: quality, MSAA samples, antialias mode (each optional, in that order).
    numbers = [int(a) for a in sys.argv[1:3]]
    quality, samples = numbers + [80, 4][len(numbers) :]
    mode = sys.argv[3] if len(sys.argv) > 3 else "auto"
    raise SystemExit(_child(quality, samples, mode if mode in ANTIALIAS_CHOICES else "auto"))
