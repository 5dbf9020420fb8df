"""Soak: 10 agents speaking continuously with 50 viewers, for 10 minutes (``--quick``: 1).

Real parts only: a Mosquitto broker, an ``emomorph serve`` process (one analysis worker per
core), real RAVDESS speech (the demo clips), real WebSocket viewers in this process.

Each agent behaves like a dialogue system that talks without pause: it publishes an utterance
with its playback event, waits for that utterance's analysis (or error) and for the audio to
finish playing, then publishes the next. Every utterance must come back as an analysis; an
error event or a missing analysis counts as lost. Five viewers watch each agent (profiles mixed)
and count frames and sequence gaps. The service's resident memory (bridge, forkserver and
workers together) is sampled every few seconds; growth is measured from the end of the warm-up
(the first 10 % of the run, at least 15 s) to the mean of the last 10 % of samples.

Targets (issue "Reliability and performance"): memory growth <= 5 %, no lost utterance, frame
rate held (every viewer within 5 % of the configured rate).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import statistics
import time
import urllib.request
from dataclasses import dataclass, field
from typing import Any

import aiomqtt
import psutil
import websockets

from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import BridgeProcess, Mosquitto
from schemas import Analysis, ErrorEvent, Playback, Topics

TOPICS = Topics()

TITLE = "Soak: 10 agents speaking continuously, 50 viewers"
AGENTS = 10
VIEWERS_PER_AGENT = 5
PROFILES = ("emotion", "arkit", "vrm")
SAMPLE_EVERY_S = 5.0


@dataclass
class AgentTally:
    published: int = 0
    analysed: int = 0
    errors: list[str] = field(default_factory=list)
    timeouts: int = 0
    latencies_ms: list[float] = field(default_factory=list)


@dataclass
class ViewerTally:
    frames: int = 0
    gaps: int = 0
    missed: int = 0
    first: float = 0.0
    last: float = 0.0
    closed: int | None = None


def _service_rss(pid: int) -> int:
    """Resident bytes of the bridge and all its descendants."""
    proc = psutil.Process(pid)
    total = proc.memory_info().rss
    for child in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            total += child.memory_info().rss
    return total


def _health(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(f"{url}/healthz", timeout=10) as resp:
        return json.loads(resp.read())  # type: ignore[no-any-return]


class Results:
    """Analyses and errors per utterance, from one subscriber."""

    def __init__(self) -> None:
        self.done: dict[tuple[str, str], asyncio.Future[str]] = {}

    def expect(self, agent: str, utterance: str) -> asyncio.Future[str]:
        fut: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        self.done[(agent, utterance)] = fut
        return fut

    def arrived(self, agent: str, utterance: str | None, outcome: str) -> None:
        fut = self.done.get((agent, utterance or ""))
        if fut is not None and not fut.done():
            fut.set_result(outcome)


async def _subscriber(broker: Mosquitto, results: Results, ready: asyncio.Event) -> None:
    async with aiomqtt.Client(
        "127.0.0.1", broker.port, protocol=aiomqtt.ProtocolVersion.V5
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
                results.arrived(agent, Analysis.decode(data).utterance, "analysed")
            else:
                event = ErrorEvent.decode(data)
                results.arrived(agent, event.utterance, f"error:{event.code}")


async def _agent(
    broker: Mosquitto, agent: str, results: Results, until: float, tally: AgentTally, offset: int
) -> None:
    clips = load_clips()
    n = 0
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        while time.monotonic() < until:
            clip = clips[(n + offset) % len(clips)]
            utterance = f"s{n:05d}"
            n += 1
            fut = results.expect(agent, utterance)
            t0 = time.monotonic()
            await client.publish(TOPICS.wav(agent, utterance), clip.wav, qos=1)
            await client.publish(
                TOPICS.playback(agent, utterance),
                Playback(time.time()).encode(),
                qos=1,
            )
            tally.published += 1
            try:
                outcome = await asyncio.wait_for(fut, 60.0)
            except TimeoutError:
                tally.timeouts += 1
                continue
            if outcome == "analysed":
                tally.analysed += 1
                tally.latencies_ms.append((time.monotonic() - t0) * 1000.0)
            else:
                tally.errors.append(outcome)
            # The agent speaks the next sentence once this one has played out.
            await asyncio.sleep(max(0.0, t0 + clip.duration - time.monotonic()))


async def _viewer(url: str, until: float, tally: ViewerTally) -> None:
    async with websockets.connect(url, max_size=None) as ws:
        last_seq: int | None = None
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(max(0.0, until - time.monotonic())):
                async for raw in ws:
                    msg = json.loads(raw)
                    if msg["type"] != "frame":
                        continue
                    now = time.monotonic()
                    if tally.frames == 0:
                        tally.first = now
                    tally.last = now
                    tally.frames += 1
                    seq = int(msg["seq"])
                    if last_seq is not None and seq != last_seq + 1:
                        tally.gaps += 1
                        tally.missed += max(0, seq - last_seq - 1)
                    last_seq = seq
        tally.closed = ws.close_code


async def _soak(duration_s: float) -> dict[str, Any]:
    warmup_s = max(15.0, duration_s * 0.1)
    load_before = os.getloadavg()
    with Mosquitto() as broker:
        bridge = BridgeProcess(
            broker.url,
            client_id="soak-bridge",
            env={
                "EMOMORPH_ANALYSIS_MAX_QUEUE_PER_AGENT": "8",
                "EMOMORPH_ANALYSIS_MAX_QUEUE_TOTAL": "64",
            },
        )
        await asyncio.to_thread(bridge.start, 120.0)
        try:
            assert bridge.process is not None
            pid = bridge.process.pid
            results = Results()
            ready = asyncio.Event()
            sub = asyncio.create_task(_subscriber(broker, results, ready))
            await asyncio.wait_for(ready.wait(), 10)
            agents = [f"soak{i:02d}" for i in range(AGENTS)]
            start = time.monotonic()
            until = start + duration_s
            viewers: list[ViewerTally] = []
            tasks = []
            for i, agent in enumerate(agents):
                for j in range(VIEWERS_PER_AGENT):
                    profile = PROFILES[(i + j) % len(PROFILES)]
                    tally = ViewerTally()
                    viewers.append(tally)
                    url = f"ws://127.0.0.1:{bridge.port}/ws/{agent}?profile={profile}"
                    tasks.append(asyncio.create_task(_viewer(url, until, tally)))
            speakers = {a: AgentTally() for a in agents}
            tasks += [
                asyncio.create_task(_agent(broker, a, results, until, speakers[a], i))
                for i, a in enumerate(agents)
            ]
            samples: list[tuple[float, int]] = []
            while time.monotonic() < until:
                samples.append((time.monotonic() - start, _service_rss(pid)))
                await asyncio.sleep(SAMPLE_EVERY_S)
            samples.append((time.monotonic() - start, _service_rss(pid)))
            await asyncio.gather(*tasks)
            health = await asyncio.to_thread(_health, bridge.http_url)
            sub.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sub
        finally:
            await asyncio.to_thread(bridge.stop)
        tracebacks = bridge.log_text().count("Traceback")
    fps = float(health["fps"])
    after_warmup = [rss for t, rss in samples if t >= warmup_s]
    baseline = after_warmup[0] if after_warmup else samples[0][1]
    tail_n = max(1, len(samples) // 10)
    final = statistics.mean(rss for _, rss in samples[-tail_n:])
    rates = [
        (v.frames - 1) / (v.last - v.first) if v.frames > 1 and v.last > v.first else 0.0
        for v in viewers
    ]
    latencies = sorted(ms for s in speakers.values() for ms in s.latencies_ms)
    return {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "fps": fps,
        "baseline_mb": baseline / 2**20,
        "final_mb": final / 2**20,
        "peak_mb": max(rss for _, rss in samples) / 2**20,
        "growth_pct": 100.0 * (final - baseline) / baseline,
        "published": sum(s.published for s in speakers.values()),
        "analysed": sum(s.analysed for s in speakers.values()),
        "errors": [e for s in speakers.values() for e in s.errors],
        "timeouts": sum(s.timeouts for s in speakers.values()),
        "latency_p50_ms": latencies[len(latencies) // 2] if latencies else None,
        "latency_p95_ms": latencies[int(0.95 * (len(latencies) - 1))] if latencies else None,
        "rate_min": min(rates),
        "rate_median": statistics.median(rates),
        "frames": sum(v.frames for v in viewers),
        "missed": sum(v.missed for v in viewers),
        "gaps": sum(v.gaps for v in viewers),
        "viewers": len(viewers),
        "health": health,
        "tracebacks": tracebacks,
        "samples": samples,
        "load": (load_before[0], os.getloadavg()[0]),
        "cores": os.cpu_count(),
    }


def _verdict(ok: bool) -> str:
    return "met" if ok else "**not met**"


def report(r: dict[str, Any]) -> str:
    """The Markdown section for one soak result."""
    h = r["health"]
    lost = r["published"] - r["analysed"]
    rate_ok = r["rate_min"] >= 0.95 * r["fps"]
    lines = [
        f"{AGENTS} agents x continuous speech (RAVDESS demo clips, next utterance once the "
        f"previous has played), {r['viewers']} WebSocket viewers ({VIEWERS_PER_AGENT} per agent, "
        f"profiles emotion/arkit/vrm), one `emomorph serve` with one worker per core, real "
        f"Mosquitto; {r['duration_s'] / 60:.0f} min, warm-up {r['warmup_s']:.0f} s. Load average "
        f"{r['load'][0]:.1f} at the start and {r['load'][1]:.1f} at the end on {r['cores']} cores "
        f"(shared machine; the bench process and its 50 viewers run on the same cores).",
        "",
        "| figure | value | target |",
        "| --- | --- | --- |",
        f"| resident memory, whole service, after warm-up | {r['baseline_mb']:.1f} MB | |",
        f"| resident memory, mean of last 10 % | {r['final_mb']:.1f} MB (peak "
        f"{r['peak_mb']:.1f} MB) | |",
        f"| memory growth | {r['growth_pct']:+.2f} % | <= 5 %: {_verdict(r['growth_pct'] <= 5)} |",
        f"| utterances published / analysed | {r['published']} / {r['analysed']} | "
        f"none lost: {_verdict(lost == 0)} |",
        f"| error events / timeouts | {len(r['errors'])} / {r['timeouts']} | 0 |",
        f"| publish to analysis, p50 / p95 | {r['latency_p50_ms']:.0f} / "
        f"{r['latency_p95_ms']:.0f} ms | |"
        if r["latency_p50_ms"] is not None
        else "| publish to analysis | no analysis | |",
        f"| frame rate per viewer, min / median | {r['rate_min']:.2f} / {r['rate_median']:.2f} "
        f"fps (configured {r['fps']:g}) | within 5 %: {_verdict(rate_ok)} |",
        f"| frames received / missed (sequence gaps) | {r['frames']} / {r['missed']} "
        f"({r['gaps']} gaps) | |",
        f"| bridge frame interval error p99 (healthz) | "
        f"{h.get('frame_interval_error_p99_ms', h.get('frame_interval_p99_ms'))} ms | |",
        f"| late ticks / outbox dropped / worker crashes | {h.get('frames_late')} / "
        f"{h['queues'].get('outbox_dropped')} / {h.get('worker_crashes')} | 0 |",
        f"| tracebacks in the bridge log | {r['tracebacks']} | 0 |",
        "",
        "Memory samples (s, MB): "
        + ", ".join(
            f"{t:.0f}: {rss / 2**20:.0f}"
            for t, rss in r["samples"][:: max(1, len(r["samples"]) // 12)]
        ),
    ]
    if r["errors"]:
        lines += ["", "Error events: " + ", ".join(sorted(set(r["errors"])))]
    return "\n".join(lines) + "\n"


def run(quick: bool) -> str:
    """Run the soak (10 min, or 1 min with ``quick``) and return its Markdown section."""
    result = asyncio.run(_soak(60.0 if quick else 600.0))
    return report(result)
