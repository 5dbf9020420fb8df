"""``GET /render/{agent}.mjpeg``: the face rendered on the server, as a multipart JPEG stream.

Any ``<img src=".../render/agent.mjpeg">`` shows it; no WebGL is needed in the client.

- Rendering never runs on the event loop: one :class:`morph_gpu.mjpeg.RenderWorker` thread owns
  the GL context; the loop hands it weight vectors and awaits JPEG bytes.
- Once per agent per frame: each watched agent has one :class:`_Channel` whose task samples the
  agent's engine at ``t = seq / render_fps`` (epoch seconds, the ticker's clock), renders one
  JPEG, and offers that same part to every client of the agent. While the weights do not change
  (a face at rest) nothing is rendered and the last JPEG is sent again only once after the last
  change (a browser shows a part when the next boundary arrives) and then every
  :data:`IDLE_RESEND_S` (so proxies see a live stream), not every tick. At most one render per agent
  is in flight; a render slower than the frame period makes the channel skip to the current
  frame, never queue.
- Latest frame wins per client: a frame is written to a client only while its unsent bytes are
  at most ``viewer_buffer_bytes``; otherwise that client skips the frame (counted). A stalled
  client so holds at most that much plus one frame (and a send buffer bounded by ``SO_SNDBUF``),
  and costs the other clients nothing: writes are synchronous and never awaited per client.
- Limits: ``render_max_clients`` clients in all (503 past it); the token and Origin rules of
  ``/ws`` (checked by :class:`agent_bridge.outputs.websocket.ViewerServer`); 404 for an agent
  the hub does not know. Anything a client sends after its request is read and discarded.
- Shutdown: each client gets the closing boundary and its connection is closed (aborted when
  it has unsent bytes), the channel tasks are cancelled, and the worker thread is joined.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from agent_bridge.config import BridgeConfig
from agent_bridge.core.hub import Hub

log = logging.getLogger("emomorph.render")

#: A face at rest re-sends its last frame this often, seconds (instead of every tick).
IDLE_RESEND_S = 1.0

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
    """The clients of one agent and the task that renders their frames."""

    def __init__(self, agent: str) -> None:
        self.agent = agent
        self.clients: set[MjpegClient] = set()
        self.task: asyncio.Task[None] | None = None
        self.last_weights: npt.NDArray[np.float32] | None = None
        self.last_part: bytes | None = None
        self.frames_rendered = 0
        self.frames_reused = 0
        self.repeats = 0  # unchanged frames re-sent since the last change
        self.sent_at = 0.0  # monotonic time the last part was offered


class MjpegStreams:
    """The MJPEG side of the bridge: the render worker, one channel per watched agent.

    Args:
        config: settings (``render_*``, ``viewer_buffer_bytes``, ``profile``).
        hub: agents and their engines (read only: frames are sampled, never fed).
        rig_for: ``rig_for(profile, target_names)`` returns the rig for the face's targets
            (``RigProvider.retarget(...).rig``: it drives the names it matched, in its own
            ``targets`` order); the profile is ``config.profile``.
        worker_factory: makes the (unstarted) render worker; by default
            ``morph_gpu.mjpeg.RenderWorker`` for the default face.

    Call :meth:`start` (raises ``RenderUnavailable`` when there is no EGL), then :meth:`open`
    for each request, and :meth:`close` at shutdown.
    """

    def __init__(
        self,
        config: BridgeConfig,
        hub: Hub,
        rig_for: Callable[[str, tuple[str, ...]], Any],
        *,
        worker_factory: Callable[[], Any] | None = None,
    ) -> None:
        self.config = config
        self.hub = hub
        self.rig_for = rig_for
        self.size = config.render_dimensions
        self.fps = config.render_fps
        self._worker_factory = worker_factory or self._default_worker
        self.worker: Any = None
        self.channels: dict[str, _Channel] = {}
        self.rejected = 0
        self.closing = False
        self._rig: Any = None
        self._slots = np.zeros(0, np.int64)  # where each rig target sits in the face's order
        self._target_count = 0
        self._closing_part = b""
        self._content_type = ""
        self._part: Callable[[bytes], bytes] | None = None

    def _default_worker(self) -> Any:
        from morph_gpu.mjpeg import RenderWorker

        return RenderWorker(
            quality=self.config.render_quality,
            antialias=self.config.render_antialias,
            samples=self.config.render_samples,
            max_pending=self.config.render_max_clients,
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
        worker = await asyncio.to_thread(self._worker_factory)
        await asyncio.to_thread(worker.start)
        try:
            names = tuple(worker.target_names)
            self._rig = self.rig_for(self.config.profile, names)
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
        refused, frames rendered and re-sent unchanged by the channels alive, frames sent and
        skipped (latest frame wins) to the clients connected now."""
        clients = [c for ch in self.channels.values() for c in ch.clients]
        return {
            "clients": len(clients),
            "agents": len(self.channels),
            "rejected": self.rejected,
            "frames_rendered": sum(ch.frames_rendered for ch in self.channels.values()),
            "frames_reused": sum(ch.frames_reused for ch in self.channels.values()),
            "frames_sent": sum(c.frames_sent for c in clients),
            "frames_skipped": sum(c.frames_skipped for c in clients),
        }

    # clients --------------------------------------------------------------------------------
    def full(self) -> bool:
        """Whether one more client would pass ``render_max_clients``."""
        return self.client_count >= self.config.render_max_clients

    def open(self, transport: asyncio.Transport, agent: str) -> MjpegClient:
        """Start the stream for ``agent`` on ``transport`` (the request is already checked):
        the response head goes out now, the frames from the agent's channel."""
        sock = transport.get_extra_info("socket")
        if sock is not None:
            # As for /ws viewers: a fixed send buffer, so a stalled client reaches the skip soon.
            with contextlib.suppress(OSError):
                sock.setsockopt(
                    socket.SOL_SOCKET, socket.SO_SNDBUF, self.config.viewer_buffer_bytes
                )
        head = "HTTP/1.1 200 OK\r\n" + f"Content-Type: {self._content_type}\r\n"
        head += "".join(f"{name}: {value}\r\n" for name, value in _HEAD_FIELDS) + "\r\n"
        transport.write(head.encode("ascii"))
        client = MjpegClient(self, agent, self.config.viewer_buffer_bytes)
        channel = self.channels.get(agent)
        if channel is None:
            channel = _Channel(agent)
            self.channels[agent] = channel
        channel.clients.add(client)
        if channel.last_part is not None:
            client.transport = transport  # the newest frame at once, before the next tick
            client.offer(channel.last_part)
        if channel.task is None:
            channel.task = asyncio.create_task(self._run(channel), name=f"render-{agent}"[:80])
        return client

    def remove(self, client: MjpegClient) -> None:
        channel = self.channels.get(client.agent)
        if channel is not None:
            channel.clients.discard(client)

    # frames ---------------------------------------------------------------------------------
    def weights_at(self, agent: str, t: float) -> npt.NDArray[np.float32]:
        """The face's weights (worker target order) for ``agent`` at epoch time ``t``."""
        weights = np.zeros(self._target_count, np.float32)
        state = self.hub.agents.get(agent)
        if state is not None:  # else forgotten while idle: the face at rest
            weights[self._slots] = self._rig.weights(state.engine.channels_at(t))
        return weights

    async def _run(self, channel: _Channel) -> None:
        from morph_gpu.errors import MorphError
        from morph_gpu.mjpeg import FrameDropped

        assert self._part is not None  # start() ran
        fps = self.fps
        seq = math.floor(time.time() * fps)
        failures = 0
        try:
            while channel.clients and not self.closing:
                seq += 1
                delay = seq / fps - time.time()
                if delay < -1.0 / fps:
                    seq = math.floor(time.time() * fps)  # behind: the current frame, no backlog
                elif delay > 0:
                    await asyncio.sleep(delay)
                weights = self.weights_at(channel.agent, seq / fps)
                part = channel.last_part
                last = channel.last_weights
                if part is None or last is None or not np.array_equal(weights, last):
                    try:
                        jpeg = await asyncio.wrap_future(self.worker.submit(weights, self.size))
                    except FrameDropped:
                        continue
                    except MorphError as exc:
                        failures += 1
                        if failures == 1 or failures % 100 == 0:
                            log.error(  # noqa: TRY400 - the message says it all
                                "rendering %s failed (%d): %s", channel.agent, failures, exc
                            )
                        await asyncio.sleep(1.0 / fps)
                        continue
                    part = self._part(jpeg)
                    channel.last_weights, channel.last_part = weights, part
                    channel.frames_rendered += 1
                    channel.repeats = 0
                elif channel.repeats and time.monotonic() - channel.sent_at < IDLE_RESEND_S:
                    continue  # at rest: nothing new to send this tick
                else:
                    channel.frames_reused += 1
                    channel.repeats += 1
                channel.sent_at = time.monotonic()
                for client in list(channel.clients):
                    client.offer(part)
        finally:
            channel.task = None
            if not channel.clients and self.channels.get(channel.agent) is channel:
                del self.channels[channel.agent]

    # shutdown -------------------------------------------------------------------------------
    async def close(self) -> None:
        """End every stream, stop the channel tasks and the GL thread; idempotent."""
        self.closing = True
        tasks = []
        for channel in list(self.channels.values()):
            for client in list(channel.clients):
                client.finish(self._closing_part)
            if channel.task is not None:
                channel.task.cancel()
                tasks.append(channel.task)
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        worker, self.worker = self.worker, None
        if worker is not None:
            await asyncio.to_thread(worker.close)
