"""``GET /render/{agent}.mjpeg``: the face rendered on the server, as a multipart JPEG stream.

Any ``<img src=".../render/agent.mjpeg">`` shows it; no WebGL is needed in the client. An output
of the frame stream (:mod:`agent_bridge.outputs.base`): it wants the agents someone watches here.

- Rendering never runs on the event loop: one :class:`morph_gpu.mjpeg.RenderWorker` (a process)
  owns the GL context; the loop hands it weight vectors and the frame's pose (the head turned by
  ``pose.head``, the eyeballs by ``pose.eyes``) and gets JPEG bytes back.
- Once per agent per render frame: of the ticker's frames (``fps``), those that start a new
  ``render_fps`` period are rendered, one JPEG per agent however many clients watch it, and that
  same part goes to every client of the agent. At most one render per agent is in flight; of the
  frames that come meanwhile only the newest waits, and is rendered next (older ones are skipped
  and counted): a slow render makes the stream skip to the current frame, never queue.
- While the weights and the pose do not change (a still face) nothing is rendered or sent,
  except the last part once every :data:`KEEPALIVE_S`, so proxies and clients see a live
  stream at a trickle.
- Latest frame wins per client: a frame is written to a client only while its unsent bytes are
  at most ``viewer_buffer_bytes``; otherwise that client skips the frame (counted). A stalled
  client so holds at most that much plus one frame (and a send buffer bounded by ``SO_SNDBUF``),
  and costs the other clients nothing: writes are synchronous and never awaited per client.
- Limits: ``render_max_clients`` clients in all (503 past it); the token and Origin rules of
  ``/ws`` (checked by :class:`agent_bridge.outputs.websocket.ViewerServer`); 404 for an agent
  the hub does not know. Anything a client sends after its request is read and discarded.
- Shutdown: each client gets the closing boundary and its connection is closed (aborted when
  it has unsent bytes), and the render process is stopped.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import socket
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from agent_bridge.config import BridgeConfig
from agent_bridge.outputs.base import Frame, RigLike
from schemas import SentenceAnalysis
from schemas.channels import Pose

if TYPE_CHECKING:
    from agent_bridge.outputs import OutputContext

log = logging.getLogger("emomorph.render")

#: While the face does not change, its last part is sent again this often (seconds).
KEEPALIVE_S = 1.0
#: The stream's response head (no Content-Length: the body ends when the connection closes).
_HEAD_FIELDS = (
    ("Cache-Control", "no-store"),
    ("Pragma", "no-cache"),
    ("X-Content-Type-Options", "nosniff"),
    ("Connection", "close"),
)


class MjpegClient(asyncio.Protocol):
    """One MJPEG client connection (the asyncio protocol that owns it once the head is sent)."""

    def __init__(self, streams: MjpegStreams, agent: str, buffer_bytes: int) -> None:
        self.streams = streams
        self.agent = agent
        self.buffer_bytes = buffer_bytes
        self.transport: asyncio.Transport | None = None
        self.frames_sent = 0
        self.frames_skipped = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)  # set by the front
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        pass  # the request was read; a client has nothing more to say (discarded, not held)

    def eof_received(self) -> bool | None:
        return False

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self.streams.remove(self)

    def offer(self, part: bytes) -> bool:
        """Write ``part`` unless this client is behind (then the frame is skipped)."""
        transport = self.transport
        if transport is None or transport.is_closing():
            return False
        if transport.get_write_buffer_size() > self.buffer_bytes:
            self.frames_skipped += 1
            return False
        transport.write(part)
        self.frames_sent += 1
        return True

    def finish(self, closing: bytes) -> None:
        """End the stream: the closing boundary, then close (abort when data is still unsent)."""
        transport = self.transport
        if transport is None or transport.is_closing():
            return
        if transport.get_write_buffer_size() > self.buffer_bytes:
            transport.abort()
            return
        transport.write(closing)
        transport.close()


class _Channel:
    """The clients of one agent and what was last rendered for them."""

    def __init__(self, agent: str) -> None:
        self.agent = agent
        self.clients: set[MjpegClient] = set()
        self.period = -1  # the render_fps period of the last frame taken
        self.rendering = False
        #: The newest frame that came while rendering (rendered next; an older one is skipped).
        self.waiting: tuple[npt.NDArray[np.float32], Pose | None, float] | None = None
        self.last_weights: npt.NDArray[np.float32] | None = None
        self.last_pose: Pose | None = None
        self.last_part: bytes | None = None
        self.last_sent_t = -math.inf
        self.frames_rendered = 0
        self.frames_reused = 0
        self.frames_busy = 0


class MjpegStreams:
    """The MJPEG side of the bridge: the render worker, one channel per watched agent.

    Args:
        config: settings (``render_*``, ``viewer_buffer_bytes``, ``profile``).
        rig_for: ``rig_for(profile, target_names)`` returns the rig for the face's targets
            (``RigProvider.retarget(...).rig``: it drives the names it matched, in its own
            ``targets`` order); the profile is ``config.animation.profile``.
        worker_factory: makes the (unstarted) render worker; by default
            ``morph_gpu.mjpeg.RenderWorker`` for the default face.

    Call :meth:`start` (raises ``RenderUnavailable`` when there is no EGL), then :meth:`open`
    for each request, and :meth:`close` at shutdown; frames come through :meth:`consume`.
    """

    name = "render"

    def __init__(
        self,
        config: BridgeConfig,
        rig_for: Callable[[str, tuple[str, ...]], RigLike],
        *,
        worker_factory: Callable[[], Any] | None = None,
    ) -> None:
        self.config = config
        self.rig_for = rig_for
        self.size = config.outputs.render.dimensions
        self.fps = config.outputs.render.fps
        self._worker_factory = worker_factory or self._default_worker
        self.worker: Any = None
        self.channels: dict[str, _Channel] = {}
        self.rejected = 0
        self.closing = False
        self._rig: RigLike | None = None
        self._slots = np.zeros(0, np.int64)  # where each rig target sits in the face's order
        self._target_count = 0
        self._closing_part = b""
        self._content_type = ""
        self._part: Callable[[bytes], bytes] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.failures = 0

    def _default_worker(self) -> Any:
        from morph_gpu.mjpeg import RenderWorker

        return RenderWorker(
            quality=self.config.outputs.render.quality,
            antialias=self.config.outputs.render.antialias,
            samples=self.config.outputs.render.samples,
            max_pending=self.config.outputs.render.max_clients,
            isolation="process",
        )

    async def start(self) -> None:
        """Start the render worker and its render process, which loads the face (off the loop).

        Raises:
            RenderUnavailable: no EGL / OpenGL 3.3 context can be made on this machine.
        """
        from morph_gpu.mjpeg import BOUNDARY, MJPEG_CONTENT_TYPE, multipart_part

        self._content_type = MJPEG_CONTENT_TYPE
        self._closing_part = f"--{BOUNDARY}--\r\n".encode("ascii")
        self._part = multipart_part
        self._loop = asyncio.get_running_loop()
        worker = await asyncio.to_thread(self._worker_factory)
        await asyncio.to_thread(worker.start)
        try:
            names = tuple(worker.target_names)
            self._rig = self.rig_for(self.config.animation.profile, names)
            self._slots = np.array([names.index(t) for t in self._rig.targets], np.int64)
        except BaseException:
            await asyncio.to_thread(worker.close)
            raise
        self.worker = worker
        self._target_count = len(names)
        log.info(
            "rendering /render/{agent}.mjpeg at %dx%d, %g fps (%s)",
            *self.size,
            self.fps,
            getattr(worker, "gl_renderer", "GL"),
        )

    @property
    def client_count(self) -> int:
        return sum(len(c.clients) for c in self.channels.values())

    def stats(self) -> dict[str, int]:
        """Counters for ``/healthz`` (``render``): clients and agents watched now, requests
        refused, frames rendered, re-sent unchanged and skipped while a render was in flight by
        the channels alive, frames sent and skipped (latest frame wins) to the clients connected
        now."""
        clients = [c for ch in self.channels.values() for c in ch.clients]
        return {
            "clients": len(clients),
            "agents": len(self.channels),
            "rejected": self.rejected,
            "frames_rendered": sum(ch.frames_rendered for ch in self.channels.values()),
            "frames_reused": sum(ch.frames_reused for ch in self.channels.values()),
            "frames_busy": sum(ch.frames_busy for ch in self.channels.values()),
            "frames_sent": sum(c.frames_sent for c in clients),
            "frames_skipped": sum(c.frames_skipped for c in clients),
        }

    # clients --------------------------------------------------------------------------------
    def full(self) -> bool:
        """Whether one more client would pass ``render_max_clients``."""
        return self.client_count >= self.config.outputs.render.max_clients

    def open(self, transport: asyncio.Transport, agent: str) -> MjpegClient:
        """Start the stream for ``agent`` on ``transport`` (the request is already checked):
        the response head goes out now, the frames from the agent's channel."""
        sock = transport.get_extra_info("socket")
        if sock is not None:
            # As for /ws viewers: a fixed send buffer, so a stalled client reaches the skip soon.
            with contextlib.suppress(OSError):
                sock.setsockopt(
                    socket.SOL_SOCKET, socket.SO_SNDBUF, self.config.outputs.render.buffer_bytes
                )
        head = "HTTP/1.1 200 OK\r\n" + f"Content-Type: {self._content_type}\r\n"
        head += "".join(f"{name}: {value}\r\n" for name, value in _HEAD_FIELDS) + "\r\n"
        transport.write(head.encode("ascii"))
        client = MjpegClient(self, agent, self.config.outputs.render.buffer_bytes)
        channel = self.channels.get(agent)
        if channel is None:
            channel = _Channel(agent)
            self.channels[agent] = channel
        channel.clients.add(client)
        if channel.last_part is not None:
            client.transport = transport  # the newest frame at once, before the next tick
            client.offer(channel.last_part)
        return client

    def remove(self, client: MjpegClient) -> None:
        channel = self.channels.get(client.agent)
        if channel is not None:
            channel.clients.discard(client)
            if not channel.clients and not channel.rendering:
                del self.channels[client.agent]

    # the output seam ------------------------------------------------------------------------
    def wants(self, agent: str) -> bool:
        channel = self.channels.get(agent)
        return channel is not None and bool(channel.clients)

    def watchers(self, agent: str) -> int:
        channel = self.channels.get(agent)
        return 0 if channel is None else len(channel.clients)

    def counters(self) -> dict[str, int]:
        return self.stats()

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """The stream shows the face only."""

    def consume(self, frames: Sequence[Frame]) -> None:
        """Render the frames that start a new render period, one per agent at a time."""
        if self.worker is None or self.closing or self._rig is None:
            return
        for frame in frames:
            channel = self.channels.get(frame.agent)
            if channel is None or not channel.clients:
                continue
            period = math.floor(frame.t * self.fps + 1e-6)
            if period == channel.period:
                continue
            channel.period = period
            weights, pose = self.face_weights(frame), frame.pose
            last = channel.last_weights
            if (
                channel.last_part is not None
                and last is not None
                and np.array_equal(weights, last)
                and pose == channel.last_pose
            ):
                if frame.t - channel.last_sent_t >= KEEPALIVE_S:
                    channel.frames_reused += 1
                    self._send(channel, channel.last_part, frame.t)
                continue
            if channel.rendering:
                if channel.waiting is not None:
                    channel.frames_busy += 1  # skipped for a newer one
                channel.waiting = (weights, pose, frame.t)
                continue
            self._submit(channel, weights, pose, frame.t)

    def _submit(
        self,
        channel: _Channel,
        weights: npt.NDArray[np.float32],
        pose: Pose | None,
        t: float,
    ) -> None:
        channel.rendering = True
        future = self.worker.submit(weights, self.size, pose)
        future.add_done_callback(lambda f: self._from_worker(channel, weights, pose, t, f))

    def face_weights(self, frame: Frame) -> npt.NDArray[np.float32]:
        """The frame's weights in the face's target order."""
        weights = np.zeros(self._target_count, np.float32)
        if self._rig is not None:
            weights[self._slots] = frame.weights(self._rig)
        return weights

    def _from_worker(
        self,
        channel: _Channel,
        weights: npt.NDArray[np.float32],
        pose: Pose | None,
        t: float,
        future: concurrent.futures.Future[bytes],
    ) -> None:
        # Called in the worker's thread: the result is handled on the loop.
        if self._loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                self._loop.call_soon_threadsafe(self._rendered, channel, weights, pose, t, future)

    def _rendered(
        self,
        channel: _Channel,
        weights: npt.NDArray[np.float32],
        pose: Pose | None,
        t: float,
        future: concurrent.futures.Future[bytes],
    ) -> None:
        from morph_gpu.errors import MorphError
        from morph_gpu.mjpeg import FrameDropped

        channel.rendering = False
        waiting, channel.waiting = channel.waiting, None
        if not channel.clients and self.channels.get(channel.agent) is channel:
            del self.channels[channel.agent]
        if self.closing or future.cancelled():
            return
        if waiting is not None and future.exception() is None and _same(waiting, weights, pose):
            channel.frames_busy += 1  # it shows the face just drawn: nothing new to send
        elif waiting is not None and channel.clients and self.worker is not None:
            self._submit(channel, *waiting)  # the newest frame next, whatever this one gave
        try:
            jpeg = future.result()
        except FrameDropped:
            return
        except MorphError as exc:
            self.failures += 1
            if self.failures == 1 or self.failures % 100 == 0:
                log.error("rendering %s failed (%d): %s", channel.agent, self.failures, exc)  # noqa: TRY400
            return
        assert self._part is not None  # start() ran
        part = self._part(jpeg)
        channel.last_weights, channel.last_pose, channel.last_part = weights, pose, part
        channel.frames_rendered += 1
        self._send(channel, part, t)

    def _send(self, channel: _Channel, part: bytes, t: float) -> None:
        channel.last_sent_t = t
        for client in list(channel.clients):
            client.offer(part)

    # shutdown -------------------------------------------------------------------------------
    async def close(self) -> None:
        """End every stream and stop the render process; idempotent."""
        self.closing = True
        for channel in list(self.channels.values()):
            for client in list(channel.clients):
                client.finish(self._closing_part)
        worker, self.worker = self.worker, None
        if worker is not None:
            await asyncio.to_thread(worker.close)


def _same(
    waiting: tuple[npt.NDArray[np.float32], Pose | None, float],
    weights: npt.NDArray[np.float32],
    pose: Pose | None,
) -> bool:
    return waiting[1] == pose and np.array_equal(waiting[0], weights)


def build(context: OutputContext) -> MjpegStreams | None:
    """The MJPEG output, when ``render`` is on."""
    if not context.config.outputs.render.enabled:
        return None
    rigs = context.rigs
    return MjpegStreams(context.config, lambda profile, names: rigs.retarget(profile, names).rig)
