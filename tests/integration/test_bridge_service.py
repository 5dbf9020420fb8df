"""The bridge in this process against a real Mosquitto, with real MQTT and WebSocket clients.

One bridge serves the whole module (starting workers and loading the model costs seconds);
every test uses its own agent id, so tests never see each other's messages. Input audio is the
shipped RAVDESS demo clips.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import json
import os
import shutil
import signal
import subprocess
import time
import urllib.request
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
import pytest_asyncio
import websockets
from websockets.exceptions import ConnectionClosed

from agent_bridge.client import BridgeClient, BridgeClientError
from agent_bridge.config import load_config
from agent_bridge.pytest_plugin import require
from agent_bridge.shell.demo import load_clips
from agent_bridge.shell.service import Bridge
from agent_bridge.testing import Mosquitto, bridge_in_process
from schemas import Analysis, EmotionMLDocument, ErrorEvent, SentenceEmotion, parse_wav_header

pytestmark = [pytest.mark.broker, pytest.mark.asyncio(loop_scope="module")]

CLIPS = load_clips()


@pytest.fixture(scope="module")
def broker(module_mosquitto: Mosquitto) -> Mosquitto:
    """One Mosquitto for the module."""
    return module_mosquitto


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def bridge(broker: Mosquitto) -> AsyncIterator[Bridge]:
    """A bridge (role all, one worker) on a free HTTP port."""
    config = load_config(
        {
            "mqtt.broker_url": broker.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "mqtt.client_id": "itest-bridge",
            "inputs.max_wav_bytes": 2_000_000,
            "inputs.stream_idle_s": 2.0,
            "analysis.max_queue_per_agent": 3,
        },
        environ={},
    )
    async with bridge_in_process(config) as service:
        yield service


class Listener:
    """An aiomqtt subscriber collecting one agent's outputs."""

    def __init__(self, broker: Mosquitto, agent: str) -> None:
        self.broker = broker
        self.agent = agent
        self.messages: list[tuple[str, bytes]] = []
        self._task: asyncio.Task[None] | None = None
        self._ready = asyncio.Event()
        self._arrived = asyncio.Event()

    async def _run(self) -> None:
        async with aiomqtt.Client(
            "127.0.0.1", self.broker.port, protocol=aiomqtt.ProtocolVersion.V5
        ) as client:
            await client.subscribe(f"eca/{self.agent}/#", qos=1)
            self._ready.set()
            async for message in client.messages:
                payload = message.payload
                self.messages.append(
                    (str(message.topic), bytes(payload) if isinstance(payload, bytes) else b"")
                )
                self._arrived.set()

    async def __aenter__(self) -> Listener:
        self._task = asyncio.create_task(self._run())
        await asyncio.wait_for(self._ready.wait(), 10)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task

    def of(self, kind: str) -> list[bytes]:
        return [p for t, p in self.messages if t == f"eca/{self.agent}/{kind}"]

    async def wait_for(self, kind: str, count: int = 1, within: float = 30.0) -> list[bytes]:
        async with asyncio.timeout(within):
            while len(self.of(kind)) < count:
                self._arrived.clear()
                await self._arrived.wait()
        return self.of(kind)

    async def wait_until(self, done: Any, within: float = 30.0) -> None:
        async with asyncio.timeout(within):
            while not done():
                self._arrived.clear()
                await self._arrived.wait()

    def errors(self) -> list[ErrorEvent]:
        return [ErrorEvent.decode(p) for p in self.of("error")]


def mosquitto_pub(broker: Mosquitto, topic: str, payload: bytes) -> None:
    """Publish with the real mosquitto_pub client (QoS 1, payload from stdin)."""
    exe = shutil.which("mosquitto_pub")
    if exe is None:
        require("mosquitto_pub not found (apt-get install mosquitto-clients)")
    subprocess.run(
        [str(exe), "-h", "127.0.0.1", "-p", str(broker.port), "-q", "1", "-t", topic, "-s"],
        input=payload,
        check=True,
        timeout=10,
    )


async def publish(broker: Mosquitto, *messages: tuple[str, bytes]) -> None:
    """Publish several messages in order on one aiomqtt connection."""
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        for topic, payload in messages:
            await client.publish(topic, payload, qos=1)


def http_get(
    bridge: Bridge, path: str, headers: dict[str, str] | None = None
) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(
        f"http://127.0.0.1:{bridge.http_port}{path}", headers=headers or {}
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, dict(resp.headers), resp.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), err.read()


async def aget(
    bridge: Bridge, path: str, headers: dict[str, str] | None = None
) -> tuple[int, dict[str, str], bytes]:
    return await asyncio.to_thread(http_get, bridge, path, headers)


async def test_whole_wav_end_to_end(bridge: Bridge, broker: Mosquitto, unique_id: str) -> None:
    """A WAV on .../wav gives emotion, emotionml and analysis on MQTT and frames plus sentence
    messages on the WebSocket, with the frames naming the utterance while it plays."""
    clip = CLIPS[0]
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}?profile=emotion"
    async with Listener(broker, unique_id) as out, websockets.connect(url) as ws:
        rig = json.loads(await ws.recv())
        assert rig["type"] == "rig"
        # The paper's six targets first, then the lids and looks of the living eyes.
        assert rig["targets"][:6] == ["happy", "sad", "angry", "afraid", "surprised", "mouthOpen"]
        assert all(name.startswith(("eyeBlink", "eyeLook")) for name in rig["targets"][6:])
        await asyncio.to_thread(
            mosquitto_pub, broker, f"eca/{unique_id}/utterance/u1/wav", clip.wav
        )
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert analysis.utterance == "u1"
        assert analysis.duration == pytest.approx(clip.duration, abs=0.05)
        assert analysis.started_at is not None
        assert abs(analysis.started_at - time.time()) < 10
        emotions = [
            SentenceEmotion.decode(p)
            for p in await out.wait_for("emotion", len(analysis.sentences))
        ]
        assert [e.sentence for e in emotions] == [s.index for s in analysis.sentences]
        doc = EmotionMLDocument.decode((await out.wait_for("emotionml"))[0])
        assert len(doc.sentences) == len(analysis.sentences)
        sentences, talking = [], []
        async with asyncio.timeout(clip.duration + 10):
            while True:  # the whole utterance, until the face is back at rest
                msg = json.loads(await ws.recv())
                if msg["type"] == "sentence":
                    sentences.append(msg)
                elif msg["type"] == "frame" and msg["utterance"] == "u1":
                    talking.append(msg)
                elif msg["type"] == "frame" and talking:
                    break
        assert [s["sentence"] for s in sentences] == [s.index for s in analysis.sentences]
        assert len(talking) >= clip.duration * bridge.config.animation.fps * 0.9
        weights = np.array([f["weights"] for f in talking])
        assert weights.shape[1] == len(rig["targets"])
        assert weights[:, 5].max() > 0.2  # the mouth talks
        assert weights[:, :5].max() > 0.05  # and the face shows some emotion
        seqs = [f["seq"] for f in talking]
        assert seqs == sorted(seqs)
        assert out.errors() == []


async def test_streamed_utterance(bridge: Bridge, broker: Mosquitto, unique_id: str) -> None:
    """start, pcm/0..n-1 and end assemble into one analysis of the right length."""
    clip = CLIPS[1]
    header = parse_wav_header(clip.wav)
    pcm = clip.wav[-header.data_bytes :]
    chunk = 3200
    base = f"eca/{unique_id}/utterance/s1"
    pieces = [pcm[i : i + chunk] for i in range(0, len(pcm), chunk)]
    start = json.dumps({"sample_rate": header.sample_rate, "channels": 1, "format": "s16le"})
    async with Listener(broker, unique_id) as out:
        await publish(
            broker,
            (f"{base}/start", start.encode()),
            *((f"{base}/pcm/{i}", p) for i, p in enumerate(pieces)),
            (f"{base}/end", json.dumps({"chunks": len(pieces)}).encode()),
        )
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert analysis.utterance == "s1"
        assert analysis.duration == pytest.approx(clip.duration, abs=0.05)
        status, headers, body = await aget(bridge, f"/audio/{unique_id}/s1.wav")
        assert status == 200
        assert headers["Content-Type"] == "audio/wav"
        assert parse_wav_header(body).data_bytes == len(pcm)
        assert out.errors() == []


async def test_playback_event_sets_the_start(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """A playback event before the audio decides started_at; frames stay idle until then."""
    started_at = time.time() + 2.0
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}"
    async with Listener(broker, unique_id) as out, websockets.connect(url) as ws:
        await publish(
            broker,
            (
                f"eca/{unique_id}/utterance/p1/playback",
                json.dumps({"started_at": started_at}).encode(),
            ),
            (f"eca/{unique_id}/utterance/p1/wav", CLIPS[2].wav),
        )
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert analysis.started_at == started_at
        before, after = [], []
        async with asyncio.timeout(15):
            while len(after) < 5:
                msg = json.loads(await ws.recv())
                if msg["type"] != "frame":
                    continue
                (after if msg["t"] >= started_at + 0.1 else before).append(msg)
        assert all(f["utterance"] is None for f in before if f["t"] < started_at - 0.05)
        assert all(f["utterance"] == "p1" for f in after)


async def test_hermes_play_bytes(bridge: Bridge, broker: Mosquitto, unique_id: str) -> None:
    """hermes/audioServer/{site}/playBytes/{request} is analysed as agent=site."""
    async with Listener(broker, unique_id) as out:
        await asyncio.to_thread(
            mosquitto_pub, broker, f"hermes/audioServer/{unique_id}/playBytes/req-1", CLIPS[3].wav
        )
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert (analysis.agent, analysis.utterance) == (unique_id, "req-1")


def _noise(n: int) -> bytes:
    return np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8).tobytes()


def _bad_inputs(agent: str) -> list[tuple[str, list[tuple[str, bytes]], str, str]]:
    """(case, messages, utterance named in the error, code)."""
    base = f"eca/{agent}/utterance"
    wav = CLIPS[0].wav
    start = json.dumps({"sample_rate": 16000, "channels": 1}).encode()
    return [
        ("random bytes", [(f"{base}/b1/wav", _noise(5000))], "b1", "bad_audio"),
        ("truncated wav", [(f"{base}/b2/wav", wav[:40])], "b2", "bad_audio"),
        (
            "wav over the limit",
            [(f"{base}/b3/wav", wav[:44] + b"\x00" * 2_100_000)],
            "b3",
            "too_large",
        ),
        (
            "wav with a bad header",
            [(f"{base}/b4/wav", b"RIFF\x00\x00\x00\x00WAVEfmt " + _noise(40))],
            "b4",
            "bad_audio",
        ),
        (
            "wrong start json",
            [
                (f"{base}/b5/start", b'{"sample_rate": "fast"}'),
                (f"{base}/b5/pcm/0", b"\x00\x00" * 100),
                (f"{base}/b5/end", b'{"chunks": 1}'),
            ],
            "b5",
            "bad_payload",
        ),
        ("not json", [(f"{base}/b6/playback", b"\xff\xfe\x00")], "b6", "bad_payload"),
        (
            "chunk out of order",
            [
                (f"{base}/b7/start", start),
                (f"{base}/b7/pcm/1", b"\x00\x00" * 100),
                (f"{base}/b7/pcm/0", b"\x00\x00" * 100),
                (f"{base}/b7/end", b'{"chunks": 2}'),
            ],
            "b7",
            "stream_gap",
        ),
        (
            "chunk missing",
            [
                (f"{base}/b8/start", start),
                (f"{base}/b8/pcm/0", b"\x00\x00" * 99),
                (f"{base}/b8/end", b'{"chunks": 2}'),
            ],
            "b8",
            "stream_gap",
        ),
        ("end without start", [(f"{base}/b9/end", b'{"chunks": 3}')], "b9", "stream_protocol"),
        ("id too long", [(f"{base}/{'x' * 200}/wav", wav)], "x" * 200, "bad_topic"),
        (
            "silent stream that stops",
            [(f"{base}/b10/start", start), (f"{base}/b10/pcm/0", b"\x00\x00" * 50)],
            "b10",
            "timeout",
        ),
    ]


async def test_every_bad_input_gives_one_error(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """Each bad input on each input topic produces exactly one error event naming its utterance
    and reason, and the next good utterance is still analysed."""
    cases = _bad_inputs(unique_id)
    async with Listener(broker, unique_id) as out:
        await publish(
            broker, (f"eca/{unique_id}/utterance/b0/other", b"x"), ("elsewhere/topic", b"y")
        )
        for _case, messages, _utt, _code in cases:
            await publish(broker, *messages)
        await out.wait_for("error", len(cases), within=20)
        await asyncio.sleep(0.5)  # any extra, duplicate event would arrive by now
        got = {(e.utterance, e.code) for e in out.errors()}
        assert len(out.errors()) == len(cases), [e.to_json() for e in out.errors()]
        for case, _messages, utterance, code in cases:
            assert (utterance, code) in got, case
        assert all(e.message for e in out.errors())
        await publish(broker, (f"eca/{unique_id}/utterance/good/wav", CLIPS[4].wav))
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert analysis.utterance == "good"


async def test_overload_is_reported(bridge: Bridge, broker: Mosquitto, unique_id: str) -> None:
    """More utterances of one agent than its queue holds: the excess get ``overloaded``."""
    n = 6  # the module's bridge admits 3 per agent
    async with Listener(broker, unique_id) as out:
        await publish(
            broker, *((f"eca/{unique_id}/utterance/o{i}/wav", CLIPS[0].wav) for i in range(n))
        )
        await out.wait_until(lambda: len(out.of("analysis")) + len(out.errors()) >= n, 60)
        codes = [e.code for e in out.errors()]
        assert set(codes) <= {"overloaded"}
        assert len(out.of("analysis")) >= 3
        assert len(out.of("analysis")) + len(codes) == n


async def test_worker_crash_is_reported_and_replaced(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """Killing the worker mid-analysis gives worker_crashed; a new worker takes the next one."""
    assert bridge.executor is not None
    async with Listener(broker, unique_id) as out:
        await publish(broker, (f"eca/{unique_id}/utterance/c1/wav", CLIPS[2].wav))
        async with asyncio.timeout(10):
            while bridge.executor.admission.total == 0:  # noqa: ASYNC110 - polls the executor
                await asyncio.sleep(0.002)
        for pid in bridge.executor.worker_pids():
            os.kill(pid, signal.SIGKILL)
        (event,) = [ErrorEvent.decode(p) for p in await out.wait_for("error")]
        assert (event.code, event.utterance) == ("worker_crashed", "c1")
        await publish(broker, (f"eca/{unique_id}/utterance/c2/wav", CLIPS[2].wav))
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert analysis.utterance == "c2"


async def test_hello_retargets(bridge: Bridge, unique_id: str) -> None:
    """A hello with a mesh's names gets a rig for exactly those names, listing the rest."""
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}?profile=arkit"
    async with websockets.connect(url) as ws:
        first = json.loads(await ws.recv())
        assert first["profile"] == "arkit"
        names = ["jawOpen", "mouthSmileLeft", "browInnerUp", "notAShape"]
        await ws.send(json.dumps({"type": "hello", "version": 1, "targets": names}))
        async with asyncio.timeout(5):
            while True:
                msg = json.loads(await ws.recv())
                if msg["type"] == "rig":
                    break
        assert "notAShape" in msg["unmatched"]
        assert "notAShape" not in msg["targets"]
        assert set(msg["targets"]) <= set(names)
        async with asyncio.timeout(5):
            while (frame := json.loads(await ws.recv()))["type"] != "frame":
                pass
        assert len(frame["weights"]) == len(msg["targets"])


async def _close_code(ws: Any) -> int | None:
    with contextlib.suppress(ConnectionClosed, TimeoutError):
        async with asyncio.timeout(10):
            while True:
                await ws.recv()
    return ws.close_code  # type: ignore[no-any-return]


async def test_misbehaving_viewers_are_closed_alone(bridge: Bridge, unique_id: str) -> None:
    """Garbage, binary and huge client messages close only that viewer; a viewer that never
    reads does not slow a healthy one."""
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}"
    async with websockets.connect(url) as healthy, websockets.connect(url) as stalled:
        del stalled  # never read: its frames are skipped, not queued without bound
        async with websockets.connect(url) as garbage:
            await garbage.send("{not json")
            assert await _close_code(garbage) == 1008
        async with websockets.connect(url) as binary:
            await binary.send(b"\x00\x01")
            assert await _close_code(binary) == 1003
        async with websockets.connect(url, max_size=None) as huge:
            await huge.send("x" * 200_000)
            assert await _close_code(huge) == 1009
        seqs = []
        t0 = time.perf_counter()
        async with asyncio.timeout(10):
            while time.perf_counter() - t0 < 1.0:
                msg = json.loads(await healthy.recv())
                if msg["type"] == "frame":
                    seqs.append(msg["seq"])
        fps = bridge.config.animation.fps
        assert len(seqs) >= 0.8 * fps
        assert seqs[-1] - seqs[0] == len(seqs) - 1  # no frame missed


async def test_http_routes(bridge: Bridge, unique_id: str) -> None:
    """healthz, agents, the face, the audio cache and refused paths."""
    status, _, body = await aget(bridge, "/healthz")
    health = json.loads(body)
    assert status == 200
    assert health["broker_connected"] is True
    assert health["version"]
    assert "analysis_total" in health["queues"]
    status, _, body = await aget(bridge, "/agents")
    assert status == 200
    assert isinstance(json.loads(body), list)
    async with asyncio.timeout(90):  # the face is built once, in a thread, at startup
        while (reply := await aget(bridge, "/models/face.glb"))[0] == 503:
            assert reply[1]["Retry-After"]
            await asyncio.sleep(1.0)
    status, headers, body = reply
    assert status == 200
    assert headers["Content-Type"] == "model/gltf-binary"
    assert body[:4] == b"glTF"
    status, _, _ = await aget(bridge, "/models/face.glb", {"If-None-Match": headers["ETag"]})
    assert status == 304
    status, zheaders, zbody = await aget(bridge, "/models/face.glb", {"Accept-Encoding": "gzip"})
    assert status == 200 and zheaders["Content-Encoding"] == "gzip"
    assert len(zbody) < len(body) * 0.7
    assert gzip.decompress(zbody) == body
    for bad in (
        "/%2e%2e/pyproject.toml",
        "/../pyproject.toml",
        "/node_modules/.bin/x",
        f"/audio/{unique_id}/nothing.wav",
    ):
        status, _, _ = await aget(bridge, bad)
        assert status == 404, bad


async def test_viewer_files(bridge: Bridge) -> None:
    """The viewer's index and three.js are served with their MIME types."""
    root = Path(bridge.config.http.viewer_root)
    if not (root / "index.html").exists():
        require("viewer/index.html is not in this checkout")
    status, headers, _ = await aget(bridge, "/")
    assert status == 200
    assert headers["Content-Type"].startswith("text/html")
    assert headers["Cache-Control"] == "no-cache"
    three = root / "node_modules" / "three" / "build" / "three.module.js"
    if three.exists():
        status, headers, _ = await aget(bridge, "/node_modules/three/build/three.module.js")
        assert status == 200
        assert headers["Content-Type"].startswith("text/javascript")


async def test_bridge_client_speaks_and_streams(
    bridge: Bridge, broker: Mosquitto, unique_id: str
) -> None:
    """BridgeClient.speak returns the magnitudes; frames() yields frames for the agent."""
    async with BridgeClient(broker.url, unique_id) as client:
        speech = await client.speak(CLIPS[0].wav)
        assert len(speech.magnitudes) == len(speech.analysis.sentences) >= 1
        assert [s.magnitudes for s in speech] == list(speech.magnitudes)
        with pytest.raises(BridgeClientError) as info:
            await client.speak(b"not audio")
        assert info.value.code == "bad_audio"
        frames = []
        async for frame in client.frames(f"http://127.0.0.1:{bridge.http_port}", profile="vrm"):
            frames.append(frame)
            if len(frames) == 3:
                break
        assert client.rig is not None
        assert client.rig.profile == "vrm"
        assert all(len(f.weights) == len(client.rig.targets) for f in frames)
