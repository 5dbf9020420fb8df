"""Outputs for avatar engines: VMC and Live Link from one process, and MQTT frames behind a broker.

Targets (issue 15):

- 100 agents x 30 fps to VMC and to Live Link from one process: every packet on time (p99 tick
  lateness <= 5 ms), CPU per agent reported;
- viewers behind Mosquitto fed by one ``--mqtt-frames`` publisher: the publisher's CPU flat as
  viewers grow (the broker does the fan-out).

How: the bridge's own parts (:class:`~agent_bridge.core.hub.Hub`, real engines each fed a 6 s
speech-like utterance that repeats, :class:`~agent_bridge.core.frames.FrameFanout`, the real
outputs) run on the bridge's own ticker (:class:`~agent_bridge.shell.ticker.Ticker`: epoch clock,
``t = seq / fps``, each tick built ahead of its due time in slices and sent at it). Utterances
are fed by a task of their own as they start, as the bridge's MQTT handler feeds them. Lateness
is the time from a tick's due time to the moment its last packet was handed to the kernel. The UDP
receivers and the MQTT viewers run in a separate process (``python -m bench.bench_outputs
receive|subscribe``), so their cost is not the publisher's. Run: ``python -m bench outputs``.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import itertools
import math
import os
import resource
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence

import aiomqtt

from agent_bridge.animation import Engine
from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs.base import Frame, FrameBatch, Output, batch_weights
from agent_bridge.outputs.livelink import LiveLinkOutput, LiveLinkSettings
from agent_bridge.outputs.mqtt_frames import MqttFramesOutput, MqttFramesSettings
from agent_bridge.outputs.vmc import VmcOutput, VmcSettings, driven_indices
from agent_bridge.shell.service import default_engine
from agent_bridge.shell.ticker import Ticker, TickTimes
from agent_bridge.testing import Mosquitto
from bench.bench_animation import _load, _utterance
from schemas import SentenceAnalysis, Topics

TITLE = "Outputs for avatar engines: VMC, Live Link, MQTT frames"
FPS = 30.0
TARGET_LATENESS_MS = 5.0
#: Agents in one tick of the per-frame cost table (the issue's 100).
TICK_AGENTS = 100
READING = (
    "How to read these tables. The CPU microseconds per agent-frame (best of N, CPU time) are "
    "the cost least disturbed by other processes. Tick lateness and tick work are wall-clock "
    "figures: on a machine whose load is many times its cores, the ticker waits for a CPU and "
    "is preempted inside a tick, so both then measure the machine, not the outputs; the 5 ms "
    "target can only be judged on a quiet machine (`python -m bench outputs`). In the MQTT "
    "table the claim under test is the publisher's CPU as viewers grow (the broker does the "
    "fan-out); frames per viewer per second is what the one viewers' process and the broker "
    "managed to deliver on this machine, not the broker's capacity."
)


class _Null:
    """An output that wants every agent and only takes its weights, a tick at once as the UDP
    outputs take theirs (the frames' own cost)."""

    name = "null"

    def __init__(self, rig: object) -> None:
        self.rig = rig

    def wants(self, agent: str) -> bool:
        return True

    def watchers(self, agent: str) -> int:
        return 0

    def consume(self, frames: Sequence[Frame]) -> None:
        batch_weights(frames, self.rig)  # type: ignore[arg-type]

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        return None

    def counters(self) -> dict[str, int]:
        return {}

    async def start(self) -> None:
        return None

    async def close(self) -> None:
        return None


class _Speakers:
    """Agents that talk 6 s of every 7, their starts spread evenly over the 7 s, so six in
    seven always talk and new utterances arrive at an even rate (``agents / 7`` a second).

    As in the bridge, an utterance reaches the hub when it starts playing, between two ticks
    (:meth:`feed_due`); the engine lays its timeline out at the next tick's ``channels_at``.
    Each agent's current utterance (begun up to 7 s before the start) is fed at once: the
    bench's warm-up, reported apart.
    """

    def __init__(self, agents: int, now: float, seconds: float, name: str = "a") -> None:
        self.hub = Hub(default_engine, max_agents=agents + 1)
        self._due: list[tuple[float, str, int]] = []
        for i in range(agents):
            begun = now - 7.0 * i / agents
            for k in range(int(seconds / 7) + 2):
                self._due.append((begun + 7.0 * k, f"{name}{i}", i * 1000 + k))
        self._due.sort(reverse=True)
        self.fed = 0
        self.feed_due(now)

    def feed_due(self, now: float) -> int:
        """Feed every utterance whose playback has begun by ``now``; returns how many."""
        count = 0
        while self._due and self._due[-1][0] <= now:
            start, agent, seed = self._due.pop()
            analysis = dataclasses.replace(_utterance(f"u{seed}", 6.0, seed), agent=agent)
            self.hub.feed(analysis, start, now)
            count += 1
        self.fed += count
        return count


@dataclasses.dataclass
class _Ticks:
    """What the ticker measured: per tick, lateness (due time to last packet sent), build time
    (its slices and staging, wall clock, yields included), lead (build start to due time) and
    the longest hold of the event loop, all ms; per tick, the utterances fed since the tick
    before it began; frames skipped as the bridge's ticker skips them."""

    lateness: list[float] = dataclasses.field(default_factory=list)
    work: list[float] = dataclasses.field(default_factory=list)
    lead: list[float] = dataclasses.field(default_factory=list)
    hold: list[float] = dataclasses.field(default_factory=list)
    fed_before: list[int] = dataclasses.field(default_factory=list)
    skipped: int = 0
    late: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0


async def _tick_loop(
    fanout: FrameFanout, seconds: float, speakers: _Speakers | None = None
) -> _Ticks:
    """Runs the bridge's ticker (:class:`~agent_bridge.shell.ticker.Ticker`) for ``seconds``;
    beside it, a task feeds ``speakers``' utterances as they start (every 5 ms) and the hub
    prunes once a second (the bridge's janitor)."""
    ticks = _Ticks()
    times: list[TickTimes] = []
    fed_at: list[float] = []
    stop = asyncio.Event()
    ticker = Ticker(fanout, FPS, on_tick=times.append)

    async def feeder() -> None:
        next_prune = time.time() + 1.0
        while not stop.is_set():
            await asyncio.sleep(0.005)
            now = time.time()
            if speakers is not None:
                fed_at.extend([now] * speakers.feed_due(now))
            if now >= next_prune:
                fanout.hub.prune(now)
                next_prune = now + 1.0

    cpu0, wall0 = time.process_time(), time.perf_counter()
    async with asyncio.TaskGroup() as tg:
        tg.create_task(ticker.run(stop))
        tg.create_task(feeder())
        await asyncio.sleep(seconds)
        stop.set()
    ticks.cpu_s = time.process_time() - cpu0
    ticks.wall_s = time.perf_counter() - wall0
    previous = -math.inf
    for tt in times:
        ticks.lateness.append((tt.sent - tt.due) * 1000.0)
        ticks.work.append((tt.built - tt.began) * 1000.0)
        ticks.lead.append((tt.due - tt.began) * 1000.0)
        ticks.hold.append(tt.longest * 1000.0)
        ticks.fed_before.append(
            bisect.bisect_right(fed_at, tt.began) - bisect.bisect_right(fed_at, previous)
        )
        previous = tt.began
    ticks.skipped, ticks.late = ticker.skipped, ticker.frames_late
    return ticks


def _receiver() -> tuple[subprocess.Popen[str], int, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.bench_outputs", "receive"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    vmc_port, link_port = (int(p) for p in proc.stdout.readline().split())
    return proc, vmc_port, link_port


def _p99(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[int(0.99 * (len(ordered) - 1))]


async def _udp_case(
    label: str, agents: int, seconds: float, vmc_port: int, link_port: int
) -> tuple[str, dict[str, float]]:
    rigs = RigProvider()
    outputs: list[Output] = [_Null(rigs.rig("emotion"))]  # type: ignore[list-item]
    if "VMC" in label:
        vrm = rigs.rig("vrm")
        vmc = VmcSettings(targets=(f"127.0.0.1:{vmc_port}",))
        outputs.append(VmcOutput(vmc, vrm, driven_indices(vrm.gains.tolist())))
    if "Live Link" in label:
        link = LiveLinkSettings(targets=(f"127.0.0.1:{link_port}",))
        outputs.append(LiveLinkOutput(link, rigs.rig("arkit"), FPS))
    for output in outputs:
        await output.start()
    speakers = _Speakers(agents, time.time(), seconds)
    fanout = FrameFanout(speakers.hub, outputs)
    # Warm-up: every agent's first utterance laid out at once, in the first tick.
    warm_began, first = time.perf_counter(), math.floor(time.time() * FPS)
    fanout.tick(first, first / FPS)
    warm_ms = (time.perf_counter() - warm_began) * 1000.0
    ticks = await _tick_loop(fanout, seconds, speakers)
    counters = fanout.counters()
    for output in outputs:
        await output.close()
    sent = sum(c.get("packets_sent", 0) for c in counters.values())
    failed = sum(c.get("send_failures", 0) for c in counters.values())
    after_feed = [w for w, n in zip(ticks.work, ticks.fed_before, strict=True) if n]
    quiet = [w for w, n in zip(ticks.work, ticks.fed_before, strict=True) if not n]
    stats = {
        "ticks": len(ticks.lateness),
        "skipped": ticks.skipped,
        "p50": statistics.median(ticks.lateness),
        "p99": _p99(ticks.lateness),
        "max": max(ticks.lateness),
        "work50": statistics.median(ticks.work),
        "work99": _p99(ticks.work),
        "warm_ms": warm_ms,
        "lead50": statistics.median(ticks.lead),
        "lead99": _p99(ticks.lead),
        "hold99": _p99(ticks.hold),
        "hold_max": max(ticks.hold),
        "late": ticks.late,
        "work_quiet": statistics.median(quiet) if quiet else math.nan,
        "work_fed": statistics.median(after_feed) if after_feed else math.nan,
        "fed_ticks": len(after_feed),
        "fed": speakers.fed - agents,
        "cpu_pct": 100 * ticks.cpu_s / ticks.wall_s,
        "us_per_agent_frame": 1e6 * ticks.cpu_s / (len(ticks.lateness) * agents),
        "sent": sent,
        "failed": failed,
    }
    return label, stats


def _per_frame_us(quick: bool) -> list[str]:
    """Best-of-N microseconds per agent-frame of each output's consume of a whole tick of
    :data:`TICK_AGENTS` agents' frames (weights, encode and send), divided by the agents: the
    figure a shared machine disturbs least (timeit's advice)."""
    import timeit

    from agent_bridge.animation import EngineConfig

    rigs = RigProvider()
    engine = Engine(EngineConfig())
    engine.feed(dataclasses.replace(_utterance("u1", 6.0, 1), agent="a0"), 0.0)
    channels = engine.channels_at(3.0)
    agents = [f"a{i}" for i in range(TICK_AGENTS)]
    proc, vmc_port, link_port = _receiver()
    vrm = rigs.rig("vrm")
    cases: list[tuple[str, Output]] = [
        (
            "VMC, vrm profile, pose on",
            VmcOutput(
                VmcSettings(targets=(f"127.0.0.1:{vmc_port}",)),
                vrm,
                driven_indices(vrm.gains.tolist()),
            ),
        ),
        (
            "Live Link, arkit profile",
            LiveLinkOutput(
                LiveLinkSettings(targets=(f"127.0.0.1:{link_port}",)), rigs.rig("arkit"), FPS
            ),
        ),
    ]
    number, repeat = (10, 3) if quick else (100, 7)
    lines = [
        f"| output | CPU us per agent-frame, ticks of {TICK_AGENTS} agents (best of "
        f"{repeat} x {number:,} ticks) | median | agents at {FPS:g} fps per core (best) |",
        "| --- | ---: | ---: | ---: |",
    ]

    async def measure() -> None:
        for label, output in cases:
            await output.start()

            counter = itertools.count()

            def one(o: Output = output, seq: Iterator[int] = counter) -> None:
                n = next(seq)
                o.consume(FrameBatch([Frame(a, n, n / FPS, channels) for a in agents]))

            # CPU time, not wall time: on a shared machine the wall clock counts the waits.
            runs = timeit.repeat(one, number=number, repeat=repeat, timer=time.process_time)
            per = number * TICK_AGENTS
            best, median = min(runs) / per * 1e6, statistics.median(runs) / per * 1e6
            lines.append(f"| {label} | {best:.1f} | {median:.1f} | {1e6 / (best * FPS):,.0f} |")
            await output.close()

    try:
        asyncio.run(measure())
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    return lines


def _layout_line(quick: bool) -> str:
    """CPU an engine spends in the first ``channels_at`` after a feed (it lays its timeline out
    then, inside the tick), against a ``channels_at`` with nothing new."""
    engines = 20 if quick else 100
    steady, after_feed = [], []
    for i in range(engines):
        engine = default_engine(f"a{i}")
        engine.feed(dataclasses.replace(_utterance("u0", 6.0, i), agent=f"a{i}"), 0.0)
        engine.channels_at(5.9)
        began = time.process_time()
        engine.channels_at(5.9 + 1 / FPS)
        steady.append(time.process_time() - began)
        engine.feed(dataclasses.replace(_utterance("u1", 6.0, i + 1), agent=f"a{i}"), 6.0)
        began = time.process_time()
        engine.channels_at(6.0)
        after_feed.append(time.process_time() - began)
    return (
        f"Layout inside a tick: the first `channels_at` after a feed costs "
        f"{1e3 * statistics.median(after_feed):.2f} ms of CPU (median of {engines} engines "
        f"holding two utterances), one with nothing new {1e3 * statistics.median(steady):.3f} "
        "ms: each utterance that arrives adds its layout to the next tick's work."
    )


def _udp_section(agents: int, seconds: float) -> list[str]:
    proc, vmc_port, link_port = _receiver()
    rows = []
    try:
        labels = ("frames only (no output)", "VMC", "Live Link", "VMC + Live Link")
        rows = [asyncio.run(_udp_case(x, agents, seconds, vmc_port, link_port)) for x in labels]
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    received = out.split()
    base = rows[0][1]["us_per_agent_frame"]
    lines = [
        f"{agents} agents x {FPS:g} fps, {seconds:g} s per row, one process (the bridge's "
        "ticker, engines, outputs); receivers in another process on loopback. Lateness: from a "
        "tick's due time to its last packet handed to the kernel. The ticker builds each tick "
        "ahead of its due time (the lead: the slowest of the last 60 builds x 1.5 + 2 ms, at "
        "least 3 ms, at most a frame), 25 agents per slice with the event loop free between "
        "slices, the outputs encode it then, and at the due time only the sends are left. "
        "Build: from its start to the packets staged, wall clock (slices, the waits between "
        "them, staging). Longest hold: the longest the tick kept the event loop at once (one "
        "slice, the staging or the sends). Each utterance is fed when it starts, by a task of "
        "its own, as the bridge's MQTT handler feeds it; its engine lays it out inside the next "
        "build (build after a feed). The warm-up tick, every agent's first utterance laid out "
        f"at once ({agents} layouts), is before the measured ticks and counted in none of the "
        "other columns.",
        "",
        "| outputs | ticks (skipped, late) | lateness p50 ms | **p99 ms** | max ms | "
        "build p50 / p99 ms | build after a feed / without, p50 ms | lead p50 / p99 ms | "
        "longest hold p99 / max ms | warm-up tick ms | CPU % of a core | us per agent-frame | "
        "of which outputs | packets sent | failed |",
        "| --- " + "| ---: " * 14 + "|",
    ]
    for label, s in rows:
        lines.append(
            f"| {label} | {s['ticks']:.0f} ({s['skipped']:.0f}, {s['late']:.0f}) | "
            f"{s['p50']:.2f} | **{s['p99']:.2f}** | {s['max']:.1f} | "
            f"{s['work50']:.2f} / {s['work99']:.2f} | "
            f"{s['work_fed']:.2f} / {s['work_quiet']:.2f} | "
            f"{s['lead50']:.1f} / {s['lead99']:.1f} | {s['hold99']:.2f} / {s['hold_max']:.1f} | "
            f"{s['warm_ms']:.0f} | {s['cpu_pct']:.0f} | {s['us_per_agent_frame']:.1f} | "
            f"{s['us_per_agent_frame'] - base:.1f} | {s['sent']:,.0f} | {s['failed']:.0f} |"
        )
    both = rows[-1][1]
    verdict = "met" if both["p99"] <= TARGET_LATENESS_MS else "not met"
    lines += [
        "",
        f"Both outputs at once: p99 tick lateness **{both['p99']:.2f} ms** (target <= "
        f"{TARGET_LATENESS_MS:g} ms: {verdict} under this load; {both['skipped']:.0f} frames "
        f"skipped, {both['late']:.0f} ticks more than a frame late); a build took "
        f"{both['work50']:.2f} ms at the median and {both['work99']:.2f} ms at p99, started "
        f"{both['lead50']:.1f} ms (p99 {both['lead99']:.1f} ms) before the due time, so an "
        "utterance fed in that window shows one frame later; the ticker held the event loop "
        f"at most {both['hold_max']:.1f} ms at once ({both['hold99']:.2f} ms at p99); a build "
        f"after a feed (one layout or more) took {both['work_fed']:.2f} ms at the median, one "
        f"without {both['work_quiet']:.2f} ms; CPU {both['us_per_agent_frame']:.1f} us per "
        f"agent-frame in all, {both['us_per_agent_frame'] - base:.1f} us of it VMC and Live "
        f"Link encoding and sending, i.e. {both['cpu_pct'] / agents:.2f} % of a core per agent. "
        f"The receivers counted {received[0] if received else '?'} VMC bundles and "
        f"{received[1] if len(received) > 1 else '?'} Live Link packets over all rows.",
    ]
    return lines


# MQTT fan-out -------------------------------------------------------------------------------------


def _proc_cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()  # noqa: SIM115
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _subscribers(broker: Mosquitto, viewers: int, agent: str) -> subprocess.Popen[str] | None:
    """The viewers' process, once every viewer is subscribed (``None`` for no viewer)."""
    if not viewers:
        return None
    sub = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.bench_outputs",
            "subscribe",
            str(broker.port),
            f"eca/{agent}0/frames",
            str(viewers),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert sub.stdout is not None
    sub.stdout.readline()  # "ready": every viewer is subscribed
    return sub


async def _mqtt_level(
    broker: Mosquitto, viewers: int, seconds: float, agent: str
) -> dict[str, float]:
    sub = _subscribers(broker, viewers, agent)
    rigs = RigProvider()
    output = MqttFramesOutput(
        MqttFramesSettings(enabled=True),
        rigs.rig("emotion"),
        FPS,
        Topics("eca"),
        lambda: aiomqtt.Client("127.0.0.1", broker.port, max_queued_outgoing_messages=1000),
    )
    await output.start()
    speakers = _Speakers(1, time.time(), seconds + 2, agent)
    fanout = FrameFanout(speakers.hub, [output])
    await _tick_loop(fanout, 1.0, speakers)  # connect and settle
    assert broker.process is not None
    broker0 = _proc_cpu_s(broker.process.pid)
    ticks = await _tick_loop(fanout, seconds, speakers)
    broker_cpu = _proc_cpu_s(broker.process.pid) - broker0
    counters = output.counters()
    await output.close()
    received = 0.0
    if sub is not None:
        sub.terminate()
        out, _ = await asyncio.to_thread(sub.communicate, timeout=30)
        got = out.split()
        received = float(got[-2]) / float(got[-1]) if len(got) >= 2 else 0.0  # frames/s, all
    return {
        "cpu_pct": 100 * ticks.cpu_s / ticks.wall_s,
        "broker_pct": 100 * broker_cpu / ticks.wall_s,
        "p99": _p99(ticks.lateness),
        "sent": counters["frames_sent"],
        "per_viewer_hz": received / viewers if viewers else 0.0,
    }


def _mqtt_section(levels: Sequence[int], seconds: float) -> list[str]:
    with Mosquitto() as broker:
        rows = [(n, asyncio.run(_mqtt_level(broker, n, seconds, f"fanout{n}"))) for n in levels]
    lines = [
        f"One publisher (the bridge's MQTT-frames output, 1 agent, {FPS:g} fps) and N viewers "
        "subscribed to its frames through one Mosquitto 2.0 on loopback; the viewers are plain "
        "MQTT 3.1.1 TCP connections, all in one other process, counting what they get. "
        f"{seconds:g} s per row.",
        "",
        "| viewers | publisher CPU % of a core | Mosquitto CPU % | publisher p99 lateness ms "
        "| frames published | frames per viewer per s |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n, s in rows:
        lines.append(
            f"| {n:,} | {s['cpu_pct']:.1f} | {s['broker_pct']:.0f} | {s['p99']:.2f} | "
            f"{s['sent']:,.0f} | {s['per_viewer_hz']:.1f} |"
        )
    return lines


def run(quick: bool) -> str:
    load = _load()
    agents, seconds = (20, 3.0) if quick else (100, 20.0)
    levels = (0, 50, 200) if quick else (0, 250, 1000, 2000)
    lines = [f"_{load} when it started; the machine is shared, figures are under its load._", ""]
    lines += ["### Cost per agent-frame (encode, send, the frame's weights)", ""]
    lines += _per_frame_us(quick)
    lines += ["", _layout_line(quick)]
    lines += ["", "### VMC and Live Link, 100 agents from one process", ""]
    lines += _udp_section(agents, seconds)
    lines += ["", "### MQTT frames: viewers behind the broker", ""]
    lines += _mqtt_section(levels, seconds / 2)
    lines += ["", READING]
    return "\n".join(lines) + "\n"


# helper processes -------------------------------------------------------------------------------


def _serve_receivers() -> None:
    """Two UDP sockets (VMC, Live Link) that count datagrams until SIGTERM."""
    import signal

    socks = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    print(*(s.getsockname()[1] for s in socks), flush=True)
    counts = [0, 0]
    stop = False

    def _stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    import selectors

    sel = selectors.DefaultSelector()
    for i, s in enumerate(socks):
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
    while not stop:
        for key, _ in sel.select(0.2):
            while True:
                try:
                    key.fileobj.recv(65536)  # type: ignore[union-attr]
                except BlockingIOError:
                    break
                counts[key.data] += 1
    print(*counts, flush=True)


def _mqtt_packet(kind: int, body: bytes) -> bytes:
    size, length = bytearray(), len(body)
    while True:
        byte, length = length % 128, length // 128
        size.append(byte | (0x80 if length else 0))
        if not length:
            break
    return bytes([kind]) + bytes(size) + body


def _mqtt_string(text: str) -> bytes:
    data = text.encode()
    return len(data).to_bytes(2, "big") + data


async def _viewer(
    port: int, topic: str, index: int, counts: list[int], ready: list[int], done: asyncio.Event
) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    connect = (
        _mqtt_string("MQTT") + bytes([4, 0x02, 0, 0]) + _mqtt_string(f"v{os.getpid()}-{index}")
    )
    writer.write(_mqtt_packet(0x10, connect))
    writer.write(_mqtt_packet(0x82, b"\x00\x01" + _mqtt_string(topic) + b"\x00"))
    await writer.drain()
    buf = b""
    subscribed = False
    while True:
        chunk = await reader.read(65536)
        if not chunk:
            return
        buf += chunk
        pos = 0
        while len(buf) - pos >= 2:
            kind, mult, length, i = buf[pos], 1, 0, pos + 1
            while i < len(buf):
                length += (buf[i] & 0x7F) * mult
                mult *= 128
                i += 1
                if not buf[i - 1] & 0x80:
                    break
            else:
                break
            if len(buf) < i + length:
                break
            if kind >> 4 == 3:
                counts[0] += 1
            elif kind >> 4 == 9 and not subscribed:  # SUBACK
                subscribed = True
                ready[0] += 1
                if ready[0] == ready[1]:
                    done.set()
            pos = i + length
        buf = buf[pos:]


async def _subscribe(port: int, topic: str, viewers: int) -> None:
    import signal

    counts, ready, done = [0], [0, viewers], asyncio.Event()
    tasks = []
    for i in range(viewers):
        tasks.append(asyncio.create_task(_viewer(port, topic, i, counts, ready, done)))
        if i % 100 == 99:
            await asyncio.sleep(0.05)  # connect in waves: the broker's accept backlog
    await done.wait()
    start, began = counts[0], time.monotonic()
    print("ready", flush=True)
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await stop.wait()
    print(counts[0] - start, time.monotonic() - began, flush=True)
    for task in tasks:
        task.cancel()


if __name__ == "__main__":
    if sys.argv[1] == "receive":
        _serve_receivers()
    elif sys.argv[1] == "subscribe":
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
        asyncio.run(_subscribe(int(sys.argv[2]), sys.argv[3], int(sys.argv[4])))
