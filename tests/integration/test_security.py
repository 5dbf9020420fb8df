"""Security checks against a real ``emomorph serve`` process and a real Mosquitto.

What is checked (docs/SECURITY.md explains each limit): static files never leave the viewer
root (``..`` in every encoding, absolute paths, backslashes, NUL, hidden files, symlinks that
point outside); the WebSocket needs the token (query or Bearer header) and an allowed Origin;
client messages and MQTT payloads over their size limits are refused with their codes; ids
that cannot be topic levels never reach a topic; the per-agent viewer limit holds. Requests are
written on raw sockets, so no client library normalises the hostile paths first.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import uuid
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
import pytest_asyncio
import websockets
from websockets.exceptions import ConnectionClosed, InvalidStatus

from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import BridgeProcess, Mosquitto
from schemas import MAX_CLIENT_MESSAGE_BYTES, MAX_ID_BYTES, ErrorEvent

pytestmark = [pytest.mark.broker, pytest.mark.asyncio(loop_scope="module")]

TOKEN = "s3cret-" + uuid.uuid4().hex
ORIGIN = "https://viewer.example"
SECRET = "TOPSECRET-" + uuid.uuid4().hex
MAX_WAV = 400_000
CLIP = load_clips()[0]


@pytest.fixture(scope="module")
def broker(module_mosquitto: Mosquitto) -> Mosquitto:
    """One Mosquitto for the module."""
    return module_mosquitto


@pytest.fixture(scope="module")
def viewer_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A viewer root with a file, a hidden file, and symlinks to a secret outside it."""
    base = tmp_path_factory.mktemp("sec")
    outside = base / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text(SECRET)
    root = base / "root"
    (root / "sub").mkdir(parents=True)
    (root / "index.html").write_text("<!doctype html><title>viewer</title>")
    (root / "sub" / "ok.js").write_text("export const ok = 1;")
    (root / ".env").write_text(SECRET)
    (root / "link-dir").symlink_to(outside, target_is_directory=True)
    (root / "link-file.txt").symlink_to(outside / "secret.txt")
    (root / "node_modules" / "three").mkdir(parents=True)
    (root / "node_modules" / "three" / "three.module.js").write_text("export {};")
    return root


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def bridge(broker: Mosquitto, viewer_root: Path) -> AsyncIterator[BridgeProcess]:
    """A bridge with a token, an Origin allowlist, small limits and the test viewer root."""
    process = BridgeProcess(
        broker.url,
        client_id=f"sec-{uuid.uuid4().hex[:8]}",
        extra_args=("--workers", "1", "--token", TOKEN, "--origin", ORIGIN),
        env={
            "EMOMORPH_HTTP_VIEWER_ROOT": str(viewer_root),
            "EMOMORPH_INPUTS_MAX_WAV_BYTES": str(MAX_WAV),
            "EMOMORPH_OUTPUTS_WEBSOCKET_MAX_VIEWERS_PER_AGENT": "3",
        },
    )
    await asyncio.to_thread(process.start)
    yield process
    await asyncio.to_thread(process.stop)
    assert "Traceback" not in process.log_text(), process.log_text()[-4000:]


def raw_get(port: int, target: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    """One HTTP/1.1 GET with ``target`` sent byte for byte; returns (status, whole response)."""
    lines = [f"GET {target} HTTP/1.1", f"Host: 127.0.0.1:{port}", "Connection: close"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else 0
    return status, data


async def aget(bridge: BridgeProcess, target: str, **headers: str) -> tuple[int, bytes]:
    return await asyncio.to_thread(raw_get, bridge.port, target, headers)


TRAVERSALS = [
    "/../outside/secret.txt",
    "/../../../../etc/passwd",
    "/%2e%2e/outside/secret.txt",
    "/%2E%2E/outside/secret.txt",
    "/.%2e/outside/secret.txt",
    "/..%2foutside%2fsecret.txt",
    "/%2e%2e%2foutside%2fsecret.txt",
    "/%252e%252e/outside/secret.txt",
    "/%252e%252e%252foutside%252fsecret.txt",
    "/sub/../../outside/secret.txt",
    "/sub/%2e%2e/%2e%2e/outside/secret.txt",
    "/..\\outside\\secret.txt",
    "/%5c..%5coutside%5csecret.txt",
    "//etc/passwd",
    "/%2fetc%2fpasswd",
    "/etc/passwd",
    "/link-dir/secret.txt",
    "/link-file.txt",
    "/.env",
    "/%2eenv",
    "/index.html%00.js",
    "/%00",
    "/sub/ok.js%00",
    "/%c0%ae%c0%ae/outside/secret.txt",
    "/node_modules/three/../../../outside/secret.txt",
    "/node_modules/three/%2e%2e/%2e%2e/%2e%2e/outside/secret.txt",
    "/node_modules/three/%2e%2e%2f%2e%2e%2f%2e%2e%2foutside%2fsecret.txt",
    "/audio/../../outside/secret.txt",
    "/" + "a/" * 1500 + "secret.txt",
]


@pytest.mark.parametrize("target", TRAVERSALS)
async def test_static_files_stay_inside_the_root(bridge: BridgeProcess, target: str) -> None:
    """A hostile path never yields a file outside the viewer root (or a hidden one)."""
    status, response = await aget(bridge, target)
    assert status in (400, 401, 404, 414), (target, response[:200])
    assert SECRET.encode() not in response
    assert b"root:" not in response


async def test_static_files_inside_the_root_are_served(bridge: BridgeProcess) -> None:
    """The positive control: the same server serves the root's own files."""
    status, response = await aget(bridge, "/sub/ok.js")
    assert status == 200
    assert b"export const ok" in response
    assert b"text/javascript" in response
    status, response = await aget(bridge, "/")
    assert status == 200
    assert b"<title>viewer</title>" in response


def _ws(bridge: BridgeProcess, agent: str, query: str = "") -> str:
    return f"ws://127.0.0.1:{bridge.port}/ws/{agent}{query}"


async def _refused(url: str, **kwargs: object) -> int:
    with pytest.raises(InvalidStatus) as info:
        async with websockets.connect(url, **kwargs):  # type: ignore[arg-type]
            pass
    return info.value.response.status_code


async def test_websocket_needs_the_token(bridge: BridgeProcess, unique_id: str) -> None:
    """No token or a wrong one: 401 before the upgrade; the token in the query or as a Bearer
    header: the rig message."""
    assert await _refused(_ws(bridge, unique_id)) == 401
    assert await _refused(_ws(bridge, unique_id, "?token=wrong")) == 401
    assert await _refused(_ws(bridge, unique_id, f"?token={TOKEN}x")) == 401
    assert (
        await _refused(_ws(bridge, unique_id), additional_headers={"Authorization": "Bearer no"})
        == 401
    )
    async with websockets.connect(_ws(bridge, unique_id, f"?token={TOKEN}")) as ws:
        assert json.loads(await ws.recv())["type"] == "rig"
    async with websockets.connect(
        _ws(bridge, unique_id), additional_headers={"Authorization": f"Bearer {TOKEN}"}
    ) as ws:
        assert json.loads(await ws.recv())["type"] == "rig"


async def test_audio_needs_the_token(bridge: BridgeProcess, unique_id: str) -> None:
    """``/audio`` holds what agents said: refused without the token."""
    status, _ = await aget(bridge, f"/audio/{unique_id}/u1.wav")
    assert status == 401
    status, _ = await aget(bridge, f"/audio/{unique_id}/u1.wav?token={TOKEN}")
    assert status == 404  # authorised, but nothing cached under that id


def _body(response: bytes) -> Any:
    return json.loads(response.split(b"\r\n\r\n", 1)[1])


async def test_status_details_need_the_token(
    bridge: BridgeProcess, broker: Mosquitto, unique_id: str
) -> None:
    """With a token set, ``/healthz`` answers a probe with its status alone and ``/agents``
    lists agents without what they said; with the token both are complete. The face and the
    viewer's files stay public (no speech in them)."""
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.publish(f"eca/{unique_id}/utterance/said/wav", CLIP.wav, qos=1)
    async with asyncio.timeout(30):
        while True:
            _, raw = await aget(bridge, f"/agents?token={TOKEN}")
            mine = [a for a in _body(raw) if a["agent"] == unique_id]
            if mine and mine[0]["audio"]:
                break
            await asyncio.sleep(0.1)
    assert mine[0]["audio"] == ["said"]
    status, raw = await aget(bridge, "/agents")
    assert status == 200
    public = [a for a in _body(raw) if a["agent"] == unique_id]
    assert public == [{"agent": unique_id, "viewers": 0}]
    status, raw = await aget(bridge, "/healthz")
    assert status == 200
    assert set(_body(raw)) == {"status", "broker_connected", "version"}
    for authorised in ({"Authorization": f"Bearer {TOKEN}"}, {}):
        target = "/healthz" if authorised else f"/healthz?token={TOKEN}"
        status, raw = await asyncio.to_thread(raw_get, bridge.port, target, authorised)
        body = _body(raw)
        assert status == 200
        assert unique_id in body["agents"]
        assert "queues" in body
    status, raw = await aget(bridge, "/healthz?token=wrong")
    assert set(_body(raw)) == {"status", "broker_connected", "version"}
    assert (await aget(bridge, "/models/face.glb"))[0] in {200, 503}
    assert (await aget(bridge, "/"))[0] == 200


async def test_websocket_origin_allowlist(bridge: BridgeProcess, unique_id: str) -> None:
    """A browser page from another origin is refused (403); the allowed origin, and clients
    that send no Origin (not browsers), are accepted."""
    url = _ws(bridge, unique_id, f"?token={TOKEN}")
    assert await _refused(url, origin="https://evil.example") == 403
    assert await _refused(url, origin="http://127.0.0.1:1") == 403
    assert await _refused(url, origin="null") == 403
    async with websockets.connect(url, origin=ORIGIN) as ws:
        assert json.loads(await ws.recv())["type"] == "rig"


async def _close_code(ws: websockets.ClientConnection) -> int | None:
    with contextlib.suppress(ConnectionClosed, TimeoutError):
        async with asyncio.timeout(10):
            while True:
                await ws.recv()
    return ws.close_code


async def test_client_message_size_limit(bridge: BridgeProcess, unique_id: str) -> None:
    """A client message one byte over the limit closes that viewer with 1009; one at the
    limit is only a bad message (1008); a viewer beside them keeps its frames."""
    url = _ws(bridge, unique_id, f"?token={TOKEN}")
    async with websockets.connect(url) as healthy:
        async with websockets.connect(url, max_size=None) as huge:
            await huge.send("x" * (MAX_CLIENT_MESSAGE_BYTES + 1))
            assert await _close_code(huge) == 1009
        async with websockets.connect(url, max_size=None) as big:
            await big.send(" " * (MAX_CLIENT_MESSAGE_BYTES - 2) + "{}")
            assert await _close_code(big) == 1008
        async with asyncio.timeout(10):
            while json.loads(await healthy.recv())["type"] != "frame":
                pass


async def test_viewer_limit_per_agent(bridge: BridgeProcess, unique_id: str) -> None:
    """Past ``max_viewers_per_agent`` (3 here) the upgrade is refused with 503."""
    url = _ws(bridge, unique_id, f"?token={TOKEN}")
    async with contextlib.AsyncExitStack() as stack:
        for _ in range(3):
            ws = await stack.enter_async_context(websockets.connect(url))
            await ws.recv()
        assert await _refused(url) == 503
        other = _ws(bridge, unique_id + "b", f"?token={TOKEN}")
        async with websockets.connect(other) as ws:
            assert json.loads(await ws.recv())["type"] == "rig"


@pytest.mark.parametrize(
    "agent",
    ["a%2Fb", "a%23", "a%2B", "%00x", "x" * (MAX_ID_BYTES + 1), "%7F"],
)
async def test_bad_viewer_ids_are_refused(bridge: BridgeProcess, agent: str) -> None:
    """An agent id that could not be a topic level is refused before the upgrade."""
    status, _ = await aget(bridge, f"/ws/{agent}?token={TOKEN}")
    assert status == 400


class Collector:
    """Everything published under ``eca/#`` while it runs."""

    def __init__(self, broker: Mosquitto) -> None:
        self.broker = broker
        self.messages: list[tuple[str, bytes]] = []
        self.ready = asyncio.Event()

    async def run(self) -> None:
        async with aiomqtt.Client(
            "127.0.0.1", self.broker.port, protocol=aiomqtt.ProtocolVersion.V5
        ) as client:
            await client.subscribe("eca/#", qos=1)
            self.ready.set()
            async for message in client.messages:
                payload = message.payload
                data = bytes(payload) if isinstance(payload, bytes | bytearray) else b""
                self.messages.append((str(message.topic), data))

    def errors(self) -> list[tuple[str, ErrorEvent]]:
        return [(t, ErrorEvent.decode(p)) for t, p in self.messages if t.endswith("/error")]


@contextlib.asynccontextmanager
async def collecting(broker: Mosquitto) -> AsyncIterator[Collector]:
    collector = Collector(broker)
    task = asyncio.create_task(collector.run())
    async with asyncio.timeout(10):
        await collector.ready.wait()
    try:
        yield collector
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _wait(done: object, within: float = 30.0) -> None:
    async with asyncio.timeout(within):
        while not done():  # type: ignore[operator]  # noqa: ASYNC110 - polls a list
            await asyncio.sleep(0.05)


async def test_mqtt_payload_size_limits(
    bridge: BridgeProcess, broker: Mosquitto, unique_id: str
) -> None:
    """A WAV over ``max_wav_bytes``, a pcm chunk over its limit and a JSON start over the JSON
    limit each get one error event with their code; the next good utterance is analysed."""
    base = f"eca/{unique_id}/utterance"
    big_wav = CLIP.wav + b"\0" * (MAX_WAV - len(CLIP.wav) + 1)
    start = json.dumps({"sample_rate": 16000, "channels": 1}).encode()
    async with collecting(broker) as out:
        async with aiomqtt.Client("127.0.0.1", broker.port) as client:
            await client.publish(f"{base}/big/wav", big_wav, qos=1)
            await client.publish(f"{base}/chunky/start", start, qos=1)
            await client.publish(f"{base}/chunky/pcm/0", b"\0" * ((1 << 20) + 2), qos=1)
            await client.publish(f"{base}/fat/start", b" " * (1 << 20) + b"{}", qos=1)
            await client.publish(f"{base}/good/wav", CLIP.wav, qos=1)
        await _wait(lambda: any(t.endswith("/analysis") for t, _ in out.messages), 60)
        await _wait(lambda: len(out.errors()) >= 3, 10)
    codes = {e.utterance: e.code for _, e in out.errors()}
    assert codes == {"big": "too_large", "chunky": "too_large", "fat": "bad_payload"}


async def test_bad_ids_never_reach_a_topic(
    bridge: BridgeProcess, broker: Mosquitto, unique_id: str
) -> None:
    """An over-long agent id is reported on the bridge's own error topic; nothing is published
    under a topic built from it, and an over-long utterance id is reported under its agent."""
    long_agent = "a" * (MAX_ID_BYTES + 1)
    long_utt = "u" * (MAX_ID_BYTES + 1)
    async with collecting(broker) as out:
        async with aiomqtt.Client("127.0.0.1", broker.port) as client:
            await client.publish(f"eca/{long_agent}/utterance/x/wav", CLIP.wav, qos=1)
            await client.publish(f"eca/{unique_id}/utterance/{long_utt}/wav", CLIP.wav, qos=1)
            await client.publish(f"hermes/audioServer/{long_agent}/playBytes/r1", CLIP.wav, qos=1)
        await _wait(lambda: len(out.errors()) >= 3, 20)
        await asyncio.sleep(1.0)
    topics = [t for t, _ in out.errors()]
    assert sum(t.startswith("eca/_bridge/") for t in topics) == 2, topics
    assert f"eca/{unique_id}/error" in topics
    assert {e.code for _, e in out.errors()} == {"bad_topic"}
    outputs = [t for t, _ in out.messages if "/utterance/" not in t]  # not our own inputs
    assert not [t for t in outputs if long_agent in t or long_utt in t]
