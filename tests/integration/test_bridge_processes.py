"""Bridge processes against a real Mosquitto: SIGTERM shutdown, two-process scale-out, the demo,
and the pytest plugin's bridge fixture."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from typing import Any

import aiomqtt
import pytest
import websockets
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from agent_bridge.client import BridgeClient
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import BridgeProcess, Mosquitto, spare_port
from schemas import Analysis, ErrorEvent

pytestmark = [pytest.mark.broker]

CLIPS = load_clips()


def _health(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(f"{url}/healthz", timeout=5) as resp:
        return json.loads(resp.read())  # type: ignore[no-any-return]


async def _collect(
    broker: Mosquitto,
    topic_filter: str,
    until: Any,
    within: float,
    sink: list[tuple[str, bytes]],
    ready: asyncio.Event | None = None,
) -> None:
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.subscribe(topic_filter, qos=1)
        if ready is not None:
            ready.set()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(within):
                async for message in client.messages:
                    payload = message.payload
                    sink.append(
                        (str(message.topic), bytes(payload) if isinstance(payload, bytes) else b"")
                    )
                    if until(sink):
                        return


async def _frames(url: str, stop: asyncio.Event) -> dict[int, tuple[str | None, list[float]]]:
    """Frames by seq until ``stop`` is set."""
    frames: dict[int, tuple[str | None, list[float]]] = {}

    async def read(ws: Any) -> None:
        while True:
            msg = json.loads(await ws.recv())
            if msg["type"] == "frame":
                frames[msg["seq"]] = (msg["utterance"], msg["weights"])

    async with websockets.connect(url) as ws:
        reader = asyncio.create_task(read(ws))
        await stop.wait()
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await reader
    return frames


SHARED = {"EMOMORPH_MQTT_SHARED_SUBSCRIPTION": "true"}
#: After the last analysis reached the test's client, the other bridge has it too within this
#: (the same broker's fan-out, on a loaded machine).
HOP_S = 0.5


@pytest.mark.asyncio
async def test_scale_out_two_processes(mosquitto_broker: Mosquitto, unique_id: str) -> None:
    """Two bridges on one broker share the audio (each utterance analysed exactly once) and,
    once each has every analysis, their viewers receive identical frames.

    Before that they may differ: a bridge cannot show an utterance before its analysis reaches
    it, and ``animation.start_delay_s`` (0.1 s) is the slack the hop has; on a 2-core machine at
    load 8 the analyses and the hop took longer, and frames differed near utterance starts in 4
    runs of 4. What must hold is that the frames are the same function of the same analyses."""
    agent = unique_id
    with (
        # Role all subscribes without $share unless asked: scale-out asks.
        BridgeProcess(
            mosquitto_broker.url,
            client_id=f"{unique_id}-a",
            extra_args=("--workers", "1"),
            env=SHARED,
        ) as a,
        BridgeProcess(
            mosquitto_broker.url,
            client_id=f"{unique_id}-b",
            extra_args=("--workers", "1"),
            env=SHARED,
        ) as b,
    ):
        n = 6
        analyses: list[tuple[str, bytes]] = []
        ready = asyncio.Event()
        collector = asyncio.create_task(
            _collect(
                mosquitto_broker, f"eca/{agent}/analysis", lambda s: False, 60.0, analyses, ready
            )
        )
        await ready.wait()
        ws_path = f"/ws/{agent}?profile=arkit"
        stop = asyncio.Event()
        viewers = [
            asyncio.create_task(_frames(u.http_url.replace("http", "ws") + ws_path, stop))
            for u in (a, b)
        ]
        await asyncio.sleep(0.5)
        async with aiomqtt.Client("127.0.0.1", mosquitto_broker.port) as client:
            for i in range(n):
                # Odd utterances announce their playback (1.5 s ahead, as a TTS buffer would);
                # even ones start from the analysing bridge's stamp in the analysis message.
                if i % 2:
                    await client.publish(
                        f"eca/{agent}/utterance/u{i}/playback",
                        json.dumps({"started_at": time.time() + 1.5}).encode(),
                        qos=1,
                    )
                await client.publish(
                    f"eca/{agent}/utterance/u{i}/wav", CLIPS[i % len(CLIPS)].wav, qos=1
                )
                await asyncio.sleep(0.3)
        async with asyncio.timeout(60):
            while len(analyses) < n:  # noqa: ASYNC110 - the collector task fills the list
                await asyncio.sleep(0.1)
        all_in = time.time() + HOP_S
        # The last utterance starts start_delay_s after its analysis and talks for seconds.
        await asyncio.sleep(4.0)  # a duplicate analysis would arrive by now, too
        stop.set()
        frames_a, frames_b = await asyncio.gather(*viewers)
        collector.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await collector
        ids = sorted(Analysis.decode(p).utterance for _, p in analyses)
        assert ids == sorted(f"u{i}" for i in range(n))
        counts = [_health(p.http_url)["counts"]["analysed"] for p in (a, b)]
        assert sum(counts) == n
        assert min(counts) >= 1, counts
        fps = 30
        common = sorted(s for s in set(frames_a) & set(frames_b) if s / fps >= all_in)
        assert len(common) >= 60, len(common)
        talking = [s for s in common if frames_a[s][0] is not None]
        assert len(talking) >= 30, (len(common), counts)
        mismatched = [s for s in common if frames_a[s] != frames_b[s]]
        assert mismatched == [], [(s, frames_a[s], frames_b[s]) for s in mismatched[:3]]


@pytest.mark.asyncio
async def test_sigterm_shuts_down_cleanly(mosquitto_broker: Mosquitto, unique_id: str) -> None:
    """SIGTERM: exit 0 within seconds, viewers closed with 1001, status retained as offline;
    every utterance is analysed, before the stop or (handed back) after the restart, or
    reported with a shutdown event, and none twice."""
    agent = unique_id
    bridge = BridgeProcess(
        mosquitto_broker.url, client_id=f"{unique_id}-t", extra_args=("--workers", "1")
    )
    bridge.start()
    try:
        outputs: list[tuple[str, bytes]] = []
        ready = asyncio.Event()
        collector = asyncio.create_task(
            _collect(mosquitto_broker, f"eca/{agent}/#", lambda s: False, 30.0, outputs, ready)
        )
        await ready.wait()
        ws = await websockets.connect(bridge.http_url.replace("http", "ws") + f"/ws/{agent}")
        n = 4
        async with aiomqtt.Client("127.0.0.1", mosquitto_broker.port) as client:
            for i in range(n):
                await client.publish(f"eca/{agent}/utterance/s{i}/wav", CLIPS[i].wav, qos=1)
        await asyncio.sleep(0.3)
        assert bridge.process is not None
        t0 = time.monotonic()
        code = await asyncio.to_thread(bridge.stop, 10.0)
        elapsed = time.monotonic() - t0
        assert code == 0, bridge.log_text()[-3000:]
        assert elapsed < 5.0
        with contextlib.suppress(websockets.ConnectionClosed):
            while True:
                await asyncio.wait_for(ws.recv(), 5)
        assert ws.close_code == 1001
        await asyncio.sleep(0.5)
        collector.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await collector
        done = {Analysis.decode(p).utterance for t, p in outputs if t.endswith("/analysis")}
        failed = {
            ErrorEvent.decode(p).utterance: ErrorEvent.decode(p).code
            for t, p in outputs
            if t.endswith("/error")
        }
        assert set(failed.values()) <= {"shutdown"}
        status: list[tuple[str, bytes]] = []
        await _collect(mosquitto_broker, f"eca/_bridge/{unique_id}-t/status", bool, 5.0, status)
        assert status[0][1] == b"offline"
        # WAVs still in analysis were handed back (never acknowledged): the broker keeps them in
        # the bridge's persistent session and delivers them to whoever resumes it. Resume it
        # with a plain client under the bridge's id (no analysis needed to see that).
        handed_back = {f"s{i}" for i in range(n)} - done - set(failed)
        redelivered: set[str] = set()
        if handed_back:
            props = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
            props.SessionExpiryInterval = 3600
            async with aiomqtt.Client(
                "127.0.0.1",
                mosquitto_broker.port,
                identifier=f"{unique_id}-t",
                protocol=aiomqtt.ProtocolVersion.V5,
                clean_start=False,
                properties=props,
            ) as resumed:
                async with asyncio.timeout(30):
                    async for message in resumed.messages:
                        redelivered.add(str(message.topic).split("/")[3])
                        if handed_back <= redelivered:
                            break
        assert handed_back <= redelivered, (handed_back, redelivered)
        assert not redelivered & done, "an analysed utterance was not acknowledged"
    finally:
        bridge.stop()


def test_demo_runs_and_stops_on_ctrl_c() -> None:
    """``emomorph demo`` starts its broker, the bridge and the sample speaker; the face gets
    utterances; SIGINT stops it with exit status 0."""
    port = spare_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agent_bridge",
            "demo",
            "--http",
            f"127.0.0.1:{port}",
            "--workers",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 60
        agents: list[dict[str, Any]] = []
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(OSError):
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/agents", timeout=2) as r:
                    agents = json.loads(r.read())
                if agents and agents[0].get("utterance"):
                    break
            time.sleep(0.3)
        assert agents, "the demo agent never spoke"
        assert agents[0]["agent"] == "demo"
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            tail = out.decode(errors="replace")[-3000:]
            raise AssertionError(f"the demo did not stop within 15 s of SIGINT:\n{tail}") from None
        text = out.decode(errors="replace")
        assert proc.returncode == 0, text[-3000:]
        assert f"http://127.0.0.1:{port}/" in text
        assert "Traceback" not in text
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.asyncio
async def test_plugin_bridge_fixture(emomorph_bridge: BridgeProcess, unique_id: str) -> None:
    """The pytest plugin's bridge answers a BridgeClient, as a user's test would use it."""
    async with BridgeClient(emomorph_bridge.broker_url, unique_id) as client:
        speech = await client.speak(CLIPS[4].wav)
    assert speech.analysis.agent == unique_id
    assert len(speech.magnitudes) >= 1


@pytest.mark.asyncio
async def test_sigusr1_writes_the_stacks_and_goes_on(
    emomorph_bridge: BridgeProcess, unique_id: str
) -> None:
    """SIGUSR1 writes every thread's stack to the bridge's stderr (what a bridge that does not
    stop is waiting on), and the bridge goes on serving."""
    assert emomorph_bridge.process is not None
    start = len(emomorph_bridge.log_text())
    os.kill(emomorph_bridge.process.pid, signal.SIGUSR1)
    # The threads come one after the other, the main thread (the event loop's) last: wait for
    # it, not for the first thread's header (read there once, the dump was half written).
    deadline = time.monotonic() + 10
    while "_run_once" not in (dump := emomorph_bridge.log_text()[start:]):
        assert time.monotonic() < deadline, dump[-2000:]
        await asyncio.sleep(0.05)
    assert dump.count("most recent call first") >= 2  # every thread, not only the loop's
    async with BridgeClient(emomorph_bridge.broker_url, unique_id) as client:
        speech = await client.speak(CLIPS[4].wav)
    assert len(speech.magnitudes) >= 1
    assert emomorph_bridge.process.poll() is None


@pytest.mark.asyncio
async def test_utterances_sent_while_down_are_analysed_after_restart(
    mosquitto_broker: Mosquitto, unique_id: str
) -> None:
    """Persistent session: utterances published while the bridge is stopped are delivered to it
    (QoS 1) when it comes back with the same client id, and analysed."""
    agent = unique_id
    client_id = f"{unique_id}-p"
    first = BridgeProcess(mosquitto_broker.url, client_id=client_id, extra_args=("--workers", "1"))
    first.start()
    assert first.stop() == 0
    async with aiomqtt.Client("127.0.0.1", mosquitto_broker.port) as client:
        for i in range(2):
            await client.publish(f"eca/{agent}/utterance/d{i}/wav", CLIPS[i].wav, qos=1)
    analyses: list[tuple[str, bytes]] = []
    ready = asyncio.Event()
    collector = asyncio.create_task(
        _collect(
            mosquitto_broker, f"eca/{agent}/analysis", lambda s: len(s) >= 2, 60.0, analyses, ready
        )
    )
    await ready.wait()
    with BridgeProcess(mosquitto_broker.url, client_id=client_id, extra_args=("--workers", "1")):
        await collector
    assert sorted(Analysis.decode(p).utterance for _, p in analyses) == ["d0", "d1"]


@pytest.mark.asyncio
async def test_broker_restart_is_survived(unique_id: str) -> None:
    """The broker stops and comes back on the same port: the bridge reconnects and analyses
    the next utterance. (What was published while the broker was down is the broker's
    business: Mosquitto 2.0.11 with persistence did not keep it in our runs.)"""
    with (
        Mosquitto(persistence=True) as broker,
        BridgeProcess(
            broker.url, client_id=f"{unique_id}-r", extra_args=("--workers", "1")
        ) as bridge,
    ):
        broker.restart()  # the bridge's connection drops; it must reconnect on its own
        async with asyncio.timeout(30):
            # Connected once before the restart, once after it.
            while bridge.log_text().count("connected to mqtt://") < 2:  # noqa: ASYNC110
                await asyncio.sleep(0.1)
        assert "broker connection lost" in bridge.log_text()
        async with BridgeClient(broker.url, unique_id) as client:
            speech = await client.speak(CLIPS[0].wav)
        assert speech.analysis.agent == unique_id


@pytest.mark.asyncio
async def test_analyze_and_animate_roles(mosquitto_broker: Mosquitto, unique_id: str) -> None:
    """An analyze-only bridge does the audio work; an animate-only bridge, which never sees
    audio, shows the utterance to its viewers from the analysis message."""
    agent = unique_id
    with (
        BridgeProcess(
            mosquitto_broker.url,
            client_id=f"{unique_id}-an",
            extra_args=("--workers", "1", "--role", "analyze"),
        ) as analyzer,
        BridgeProcess(
            mosquitto_broker.url, client_id=f"{unique_id}-am", extra_args=("--role", "animate")
        ) as animator,
    ):
        assert _health(animator.http_url)["workers"] == 0
        url = animator.http_url.replace("http", "ws") + f"/ws/{agent}"
        async with websockets.connect(url) as ws:
            async with aiomqtt.Client("127.0.0.1", mosquitto_broker.port) as client:
                await client.publish(f"eca/{agent}/utterance/r1/wav", CLIPS[0].wav, qos=1)
            kinds = set()
            async with asyncio.timeout(30):
                while "frame:r1" not in kinds:
                    msg = json.loads(await ws.recv())
                    kinds.add(f"{msg['type']}:{msg.get('utterance')}")
        assert "sentence:r1" in kinds
        assert _health(analyzer.http_url)["counts"]["analysed"] == 1
        assert _health(animator.http_url)["counts"]["analysed"] == 0
