"""The port's front door on real loopback sockets: routing by the request line, bytes handed on
unchanged however they are split, head limits and the head timeout."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest_asyncio
from websockets.http11 import Request

from agent_bridge.web.front import MAX_HEAD_BYTES, Front


class Recorder(asyncio.Protocol):
    """Stands for the websockets connection the front hands other requests to: keeps every
    byte it is given and answers once it has a whole head."""

    instances: list[Recorder] = []  # noqa: RUF012 - a test's record of what was made

    def __init__(self) -> None:
        self.data = b""
        self.transport: asyncio.Transport | None = None
        Recorder.instances.append(self)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        self.data += data
        if self.data.endswith(b"\r\n\r\n") and self.transport is not None:
            self.transport.write(b"HTTP/1.1 204 No Content\r\n\r\n")
            self.transport.close()


class Opened:
    """The streaming route's opener: records the request and answers it."""

    def __init__(self) -> None:
        self.calls: list[tuple[Request | None, str]] = []

    def __call__(
        self, transport: asyncio.Transport, request: Request | None, problem: str
    ) -> asyncio.Protocol | None:
        self.calls.append((request, problem))
        transport.write(b"HTTP/1.1 200 OK\r\n\r\nstream")
        transport.close()
        return None


@pytest_asyncio.fixture
async def front() -> AsyncIterator[tuple[int, Opened]]:
    """A front on a free port with one streaming prefix and a 1.5 s head timeout."""
    Recorder.instances.clear()
    opened = Opened()
    server = await Front(Recorder, {b"GET /s/": opened}, head_timeout_s=1.5).listen("127.0.0.1", 0)
    yield int(server.sockets[0].getsockname()[1]), opened
    server.close()
    await server.wait_closed()


async def _exchange(port: int, chunks: list[bytes]) -> bytes:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    for chunk in chunks:
        writer.write(chunk)
        await writer.drain()
        await asyncio.sleep(0.005)
    reply = await asyncio.wait_for(reader.read(), 5)
    writer.close()
    await writer.wait_closed()
    return reply


async def test_streaming_prefix_split_byte_by_byte(front: tuple[int, Opened]) -> None:
    """A streaming request sent one byte at a time reaches the opener parsed, headers and all."""
    port, opened = front
    head = b"GET /s/a.mjpeg?token=t HTTP/1.1\r\nHost: x\r\nOrigin: http://o\r\n\r\n"
    reply = await _exchange(port, [head[i : i + 1] for i in range(len(head))])
    assert reply.endswith(b"stream")
    ((request, problem),) = opened.calls
    assert request is not None and problem == ""
    assert request.path == "/s/a.mjpeg?token=t"
    assert request.headers["Origin"] == "http://o"
    assert Recorder.instances == []


async def test_other_requests_are_handed_on_unchanged(front: tuple[int, Opened]) -> None:
    """Any other request, however split (even inside the prefix), reaches the fallback protocol
    byte for byte; the streaming opener is not called."""
    port, opened = front
    head = b"GET /ws/robot HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n\r\n"
    for chunks in ([head], [b"G", b"ET /", b"w", head[5:]], [b"GET /s", b"x/", head[8:]]):
        Recorder.instances.clear()
        reply = await _exchange(port, chunks)
        assert reply.startswith(b"HTTP/1.1 204")
        (recorder,) = Recorder.instances
        assert recorder.data == b"".join(chunks)
    assert opened.calls == []


async def test_bad_heads_reach_the_opener_as_problems(front: tuple[int, Opened]) -> None:
    """A malformed head and an oversized one reach the opener without a request (for a 400)."""
    port, opened = front
    await _exchange(port, [b"GET /s/a HTTP/1.1\r\nno colon here\r\n\r\n"])
    await _exchange(port, [b"GET /s/a HTTP/1.1\r\nX: " + b"y" * (MAX_HEAD_BYTES + 10)])
    (bad, big) = opened.calls
    assert bad[0] is None and "header" in bad[1]
    assert big == (None, "request head too large")


async def test_silent_connection_is_closed_after_the_head_timeout(
    front: tuple[int, Opened],
) -> None:
    """A client that sends nothing (or half a prefix) is disconnected after head_timeout_s."""
    port, _ = front
    for first in (b"", b"GET /s"):
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(first)
        loop = asyncio.get_running_loop()
        began = loop.time()
        assert await asyncio.wait_for(reader.read(), 5) == b""
        assert 1.2 < loop.time() - began < 4.0
        writer.close()
        await writer.wait_closed()
