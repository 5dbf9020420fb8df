"""The HTTP + WebSocket port on its own (no broker): token, Origin allowlist, viewer limits,
and a close with 1001, against real websockets clients and the real animation engine."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio
import websockets
from websockets.exceptions import InvalidStatus

import agent_bridge.animation as animation
from agent_bridge.config import load_config
from agent_bridge.core.buffers import AudioCache
from agent_bridge.core.hub import Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs.viewers import ViewerFanout
from agent_bridge.outputs.websocket import ViewerServer

TOKEN = "s3cret-token"


@pytest_asyncio.fixture
async def server() -> AsyncIterator[ViewerServer]:
    """A viewer server with a token and a limit of two viewers per agent."""
    config = load_config(
        {
            "http.port": 0,
            "http.token": TOKEN,
            "outputs.websocket.max_viewers": 3,
            "outputs.websocket.max_viewers_per_agent": 2,
            "outputs.websocket.ping_interval_s": 0.5,
            "outputs.websocket.ping_timeout_s": 0.5,
        },
        environ={},
    )
    hub = Hub(lambda agent: animation.Engine(animation.EngineConfig(fps=config.animation.fps)))
    viewers = ViewerFanout(
        fps=config.animation.fps,
        buffer_bytes=config.outputs.websocket.buffer_bytes,
        sentence_queue=config.outputs.websocket.sentence_queue,
    )
    hub.watched = viewers.wants
    audio = AudioCache(per_agent=2, max_bytes=1 << 20)
    audio.put("robot", "u1", b"RIFF....WAVE")
    srv = ViewerServer(config, hub, viewers, RigProvider(), audio, health=dict, face=bytes)
    await srv.start()
    yield srv
    await srv.close()


def _status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:
            return int(resp.status)
    except urllib.error.HTTPError as err:
        return int(err.code)


async def _rejected_with(url: str, **kwargs: object) -> int:
    with pytest.raises(InvalidStatus) as info:
        async with websockets.connect(url, **kwargs):  # type: ignore[arg-type]
            pass
    return info.value.response.status_code


async def test_token_is_required(server: ViewerServer) -> None:
    """No token or a wrong one is 401; the right one (query or Bearer header) opens."""
    base = f"ws://127.0.0.1:{server.port}/ws/robot"
    assert await _rejected_with(base) == 401
    assert await _rejected_with(f"{base}?token=wrong") == 401
    async with websockets.connect(f"{base}?token={TOKEN}") as ws:
        assert json.loads(await ws.recv())["type"] == "rig"
    async with websockets.connect(
        base, additional_headers={"Authorization": f"Bearer {TOKEN}"}
    ) as ws:
        assert json.loads(await ws.recv())["type"] == "rig"
    http = f"http://127.0.0.1:{server.port}/audio/robot/u1.wav"
    assert await asyncio.to_thread(_status, http) == 401
    assert await asyncio.to_thread(_status, f"{http}?token={TOKEN}") == 200


async def test_origin_allowlist(server: ViewerServer) -> None:
    """A foreign Origin is refused with 403; this server's own origin is accepted."""
    url = f"ws://127.0.0.1:{server.port}/ws/robot?token={TOKEN}"
    assert await _rejected_with(url, origin="http://evil.example") == 403
    async with websockets.connect(url, origin=f"http://127.0.0.1:{server.port}") as ws:
        assert json.loads(await ws.recv())["type"] == "rig"


async def test_viewer_limits_and_bad_requests(server: ViewerServer) -> None:
    """Past the per-agent limit a viewer gets 503; bad agent ids and profiles are 400."""
    url = f"ws://127.0.0.1:{server.port}/ws/robot?token={TOKEN}"
    async with websockets.connect(url) as a, websockets.connect(url) as b:
        await a.recv()
        await b.recv()
        assert await _rejected_with(url) == 503
    base = f"ws://127.0.0.1:{server.port}/ws"
    assert await _rejected_with(f"{base}/{'x' * 200}?token={TOKEN}") == 400
    assert await _rejected_with(f"{base}/robot?profile=cartoon&token={TOKEN}") == 400


async def test_silent_client_is_closed_by_ping_timeout(server: ViewerServer) -> None:
    """A client that never answers pings is dropped while the other viewer stays served."""
    url = f"ws://127.0.0.1:{server.port}/ws/robot?token={TOKEN}"
    async with websockets.connect(url) as healthy:
        silent = await websockets.connect(url, ping_interval=None)
        silent.transport.pause_reading()  # reads nothing, so it never answers a ping
        async with asyncio.timeout(8):  # ping 0.5 s + pong timeout 0.5 s + close 2 s
            while server.viewers.count() > 1:  # noqa: ASYNC110 - polls the server's state
                await asyncio.sleep(0.1)
        await healthy.send(json.dumps({"type": "hello", "version": 1, "targets": ["happy"]}))
        async with asyncio.timeout(5):
            while json.loads(await healthy.recv())["type"] != "rig":
                pass
        assert silent.close_code is None or silent.close_code == 1011
        silent.transport.abort()


async def test_close_sends_going_away(server: ViewerServer) -> None:
    """Closing the server closes viewers with 1001."""
    url = f"ws://127.0.0.1:{server.port}/ws/robot?token={TOKEN}"
    ws = await websockets.connect(url)
    await ws.recv()
    await server.close()
    await ws.wait_closed()
    assert ws.close_code == 1001
