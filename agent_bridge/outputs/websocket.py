"""The one HTTP + WebSocket port: websockets' asyncio server with a ``process_request`` hook,
behind :mod:`agent_bridge.web.front`, which takes ``GET /render/...`` (the MJPEG stream of
:mod:`agent_bridge.outputs.render`, which websockets' complete-body responses cannot carry)
and hands every other connection to websockets untouched.

Viewer protocol (``ws://HOST:PORT/ws/{agent}?profile=emotion|arkit|vrm&token=…``): the server
writes a :class:`schemas.RigMessage`, then :class:`schemas.FrameMessage` at the frame rate and
:class:`schemas.SentenceMessage` as analyses arrive; the client may send a
:class:`schemas.HelloMessage` and gets a retargeted rig back. Limits, all checked before the
upgrade where possible: viewers in all and per agent (503), token (401), Origin allowlist (403,
websockets' own check), client message size (``MAX_CLIENT_MESSAGE_BYTES``, close 1009), a
malformed client message (close 1008), a binary one (close 1003), pings every
``ping_interval_s`` with ``ping_timeout_s`` to answer (close 1011). Frames are not compressed:
per-message deflate would cost a compressor per viewer per frame.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import hmac
import logging
import socket
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from pathlib import Path
from typing import Any

from websockets.asyncio.server import Server, ServerConnection
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.protocol import State
from websockets.server import ServerProtocol

from agent_bridge.config import BridgeConfig
from agent_bridge.core.buffers import AudioCache
from agent_bridge.core.hub import Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs.render import MjpegStreams
from agent_bridge.outputs.viewers import Viewer, ViewerFanout
from agent_bridge.web.front import Front
from agent_bridge.web.http import (
    RENDER_PREFIX,
    Reply,
    bytes_reply,
    json_reply,
    resolve_static,
    route,
    split_target,
    static_reply,
    text_reply,
)
from schemas import MAX_CLIENT_MESSAGE_BYTES, PROFILES, SchemaError, decode_client_message
from schemas import validate_id as _validate_id

log = logging.getLogger("emomorph.ws")

#: ``/healthz`` fields answered without the token when one is set (enough for a probe).
PUBLIC_HEALTH = ("status", "broker_connected", "version")


class _HandshakeFailureFilter(logging.Filter):
    """websockets logs every failed opening handshake (an Origin not allowed, a malformed
    request, a client gone mid-handshake) at ERROR with a traceback. Each is the peer's doing
    (our own hook catches and logs its errors), so it becomes one INFO line naming the reason."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg == "opening handshake failed" and record.exc_info:
            exc = record.exc_info[1]
            record.msg, record.args = (
                "opening handshake failed: %s",
                (f"{type(exc).__name__}: {exc}"[:200],),
            )
            record.exc_info, record.exc_text = None, None
            record.levelno, record.levelname = logging.INFO, "INFO"
        return True


logging.getLogger("websockets.server").addFilter(_HandshakeFailureFilter())

#: Longest a request for the face waits for it to be built (below the 10 s handshake timeout).
FACE_WAIT_S = 7.0
#: On shutdown, viewers get this long to answer the close frame (1001) before their connections
#: are dropped, so a viewer that stopped reading cannot hold SIGTERM for its close timeout.
CLOSE_GRACE_S = 0.3


class _ConnectionSink:
    """A :class:`~agent_bridge.outputs.viewers.Sink` over a websockets connection: synchronous
    writes into its transport (as ``websockets.broadcast`` writes), and the unsent byte count."""

    __slots__ = ("conn",)

    def __init__(self, conn: ServerConnection) -> None:
        self.conn = conn

    def write_text(self, text: bytes) -> None:
        conn = self.conn
        if conn.protocol.state is not State.OPEN:
            return
        conn.protocol.send_text(text)
        conn.send_data()

    def buffered(self) -> int:
        transport = self.conn.transport
        return int(transport.get_write_buffer_size()) if transport is not None else 0


def _report_face(future: asyncio.Future[bytes]) -> None:
    # Retrieves the exception (so asyncio does not report it again at exit) and says it once.
    if not future.cancelled() and future.exception() is not None:
        log.error("the default face could not be built: %r", future.exception())


def _to_response(reply: Reply) -> Response:
    headers = Headers()
    headers["Content-Type"] = reply.content_type
    headers["Content-Length"] = str(len(reply.body))
    headers["Connection"] = "close"
    for name, value in reply.headers.items():
        headers[name] = value
    phrase = HTTPStatus(reply.status).phrase
    return Response(reply.status, phrase, headers, reply.body)


class ViewerServer:
    """HTTP routes and viewer connections on one port.

    Args:
        config: settings (limits, token, origins, viewer root).
        hub: agents and their engines.
        viewers: the WebSocket output, where each connection becomes a viewer.
        rigs: rig profiles.
        audio: recent utterance audio.
        health: returns the ``/healthz`` body.
        face: returns the default face's GLB bytes (called once, in a thread).
        mjpeg: the MJPEG output, started, when ``render`` is on (its route is served here).
        serve_viewers: whether ``/ws`` is open (not in the ``analyze`` role).
    """

    def __init__(
        self,
        config: BridgeConfig,
        hub: Hub,
        viewers: ViewerFanout,
        rigs: RigProvider,
        audio: AudioCache,
        *,
        health: Callable[[], dict[str, Any]],
        face: Callable[[], bytes],
        mjpeg: MjpegStreams | None = None,
        serve_viewers: bool = True,
    ) -> None:
        self.config = config
        self.hub = hub
        self.viewers = viewers
        self.rigs = rigs
        self.audio = audio
        self.health = health
        self.face = face
        self.serve_viewers = serve_viewers
        self.root = Path(config.http.viewer_root)
        self._face_future: asyncio.Future[bytes] | None = None
        self._face_gzip: bytes | None = None
        self._server: Server | None = None
        self.connections: set[ServerConnection] = set()
        self.rejected = 0
        #: The MJPEG streams (``render`` on and this bridge serves viewers), else ``None``.
        self.mjpeg = mjpeg if serve_viewers else None

    @property
    def port(self) -> int:
        """The bound port (useful with ``http_port = 0`` in tests)."""
        if self._server is None:
            raise RuntimeError("server not started")
        sock = next(iter(self._server.sockets))
        return int(sock.getsockname()[1])

    async def start(self) -> None:
        """Bind the port.

        Raises:
            OSError: the port is taken.
        """
        cfg = self.config
        # What websockets.asyncio.server.serve() does, with the listening socket ours (the
        # front), through websockets' public classes: Server, ServerProtocol, ServerConnection.
        server = Server(
            self._handle,
            process_request=self._process_request,
            server_header=None,
            open_timeout=10.0,
        )

        def websocket_connection() -> ServerConnection:
            # No extensions: frames are not compressed (see the module docstring).
            protocol = ServerProtocol(max_size=MAX_CLIENT_MESSAGE_BYTES, logger=server.logger)
            return ServerConnection(
                protocol,
                server,
                ping_interval=cfg.outputs.websocket.ping_interval_s,
                ping_timeout=cfg.outputs.websocket.ping_timeout_s,
                close_timeout=2.0,
                max_queue=4,
            )

        openers = {b"GET " + RENDER_PREFIX.encode(): self._open_render} if self.mjpeg else {}
        front = Front(websocket_connection, openers, head_timeout_s=10.0)
        server.wrap(await front.listen(cfg.http.host, cfg.http.port))
        self._server = server
        if self.config.http.prebuild_face:
            self.warm_face()

    async def close(self, code: int = 1001, reason: str = "server shutting down") -> None:
        """Close every viewer with ``code`` (1001, going away) and stop listening."""
        if self._server is None:
            return
        for conn in list(self.connections):
            await_close = conn.close(code, reason)
            asyncio.ensure_future(await_close)  # noqa: RUF006 - awaited by wait_closed below
        self._server.close(close_connections=False)
        try:
            async with asyncio.timeout(CLOSE_GRACE_S):
                await self._server.wait_closed()
        except TimeoutError:
            # A viewer that stopped reading cannot take the close frame: waiting for its close
            # timeout would hold the whole shutdown, so its connection is dropped instead.
            stalled = list(self.connections)
            for conn in stalled:
                conn.transport.abort()
            log.info(
                "%d viewers had not closed within %.1f s: dropped", len(stalled), CLOSE_GRACE_S
            )
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(CLOSE_GRACE_S):
                    await self._server.wait_closed()

    # HTTP ---------------------------------------------------------------------------------------
    def _authorised(self, request: Request, query: dict[str, str]) -> bool:
        token = self.config.http.token
        if token is None:
            return True
        given = query.get("token")
        if given is None:
            auth = request.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                given = auth[len("Bearer ") :]
        return given is not None and hmac.compare_digest(given.encode(), token.encode())

    async def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        try:
            reply = await self._reply(request)
        except Exception:
            log.exception("HTTP request %r failed", request.path[:200])
            reply = text_reply(500, "internal error")
        return None if reply is None else _to_response(reply)

    async def _reply(self, request: Request) -> Reply | None:
        path, query = split_target(request.path)
        match = route(path)
        inm = request.headers.get("If-None-Match")
        if match.kind == "ws":
            return self._check_upgrade(request, match.agent or "", query)
        if match.kind == "healthz":
            body = self.health()
            if self.mjpeg is not None:
                body["render"] = self.mjpeg.stats()
            if not self._authorised(request, query):
                # Probes need no token; the details (agent ids, counts, render) do.
                body = {k: body[k] for k in PUBLIC_HEALTH if k in body}
            return json_reply(body)
        if match.kind == "agents":
            agents = self.agents()
            if not self._authorised(request, query):
                # The viewer's selector needs agent ids; which utterances were said does not.
                agents = [{"agent": a["agent"], "viewers": a["viewers"]} for a in agents]
            return json_reply(agents)
        if match.kind == "face":
            try:
                data = await self._face_bytes()
            except Exception:  # reported once by _report_face
                return text_reply(500, "the default face could not be built; see the log")
            if data is None:
                return Reply(
                    503, b"the default face is still being built\n", headers={"Retry-After": "5"}
                )
            if self._face_gzip is not None and "gzip" in request.headers.get("Accept-Encoding", ""):
                reply = bytes_reply(
                    self._face_gzip, "model/gltf-binary", if_none_match=inm, cache="no-cache"
                )
                reply.headers.update({"Content-Encoding": "gzip", "Vary": "Accept-Encoding"})
                return reply
            reply = bytes_reply(data, "model/gltf-binary", if_none_match=inm, cache="no-cache")
            reply.headers["Vary"] = "Accept-Encoding"
            return reply
        if match.kind == "render":  # with render on, the front streams these itself
            why = "this bridge does not serve viewers (role analyze)"
            return text_reply(404, why if not self.serve_viewers else "rendering is off (--render)")
        if match.kind == "audio":
            if not self._authorised(request, query):
                return text_reply(401, "token required")
            wav = self.audio.get(match.agent or "", match.utterance or "")
            if wav is None:
                return text_reply(404, "no such utterance in the audio cache")
            return bytes_reply(wav, "audio/wav", if_none_match=inm, cache="private, max-age=600")
        if match.kind == "three":
            found = resolve_static(self.root / "node_modules" / match.package, match.rest)
            if found is None:
                return text_reply(404, "not found")
            return static_reply(found, if_none_match=inm, immutable=True)
        if match.kind == "static":
            found = resolve_static(self.root, match.rest)
            if found is None or "node_modules" in found.relative_to(self.root.resolve()).parts:
                return text_reply(404, "not found")
            return static_reply(found, if_none_match=inm, immutable=False)
        return text_reply(404, "not found")

    def warm_face(self) -> asyncio.Future[bytes]:
        """Start building the default face (it takes seconds) in a daemon thread, so a shutdown
        never waits for it; idempotent."""
        if self._face_future is None:
            loop = asyncio.get_running_loop()
            future: asyncio.Future[bytes] = loop.create_future()
            self._face_future = future

            def settle(data: bytes | None, exc: BaseException | None) -> None:
                if future.done():
                    return
                if exc is not None:
                    future.set_exception(exc)
                else:
                    future.set_result(data or b"")

            def build() -> None:
                try:
                    data, exc = self.face(), None
                    # GLB float data gzips to about half; compressed once, here, off the loop.
                    self._face_gzip = gzip.compress(data, compresslevel=6)
                except Exception as error:  # reported to the request that waits for it
                    data, exc = None, error
                with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                    loop.call_soon_threadsafe(settle, data, exc)

            future.add_done_callback(_report_face)
            threading.Thread(target=build, name="face", daemon=True).start()
        return self._face_future

    async def _face_bytes(self) -> bytes | None:
        # The handshake timeout bounds how long a request may wait here.
        future = self.warm_face()
        try:
            return await asyncio.wait_for(asyncio.shield(future), FACE_WAIT_S)
        except TimeoutError:
            return None

    def _check_upgrade(self, request: Request, agent: str, query: dict[str, str]) -> Reply | None:
        if not self.serve_viewers:
            return text_reply(404, "this bridge does not serve viewers (role analyze)")
        try:
            _validate_id(agent)
        except SchemaError as exc:
            return text_reply(400, f"agent id: {exc}")
        profile = query.get("profile", self.config.animation.profile)
        if profile not in PROFILES:
            return text_reply(400, f"profile must be one of {', '.join(PROFILES)}")
        if not self._authorised(request, query):
            self.rejected += 1
            return text_reply(401, "token required")
        allowed = self.config.http.allowed_origins(self.port)
        if allowed is not None and request.headers.get("Origin") not in allowed:
            self.rejected += 1
            return text_reply(403, "origin not allowed")
        if self.viewers.count() >= self.config.outputs.websocket.max_viewers:
            self.rejected += 1
            return text_reply(503, "too many viewers")
        if self.viewers.watchers(agent) >= self.config.outputs.websocket.max_viewers_per_agent:
            self.rejected += 1
            return text_reply(503, "too many viewers of this agent")
        return None

    def _check_render(self, request: Request, agent: str, query: dict[str, str]) -> Reply | None:
        # The rules of /ws (token, Origin), then the render-specific ones.
        if not self._authorised(request, query):
            return text_reply(401, "token required")
        allowed = self.config.http.allowed_origins(self.port)
        if allowed is not None and request.headers.get("Origin") not in allowed:
            return text_reply(403, "origin not allowed")
        try:
            _validate_id(agent)
        except SchemaError as exc:
            return text_reply(400, f"agent id: {exc}")
        if agent not in self.hub.agents:
            return text_reply(404, "no such agent (not seen since this bridge started)")
        assert self.mjpeg is not None  # only routed here with render on
        if self.mjpeg.closing:
            return text_reply(503, "server shutting down")
        if self.mjpeg.full():
            return text_reply(503, "too many render clients")
        return None

    def _open_render(
        self, transport: asyncio.Transport, request: Request | None, problem: str
    ) -> asyncio.Protocol | None:
        """The front's opener for ``GET /render/...``: an error reply, or the MJPEG stream."""
        reply: Reply | None
        if request is None:
            reply = text_reply(400, f"bad request: {problem}")
        else:
            path, query = split_target(request.path)
            match = route(path)
            if match.kind != "render":
                reply = text_reply(404, "not found")
            else:
                reply = self._check_render(request, match.agent or "", query)
                if reply is None and self.mjpeg is not None:
                    return self.mjpeg.open(transport, match.agent or "")
        if reply is not None and reply.status != 404:
            assert self.mjpeg is not None  # only routed here with render on
            self.mjpeg.rejected += 1
        transport.write(_to_response(reply or text_reply(500, "internal error")).serialize())
        transport.close()
        return None

    def agents(self) -> list[dict[str, Any]]:
        """Active agents for the viewer's selector (``GET /agents``)."""
        return [
            {
                "agent": name,
                "viewers": self.viewers.watchers(name),
                "utterance": state.last_utterance,
                "audio": self.audio.utterances(name),
            }
            for name, state in sorted(self.hub.agents.items())
        ]

    # WebSocket ----------------------------------------------------------------------------------
    def _bound_send_buffer(self, conn: ServerConnection) -> None:
        # Linux autotunes a socket's send buffer up to tcp_wmem's maximum (4 MiB by default),
        # so a viewer that stops reading would pin megabytes in the kernel and take minutes to
        # reach the latest-frame-wins skip; a fixed SO_SNDBUF bounds it (socket(7)).
        sock = conn.transport.get_extra_info("socket") if conn.transport else None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(
                    socket.SOL_SOCKET, socket.SO_SNDBUF, self.config.outputs.websocket.buffer_bytes
                )

    async def _handle(self, conn: ServerConnection) -> None:
        path, query = split_target(conn.request.path if conn.request else "/")
        match = route(path)
        agent = match.agent or ""
        profile = query.get("profile", self.config.animation.profile)
        self.connections.add(conn)
        self._bound_send_buffer(conn)
        viewer: Viewer | None = None
        try:
            self.hub.agent(agent, time.time())
            viewer = self.viewers.add(
                _ConnectionSink(conn),
                agent,
                profile,
                self.rigs.rig(profile),
                pose=query.get("pose") != "0",
            )
            async for message in conn:
                if isinstance(message, bytes):
                    await conn.close(1003, "binary messages are not accepted")
                    break
                try:
                    hello = decode_client_message(message)
                except SchemaError as exc:
                    await conn.close(1008, f"bad message: {str(exc)[:100]}")
                    break
                result = self.rigs.retarget(profile, tuple(hello.targets))
                self.viewers.set_rig(viewer, result.rig, result.unmatched, result.missing)
        except ConnectionClosed:
            pass
        finally:
            if viewer is not None:
                self.viewers.remove(viewer)
                self.hub.touch(agent, time.time())
            self.connections.discard(conn)
