"""The one port's front door: each new connection goes to websockets or to a streaming route.

websockets' server answers plain HTTP through ``process_request``, but its ``Response`` is one
complete body: it cannot stream ``multipart/x-mixed-replace``. So the port is an asyncio server
of our own whose per-connection protocol, :class:`_Sniffer`, reads only the start of the request:

- a request line that starts with one of the streaming prefixes (``GET /render/``): the whole
  head is read (websockets' own parser and limits, :func:`parse_request_head`) and handed to the
  route's opener, which answers it and returns the asyncio protocol that owns the connection
  from then on;
- anything else: the bytes read so far go, unchanged, to a fresh websockets ``ServerConnection``
  that takes over the transport (``transport.set_protocol``), exactly as if websockets had
  accepted the connection itself. The connection is made by websockets' public classes
  (``ServerProtocol``, ``ServerConnection``, and ``Server.wrap``, which websockets documents for
  attaching its ``Server`` to an asyncio server made elsewhere), so handshakes, ``process_request``,
  pings, limits and shutdown are websockets' own.

Only a request head is ever buffered here: at most :data:`MAX_HEAD_BYTES`, for at most
``head_timeout_s``; a longer or slower head closes the connection.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Mapping

from websockets.http11 import Request
from websockets.streams import StreamReader

log = logging.getLogger("emomorph.front")

#: Largest request head read for a streaming route (websockets allows 8 KiB per line).
MAX_HEAD_BYTES = 16 * 1024

#: Opens a streaming route: answers ``request`` on ``transport`` (an error reply, or the start of
#: the stream) and returns the protocol that owns the connection from then on, or ``None`` when
#: it answered and closed the connection.
Opener = Callable[[asyncio.Transport, Request | None, str], asyncio.Protocol | None]


class RequestHeadError(ValueError):
    """A request head that cannot be parsed; the message says why (for a 400 reply)."""


def parse_request_head(head: bytes) -> Request:
    """Parse one complete HTTP/1.1 request head (up to and including the blank line) with
    websockets' parser, so streaming routes keep the same header limits as the WebSocket side.

    Raises:
        RequestHeadError: not a GET, not HTTP/1.1, a malformed line, too many headers, a body.
    """
    reader = StreamReader()
    reader.feed_data(head)
    reader.feed_eof()
    parser = Request.parse(reader.read_line)
    try:
        next(parser)
    except StopIteration as done:
        request: Request = done.value
        return request
    except (EOFError, ValueError, NotImplementedError) as exc:
        raise RequestHeadError(str(exc)[:200]) from None
    except Exception as exc:  # websockets' SecurityError: a line or the header count too large
        raise RequestHeadError(f"{type(exc).__name__}: {exc}"[:200]) from None
    raise RequestHeadError("incomplete request head")  # pragma: no cover - fed_eof ends it


class _Sniffer(asyncio.Protocol):
    """Reads the start of one connection and hands it on (see the module docstring)."""

    def __init__(self, front: Front) -> None:
        self.front = front
        self.transport: asyncio.Transport | None = None
        self.buffer = bytearray()
        self.timer: asyncio.TimerHandle | None = None
        self.prefix: bytes | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)  # a stream server's transport
        self.transport = transport
        loop = asyncio.get_running_loop()
        self.timer = loop.call_later(self.front.head_timeout_s, transport.abort)

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        if self.prefix is None:
            head = bytes(self.buffer[: self.front.longest_prefix])
            matches = [p for p in self.front.prefixes if p.startswith(head) or head.startswith(p)]
            if not matches:
                self._hand_to_websockets()
                return
            exact = [p for p in matches if head.startswith(p)]
            if not exact:
                return  # too few bytes to tell yet
            self.prefix = exact[0]
        end = self.buffer.find(b"\r\n\r\n")
        if end < 0:
            if len(self.buffer) > MAX_HEAD_BYTES:
                self._open(None, "request head too large")
            return
        head_bytes = bytes(self.buffer[: end + 4])
        try:
            request: Request | None = parse_request_head(head_bytes)
            problem = ""
        except RequestHeadError as exc:
            request, problem = None, str(exc)
        self._open(request, problem)

    def _stop_timer(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None

    def _open(self, request: Request | None, problem: str) -> None:
        self._stop_timer()
        transport = self.transport
        assert transport is not None  # data only arrives after connection_made
        opener = self.front.openers[self.prefix or b""]
        protocol = opener(transport, request, problem)
        if protocol is not None:
            transport.set_protocol(protocol)
            protocol.connection_made(transport)

    def _hand_to_websockets(self) -> None:
        self._stop_timer()
        transport = self.transport
        assert transport is not None  # data only arrives after connection_made
        connection = self.front.websocket_factory()
        transport.set_protocol(connection)
        connection.connection_made(transport)
        connection.data_received(bytes(self.buffer))
        self.buffer.clear()

    def eof_received(self) -> bool | None:
        return False  # the peer closed before we could tell what it wanted: close

    def connection_lost(self, exc: Exception | None) -> None:
        self._stop_timer()


class Front:
    """The listening socket and the routing of new connections.

    Args:
        websocket_factory: makes a websockets ``ServerConnection`` (an asyncio protocol) for a
            connection that is not a streaming route.
        openers: request-line prefix (``b"GET /render/"``) to the route's :data:`Opener`.
        head_timeout_s: longest wait for a request line (and, on a streaming route, its head).
    """

    def __init__(
        self,
        websocket_factory: Callable[[], asyncio.Protocol],
        openers: Mapping[bytes, Opener],
        *,
        head_timeout_s: float = 10.0,
    ) -> None:
        self.websocket_factory = websocket_factory
        self.openers = openers
        self.prefixes = tuple(openers)
        self.longest_prefix = max((len(p) for p in self.prefixes), default=0)
        self.head_timeout_s = head_timeout_s

    async def listen(self, host: str, port: int) -> asyncio.Server:
        """Bind ``host:port`` and start accepting.

        Raises:
            OSError: the port is taken.
        """
        loop = asyncio.get_running_loop()
        return await loop.create_server(lambda: _Sniffer(self), host, port)
