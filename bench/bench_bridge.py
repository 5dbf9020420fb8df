"""Bridge benchmarks: latency, fan-out beside a bare websockets broadcast, frame timing, memory.

Everything runs for real on this machine: Mosquitto, an ``emomorph serve`` subprocess (its
analysis workers included), and viewers as raw WebSocket clients in a separate process (a
minimal RFC 6455 reader that counts frames and answers pings, so the clients cost as little CPU
as possible). The peer for fan-out is a bare ``websockets`` server that broadcasts a frame of the
same size at the same rate with ``websockets.broadcast``, measured in the same run with the same
clients.

``python -m bench bridge [--quick]``; the client process is this module run with ``--clients``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import selectors
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

from schemas import Topics, UtteranceEnd, UtteranceStart

TITLE = "Bridge: latency, fan-out, frame timing, memory"
ROOT = Path(__file__).resolve().parents[1]
TOPICS = Topics()


# --------------------------------------------------------------------------------------------
# Raw WebSocket viewers (run in their own process)


def _handshake(port: int, path: str) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    request = (
        f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    sock.sendall(request.encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("closed during handshake")
        head += chunk
    if b" 101 " not in head.split(b"\r\n", 1)[0]:
        raise ConnectionError(head.split(b"\r\n", 1)[0].decode(errors="replace"))
    sock.setblocking(False)
    rest = head.split(b"\r\n\r\n", 1)[1]
    sock_buffers[sock.fileno()] = bytearray(rest)
    return sock


sock_buffers: dict[int, bytearray] = {}


def _pong(sock: socket.socket, payload: bytes) -> None:
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    with contextlib.suppress(BlockingIOError):
        sock.send(bytes([0x8A, 0x80 | len(payload)]) + mask + masked)


def _drain(sock: socket.socket, counts: dict[int, int]) -> None:
    buf = sock_buffers[sock.fileno()]
    try:
        while True:
            chunk = sock.recv(1 << 16)
            if not chunk:
                break
            buf += chunk
            if len(chunk) < 1 << 16:
                break
    except BlockingIOError:
        pass
    pos = 0
    while len(buf) - pos >= 2:
        opcode = buf[pos] & 0x0F
        length = buf[pos + 1] & 0x7F
        head = 2
        if length == 126:
            if len(buf) - pos < 4:
                break
            length = int.from_bytes(buf[pos + 2 : pos + 4], "big")
            head = 4
        elif length == 127:
            if len(buf) - pos < 10:
                break
            length = int.from_bytes(buf[pos + 2 : pos + 10], "big")
            head = 10
        if len(buf) - pos < head + length:
            break
        payload = bytes(buf[pos + head : pos + head + length])
        if opcode == 0x1 and payload.startswith(b'{"type":"frame"'):
            counts[sock.fileno()] += 1
        elif opcode == 0x9:
            _pong(sock, payload)
        pos += head + length
    del buf[:pos]


def clients_main(port: int, path: str, n: int, warm_s: float, seconds: float) -> None:
    """Connect ``n`` viewers, wait ``warm_s``, count frames for ``seconds``; print JSON."""
    sel = selectors.DefaultSelector()
    socks = []
    for _ in range(n):
        s = _handshake(port, path)
        socks.append(s)
        sel.register(s, selectors.EVENT_READ)
    counts = {s.fileno(): 0 for s in socks}
    t_end_warm = time.monotonic() + warm_s
    t_stop = t_end_warm + seconds
    measuring = False
    while True:
        now = time.monotonic()
        if not measuring and now >= t_end_warm:
            for k in counts:
                counts[k] = 0
            measuring = True
        if now >= t_stop:
            break
        for key, _ in sel.select(timeout=0.05):
            _drain(key.fileobj, counts)  # type: ignore[arg-type]
    per_client = sorted(counts.values())
    print(
        json.dumps(
            {
                "n": n,
                "seconds": seconds,
                "min": per_client[0],
                "median": per_client[len(per_client) // 2],
            }
        )
    )
    for s in socks:
        s.close()


def _run_clients(
    port: int, path: str, n: int, warm_s: float, seconds: float, rss_of: int | None = None
) -> dict[str, Any]:
    """Run the viewers' process; with ``rss_of``, sample that process tree's resident memory
    halfway through the measuring window."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.bench_bridge",
            "--clients",
            str(port),
            path,
            str(n),
            str(warm_s),
            str(seconds),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    rss = None
    if rss_of is not None:
        time.sleep(warm_s + seconds / 2 + n / 500)
        rss = _rss_mb(rss_of)
    out, _ = proc.communicate(timeout=warm_s + seconds + 120)
    result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    result["rss_mb"] = rss
    return result


# --------------------------------------------------------------------------------------------
# Peer: a bare websockets broadcast loop


BARE_SERVER = r"""
import asyncio, json, sys, time
from websockets.asyncio.server import serve, broadcast
clients = set()
async def handler(ws):
    clients.add(ws)
    try:
        await ws.wait_closed()
    finally:
        clients.discard(ws)
async def main(port, fps, frame):
    async with serve(handler, "127.0.0.1", port, compression=None):
        seq = int(time.time() * fps)
        while True:
            seq += 1
            await asyncio.sleep(max(0.0, seq / fps - time.time()))
            broadcast(clients, frame.replace("SEQ", str(seq)))
asyncio.run(main(int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]))
"""


# --------------------------------------------------------------------------------------------
# Helpers


def _health(port: int) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as resp:
        return json.loads(resp.read())  # type: ignore[no-any-return]


def _rss_mb(pid: int) -> float:
    import psutil

    proc = psutil.Process(pid)
    total = proc.memory_info().rss
    for child in proc.children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):
            total += child.memory_info().rss
    return total / 1e6


def _cpu_seconds(pid: int) -> float:
    import psutil

    t = psutil.Process(pid).cpu_times()
    return float(t.user + t.system)


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def _free_port() -> int:
    import random

    return random.randint(20000, 60000)


# --------------------------------------------------------------------------------------------
# Benchmarks


async def _latency(broker_port: int, http_port: int, count: int, clips: list[Any]) -> list[float]:
    import aiomqtt
    import websockets

    agent = "bench-latency"
    latencies: list[float] = []
    async with (
        websockets.connect(f"ws://127.0.0.1:{http_port}/ws/{agent}") as ws,
        aiomqtt.Client("127.0.0.1", broker_port) as client,
    ):
        await ws.recv()  # rig
        for i in range(count):
            clip = clips[i % len(clips)]
            uid = f"l{i}"
            await client.publish(TOPICS.wav(agent, uid), clip.wav, qos=1)
            sent = time.perf_counter()  # PUBACK received: the broker has the last byte
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg["type"] == "sentence" and msg["utterance"] == uid:
                    latencies.append((time.perf_counter() - sent) * 1000)
                    break
    return latencies


def _predictor_peer(clips: list[Any], count: int) -> list[float]:
    """The predictor alone in this process (extract + predict), the latency's floor."""
    import predictor

    model = predictor.load_default_model()
    times = []
    for i in range(count):
        clip = clips[i % len(clips)]
        t0 = time.perf_counter()
        ex = predictor.extract_audio(clip.wav, name="bench")
        predictor.predict(ex, agent="a", utterance="u", model=model)
        times.append((time.perf_counter() - t0) * 1000)
    return times


async def _load(broker_port: int, agents: int, seconds: float, clips: list[Any]) -> int:
    """Every agent speaks back to back (as fast as the bridge takes it) for ``seconds``."""
    import aiomqtt

    sent = 0
    async with aiomqtt.Client("127.0.0.1", broker_port) as client:
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            for a in range(agents):
                await client.publish(
                    TOPICS.wav(f"agent{a}", f"x{i}"), clips[(i + a) % len(clips)].wav, qos=1
                )
                sent += 1
            i += 1
            await asyncio.sleep(clips[0].duration)
    return sent


STREAM_RATE = 16_000
STREAM_CHUNK_S = 0.1
#: Silence after the 0.1 s kept behind the last sentence's speech, seconds.
TRAILING_S = [0.4, 0.1, 0.0]


def _stream_utterances(trailing_s: float, count: int = 20) -> list[bytes]:
    """Two-sentence utterances of 3-4 s of real speech: RAVDESS files whose speech lasts
    1.2-1.5 s, trimmed to it (0.1 s kept either side), paired, 0.4 s apart, then
    ``trailing_s`` of silence; s16le, 16 kHz."""
    import numpy as np

    import predictor
    from predictor.audio import read_audio

    corpus = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"
    speech = []
    for path in sorted(corpus.glob("Actor_*/*.flac")):
        spans = predictor.extract_audio(path.read_bytes()).spans
        if len(spans) != 1 or not 1.2 <= spans[0][1] - spans[0][0] <= 1.5:
            continue
        audio = read_audio(path)
        a, b = spans[0][0] - 0.1, spans[0][1] + 0.1
        speech.append(audio.samples[int(a * STREAM_RATE) : int(b * STREAM_RATE)])
        if len(speech) == count:
            break
    out = []
    for i in range(len(speech)):
        x = np.concatenate(
            [
                speech[i],
                np.zeros(int(0.4 * STREAM_RATE)),
                speech[(i + 1) % len(speech)],
                np.zeros(int(trailing_s * STREAM_RATE)),
            ]
        )
        out.append((np.clip(x, -1, 1) * 32767).astype("<i2").tobytes())
    return out


async def _stream_latency(
    broker_port: int, http_port: int, agents: int, per_agent: int, utterances: list[bytes]
) -> tuple[list[float], list[int], list[float]]:
    """Each agent streams ``per_agent`` utterances back to back at real-time pace in 0.1 s
    chunks, all agents at once. Returns, per utterance, the time from publishing ``end`` to the
    WebSocket sentence message of its last sentence (ms; negative when it came first), its
    sentence count, and its duration."""
    import aiomqtt
    import websockets

    arrivals: dict[tuple[str, str, int], float] = {}
    counts: dict[tuple[str, str], int] = {}
    ended: dict[tuple[str, str], float] = {}
    durations: list[float] = []
    errors: list[dict[str, Any]] = []

    async def watch(agent: str) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{http_port}/ws/{agent}") as ws:
            async for raw in ws:
                msg = json.loads(raw)
                if msg["type"] == "sentence":
                    arrivals[(agent, msg["utterance"], msg["sentence"])] = time.perf_counter()

    async def analyses() -> None:
        async with aiomqtt.Client("127.0.0.1", broker_port) as client:
            await client.subscribe(TOPICS.output_filter("analysis"), qos=1)
            await client.subscribe(TOPICS.output_filter("error"), qos=1)
            async for message in client.messages:
                body = json.loads(bytes(message.payload))  # type: ignore[arg-type]
                match = TOPICS.parse_output(str(message.topic))
                if match is not None and match.kind == "error":
                    errors.append(body)
                    counts[(body["agent"], body["utterance"])] = 0
                else:
                    counts[(body["agent"], body["utterance"])] = len(body["sentences"])

    async def speak(agent: str, offset: int) -> None:
        async with aiomqtt.Client("127.0.0.1", broker_port) as client:
            for k in range(per_agent):
                pcm = utterances[(offset + k) % len(utterances)]
                uid = f"s{k}"
                step = int(STREAM_CHUNK_S * STREAM_RATE) * 2
                pieces = [pcm[i : i + step] for i in range(0, len(pcm), step)]
                start = UtteranceStart(STREAM_RATE, 1).encode()
                await client.publish(TOPICS.start(agent, uid), start, qos=1)
                t0 = time.perf_counter()
                for i, piece in enumerate(pieces):
                    await client.publish(TOPICS.pcm(agent, uid, i), piece, qos=1)
                    await asyncio.sleep(
                        max(0.0, t0 + (i + 1) * STREAM_CHUNK_S - time.perf_counter())
                    )
                end = UtteranceEnd(len(pieces)).encode()
                await client.publish(TOPICS.end(agent, uid), end, qos=1)
                ended[(agent, uid)] = time.perf_counter()  # PUBACK: the broker has the end
                durations.append(len(pcm) / 2 / STREAM_RATE)
                try:
                    # Generous: workers run at nice +10, so other load on the machine can
                    # starve them for seconds; a real loss still fails the run.
                    async with asyncio.timeout(120):
                        while (agent, uid) not in counts:  # noqa: ASYNC110 - polls a dict
                            await asyncio.sleep(0.01)
                except TimeoutError:
                    raise RuntimeError(f"no analysis of {agent}/{uid} within 120 s") from None

    names = [f"bench-stream{a}" for a in range(agents)]
    watchers = [asyncio.create_task(watch(n)) for n in names]
    listener = asyncio.create_task(analyses())
    await asyncio.sleep(1.0)  # viewers and the listener are connected
    await asyncio.gather(*(speak(n, a) for a, n in enumerate(names)))
    await asyncio.sleep(0.5)
    for task in [*watchers, listener]:
        task.cancel()
    await asyncio.gather(*watchers, listener, return_exceptions=True)
    if errors:
        raise RuntimeError(f"the bridge rejected streamed utterances: {errors[:5]}")
    latencies, sentences = [], []
    for (agent, uid), t_end in ended.items():
        n = counts[(agent, uid)]
        sentences.append(n)
        latencies.append((arrivals[(agent, uid, n - 1)] - t_end) * 1000)
    return latencies, sentences, durations


def streaming_section(quick: bool) -> str:
    """Streamed input: latency from ``end`` to the last sentence's WebSocket message."""
    from agent_bridge.testing import BridgeProcess, Mosquitto

    agents, per_agent = (4, 3) if quick else (4, 25)
    load_before = os.getloadavg()[0]
    lines = [
        "### Streamed input: `end` to the last sentence's WebSocket message\n",
        f"{agents} agents stream at once, each {per_agent} utterances back to back at real-time "
        f"pace in {STREAM_CHUNK_S * 1000:.0f} ms chunks (`start`, `pcm/…`, `end`, QoS 1). An "
        "utterance is two RAVDESS sentences (files of actors 1-20 whose speech lasts "
        "1.2-1.5 s), each trimmed to its speech with 0.1 s kept either side, 0.4 s apart, "
        "then the trailing silence of the row (so the last sentence's speech is followed by "
        "0.1 s more than that). Latency: from the PUBACK of `end` to the `sentence` message of "
        "the utterance's last sentence on a viewer's WebSocket (negative: it came before "
        "`end`). Bridge: `emomorph serve`, one analysis worker per core.\n",
        "| trailing silence | utterances | sentences each | seconds each | p50 ms | p95 ms "
        "| max ms | last sentence before `end` |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    with Mosquitto() as broker, BridgeProcess(broker.url, client_id="bench-stream") as bridge:
        for trailing in TRAILING_S:
            utterances = _stream_utterances(trailing)
            try:
                lat, sentences, durations = asyncio.run(
                    _stream_latency(broker.port, bridge.port, agents, per_agent, utterances)
                )
            except RuntimeError:
                print(bridge.log_text()[-6000:], file=sys.stderr)
                print(json.dumps(_health(bridge.port)), file=sys.stderr)
                raise
            before = sum(1 for v in lat if v < 0) / len(lat)
            lines.append(
                f"| {trailing:.1f} s | {len(lat)} | {min(sentences)}-{max(sentences)} | "
                f"{min(durations):.1f}-{max(durations):.1f} | {_pct(lat, 0.5):.1f} | "
                f"{_pct(lat, 0.95):.1f} | {max(lat):.1f} | {before:.0%} |"
            )
    lines.append(
        "\nTarget: p95 <= 30 ms. With 0.4 s of trailing silence the last sentence closes on its "
        "pause before `end` arrives; with 0.1 s it is still open at `end` but was analysed "
        "ahead, so the end costs the envelope and a look at the intensity; with none it was "
        "analysed ahead only when a look came at least 50 ms after its speech, else its "
        "features are computed after `end`. Load average (1 min): "
        f"{load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on "
        f"{os.cpu_count()} cores shared with other work."
    )
    return "\n".join(lines)


def run(quick: bool) -> str:
    from agent_bridge.shell.demo import load_clips
    from agent_bridge.testing import BridgeProcess, Mosquitto

    clips = load_clips()
    n_latency = 20 if quick else 120
    fanout_sizes = [50, 200] if quick else [100, 250, 500, 1000, 1500, 2000]
    window = 4.0 if quick else 8.0
    lines: list[str] = []
    cores = os.cpu_count()
    load_before = os.getloadavg()[0]
    lines.append(
        f"Machine: {cores} cores shared with other work; bridge with one analysis "
        "worker per core; clips are the shipped RAVDESS demo clips (3.4-4.4 s).\n"
    )
    with Mosquitto() as broker, BridgeProcess(broker.url, client_id="bench-bridge") as bridge:
        # 1. latency ----------------------------------------------------------------------
        lat = asyncio.run(_latency(broker.port, bridge.port, n_latency, clips))
        peer = _predictor_peer(clips, min(n_latency, 30))
        lines.append(
            "### Latency: last byte of a whole-WAV utterance to the first WebSocket "
            "sentence message\n"
        )
        lines.append("| measure | n | p50 ms | p95 ms | max ms |\n| --- | --- | --- | --- | --- |")
        lines.append(
            f"| bridge, end to end | {len(lat)} | {_pct(lat, 0.5):.1f} | "
            f"{_pct(lat, 0.95):.1f} | {max(lat):.1f} |"
        )
        lines.append(
            f"| predictor alone (extract + predict, one process) | {len(peer)} | "
            f"{_pct(peer, 0.5):.1f} | {_pct(peer, 0.95):.1f} | {max(peer):.1f} |"
        )
        lines.append(
            f"\nRatio of medians (bridge / predictor alone): "
            f"{statistics.median(lat) / statistics.median(peer):.2f}. Target p95 <= 60 ms."
            "\n"
        )

        # 2. fan-out ----------------------------------------------------------------------
        frame_example = json.dumps(
            {
                "type": "frame",
                "version": 1,
                "seq": "SEQ",
                "t": 0.0,
                "utterance": None,
                "weights": [0.1234] * 6,
            },
            separators=(",", ":"),
        )
        frame_example = frame_example.replace('"SEQ"', "SEQ")
        bare_port = _free_port()
        bare = subprocess.Popen(
            [sys.executable, "-c", BARE_SERVER, str(bare_port), "30", frame_example]
        )
        time.sleep(1.5)
        lines.append("### Fan-out: viewers of one agent at 30 fps\n")
        lines.append(
            "Each row: viewers connected; frames the slowest and the median viewer "
            f"received in {window:g} s (30 fps gives {30 * window:g}); server CPU as a "
            "share of one core; the same for the bare websockets broadcast loop.\n"
        )
        lines.append(
            "| viewers | bridge min/median frames | bridge CPU % | bare min/median "
            "frames | bare CPU % | CPU ratio |\n| --- | --- | --- | --- | --- | --- |"
        )
        held = 0
        held_rss = None
        try:
            for n in fanout_sizes:
                row = []
                for port, pid in (
                    (bridge.port, bridge.process.pid),  # type: ignore[union-attr]
                    (bare_port, bare.pid),
                ):
                    c0, t0 = _cpu_seconds(pid), time.monotonic()
                    res = _run_clients(
                        port,
                        "/ws/fanout",
                        n,
                        2.0 + n / 500,
                        window,
                        rss_of=pid if port == bridge.port else None,
                    )
                    cpu = (_cpu_seconds(pid) - c0) / (time.monotonic() - t0) * 100
                    row.append((res, cpu))
                (b, bcpu), (p, pcpu) = row
                full = 30 * window
                if b["min"] >= 0.97 * full:
                    held = n
                    held_rss = b["rss_mb"]
                lines.append(
                    f"| {n} | {b['min']}/{b['median']} | {bcpu:.0f} | "
                    f"{p['min']}/{p['median']} | {pcpu:.0f} | "
                    f"{bcpu / max(pcpu, 0.1):.2f} |"
                )
        finally:
            bare.terminate()
            bare.wait()
        lines.append(
            f"\nLargest count held (slowest viewer >= 97 % of frames): {held}; "
            f"resident memory of the bridge and its workers then: "
            f"{held_rss if held_rss is None else round(held_rss)} MB.\n"
        )

        # 3. frame timing under load, 20 agents, memory ----------------------------------
        load_s = 10.0 if quick else 30.0
        viewers_proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench.bench_bridge",
                "--clients",
                str(bridge.port),
                "/ws/agent0",
                "20",
                "1.0",
                str(load_s),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
        )
        time.sleep(1.0)
        sent = asyncio.run(_load(broker.port, 20, load_s, clips))
        viewers_proc.wait(timeout=load_s + 60)
        health = _health(bridge.port)
        rss = _rss_mb(bridge.process.pid)  # type: ignore[union-attr]
        lines.append("### Under load: 20 agents speaking at once\n")
        lines.append(
            f"20 agents each published an utterance every {clips[0].duration:.1f} s for "
            f"{load_s:g} s ({sent} utterances; the bridge analysed "
            f"{health['counts']['analysed']} in all, rejected "
            f"{health['counts']['rejected']} as overloaded or otherwise), 20 viewers "
            "watching.\n"
        )
        lines.append("| measure | value |\n| --- | --- |")
        lines.append(
            f"| frame interval error p99 (last ~33 s of ticks) | "
            f"{health['frame_interval_error_p99_ms']} ms |"
        )
        lines.append(f"| ticks more than a frame late | {health['frames_late']} |")
        lines.append(f"| resident memory, bridge + workers + forkserver | {rss:.0f} MB |")
        lines.append(f"| analysis workers | {health['workers']} |")
    lines.append(
        f"\nLoad average (1 min) on the machine: {load_before:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end, on {cores} cores: other work was running, so "
        "these figures are upper bounds on what the bridge itself costs.\n"
    )
    # The streaming section reports its own load average.
    lines.append(streaming_section(quick))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--clients":
        clients_main(
            int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6])
        )
    elif len(sys.argv) >= 2 and sys.argv[1] == "--streaming":
        if "--trailing" in sys.argv:
            TRAILING_S[:] = [float(sys.argv[sys.argv.index("--trailing") + 1])]
        print(streaming_section("--quick" in sys.argv))
    else:
        print(run("--quick" in sys.argv))
