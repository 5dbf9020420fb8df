"""Faults a deployed bridge must survive, with real processes and real speech.

Every test runs ``emomorph serve`` as a subprocess against a real Mosquitto and feeds it the
shipped RAVDESS demo clips, then breaks something the way production breaks it: the broker is
restarted, the bridge gets SIGTERM while utterances keep coming, an analysis worker is SIGKILLed,
a thousand viewers come and go, a viewer stops reading. Each test counts what came out (analyses,
error events, frames) rather than trusting logs. The long variants are marked ``slow``.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import signal
import socket
import time
import urllib.request
import wave
from collections.abc import AsyncIterator, Iterator
from typing import Any

import aiomqtt
import psutil
import pytest
import websockets

from agent_bridge.pytest_plugin import require
from agent_bridge.shell.demo import Clip, load_clips
from agent_bridge.testing import BridgeProcess, ComponentMissingError, Mosquitto
from schemas import Analysis, ErrorEvent, parse_wav_header

pytestmark = [pytest.mark.broker]

CLIPS: list[Clip] = load_clips()
#: Queue limits raised for these tests: a backlog of queued utterances arrives at once after a
#: restart, and the admission limits and the wait bound (tested elsewhere) must not be what these
#: tests measure.
QUEUE_ENV = {
    "EMOMORPH_ANALYSIS_MAX_QUEUE_PER_AGENT": "64",
    "EMOMORPH_ANALYSIS_MAX_QUEUE_TOTAL": "128",
    "EMOMORPH_ANALYSIS_MAX_WAIT_S": "600",
}


# --- helpers --------------------------------------------------------------------------------------
@contextlib.contextmanager
def broker_with_persistence() -> Iterator[Mosquitto]:
    """A Mosquitto that keeps sessions and queued messages across its own restarts."""
    try:
        broker = Mosquitto(persistence=True)
    except ComponentMissingError as exc:
        require(str(exc))
    with broker:
        yield broker


def health(bridge: BridgeProcess) -> dict[str, Any]:
    """The bridge's ``/healthz`` body."""
    with urllib.request.urlopen(f"{bridge.http_url}/healthz", timeout=5) as resp:
        return json.loads(resp.read())  # type: ignore[no-any-return]


async def ahealth(bridge: BridgeProcess) -> dict[str, Any]:
    return await asyncio.to_thread(health, bridge)


async def wait_health(bridge: BridgeProcess, check: Any, within: float) -> dict[str, Any]:
    """Poll ``/healthz`` until ``check(body)`` holds."""
    async with asyncio.timeout(within):
        while True:
            with contextlib.suppress(OSError):
                body = await ahealth(bridge)
                if check(body):
                    return body
            await asyncio.sleep(0.1)


def ws_url(bridge: BridgeProcess, agent: str, profile: str = "emotion") -> str:
    return f"ws://127.0.0.1:{bridge.port}/ws/{agent}?profile={profile}"


class Outputs:
    """A real MQTT subscriber that collects what the bridge publishes for one agent."""

    def __init__(self, broker: Mosquitto, topic_filter: str) -> None:
        self.broker = broker
        self.topic_filter = topic_filter
        self.messages: list[tuple[str, bytes]] = []
        self._ready = asyncio.Event()
        self._arrived = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    async def _run(self) -> None:
        async with aiomqtt.Client(
            "127.0.0.1", self.broker.port, protocol=aiomqtt.ProtocolVersion.V5
        ) as client:
            await client.subscribe(self.topic_filter, qos=1)
            self._ready.set()
            async for message in client.messages:
                payload = message.payload
                data = bytes(payload) if isinstance(payload, bytes | bytearray) else b""
                self.messages.append((str(message.topic), data))
                self._arrived.set()

    async def __aenter__(self) -> Outputs:
        self._task = asyncio.create_task(self._run(), name="outputs")
        async with asyncio.timeout(10):
            await self._ready.wait()
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
            await self._task

    def analysed(self) -> list[str]:
        """Utterance ids of the analyses published so far, in arrival order."""
        return [Analysis.decode(p).utterance for t, p in self.messages if t.endswith("/analysis")]

    def errors(self) -> list[ErrorEvent]:
        return [ErrorEvent.decode(p) for t, p in self.messages if t.endswith("/error")]

    async def wait_until(self, done: Any, within: float) -> None:
        async with asyncio.timeout(within):
            while not done():
                self._arrived.clear()
                await self._arrived.wait()


async def publish(broker: Mosquitto, *messages: tuple[str, bytes]) -> None:
    """Publish in order at QoS 1 on one connection."""
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        for topic, payload in messages:
            await client.publish(topic, payload, qos=1)


async def retained(broker: Mosquitto, topic: str) -> bytes | None:
    """The retained message on ``topic`` (``None`` when there is none within 2 s)."""
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.subscribe(topic, qos=1)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(2.0):
                async for message in client.messages:
                    payload = message.payload
                    return bytes(payload) if isinstance(payload, bytes | bytearray) else b""
    return None


def long_wav(seconds: float) -> bytes:
    """The demo clips joined end to end into one WAV of at least ``seconds`` (real speech)."""
    rate = parse_wav_header(CLIPS[0].wav).sample_rate
    frames = bytearray()
    while len(frames) < seconds * rate * 2:
        for clip in CLIPS:
            header = parse_wav_header(clip.wav)
            assert header.sample_rate == rate and header.channels == 1
            frames += clip.wav[-header.data_bytes :]
    buf = io.BytesIO()
    with wave.open(buf, "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(rate)
        out.writeframes(bytes(frames))
    return buf.getvalue()


class FrameCounter:
    """A healthy viewer that reads every message and records each frame's arrival."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.frames: list[tuple[float, int, str | None]] = []
        self.closed_with: int | None = None
        self._task: asyncio.Task[None] | None = None
        self._open = asyncio.Event()

    async def _run(self) -> None:
        async with websockets.connect(self.url) as ws:
            self._open.set()
            try:
                async for raw in ws:
                    msg = json.loads(raw)
                    if msg["type"] == "frame":
                        self.frames.append((time.monotonic(), msg["seq"], msg["utterance"]))
            finally:
                self.closed_with = ws.close_code

    async def __aenter__(self) -> FrameCounter:
        self._task = asyncio.create_task(self._run(), name="frame-counter")
        async with asyncio.timeout(10):
            await self._open.wait()
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError, websockets.ConnectionClosed):
            await self._task

    def between(self, t0: float, t1: float) -> list[int]:
        return [seq for t, seq, _ in self.frames if t0 <= t < t1]

    def utterances(self) -> set[str]:
        return {u for _, _, u in self.frames if u is not None}

    async def wait_for_utterance(self, utterance: str, within: float) -> None:
        async with asyncio.timeout(within):
            while utterance not in self.utterances():  # noqa: ASYNC110 - the reader task fills it
                await asyncio.sleep(0.05)


@contextlib.asynccontextmanager
async def running_bridge(
    broker: Mosquitto, client_id: str, *args: str, env: dict[str, str] | None = None
) -> AsyncIterator[BridgeProcess]:
    """An ``emomorph serve`` subprocess with one analysis worker."""
    bridge = BridgeProcess(
        broker.url,
        client_id=client_id,
        extra_args=("--workers", "1", *args),
        env={**QUEUE_ENV, **(env or {})},
    )
    await asyncio.to_thread(bridge.start)
    try:
        yield bridge
    finally:
        await asyncio.to_thread(bridge.stop)


def stream_messages(base: str, wav: bytes, chunk_bytes: int = 6400) -> list[tuple[str, bytes]]:
    """A WAV as a streamed utterance: start, pcm/0..n-1, end."""
    header = parse_wav_header(wav)
    pcm = wav[-header.data_bytes :]
    pieces = [pcm[i : i + chunk_bytes] for i in range(0, len(pcm), chunk_bytes)]
    start = {"sample_rate": header.sample_rate, "channels": header.channels, "format": "s16le"}
    return [
        (f"{base}/start", json.dumps(start).encode()),
        *((f"{base}/pcm/{i}", p) for i, p in enumerate(pieces)),
        (f"{base}/end", json.dumps({"chunks": len(pieces)}).encode()),
    ]


def assert_no_tracebacks(bridge: BridgeProcess) -> None:
    log = bridge.log_text()
    assert "Traceback" not in log, log[-4000:]


# --- broker restart -------------------------------------------------------------------------------
async def test_broker_restart_mid_stream(unique_id: str) -> None:
    """The broker stops and comes back while a streamed utterance is half sent and a viewer
    watches: frames keep flowing through the outage, the bridge reconnects by itself, the rest
    of the stream completes it, and the next utterance is analysed and animated."""
    agent = unique_id
    with broker_with_persistence() as broker:
        async with (
            running_bridge(broker, f"{unique_id}-r") as bridge,
            FrameCounter(ws_url(bridge, agent)) as viewer,
        ):
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await publish(broker, (f"eca/{agent}/utterance/before/wav", CLIPS[0].wav))
                await out.wait_until(lambda: "before" in out.analysed(), 60)
            # The stream below interrupts what plays (it animates as it arrives), so see
            # "before" on the viewer first.
            await viewer.wait_for_utterance("before", 15)
            stream = stream_messages(f"eca/{agent}/utterance/across", CLIPS[1].wav)
            half = len(stream) // 2
            await publish(broker, *stream[:half])
            await asyncio.sleep(0.5)  # let the bridge take the first half

            broker.stop()
            down_at = time.monotonic()
            body = await wait_health(bridge, lambda b: not b["broker_connected"], 10)
            assert body["status"] == "degraded"
            await asyncio.sleep(2.0)
            outage_frames = viewer.between(down_at + 0.5, time.monotonic())
            await asyncio.to_thread(broker.start, broker.port)
            await wait_health(bridge, lambda b: b["broker_connected"], 30)

            async with Outputs(broker, f"eca/{agent}/#") as out:
                await publish(broker, *stream[half:])
                await publish(broker, (f"eca/{agent}/utterance/after/wav", CLIPS[2].wav))
                await out.wait_until(lambda: {"across", "after"} <= set(out.analysed()), 60)
                assert out.errors() == []
            await viewer.wait_for_utterance("after", 15)
    # About 1.5 s of the outage at 30 fps, with room for a loaded machine.
    assert len(outage_frames) >= 20, len(outage_frames)
    assert {"before", "across", "after"} <= viewer.utterances()
    assert_no_tracebacks(bridge)


# --- SIGTERM while utterances keep arriving -------------------------------------------------------
async def _sigterm_nothing_lost(unique_id: str, before: int, during: int, after: int) -> None:
    agent = unique_id
    client_id = f"{unique_id}-s"
    status_topic = f"eca/_bridge/{client_id}/status"
    clips = [CLIPS[i % len(CLIPS)].wav for i in range(before + during + after)]
    names = [f"u{i:03d}" for i in range(len(clips))]
    with broker_with_persistence() as broker:

        async def speak(indices: range) -> None:
            for i in indices:
                await publish(broker, (f"eca/{agent}/utterance/{names[i]}/wav", clips[i]))
                await asyncio.sleep(0.2)

        async with Outputs(broker, f"eca/{agent}/#") as out:
            bridge = BridgeProcess(
                broker.url, client_id=client_id, extra_args=("--workers", "1"), env=QUEUE_ENV
            )
            await asyncio.to_thread(bridge.start)
            try:
                assert await retained(broker, status_topic) == b"online"
                # Utterances arrive every 0.2 s; the bridge is told to stop part way through.
                await speak(range(before))
                t0 = time.monotonic()
                code = await asyncio.to_thread(bridge.stop, 10.0)
                stop_s = time.monotonic() - t0
                assert code == 0, bridge.log_text()[-3000:]
                stopped = [ln for ln in bridge.log_text().splitlines() if "bridge stopped" in ln]
                print(f"SIGTERM mid-traffic to exit: {stop_s:.2f} s; {stopped}")
                assert await retained(broker, status_topic) == b"offline"
                # While it is down, the dialogue system keeps talking.
                await speak(range(before, before + during))
                await asyncio.to_thread(bridge.start)
                await speak(range(before + during, len(names)))
                assert await retained(broker, status_topic) == b"online"

                def accounted() -> set[str]:
                    return set(out.analysed()) | {e.utterance or "" for e in out.errors()}

                await out.wait_until(lambda: set(names) <= accounted(), 30 + 3 * len(names))
                await asyncio.sleep(1.0)  # a duplicate would arrive by now
            finally:
                await asyncio.to_thread(bridge.stop)
    analysed = out.analysed()
    errors = out.errors()
    # Only utterances in analysis at the moment of SIGTERM may be abandoned, and each of those
    # says so; everything published while the bridge was down or after is analysed.
    assert {e.code for e in errors} <= {"shutdown"}, errors
    abandoned = {e.utterance for e in errors}
    assert abandoned <= set(names[:before])
    assert set(names[before:]) <= set(analysed)
    assert set(analysed) | abandoned == set(names)
    assert len(analysed) == len(set(analysed)), "an utterance was analysed twice"
    assert_no_tracebacks(bridge)


# Two bridge starts and 11 analyses on one worker: 57 to 116 s at load 6 to 9 on 2 cores, too
# close to the default 120 s limit; what this test bounds is the stop (10 s), asserted above.
@pytest.mark.timeout(300)
async def test_sigterm_while_utterances_arrive_loses_nothing(unique_id: str) -> None:
    """SIGTERM mid-traffic: exit 0, retained status ``offline``; after the restart every
    utterance published meanwhile is analysed (persistent session, QoS 1), none twice."""
    await _sigterm_nothing_lost(unique_id, before=4, during=5, after=2)


async def test_a_disconnect_with_will_still_says_offline(unique_id: str) -> None:
    """When the shutdown flush could not write ``offline`` in time, the bridge leaves with the
    DISCONNECT reason "with will message" (MQTT 5): the broker publishes the will, so the
    retained status is ``offline`` although the bridge left on purpose."""
    from agent_bridge.shell.mqtt_link import disconnect

    topic = f"eca/_bridge/{unique_id}/status"
    with broker_with_persistence() as broker:
        # A plain DISCONNECT drops the will.
        for with_will, left in ((True, b"offline"), (False, b"online")):
            async with aiomqtt.Client(
                "127.0.0.1",
                broker.port,
                identifier=unique_id,
                protocol=aiomqtt.ProtocolVersion.V5,
                will=aiomqtt.Will(topic, b"offline", 1, True),
            ) as client:
                await client.publish(topic, b"online", qos=1, retain=True)
                await disconnect(client, with_will=with_will)
            assert await retained(broker, topic) == left, with_will


@pytest.mark.slow
async def test_sigterm_long_backlog_loses_nothing(unique_id: str) -> None:
    """The same with a 30-utterance backlog built while the bridge is down."""
    await _sigterm_nothing_lost(unique_id, before=6, during=30, after=4)


# --- analysis worker killed -----------------------------------------------------------------------
def analysis_workers(bridge_pid: int) -> list[psutil.Process]:
    """The pool's worker processes: children of the bridge's forkserver process."""
    workers: list[psutil.Process] = []
    for child in psutil.Process(bridge_pid).children(recursive=False):
        with contextlib.suppress(psutil.Error):
            if "forkserver" in " ".join(child.cmdline()):
                workers += child.children()
    return workers


async def test_worker_killed_mid_analysis(unique_id: str) -> None:
    """SIGKILL the analysis worker while it analyses: that utterance gets ``worker_crashed``,
    a fresh worker replaces it, and the next utterance is analysed normally."""
    agent = unique_id
    with broker_with_persistence() as broker:
        async with running_bridge(broker, f"{unique_id}-w") as bridge:
            assert bridge.process is not None
            (worker,) = analysis_workers(bridge.process.pid)
            idle_cpu = sum(worker.cpu_times()[:2])
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await publish(broker, (f"eca/{agent}/utterance/doomed/wav", long_wav(20.0)))
                # The worker is analysing once it burns CPU; kill it then.
                async with asyncio.timeout(30):
                    while sum(worker.cpu_times()[:2]) - idle_cpu < 0.05:  # noqa: ASYNC110 - polls a process
                        await asyncio.sleep(0.01)
                os.kill(worker.pid, signal.SIGKILL)
                await out.wait_until(lambda: bool(out.errors()), 30)
                (event,) = out.errors()
                assert (event.code, event.utterance) == ("worker_crashed", "doomed")
                assert "doomed" not in out.analysed()
                await publish(broker, (f"eca/{agent}/utterance/next/wav", CLIPS[3].wav))
                await out.wait_until(lambda: "next" in out.analysed(), 60)
                assert len(out.errors()) == 1
            body = await ahealth(bridge)
            assert body["worker_crashes"] == 1
            assert body["workers"] == 1
            (replacement,) = analysis_workers(bridge.process.pid)
            assert replacement.pid != worker.pid
            code = await asyncio.to_thread(bridge.stop)
        # On a timeout the log ends with every thread's stack (SIGUSR1 before the kill).
        assert code == 0, bridge.log_text()[-6000:]
    assert "Traceback" not in bridge.log_text()


# --- 1,000 viewers in bursts ----------------------------------------------------------------------
async def _viewer_burst(url: str, count: int, *, abrupt: bool) -> int:
    """Open ``count`` viewers at once, read each one's rig message, then leave: with a close
    handshake, or (``abrupt``) by dropping the TCP connection. Returns rigs received."""

    async def one() -> int:
        ws = await websockets.connect(url, open_timeout=30, close_timeout=2)
        try:
            first = json.loads(await asyncio.wait_for(ws.recv(), 30))
            return int(first["type"] == "rig")
        finally:
            if abrupt and ws.transport is not None:
                ws.transport.abort()
            else:
                await ws.close()

    results = await asyncio.gather(*(one() for _ in range(count)))
    return sum(results)


async def _viewer_churn(unique_id: str, bursts: int, per_burst: int) -> None:
    agent = unique_id
    with broker_with_persistence() as broker:
        async with running_bridge(broker, f"{unique_id}-v") as bridge:
            assert bridge.process is not None
            proc = psutil.Process(bridge.process.pid)
            url = ws_url(bridge, agent, "arkit")
            # A warm-up burst: first-use allocations (rigs, caches, the allocator's arenas).
            await _viewer_burst(url, per_burst, abrupt=False)
            await wait_health(bridge, lambda b: b["viewers"] == 0, 30)
            base_rss = proc.memory_info().rss
            base_tasks = (await ahealth(bridge)).get("tasks")
            rigs = 0
            for i in range(bursts):
                rigs += await _viewer_burst(url, per_burst, abrupt=i % 2 == 1)
                body = await wait_health(bridge, lambda b: b["viewers"] == 0, 30)
            grown = proc.memory_info().rss - base_rss
            assert rigs == bursts * per_burst
            assert body["viewers"] == 0
            if base_tasks is not None:
                assert body["tasks"] <= base_tasks + 2, (base_tasks, body["tasks"])
            # Bounded: a leak of even 10 kB per viewer would exceed this.
            assert grown < 8 << 20, f"RSS grew {grown / 2**20:.1f} MiB"
            # The bridge still serves a viewer normally afterwards.
            async with FrameCounter(url) as viewer:
                await asyncio.sleep(1.5)
            assert len(viewer.frames) >= 20
    assert_no_tracebacks(bridge)


async def test_thousand_viewers_in_bursts_leak_nothing(unique_id: str) -> None:
    """1,000 viewers connect and leave in bursts of 200 (half of them dropping the TCP
    connection without a close): the viewer count returns to 0, no task is left behind and
    resident memory stays within a few MiB."""
    await _viewer_churn(unique_id, bursts=5, per_burst=200)


@pytest.mark.slow
async def test_five_thousand_viewers_in_bursts_leak_nothing(unique_id: str) -> None:
    """The same with 5,000 viewers in bursts of 500."""
    await _viewer_churn(unique_id, bursts=10, per_burst=500)


# --- a viewer that never reads --------------------------------------------------------------------
def stalled_viewer(port: int, agent: str) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads again, with a
    small receive window so the backlog reaches the bridge's own buffers quickly."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = "dGhlIHNhbXBsZSBub25jZQ=="  # RFC 6455 section 1.3's sample nonce
    sock.sendall(
        (
            f"GET /ws/{agent}?profile=arkit HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)  # byte by byte: nothing past the handshake is read
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


async def talk(broker: Mosquitto, agent: str, stop: asyncio.Event) -> set[str]:
    """Publish 20 s utterances ``talk0``, ``talk1``, ... until ``stop``; returns their ids."""
    speech = long_wav(20.0)
    published: set[str] = set()
    while not stop.is_set():
        name = f"talk{len(published)}"
        await publish(broker, (f"eca/{agent}/utterance/{name}/wav", speech))
        published.add(name)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 17.0)
    return published


async def _stalled_beside_healthy(unique_id: str, seconds: float) -> None:
    agent = unique_id
    with broker_with_persistence() as broker:
        # A 4 KiB viewer buffer (default 64 KiB) so the stalled viewer reaches the skip point
        # within a second or two of idle-rate frames.
        small = {"EMOMORPH_OUTPUTS_WEBSOCKET_BUFFER_BYTES": "4096"}
        async with running_bridge(broker, f"{unique_id}-h", env=small) as bridge:
            stalled = await asyncio.to_thread(stalled_viewer, bridge.port, agent)
            try:
                async with FrameCounter(ws_url(bridge, agent)) as healthy:
                    # Speech plays throughout: 20 s utterances (under the predictor's 60 s
                    # limit), each published shortly before the previous one ends.
                    stop = asyncio.Event()
                    speaker = asyncio.create_task(talk(broker, agent, stop))
                    await healthy.wait_for_utterance("talk0", 60)
                    await wait_health(bridge, lambda b: b["frames_skipped"] > 0, 60)
                    t0 = time.monotonic()
                    await asyncio.sleep(seconds)
                    t1 = time.monotonic()
                    body = await ahealth(bridge)
                    stop.set()
                    published = await speaker
                seqs = healthy.between(t0, t1)
            finally:
                stalled.close()
            fps = float(body["fps"])
            # The healthy viewer gets the frames the ticker makes: all of them on a quiet machine.
            # On a saturated one the ticker itself skips a late frame now and then (counted in
            # frames_late) for every viewer alike, hence the 10 % allowance.
            expected = fps * (t1 - t0)
            missing = (seqs[-1] - seqs[0] + 1) - len(seqs)
            late = body["frames_late"]
            assert len(seqs) >= 0.9 * expected - 3, (len(seqs), expected, late)
            assert missing <= 0.1 * expected, (missing, late)
            # A viewer that never reads cannot answer pings either: past ping_interval_s +
            # ping_timeout_s (40 s by default) the bridge closes it, which is the policy.
            assert body["viewers"] == (2 if seconds < 40 else 1)
            assert body["frames_skipped"] > 0
            talking = {u for t, _, u in healthy.frames if t0 <= t < t1}
            assert talking and talking <= published, (talking, published)
    assert_no_tracebacks(bridge)


async def test_stalled_viewer_costs_a_healthy_one_nothing(unique_id: str) -> None:
    """A viewer that never reads sits beside a healthy one for 4 s of speech: the stalled one
    skips frames (latest wins) and the healthy one receives every frame at the full rate."""
    await _stalled_beside_healthy(unique_id, 4.0)


@pytest.mark.slow
async def test_stalled_viewer_for_a_minute(unique_id: str) -> None:
    """The same over 60 s."""
    await _stalled_beside_healthy(unique_id, 60.0)


async def test_sigterm_with_a_stalled_viewer_is_not_held_by_it(unique_id: str) -> None:
    """SIGTERM while a viewer has stopped reading: the bridge exits 0 without waiting for that
    viewer's close timeout (2 s), and a healthy viewer still gets its 1001."""
    agent = unique_id
    with broker_with_persistence() as broker:
        small = {"EMOMORPH_OUTPUTS_WEBSOCKET_BUFFER_BYTES": "4096"}
        bridge = BridgeProcess(
            broker.url, client_id=f"{unique_id}-q", extra_args=("--workers", "1"), env=small
        )
        await asyncio.to_thread(bridge.start)
        try:
            stalled = await asyncio.to_thread(stalled_viewer, bridge.port, agent)
            try:
                async with FrameCounter(ws_url(bridge, agent)) as healthy:
                    await wait_health(bridge, lambda b: b["frames_skipped"] > 0, 60)
                    t0 = time.monotonic()
                    code = await asyncio.to_thread(bridge.stop, 10.0)
                    elapsed = time.monotonic() - t0
                    async with asyncio.timeout(5):
                        while healthy.closed_with is None:  # noqa: ASYNC110 - the reader sets it
                            await asyncio.sleep(0.02)
            finally:
                stalled.close()
        finally:
            await asyncio.to_thread(bridge.stop)
    assert code == 0, bridge.log_text()[-3000:]
    assert healthy.closed_with == 1001
    # Before, the stalled viewer's close timeout (2 s) held the exit; the process's own exit
    # (workers reaped, interpreter shutdown) is the rest. Figure in docs/RELIABILITY.md.
    assert elapsed < 2.0, elapsed
    print(f"SIGTERM to exit with a stalled viewer: {elapsed:.2f} s")
    assert_no_tracebacks(bridge)
