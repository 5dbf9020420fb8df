"""Server-side rendering for ``GET /render/{agent}.mjpeg``: a GL worker thread that makes JPEGs.

OpenGL contexts belong to one thread, so one :class:`RenderWorker` thread owns the EGL context
and every renderer; other threads (or the asyncio loop, through :meth:`RenderWorker.submit` and
``asyncio.wrap_future``) hand it weight vectors and get JPEG bytes back.

Drop policy: at most ``max_pending`` requests wait. When a new one arrives and the queue is full,
the OLDEST waiting request is dropped and its future fails with :class:`FrameDropped`; for a live
stream the newest weights are the ones worth drawing. Renderers are kept per frame size, at most
:data:`MAX_SIZES` of them (least recently used closed first).

The HTTP side sends ``MJPEG_CONTENT_TYPE`` and then :func:`multipart_part` for each frame.
"""

from __future__ import annotations

import collections
import io
import queue
import threading
from concurrent.futures import Future
from typing import Any

import numpy as np
import numpy.typing as npt

from morph_gpu.errors import MorphError, RenderError
from morph_gpu.model import MorphModel

#: Boundary and content type of the multipart stream (RFC 2046 section 5.1, as browsers expect).
BOUNDARY = "emomorphframe"
MJPEG_CONTENT_TYPE = f"multipart/x-mixed-replace; boundary={BOUNDARY}"
#: Renderers kept alive at once, one per distinct frame size.
MAX_SIZES = 4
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


_Request = tuple[npt.NDArray[np.float32] | None, tuple[int, int], "Future[bytes]"]


class RenderWorker:
    """A thread that owns a GL context and renders weight vectors to JPEG.

    Args:
        model: the face to draw (default: :func:`morph_gpu.default_face`, built in the worker
            thread after its GL context exists, so a machine without EGL fails fast).
        quality: JPEG quality 1..95.
        max_pending: requests that may wait (see the module's drop policy).

    Call :meth:`start` (raises :class:`~morph_gpu.errors.RenderUnavailable` when there is no GL),
    then :meth:`submit` or :meth:`render_jpeg`; call :meth:`close` when done.
    """

    def __init__(
        self, model: MorphModel | None = None, *, quality: int = 80, max_pending: int = 2
    ) -> None:
        self.model = model
        #: Target names of the face, the order of weight vectors (known once started).
        self.target_names: tuple[str, ...] = () if model is None else model.target_names
        #: The GL_RENDERER string of the worker's context (known once started).
        self.gl_renderer = ""
        self.quality = min(max(int(quality), 1), 95)
        self._queue: queue.Queue[_Request | None] = queue.Queue(maxsize=max(1, max_pending))
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._start_error: BaseException | None = None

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

    def submit(
        self, weights: npt.ArrayLike | None, size: tuple[int, int] = (320, 320)
    ) -> Future[bytes]:
        """Queue one frame; the future resolves to JPEG bytes.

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
                    self._queue.put_nowait((vec, (w, h), future))
                    break
                except queue.Full:
                    try:
                        oldest = self._queue.get_nowait()
                    except queue.Empty:
                        continue
                    if oldest is not None:
                        oldest[2].set_exception(FrameDropped("dropped: a newer frame replaced it"))
        return future

    def render_jpeg(
        self,
        weights: npt.ArrayLike | None,
        size: tuple[int, int] = (320, 320),
        timeout: float = 10.0,
    ) -> bytes:
        """Render one frame and wait for its JPEG bytes (from any thread but the worker's)."""
        return self.submit(weights, size).result(timeout=timeout)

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
        from morph_gpu.render import Renderer, create_context

        try:
            ctx = create_context()
        except MorphError as exc:
            self._start_error = exc
            self._started.set()
            return
        try:
            self.gl_renderer = str(ctx.info.get("GL_RENDERER", ""))
            if self.model is None:
                from morph_gpu.face import default_face

                self.model = default_face()
                self.target_names = self.model.target_names
        except Exception as exc:  # re-raised by start() in the caller's thread
            ctx.release()
            self._start_error = exc
            self._started.set()
            return
        self._started.set()
        model = self.model
        renderers: collections.OrderedDict[tuple[int, int], Any] = collections.OrderedDict()
        try:
            while (request := self._queue.get()) is not None:
                weights, size, future = request
                if not future.set_running_or_notify_cancel():
                    continue
                try:
                    if size not in renderers:
                        if len(renderers) >= MAX_SIZES:
                            renderers.popitem(last=False)[1].close()
                        renderers[size] = Renderer(model, *size, context=ctx)
                    renderers.move_to_end(size)
                    image = renderers[size].render(weights)
                    future.set_result(encode_jpeg(image, self.quality))
                except MorphError as exc:
                    future.set_exception(exc)
        finally:
            for renderer in renderers.values():
                renderer.close()
            ctx.release()
