"""``GET /render/{agent}.mjpeg`` on a real bridge: real Mosquitto, real RAVDESS speech, real EGL
(llvmpipe), read by a real HTTP client that splits the multipart stream and decodes the JPEGs.

One bridge (render on, 160 x 128 at 10 fps, a token, at most 4 MJPEG clients) serves the module;
each test uses its own agent id, but for :data:`STILL`, whose eyes and head are off
(``[animation.agents.STILL.*]``): a face that does not move at rest.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import aiomqtt
import numpy as np
import pytest
import pytest_asyncio
from PIL import Image

from agent_bridge.config import load_config
from agent_bridge.core.buffers import AudioCache
from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs import OUTPUTS, OutputContext
from agent_bridge.outputs.render import KEEPALIVE_S, MjpegStreams
from agent_bridge.outputs.viewers import ViewerFanout
from agent_bridge.outputs.websocket import ViewerServer
from agent_bridge.pytest_plugin import require
from agent_bridge.shell.demo import load_clips
from agent_bridge.shell.service import Bridge, default_engine
from agent_bridge.testing import Mosquitto, bridge_in_process
from morph_gpu.errors import RenderUnavailable
from morph_gpu.mjpeg import BOUNDARY, MJPEG_CONTENT_TYPE

pytestmark = [pytest.mark.gl, pytest.mark.asyncio(loop_scope="module")]

TOKEN = "render-token"
SIZE = (160, 128)
FPS = 10.0
CLIPS = load_clips()
#: An agent configured without its living layers: nothing moves while it is silent.
STILL = "still-face"
#: Where a run may leave the frames it read, to look at (unset: nowhere).
FRAMES_DIR = os.environ.get("EMOMORPH_RENDER_FRAMES")


class MjpegReader:
    """A minimal HTTP/1.1 client for a multipart/x-mixed-replace stream over asyncio streams."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer
        self.status = 0
        self.headers: dict[str, str] = {}
        self.body = b""

    @classmethod
    async def open(cls, port: int, path: str, headers: dict[str, str] | None = None) -> MjpegReader:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        lines = [f"GET {path} HTTP/1.1", f"Host: 127.0.0.1:{port}"]
        lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
        writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
        client = cls(reader, writer)
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 30)
        status_line, *fields = head.decode("latin-1").split("\r\n")
        client.status = int(status_line.split()[1])
        for field in fields:
            if field:
                name, _, value = field.partition(":")
                client.headers[name.strip().lower()] = value.strip()
        if client.status != 200:
            length = int(client.headers.get("content-length", "0"))
            client.body = await reader.readexactly(length)
            await client.close()
        return client

    async def part(self) -> bytes | None:
        """The next JPEG, or ``None`` at the closing boundary or the end of the stream."""
        async with asyncio.timeout(10):
            line = await self.reader.readline()
            while line in (b"\r\n", b"\n"):
                line = await self.reader.readline()
            if not line or line.strip() == f"--{BOUNDARY}--".encode():
                return None
            assert line.strip() == f"--{BOUNDARY}".encode(), line[:80]
            fields = {}
            while (line := await self.reader.readline()) not in (b"\r\n", b""):
                name, _, value = line.decode("latin-1").partition(":")
                fields[name.strip().lower()] = value.strip()
            assert fields["content-type"] == "image/jpeg"
            data = await self.reader.readexactly(int(fields["content-length"]))
            assert await self.reader.readexactly(2) == b"\r\n"
            return data

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(ConnectionError):
            await self.writer.wait_closed()


async def until(done: Callable[[], bool], within: float) -> None:
    """Poll the bridge's state (it has no event for these) until ``done()``."""
    async with asyncio.timeout(within):
        while not done():  # noqa: ASYNC110 - polls server state
            await asyncio.sleep(0.05)


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as reply:
        return bytes(reply.read())


def decode(jpeg: bytes) -> np.ndarray:
    image = Image.open(io.BytesIO(jpeg))
    assert image.format == "JPEG"
    return np.asarray(image.convert("RGB"), dtype=np.float64)


@pytest.fixture(scope="module")
def broker(module_mosquitto: Mosquitto) -> Mosquitto:
    return module_mosquitto


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def bridge(broker: Mosquitto) -> AsyncIterator[Bridge]:
    """A bridge (one worker) with server-side rendering on."""
    config = load_config(
        {
            "mqtt.broker_url": broker.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "mqtt.client_id": "render-itest",
            "http.token": TOKEN,
            "outputs.render.enabled": True,
            "outputs.render.size": f"{SIZE[0]}x{SIZE[1]}",
            "outputs.render.fps": FPS,
            "outputs.render.max_clients": 4,
            f"animation.agents.{STILL}.eyes.enabled": False,
            f"animation.agents.{STILL}.head.enabled": False,
        },
        environ={},
    )
    try:
        async with bridge_in_process(config, ready_within=120) as service:
            yield service
    except RenderUnavailable as exc:
        require(str(exc))


async def speak(broker: Mosquitto, bridge: Bridge, agent: str, clip_index: int = 0) -> float:
    """Publish a RAVDESS clip for ``agent``; return once the bridge animates it (its start)."""
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.publish(f"eca/{agent}/utterance/u1/wav", CLIPS[clip_index].wav, qos=1)
    await until(lambda: agent in bridge.hub.agents and "u1" in bridge.hub.agents[agent].starts, 60)
    start = bridge.hub.agents[agent].starts.get("u1")
    assert start is not None
    return start


def path_for(agent: str, token: str | None = TOKEN) -> str:
    return f"/render/{agent}.mjpeg" + (f"?token={token}" if token else "")


@pytest.mark.broker
async def test_rejections_follow_the_ws_rules(bridge: Bridge, unique_id: str) -> None:
    """Unknown agent 404, bad id 400, no or wrong token 401, a foreign Origin 403; a rejection
    is a complete plain-text reply."""
    port = bridge.http_port
    r = await MjpegReader.open(port, path_for(unique_id))
    assert (r.status, r.body) == (404, b"no such agent (not seen since this bridge started)\n")
    bridge.hub.agent(unique_id, time.time())  # now known (as after an analysis or a /ws viewer)
    assert (await MjpegReader.open(port, path_for(unique_id, None))).status == 401
    assert (await MjpegReader.open(port, path_for(unique_id, "wrong"))).status == 401
    foreign = {"Origin": "http://evil.example"}
    assert (await MjpegReader.open(port, path_for(unique_id), foreign)).status == 403
    assert (await MjpegReader.open(port, path_for("a%2Fb"))).status == 400
    bearer = {"Authorization": f"Bearer {TOKEN}", "Origin": f"http://127.0.0.1:{port}"}
    ok = await MjpegReader.open(port, path_for(unique_id, None), bearer)
    assert ok.status == 200
    assert ok.headers["content-type"] == MJPEG_CONTENT_TYPE
    assert ok.headers["cache-control"] == "no-store"
    jpeg = await ok.part()
    assert jpeg is not None and decode(jpeg).shape == (SIZE[1], SIZE[0], 3)
    await ok.close()


@pytest.mark.broker
async def test_speech_animates_the_stream(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """Real speech makes the face move on the stream (the mouth region changes frame to frame
    while talking) and come back to rest; three clients share one render per frame."""
    port = bridge.http_port
    bridge.hub.agent(unique_id, time.time())
    clients = [await MjpegReader.open(port, path_for(unique_id)) for _ in range(3)]
    assert [c.status for c in clients] == [200, 200, 200]
    rest = await clients[0].part()
    assert rest is not None
    start = await speak(broker, bridge, unique_id)
    duration = CLIPS[0].duration
    channel = bridge.server.mjpeg.channels[unique_id]  # type: ignore[union-attr]
    rendered_before = channel.frames_rendered
    began = time.monotonic()
    frames: list[tuple[float, bytes]] = []
    others: list[list[bytes]] = [[], []]

    async def drain(i: int) -> None:
        while (part := await clients[i + 1].part()) is not None:
            others[i].append(part)

    drains = [asyncio.create_task(drain(i)) for i in range(2)]
    async with asyncio.timeout(duration + 30):
        while time.time() < start + duration + 2.0:
            part = await clients[0].part()
            assert part is not None
            frames.append((time.time() - start, part))
    elapsed = time.monotonic() - began
    rendered = channel.frames_rendered - rendered_before
    for task in drains:
        task.cancel()
    for c in clients:
        await c.close()
    # One render per frame for the agent, whatever the number of clients. The living face is
    # re-rendered at rest too, so at the first count one render may be in flight and one
    # waiting (+2), and the partial periods at the ends add one.
    assert rendered <= elapsed * FPS + 3
    assert rendered >= 0.5 * duration * FPS  # and the face really was re-rendered while talking
    images = [(t, decode(p)) for t, p in frames]
    assert all(img.shape == (SIZE[1], SIZE[0], 3) for _, img in images)
    talking = [img for t, img in images if 0.3 < t < duration - 0.2]
    assert len(talking) >= 0.5 * (duration - 0.5) * FPS
    # The lower face (the mouth) changes between consecutive frames while talking.
    lower = slice(int(SIZE[1] * 0.55), int(SIZE[1] * 0.85))
    diffs = [np.abs(a[lower] - b[lower]).mean() for a, b in itertools.pairwise(talking)]
    assert max(diffs) > 2.0, diffs
    neutral = decode(rest)
    assert max(np.abs(img - neutral).mean() for img in talking) > 1.0
    # Every other client saw the same bytes (the shared render), not frames of its own.
    seen = {p for _, p in frames}
    assert others[0] and others[1]
    assert sum(p in seen for p in others[0]) >= 0.8 * len(others[0])
    if FRAMES_DIR:  # to look at: neutral, then eight frames across the utterance
        picks = [img for _, img in images][:: max(1, len(images) // 8)][:8]
        strip = np.concatenate([neutral, *picks], axis=1).astype(np.uint8)
        Image.fromarray(strip).save(Path(FRAMES_DIR) / "mjpeg_speech_strip.png")


async def _keep_talking(broker: Mosquitto, agent: str) -> None:
    """Publish clip after clip for ``agent`` (a new utterance each), until cancelled."""
    clip = CLIPS[0]
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        for n in itertools.count():
            await client.publish(f"eca/{agent}/utterance/talk{n}/wav", clip.wav, qos=1)
            await asyncio.sleep(max(0.5, clip.duration - 0.5))


@pytest.mark.broker
async def test_stalled_client_costs_others_nothing(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """A client that never reads skips frames (bounded memory); a reading client of the same
    agent keeps getting frames at the stream's rate meanwhile (while the face moves)."""
    port = bridge.http_port
    bridge.hub.agent(unique_id, time.time())
    stalled = socket.create_connection(("127.0.0.1", port))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(f"GET {path_for(unique_id)} HTTP/1.1\r\nHost: x\r\n\r\n".encode())
    reader = await MjpegReader.open(port, path_for(unique_id))
    streams = bridge.server.mjpeg  # type: ignore[union-attr]
    talking = asyncio.create_task(_keep_talking(broker, unique_id))
    try:
        async with asyncio.timeout(60):
            while True:
                stuck = [c for c in streams.channels[unique_id].clients if c.frames_skipped]
                if stuck:
                    break
                assert await reader.part() is not None
        began, count = time.monotonic(), 0
        while time.monotonic() - began < 2.0:
            assert await reader.part() is not None
            count += 1
        assert count >= 0.6 * 2.0 * FPS
        transport = stuck[0].transport
        assert transport is not None
        assert (
            transport.get_write_buffer_size() <= bridge.config.outputs.render.buffer_bytes + 64_000
        )
        assert stuck[0].frames_skipped > 0
    finally:
        talking.cancel()
        stalled.close()
        await reader.close()


@pytest.mark.broker
async def test_a_face_at_rest_is_not_sent_again_each_frame(bridge: Bridge) -> None:
    """While nothing changes (an agent without eyes and head layers, silent) the stream carries
    one keepalive part a second, not one a frame."""
    bridge.hub.agent(STILL, time.time())
    reader = await MjpegReader.open(bridge.http_port, path_for(STILL))
    try:
        first = await reader.part()
        began, parts = time.monotonic(), []
        while time.monotonic() - began < 3.0:
            part = await reader.part()
            assert part is not None
            parts.append(part)
        assert len(parts) <= 3.0 / KEEPALIVE_S + 1  # FPS would give 30
        assert set(parts) == {first}  # the same rendered face, sent again
    finally:
        await reader.close()


@pytest.mark.broker
async def test_the_stream_turns_the_head_at_rest(bridge: Bridge, unique_id: str) -> None:
    """A silent agent with the living layers: the rig's weights stay put (the emotion profile has
    no eye shapes) but the head drifts and the eyes move by the frame's pose, so the stream is
    re-rendered and the face moves; what moves is the whole head, its top and sides too."""
    bridge.hub.agent(unique_id, time.time())
    reader = await MjpegReader.open(bridge.http_port, path_for(unique_id))
    try:
        parts = []
        began = time.monotonic()
        while time.monotonic() - began < 3.0:
            part = await reader.part()
            assert part is not None
            parts.append(part)
    finally:
        await reader.close()
    assert len(set(parts)) >= 0.5 * 3.0 * FPS  # rendered anew, not keepalives
    images = [decode(p) for p in parts]
    first, moved = images[0], max(images, key=lambda img: np.abs(img - images[0]).mean())
    assert np.abs(moved - first).mean() > 0.3
    # The crown moves (a head turn): the eye layer alone moves only the eyeballs.
    crown = slice(0, SIZE[1] // 4)
    assert np.abs(moved[crown] - first[crown]).mean() > 0.1
    if FRAMES_DIR:
        strip = np.concatenate(images[:: max(1, len(images) // 8)][:8], axis=1).astype(np.uint8)
        Image.fromarray(strip).save(Path(FRAMES_DIR) / "mjpeg_rest_strip.png")


@pytest.mark.broker
async def test_client_cap(bridge: Bridge, unique_id: str) -> None:
    """Past render_max_clients (4 here) the next client gets 503; a slot frees on disconnect."""
    port = bridge.http_port
    bridge.hub.agent(unique_id, time.time())
    streams = bridge.server.mjpeg  # type: ignore[union-attr]
    await until(lambda: streams.client_count == 0, 10)  # other tests' clients are gone
    clients = [await MjpegReader.open(port, path_for(unique_id)) for _ in range(4)]
    try:
        assert all(c.status == 200 for c in clients)
        over = await MjpegReader.open(port, path_for(unique_id))
        clients.append(over)
        assert (over.status, over.body) == (503, b"too many render clients\n")
        # Render counters are details: without the token /healthz gives status only.
        url = f"http://127.0.0.1:{port}/healthz?token={TOKEN}"
        health = json.loads(await asyncio.to_thread(_get, url))
        assert health["render"]["clients"] == 4
        assert health["render"]["rejected"] >= 1
        public = json.loads(await asyncio.to_thread(_get, f"http://127.0.0.1:{port}/healthz"))
        assert "render" not in public
        await clients[0].close()
        await until(lambda: streams.client_count < 4, 10)
        again = await MjpegReader.open(port, path_for(unique_id))
        clients.append(again)
        assert again.status == 200
    finally:
        for c in clients:
            await c.close()


class _Served:
    """The viewer server with the registered outputs and a ticker, as the bridge runs them,
    without MQTT: one agent, ``robot``, at rest."""

    def __init__(self, render: bool) -> None:
        self.config = load_config(
            {
                "http.port": 0,
                "outputs.render.enabled": render,
                "outputs.render.size": "64",
                "outputs.render.fps": 20.0,
                "http.prebuild_face": False,
            },
            environ={},
        )
        self.hub = Hub(default_engine)
        self.hub.agent("robot")
        rigs = RigProvider()
        built = (make(OutputContext(self.config, rigs)) for make in OUTPUTS)
        self.outputs = [o for o in built if o is not None]
        self.frames = FrameFanout(self.hub, self.outputs)
        self.mjpeg = next((o for o in self.outputs if isinstance(o, MjpegStreams)), None)
        viewers = next(o for o in self.outputs if isinstance(o, ViewerFanout))
        self.server = ViewerServer(
            self.config,
            self.hub,
            viewers,
            rigs,
            AudioCache(per_agent=1, max_bytes=1),
            health=dict,
            face=bytes,
            mjpeg=self.mjpeg,
        )
        self._ticker: asyncio.Task[None] | None = None

    @property
    def port(self) -> int:
        return self.server.port

    async def start(self) -> None:
        for output in self.outputs:
            await output.start()
        await self.server.start()
        self._ticker = asyncio.create_task(self._tick())

    async def _tick(self) -> None:
        fps = self.config.animation.fps
        while True:
            seq = math.floor(time.time() * fps) + 1
            await asyncio.sleep(max(0.0, seq / fps - time.time()))
            self.frames.tick(seq, seq / fps)

    async def close(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
        await self.server.close()
        for output in self.outputs:
            await output.close()


def _server(render: bool) -> _Served:
    return _Served(render)


async def test_render_off_is_404() -> None:
    """Without render the route exists but answers 404 (through websockets' HTTP side)."""
    server = _server(render=False)
    await server.start()
    try:
        r = await MjpegReader.open(server.port, "/render/robot.mjpeg")
        assert (r.status, r.body) == (404, b"rendering is off (--render)\n")
    finally:
        await server.close()


async def test_shutdown_ends_streams_and_the_gl_thread() -> None:
    """close() sends the closing boundary, closes the connection and joins the GL thread."""
    server = _server(render=True)
    before = set(threading.enumerate())
    try:
        await server.start()
    except RenderUnavailable as exc:
        require(str(exc))
    assert server.mjpeg is not None
    (gl_thread,) = [t for t in set(threading.enumerate()) - before if t.name == "morph-gpu-render"]
    child = server.mjpeg.worker.child_pid
    assert child is not None  # the bridge renders in a process (no GIL held by the driver)
    client = await MjpegReader.open(server.port, "/render/robot.mjpeg")
    assert client.status == 200
    assert await client.part() is not None
    await server.close()
    async with asyncio.timeout(5):
        while (part := await client.part()) is not None:
            assert part[:2] == b"\xff\xd8"
        assert await client.reader.read() == b""  # the connection is closed
    assert not gl_thread.is_alive()
    assert server.mjpeg.worker is None
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)  # the render process has exited and was reaped
    await client.close()


async def test_no_egl_is_one_line_at_startup(tmp_path: Path) -> None:
    """``serve --render`` on a machine without an EGL driver exits 1 with one line naming the
    packages, before binding or connecting."""
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "none.json"))
    proc = await asyncio.to_thread(
        subprocess.run,
        [
            sys.executable,
            "-m",
            "agent_bridge",
            "serve",
            "--render",
            "--http",
            "127.0.0.1:0",
            "--broker",
            "mqtt://127.0.0.1:9",
        ],
        env=env,
        capture_output=True,
        timeout=120,
        check=False,
    )
    err = proc.stderr.decode()
    assert proc.returncode == 1, err[-2000:]
    assert "emomorph serve: --render: cannot create an EGL OpenGL 3.3 context" in err
    assert "libegl-mesa0" in err
    assert "Traceback" not in err
