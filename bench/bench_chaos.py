"""Chaos soak: utterances at a steady rate while the broker, workers and a bridge are broken.

``python -m bench chaos [--minutes N]`` (10 minutes by default; ``--quick``: 2). Real parts only:
a Mosquitto with persistence, three ``emomorph serve`` processes (two ``analyze`` bridges sharing
the audio through ``$share``, one worker each, and one ``animate`` bridge that serves the
viewers), real speech (the demo clips), real WebSocket viewers and MQTT clients in this process.

What runs, all at once:

- agents: ``AGENTS`` agents each publish a whole-WAV utterance every ``PERIOD_S`` seconds (QoS 1,
  through one publisher connection that reconnects and re-sends what it could not send);
- the publisher behaves as docs/RELIABILITY.md tells a sender of shared roles to: an utterance
  that got neither an analysis nor an error within ``RETRY_AFTER_S``, or got an error, is sent
  again with the same id (at most ``MAX_ATTEMPTS`` times; after ``overloaded``, once
  ``OVERLOADED_RETRY_S`` have passed);
- chaos: the broker is stopped (SIGTERM; it saves its database) and started again every 20 to
  60 s, down for 0.5 to 3 s; an analysis worker of either analyze bridge is SIGKILLed every 40
  to 80 s; the second analyze bridge is SIGKILLed every 60 to 120 s and started again 2 to 5 s
  later; viewers drop their connection (half of them without a close frame) every 5 to 30 s
  and connect again.

Counted at the end (after a quiet period for retries to finish), from a persistent-session
subscriber: utterance ids published, analysed, analysed twice (two analyses with different
content: a second analysis, not a redelivered copy), lost (published, never analysed), and
copies of one analysis message received more than once (QoS 1 redeliveries). Per broker
restart: how long each bridge took to reconnect, and how long until every viewer that watched
through the restart received a sentence of an utterance published after it. Frames: the longest
gap a connected viewer saw. Memory: resident memory of the bridges that are never killed (the
animate bridge and the first analyze bridge, each with its workers), from after the warm-up to
the last tenth of the run.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import signal
import statistics
import time
import urllib.request
from dataclasses import dataclass, field
from typing import Any

import aiomqtt
import psutil
import websockets
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import BridgeProcess, Mosquitto
from schemas import Analysis, ErrorEvent, Topics

TOPICS = Topics()

TITLE = "Chaos soak: broker restarts, killed workers and bridges, viewer churn"
#: Agents and seconds between one agent's utterances (``EMOMORPH_CHAOS_AGENTS``,
#: ``EMOMORPH_CHAOS_PERIOD_S``): the rate must stay below what two workers analyse on the machine,
#: or the run measures a backlog (analysis timeouts) rather than faults.
AGENTS = int(os.environ.get("EMOMORPH_CHAOS_AGENTS", "3"))
PERIOD_S = float(os.environ.get("EMOMORPH_CHAOS_PERIOD_S", "12.0"))
VIEWERS = 8
#: The sender's retry bound: longer than the most a bridge that holds the utterance takes to
#: answer (``analysis.max_wait_s`` in the queue plus ``analysis.timeout_s`` in a worker, 30 + 30 s
#: by default: an analysis, or an ``overloaded`` or ``timeout`` event), so it is not sent again
#: while an answer is still coming.
RETRY_AFTER_S = float(os.environ.get("EMOMORPH_CHAOS_RETRY_AFTER_S", "75"))
MAX_ATTEMPTS = 5
#: A sender's pause before sending again an utterance refused as ``overloaded``.
OVERLOADED_RETRY_S = 10.0
SAMPLE_EVERY_S = 5.0
WARMUP_S = 20.0
QUIET_S = 90.0
#: Viewer recovery target (issue 18): every viewer back within 5 s of each broker restart.
VIEWER_BACK_TARGET_S = 5.0
QUEUE_ENV = {
    "EMOMORPH_ANALYSIS_MAX_QUEUE_PER_AGENT": "32",
    "EMOMORPH_ANALYSIS_MAX_QUEUE_TOTAL": "128",
}


# --- bookkeeping ------------------------------------------------------------------------------
@dataclass
class Utterance:
    agent: str
    uid: str
    wav: bytes
    first_sent: float | None = None  # monotonic time of the first successful publish
    last_sent: float = 0.0
    attempts: int = 0
    queued: bool = False
    payloads: set[bytes] = field(default_factory=set)  # distinct analysis messages
    copies: int = 0  # analysis messages received in all
    errors: list[str] = field(default_factory=list)
    analysed_at: float | None = None


@dataclass
class Tally:
    utterances: dict[tuple[str, str], Utterance] = field(default_factory=dict)
    outbox: asyncio.Queue[Utterance] = field(default_factory=asyncio.Queue)
    restarts: list[float] = field(default_factory=list)  # broker start times (monotonic)
    reconnects: list[dict[str, float]] = field(default_factory=list)  # per restart, per bridge
    worker_kills: int = 0
    bridge_kills: int = 0
    viewer_drops: int = 0
    sentences: list[tuple[int, float, str, str]] = field(default_factory=list)
    connected: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    frame_gaps_s: list[float] = field(default_factory=list)
    publish_failures: int = 0

    def send(self, utt: Utterance) -> None:
        if not utt.queued:
            utt.queued = True
            self.outbox.put_nowait(utt)


def _service_rss(pid: int) -> int:
    """Resident bytes of a bridge and all its descendants."""
    proc = psutil.Process(pid)
    total = proc.memory_info().rss
    for child in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            total += child.memory_info().rss
    return total


def _health(bridge: BridgeProcess) -> dict[str, Any]:
    with urllib.request.urlopen(f"{bridge.http_url}/healthz", timeout=5) as resp:
        return json.loads(resp.read())  # type: ignore[no-any-return]


def _workers(bridge: BridgeProcess) -> list[psutil.Process]:
    """The pool's worker processes: children of the bridge's forkserver process."""
    if bridge.process is None:
        return []
    found: list[psutil.Process] = []
    with contextlib.suppress(psutil.Error):
        for child in psutil.Process(bridge.process.pid).children():
            with contextlib.suppress(psutil.Error):
                if "forkserver" in " ".join(child.cmdline()):
                    found += child.children()
    return found


# --- MQTT clients -----------------------------------------------------------------------------
async def _publisher(broker: Mosquitto, tally: Tally, stop: asyncio.Event) -> None:
    """Send what the outbox holds; on a lost connection, reconnect and send it again."""
    while not stop.is_set():
        try:
            async with aiomqtt.Client(
                "127.0.0.1", broker.port, identifier="chaos-publisher", timeout=5
            ) as client:
                while True:
                    utt = await tally.outbox.get()
                    try:
                        await client.publish(
                            TOPICS.wav(utt.agent, utt.uid), utt.wav, qos=1, timeout=5
                        )
                    except BaseException:
                        tally.outbox.put_nowait(utt)  # not confirmed: send again
                        raise
                    now = time.monotonic()
                    utt.queued = False
                    utt.attempts += 1
                    utt.last_sent = now
                    if utt.first_sent is None:
                        utt.first_sent = now
        except aiomqtt.MqttError:
            tally.publish_failures += 1
            await asyncio.sleep(0.2)


async def _counter(broker: Mosquitto, tally: Tally, ready: asyncio.Event) -> None:
    """Count analyses and errors through a persistent session (the broker keeps what arrives
    while this client reconnects, and restores the plain subscriptions after a restart)."""
    props = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
    props.SessionExpiryInterval = 3600
    while True:
        try:
            async with aiomqtt.Client(
                "127.0.0.1",
                broker.port,
                identifier="chaos-counter",
                protocol=aiomqtt.ProtocolVersion.V5,
                clean_start=False,
                properties=props,
                timeout=5,
            ) as client:
                await client.subscribe(TOPICS.output_filter("analysis"), qos=1)
                await client.subscribe(TOPICS.output_filter("error"), qos=1)
                ready.set()
                async for message in client.messages:
                    payload = message.payload
                    data = bytes(payload) if isinstance(payload, bytes | bytearray) else b""
                    match = TOPICS.parse_output(str(message.topic))
                    if match is None:
                        continue
                    agent = match.agent
                    if match.kind == "analysis":
                        uid = Analysis.decode(data).utterance
                        utt = tally.utterances.get((agent, uid))
                        if utt is not None:
                            utt.copies += 1
                            utt.payloads.add(data)
                            utt.analysed_at = utt.analysed_at or time.monotonic()
                    else:
                        event = ErrorEvent.decode(data)
                        utt = tally.utterances.get((agent, event.utterance or ""))
                        if utt is not None:
                            utt.errors.append(event.code)
                            if not utt.payloads and utt.attempts < MAX_ATTEMPTS:
                                if event.code == "overloaded":
                                    # Refused at the door: try again after a pause, not at
                                    # once into the same queue (the retrier sends it then).
                                    utt.last_sent = (
                                        time.monotonic() - RETRY_AFTER_S + OVERLOADED_RETRY_S
                                    )
                                else:
                                    tally.send(utt)  # an error is final for that attempt: retry
        except aiomqtt.MqttError:
            await asyncio.sleep(0.2)


async def _agent(agent: str, index: int, tally: Tally, until: float) -> None:
    clips = load_clips()
    n = 0
    next_at = time.monotonic() + index * PERIOD_S / AGENTS
    while next_at < until:
        await asyncio.sleep(max(0.0, next_at - time.monotonic()))
        utt = Utterance(agent, f"c{n:05d}", clips[(n + index) % len(clips)].wav)
        n += 1
        tally.utterances[(agent, utt.uid)] = utt
        tally.send(utt)
        next_at += PERIOD_S


async def _retrier(tally: Tally, stop: asyncio.Event) -> None:
    """Send again what got no answer within RETRY_AFTER_S."""
    while not stop.is_set():
        now = time.monotonic()
        for utt in tally.utterances.values():
            if (
                not utt.payloads
                and utt.first_sent is not None
                and not utt.queued
                and utt.attempts < MAX_ATTEMPTS
                and now - utt.last_sent > RETRY_AFTER_S
            ):
                tally.send(utt)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 1.0)


# --- viewers ----------------------------------------------------------------------------------
async def _viewer(index: int, port: int, agent: str, tally: Tally, until: float) -> None:
    """Watch ``agent``; drop the connection every 5 to 30 s (every other time without a close
    frame) and come back."""
    rng = random.Random(index)
    spans = tally.connected.setdefault(index, [])
    while time.monotonic() < until:
        url = f"ws://127.0.0.1:{port}/ws/{agent}?profile=emotion"
        stay = rng.uniform(5.0, 30.0)
        try:
            async with websockets.connect(url, open_timeout=10, close_timeout=1) as ws:
                opened = time.monotonic()
                last_frame: float | None = None
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(min(stay, max(0.0, until - opened))):
                        async for raw in ws:
                            msg = json.loads(raw)
                            now = time.monotonic()
                            if msg["type"] == "frame":
                                if last_frame is not None:
                                    tally.frame_gaps_s.append(now - last_frame)
                                last_frame = now
                            elif msg["type"] == "sentence":
                                tally.sentences.append((index, now, agent, msg["utterance"]))
                spans.append((opened, time.monotonic()))
                tally.viewer_drops += 1
                if index % 2 and ws.transport is not None:
                    ws.transport.abort()
        except (OSError, websockets.WebSocketException, TimeoutError):
            await asyncio.sleep(0.5)


# --- chaos ------------------------------------------------------------------------------------
async def _reconnect_times(bridges: dict[str, BridgeProcess], since: float) -> dict[str, float]:
    """Seconds from ``since`` until each bridge's /healthz says connected (30 s at most)."""
    pending = dict(bridges)
    done: dict[str, float] = {}
    deadline = since + 30.0
    while pending and time.monotonic() < deadline:
        for name, bridge in list(pending.items()):
            with contextlib.suppress(OSError, ValueError):
                if (await asyncio.to_thread(_health, bridge))["broker_connected"]:
                    done[name] = time.monotonic() - since
                    del pending[name]
        await asyncio.sleep(0.05)
    return done


async def _broker_chaos(
    broker: Mosquitto, bridges: dict[str, BridgeProcess], tally: Tally, until: float
) -> None:
    rng = random.Random(1)
    while True:
        wait = rng.uniform(20.0, 60.0)
        if time.monotonic() + wait > until:
            return
        await asyncio.sleep(wait)
        down = rng.uniform(0.5, 3.0)
        await asyncio.to_thread(broker.stop)
        await asyncio.sleep(down)
        await asyncio.to_thread(broker.start, broker.port)
        started = time.monotonic()
        tally.restarts.append(started)
        alive = {n: b for n, b in bridges.items() if b.process is not None}
        tally.reconnects.append(await _reconnect_times(alive, started))


async def _worker_chaos(bridges: list[BridgeProcess], tally: Tally, until: float) -> None:
    rng = random.Random(2)
    while True:
        wait = rng.uniform(40.0, 80.0)
        if time.monotonic() + wait > until:
            return
        await asyncio.sleep(wait)
        workers = [w for b in bridges for w in _workers(b)]
        if workers:
            with contextlib.suppress(psutil.Error):
                rng.choice(workers).send_signal(signal.SIGKILL)
                tally.worker_kills += 1


async def _bridge_chaos(victim: BridgeProcess, tally: Tally, until: float) -> None:
    rng = random.Random(3)
    while True:
        wait = rng.uniform(60.0, 120.0)
        if time.monotonic() + wait + 5.0 > until:
            return
        await asyncio.sleep(wait)
        if victim.process is None:
            continue
        victim.process.kill()
        await asyncio.to_thread(victim.process.wait)
        victim.process = None
        tally.bridge_kills += 1
        await asyncio.sleep(rng.uniform(2.0, 5.0))
        with contextlib.suppress(RuntimeError):  # the broker may be down right then
            await asyncio.to_thread(victim.start, 120.0)
        while victim.process is None and time.monotonic() < until:
            await asyncio.sleep(1.0)
            with contextlib.suppress(RuntimeError):
                await asyncio.to_thread(victim.start, 120.0)


# --- the run ----------------------------------------------------------------------------------
def _viewer_back_times(tally: Tally) -> tuple[list[float], list[float]]:
    """Per broker restart and viewer connected across it: seconds until its first sentence of an
    utterance first published after the restart, from the restart (which includes waiting for
    the agent's next utterance, up to PERIOD_S) and from that utterance's publication (what the
    restart costs: the bridges' reconnection, the analysis, the start delay)."""
    # By agent and id: every agent numbers its utterances alike.
    first_sent = {(u.agent, u.uid): u.first_sent for u in tally.utterances.values()}
    backs: list[float] = []
    from_publish: list[float] = []
    for started in tally.restarts:
        for index, spans in tally.connected.items():
            span = next((s for s in spans if s[0] <= started - 0.5 and s[1] >= started), None)
            if span is None:
                continue
            seen = [
                (t, first_sent.get((agent, uid)) or 0.0)
                for i, t, agent, uid in tally.sentences
                if i == index and t > started and (first_sent.get((agent, uid)) or 0.0) > started
            ]
            if seen and min(seen)[0] <= span[1]:
                at, sent = min(seen)
                backs.append(at - started)
                from_publish.append(at - sent)
            elif span[1] - started > 15.0:
                backs.append(float("inf"))  # watched 15 s more and saw nothing new
                from_publish.append(float("inf"))
    return backs, from_publish


async def _chaos(duration_s: float) -> dict[str, Any]:
    load_before = os.getloadavg()
    tally = Tally()
    stop = asyncio.Event()
    with Mosquitto(persistence=True) as broker:
        analyze = [
            BridgeProcess(
                broker.url,
                client_id=f"chaos-analyze-{i}",
                extra_args=("--workers", "1", "--role", "analyze"),
                env=QUEUE_ENV,
            )
            for i in (1, 2)
        ]
        view = BridgeProcess(
            broker.url, client_id="chaos-animate", extra_args=("--role", "animate")
        )
        for bridge in (*analyze, view):
            await asyncio.to_thread(bridge.start, 120.0)
        tasks: list[asyncio.Task[Any]] = []
        try:
            assert view.process is not None
            assert analyze[0].process is not None
            steady = {"animate": view.process.pid, "analyze-1": analyze[0].process.pid}
            ready = asyncio.Event()
            tasks.append(asyncio.create_task(_counter(broker, tally, ready)))
            await asyncio.wait_for(ready.wait(), 10)
            tasks.append(asyncio.create_task(_publisher(broker, tally, stop)))
            tasks.append(asyncio.create_task(_retrier(tally, stop)))
            start = time.monotonic()
            chaos_from = start + WARMUP_S
            until = chaos_from + duration_s
            agents = [f"chaos{i}" for i in range(AGENTS)]
            speakers = [
                asyncio.create_task(_agent(a, i, tally, until)) for i, a in enumerate(agents)
            ]
            viewers = [
                asyncio.create_task(_viewer(i, view.port, agents[i % AGENTS], tally, until))
                for i in range(VIEWERS)
            ]
            await asyncio.sleep(WARMUP_S)
            bridges = {"analyze-1": analyze[0], "analyze-2": analyze[1], "animate": view}
            chaos = [
                asyncio.create_task(_broker_chaos(broker, bridges, tally, until)),
                asyncio.create_task(_worker_chaos(analyze, tally, until)),
                asyncio.create_task(_bridge_chaos(analyze[1], tally, until)),
            ]
            samples: dict[str, list[tuple[float, int]]] = {k: [] for k in steady}
            while time.monotonic() < until:
                for name, pid in steady.items():
                    with contextlib.suppress(psutil.Error):
                        samples[name].append((time.monotonic() - chaos_from, _service_rss(pid)))
                await asyncio.sleep(SAMPLE_EVERY_S)
            await asyncio.gather(*speakers, *viewers, *chaos)
            # Quiet: no more chaos; retries finish.
            quiet_until = time.monotonic() + QUIET_S
            while time.monotonic() < quiet_until:
                open_ = [
                    u
                    for u in tally.utterances.values()
                    if not u.payloads and u.attempts < MAX_ATTEMPTS
                ]
                if not open_ and tally.outbox.empty():
                    break
                await asyncio.sleep(0.5)
            await asyncio.sleep(3.0)  # a late second analysis would arrive by now
            health = {}
            for name, bridge in bridges.items():
                with contextlib.suppress(OSError):
                    health[name] = await asyncio.to_thread(_health, bridge)
        finally:
            stop.set()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            for bridge in (*analyze, view):
                await asyncio.to_thread(bridge.stop)
        tracebacks = {
            name: b.log_text().count("Traceback")
            for name, b in (("analyze-1", analyze[0]), ("analyze-2", analyze[1]), ("animate", view))
        }
    utts = [u for u in tally.utterances.values() if u.first_sent is not None]
    memory = {}
    for name, rows in samples.items():
        tail = rows[-max(1, len(rows) // 10) :]
        base = rows[0][1] if rows else 0
        final = statistics.mean(r for _, r in tail) if tail else 0.0
        memory[name] = {
            "baseline_mb": base / 2**20,
            "final_mb": final / 2**20,
            "peak_mb": max((r for _, r in rows), default=0) / 2**20,
            "growth_pct": 100.0 * (final - base) / base if base else 0.0,
        }
    errors: dict[str, int] = {}
    for u in utts:
        for code in u.errors:
            errors[code] = errors.get(code, 0) + 1
    backs, from_publish = _viewer_back_times(tally)
    reconnect_all = [max(r.values()) for r in tally.reconnects if r]
    return {
        "duration_s": duration_s,
        "published": len(utts),
        "publishes": sum(u.attempts for u in utts),
        "retried": sum(1 for u in utts if u.attempts > 1),
        "analysed": sum(1 for u in utts if u.payloads),
        "doubled": sum(1 for u in utts if len(u.payloads) > 1),
        "copies": sum(max(0, u.copies - len(u.payloads)) for u in utts),
        "lost": sum(1 for u in utts if not u.payloads),
        "lost_detail": [(u.agent, u.uid, u.attempts, u.errors) for u in utts if not u.payloads],
        "doubled_detail": [
            (u.agent, u.uid, u.attempts, u.errors) for u in utts if len(u.payloads) > 1
        ][:20],
        "errors": errors,
        "restarts": len(tally.restarts),
        "reconnect_max_s": max(reconnect_all, default=None),
        "reconnect_median_s": statistics.median(reconnect_all) if reconnect_all else None,
        "reconnect_missing": sum(1 for r in tally.reconnects if len(r) < 2),
        "viewer_back_max_s": max(backs, default=None),
        "viewer_back_median_s": statistics.median(backs) if backs else None,
        "viewer_back_n": len(backs),
        "viewer_back_over_target": sum(1 for b in backs if b > VIEWER_BACK_TARGET_S),
        "viewer_back_from_publish_max_s": max(from_publish, default=None),
        "viewer_back_from_publish_median_s": (
            statistics.median(from_publish) if from_publish else None
        ),
        "viewer_back_from_publish_over_target": sum(
            1 for b in from_publish if b > VIEWER_BACK_TARGET_S
        ),
        "frame_gap_max_s": max(tally.frame_gaps_s, default=None),
        "frame_gaps_over_1s": sum(1 for g in tally.frame_gaps_s if g > 1.0),
        "frames": len(tally.frame_gaps_s),
        "worker_kills": tally.worker_kills,
        "bridge_kills": tally.bridge_kills,
        "viewer_drops": tally.viewer_drops,
        "memory": memory,
        "health": {n: h.get("counts") for n, h in health.items()},
        "tracebacks": tracebacks,
        "load": (load_before[0], os.getloadavg()[0]),
        "cores": os.cpu_count(),
    }


async def _kill9_cost(burst: int = 20) -> dict[str, Any]:
    """SIGKILL one of two analyze bridges while a burst of utterances is being analysed: how
    many were lost with it, how long the broker took to notice (its last will), and how long
    the survivor took to analyse the sender's retries of the lost ones."""
    clips = load_clips()
    with Mosquitto(persistence=True) as broker:
        bridges = [
            BridgeProcess(
                broker.url,
                client_id=f"kill9-{i}",
                extra_args=("--workers", "1", "--role", "analyze"),
                env=QUEUE_ENV,
            )
            for i in (1, 2)
        ]
        for bridge in bridges:
            await asyncio.to_thread(bridge.start, 120.0)
        survivor, victim = bridges
        tally = Tally()
        ready = asyncio.Event()
        stop = asyncio.Event()
        tasks = [asyncio.create_task(_counter(broker, tally, ready))]
        try:
            await asyncio.wait_for(ready.wait(), 10)
            tasks.append(asyncio.create_task(_publisher(broker, tally, stop)))
            for n in range(burst):
                utt = Utterance("kill9", f"b{n:02d}", clips[n % len(clips)].wav)
                tally.utterances[("kill9", utt.uid)] = utt
                tally.send(utt)
            # Kill once the victim has analysed one: it holds the rest of its share.
            async with asyncio.timeout(120):
                while (await asyncio.to_thread(_health, victim))["counts"]["analysed"] < 1:  # noqa: ASYNC110 - polls another process
                    await asyncio.sleep(0.05)
            assert victim.process is not None
            victim.process.kill()
            killed = time.monotonic()
            await asyncio.to_thread(victim.process.wait)
            victim.process = None
            async with aiomqtt.Client("127.0.0.1", broker.port) as client:
                await client.subscribe(TOPICS.status("kill9-2"), qos=1)
                async with asyncio.timeout(60):
                    async for message in client.messages:
                        if message.payload == b"offline":
                            break
            noticed_s = time.monotonic() - killed
            # Everything the survivor will do, it does once its queue is empty.
            async with asyncio.timeout(180):
                while True:
                    body = await asyncio.to_thread(_health, survivor)
                    if body["queues"]["analysis_total"] == 0 and tally.outbox.empty():
                        break
                    await asyncio.sleep(0.2)
            await asyncio.sleep(1.0)  # the last analysis message reaches the counter
            lost = [u for u in tally.utterances.values() if not u.payloads]
            retry_from = time.monotonic()
            for utt in lost:
                tally.send(utt)
            async with asyncio.timeout(180):
                while any(not u.payloads for u in lost):  # noqa: ASYNC110 - the counter task fills it
                    await asyncio.sleep(0.1)
            retried_s = time.monotonic() - retry_from
        finally:
            stop.set()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            for bridge in bridges:
                await asyncio.to_thread(bridge.stop)
    return {
        "burst": burst,
        "lost": len(lost),
        "noticed_s": noticed_s,
        "retried_s": retried_s,
        "doubled": sum(1 for u in tally.utterances.values() if len(u.payloads) > 1),
    }


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def report(r: dict[str, Any]) -> str:
    """The Markdown section for one chaos result."""
    mem = r["memory"]
    lines = [
        f"{r['duration_s'] / 60:.0f} minutes of chaos after a {WARMUP_S:.0f} s warm-up, "
        f"{r['cores']} cores shared with other work (load average {r['load'][0]:.1f} before, "
        f"{r['load'][1]:.1f} after; run under `nice`). {AGENTS} agents, one WAV each every "
        f"{PERIOD_S:g} s; two analyze bridges (one worker each) and one animate bridge; "
        f"{VIEWERS} viewers.",
        "",
        "| measure | figure | target |",
        "| --- | --- | --- |",
        f"| broker restarts (persistence on) | {r['restarts']} | every 20-60 s |",
        f"| workers SIGKILLed / analyze bridge SIGKILLed and restarted | "
        f"{r['worker_kills']} / {r['bridge_kills']} | now and then |",
        f"| viewer connections dropped and reopened | {r['viewer_drops']} | |",
        f"| utterances published (distinct ids) / sends in all | {r['published']} / "
        f"{r['publishes']} | |",
        f"| sent again by the publisher (no answer in {RETRY_AFTER_S:g} s, or an error) | "
        f"{r['retried']} | |",
        f"| analysed | {r['analysed']} | all |",
        f"| analysed twice (two different analyses of one id) | {r['doubled']} | 0 |",
        f"| lost (published, never analysed) | {r['lost']} | 0 |",
        f"| redelivered copies of an analysis message (QoS 1) | {r['copies']} | |",
        f"| error events by code | {r['errors'] or 'none'} | |",
        f"| bridges reconnected after a restart: median / max | "
        f"{_fmt(r['reconnect_median_s'])} / {_fmt(r['reconnect_max_s'])} s | |",
        f"| viewer back (first sentence of a new utterance after a restart): median / max "
        f"({r['viewer_back_n']} viewer-restarts) | {_fmt(r['viewer_back_median_s'])} / "
        f"{_fmt(r['viewer_back_max_s'])} s, {r['viewer_back_over_target']} over "
        f"{VIEWER_BACK_TARGET_S:g} s (this counts the wait for the agent's next utterance, "
        f"one every {PERIOD_S:g} s) | |",
        f"| the same, from that utterance's publication: median / max | "
        f"{_fmt(r['viewer_back_from_publish_median_s'])} / "
        f"{_fmt(r['viewer_back_from_publish_max_s'])} s, "
        f"{r['viewer_back_from_publish_over_target']} over {VIEWER_BACK_TARGET_S:g} s | "
        f"<= {VIEWER_BACK_TARGET_S:g} s |",
        f"| longest frame gap on a connected viewer | {_fmt(r['frame_gap_max_s'], 2)} s "
        f"({r['frame_gaps_over_1s']} gaps over 1 s in {r['frames']} frames) | |",
    ]
    for name, m in mem.items():
        lines.append(
            f"| resident memory, {name} bridge with its workers | {m['baseline_mb']:.0f} MB "
            f"after warm-up, {m['final_mb']:.0f} MB at the end ({m['growth_pct']:+.1f} %, peak "
            f"{m['peak_mb']:.0f} MB) | flat |"
        )
    lines.append(f"| tracebacks in the bridges' logs | {r['tracebacks']} | 0 |")
    lines += ["", f"Bridge counts at the end: `{json.dumps(r['health'])}`."]
    return "\n".join(lines) + "\n"


def kill9_report(k: dict[str, Any]) -> str:
    """The Markdown paragraph for the kill -9 measurement."""
    return (
        f"**kill -9 of one of two analyze bridges** ({k['burst']} utterances published at once, "
        f"the victim killed once it had analysed its first): the broker noticed in "
        f"{k['noticed_s']:.2f} s (its last will); {k['lost']} utterances went down with it "
        f"(taken, not yet analysed; Mosquitto does not give a dead member's unacknowledged "
        f"messages to the survivor); the sender's retries of those were all analysed by the "
        f"survivor within {k['retried_s']:.1f} s; {k['doubled']} analysed twice.\n"
    )


def run(quick: bool) -> str:
    minutes = float(os.environ.get("EMOMORPH_BENCH_MINUTES", "2" if quick else "10"))
    kill9 = asyncio.run(_kill9_cost())
    print(json.dumps(kill9, indent=1), flush=True)
    result = asyncio.run(_chaos(minutes * 60.0))
    print(json.dumps(result, indent=1, default=str), flush=True)
    return kill9_report(kill9) + "\n" + report(result)
