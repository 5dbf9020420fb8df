"""Streamed lips: the viseme step per PCM chunk (event-loop time, the helper thread's time, the
wait for the frames), the first frame of a stream, the face's update, and stream against whole.

The stream core runs as the shell drives it: a real :class:`~agent_bridge.inputs.streams.
StreamAssembler`, looks refused (only the envelope and the visemes run), the envelope step on
the loop, and the viseme step either in one helper thread (``run_in_executor`` and a done
callback into :meth:`~agent_bridge.core.stream.StreamCore.visemed`: what the shell does) or on
the loop (the alternative). Chunks come one after another, each once the last one's frames are
back. "Loop" is wall time on the event-loop thread per chunk (the core, the envelope, handing
the step over, taking its frames back); "wait" is from the chunk's arrival to its frames on the
loop. The audio is RAVDESS speech (actors 1-4, joined) at each stream's rate.

Stream against whole: RAVDESS files at the wire's rate (resampled from 16 kHz, s16), fed to a
:class:`~predictor.visemes.VisemeStream` at that rate in 20 ms chunks, against the analysis's
track (``prepare_samples`` then ``viseme_track`` on the whole). Run: ``python -m bench
stream_visemes [--quick]``.
"""

from __future__ import annotations

import asyncio
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from agent_bridge.animation import Engine
from agent_bridge.core.stream import (
    ExtendFace,
    RunEnvelope,
    RunVisemes,
    StreamAction,
    StreamCore,
    envelope_levels,
    viseme_frames,
)
from agent_bridge.inputs.streams import StreamAssembler
from bench.common import RAVDESS, NoLooks
from predictor.api import quantised_viseme_bytes
from predictor.audio import prepare_samples, read_audio, resample
from predictor.visemes import LOOKAHEAD_S, VisemeStream, load_default_viseme_model, viseme_track
from schemas import UtteranceStart, VisemeTrack

TITLE = "Streamed lips: viseme steps per chunk, first frame, stream against whole"
CASES = ((16_000, 1, 0.02), (48_000, 1, 0.02), (22_050, 1, 0.02), (48_000, 2, 0.1))


def _files(count: int) -> list[Path]:
    files = sorted(RAVDESS.glob("Actor_0[1-4]/*.flac"))
    return files[:: max(1, len(files) // count)][:count]


def _speech(seconds: float) -> np.ndarray:
    parts, total = [], 0.0
    for path in _files(40):
        x = read_audio(path).samples
        parts.append(x)
        total += len(x) / 16_000
        if total >= seconds:
            break
    return np.concatenate(parts)[: int(seconds * 16_000)]


def _pcm(x16: np.ndarray, rate: int, channels: int) -> bytes:
    wire = resample(x16, 16_000, rate)
    ints = (np.clip(wire, -1.0, 1.0) * 32767).astype("<i2")
    return np.repeat(ints, channels).tobytes()


async def _run(
    rate: int, channels: int, chunk_s: float, pcm: bytes, mode: str
) -> tuple[list[float], list[float], list[float]]:
    """One stream through the core; per chunk the loop's seconds and the wait for its frames,
    and the thread's seconds per step. ``mode``: ``off``, ``thread`` or ``inline``."""
    model = load_default_viseme_model()
    asm = StreamAssembler(max_bytes=1 << 30, max_per_agent=4, max_total=4)
    asm.start("a", "u", UtteranceStart(rate, channels), 0.0)
    factory = None if mode == "off" else (lambda r: VisemeStream(model, r))
    core = StreamCore(asm, NoLooks(), animates=True, start_delay_s=0.1, visemes=factory)
    loop = asyncio.get_running_loop()
    pool = ThreadPoolExecutor(1)
    step = round(chunk_s * rate) * 2 * channels
    loop_s: list[float] = []
    wait_s: list[float] = []
    thread_s: list[float] = []
    arrived: asyncio.Queue[None] = asyncio.Queue()

    def timed(job: object) -> bytes:
        t0 = time.perf_counter()
        assert isinstance(job, RunVisemes)
        out = viseme_frames(job.job)
        thread_s.append(time.perf_counter() - t0)
        return out

    def perform(actions: list[StreamAction], spent: list[float]) -> None:
        for action in actions:
            if isinstance(action, RunEnvelope):
                levels = envelope_levels(action.job)
                perform(core.enveloped(action.stream, action.job, levels), spent)
            elif isinstance(action, RunVisemes):
                if mode == "inline":
                    frames = viseme_frames(action.job)
                    perform(core.visemed(action.stream, action.job, frames), spent)
                else:
                    in_thread.append(action)
                    future = loop.run_in_executor(pool, timed, action)
                    future.add_done_callback(lambda f, a=action: back(a, f))

    def back(action: RunVisemes, future: asyncio.Future[bytes]) -> None:
        t0 = time.perf_counter()
        perform(core.visemed(action.stream, action.job, future.result()), [])
        callback_s.append(time.perf_counter() - t0)
        arrived.put_nowait(None)  # the step's frames (none for a chunk inside the lookahead)

    callback_s: list[float] = []
    in_thread: list[RunVisemes] = []
    try:
        for seq, i in enumerate(range(0, len(pcm), step)):
            asm.chunk("a", "u", seq, pcm[i : i + step], 0.0)
            t0 = time.perf_counter()
            in_thread.clear()
            perform(core.grew("a", "u", 1000.0), [])
            spent = time.perf_counter() - t0
            if in_thread:
                await arrived.get()
            wait_s.append(time.perf_counter() - t0)
            spent += sum(callback_s)
            callback_s.clear()
            loop_s.append(spent)
    finally:
        pool.shutdown()
    return loop_s, wait_s, thread_s


async def _first_frame(rate: int, chunk_s: float, pcm: bytes) -> float:
    """Seconds from the arrival of the chunk that completes frame 0 to its frames on the loop
    (the helper thread, as the shell runs it)."""
    model = load_default_viseme_model()
    asm = StreamAssembler(max_bytes=1 << 30, max_per_agent=4, max_total=4)
    asm.start("a", "u", UtteranceStart(rate, 1), 0.0)
    core = StreamCore(
        asm, NoLooks(), animates=True, start_delay_s=0.1, visemes=lambda r: VisemeStream(model, r)
    )
    loop = asyncio.get_running_loop()
    pool = ThreadPoolExecutor(1)
    step = round(chunk_s * rate) * 2
    got: asyncio.Future[float] = loop.create_future()
    arrival = 0.0

    def perform(actions: list[StreamAction]) -> None:
        for action in actions:
            if isinstance(action, RunVisemes):
                fut = loop.run_in_executor(pool, viseme_frames, action.job)
                fut.add_done_callback(
                    lambda f, a=action: perform(core.visemed(a.stream, a.job, f.result()))
                )
            elif isinstance(action, ExtendFace) and action.visemes and not got.done():
                got.set_result(time.perf_counter())

    try:
        for seq, i in enumerate(range(0, len(pcm), step)):
            arrival = time.perf_counter()
            asm.chunk("a", "u", seq, pcm[i : i + step], 0.0)
            perform(core.grew("a", "u", 1000.0))
            await asyncio.sleep(0)
            if (i + step) / 2 / rate >= LOOKAHEAD_S + 0.002:
                break
        return await got - arrival
    finally:
        pool.shutdown()


def _face_update(seconds: float, chunk_s: float) -> list[float]:
    """Engine.extend with one chunk's frames and the next channels_at, seconds, late in a
    stream of ``seconds``."""
    rng = np.random.default_rng(0)
    frames = rng.dirichlet(np.ones(15), size=int(seconds * 100))
    weights = VisemeTrack.from_weights(frames.tolist(), 100.0).weights()
    engine = Engine()
    engine.begin("u", 0.0)
    per = round(chunk_s * 100)
    costs = []
    for k in range(0, len(weights), per):
        t0 = time.perf_counter()
        engine.extend("u", k / 100 - 0.05, visemes=weights[k : k + per])
        engine.channels_at(k / 100)
        costs.append(time.perf_counter() - t0)
    return costs[len(costs) // 2 :]


def _against_whole(count: int) -> list[str]:
    model = load_default_viseme_model()
    rows = []
    for rate in (16_000, 22_050, 48_000):
        worst, differ, total, steps = 0.0, 0, 0, 0
        for path in _files(count):
            wire = resample(read_audio(path).samples, 16_000, rate)
            x32 = (np.round(np.clip(wire, -1, 1) * 32767) / 32768.0).astype(np.float32)
            whole = viseme_track(prepare_samples(x32, rate).samples, model)
            stream = VisemeStream(model, rate)
            n = rate // 50
            parts = [stream.feed(x32[i : i + n]) for i in range(0, len(x32), n)]
            streamed = np.concatenate([*parts, stream.finish()])
            worst = max(worst, float(np.abs(streamed - whole).max()))
            a = np.frombuffer(quantised_viseme_bytes(whole), np.uint8).astype(int)
            b = np.frombuffer(quantised_viseme_bytes(streamed), np.uint8).astype(int)
            differ += int(np.count_nonzero(a != b))
            steps = max(steps, int(np.abs(a - b).max()))
            total += len(a)
        rows.append(
            f"| {rate / 1000:g} kHz | {count} | {worst:.1e} | {differ} of {total} | {steps} |"
        )
    return rows


def _us(values: list[float], q: float) -> str:
    return f"{float(np.quantile(np.asarray(values) * 1e6, q)):.0f}" if values else "-"


def _ms(values: list[float], q: float) -> str:
    return f"{float(np.quantile(np.asarray(values) * 1e3, q)):.2f}" if values else "-"


def run(quick: bool) -> str:
    if not _files(1):
        return f"Not measured: no RAVDESS recordings under {RAVDESS}."
    seconds = 4.0 if quick else 20.0
    x16 = _speech(seconds)
    rows = []
    for rate, channels, chunk_s in CASES:
        pcm = _pcm(x16, rate, channels)
        runs: dict[str, tuple[list[float], list[float], list[float]]] = {}
        for mode in ("off", "thread", "inline"):
            runs[mode] = asyncio.run(_run(rate, channels, chunk_s, pcm, mode))
        off, thread, inline = runs["off"], runs["thread"], runs["inline"]
        rows.append(
            f"| {rate / 1000:g} kHz x{channels}, {chunk_s * 1000:.0f} ms | {len(off[0])} "
            f"| {_us(off[0], 0.5)} / {_us(off[0], 0.99)} "
            f"| {_us(thread[0], 0.5)} / {_us(thread[0], 0.99)} "
            f"| {_us(thread[2], 0.5)} | {_ms(thread[1], 0.5)} / {_ms(thread[1], 0.99)} "
            f"| {_us(inline[0], 0.5)} / {_us(inline[0], 0.99)} |"
        )
    pcm48 = _pcm(x16[:16_000], 48_000, 1)
    firsts = [asyncio.run(_first_frame(48_000, 0.02, pcm48)) for _ in range(5 if quick else 20)]
    face = _face_update(10.0 if quick else 30.0, 0.02)
    load = os.getloadavg()[0]
    whole_rows = _against_whole(4 if quick else 24)
    return "\n".join(
        [
            f"Single process, one-minute load average {load:.1f} at the end (2 cores shared).",
            "",
            "Per chunk, microseconds, median / p99 (wait: milliseconds).",
            "",
            "| stream, chunk | chunks | loop, envelope only (before) | loop, with visemes in "
            "the thread (the shell) | viseme step in the thread (median) | chunk to frames on "
            "the loop | loop, with visemes inline (not used) |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
            *rows,
            "",
            "First frame of a stream (48 kHz, 20 ms chunks): it needs "
            f"{LOOKAHEAD_S * 1000:.1f} ms of audio (plus 0.6 ms through the resampler); from the "
            "arrival of the chunk that completes it to its frames on the loop "
            f"{_ms(firsts, 0.5)} ms median, {max(firsts) * 1000:.2f} ms the slowest of "
            f"{len(firsts)}.",
            "",
            "Face update (`Engine.extend` with a 20 ms chunk's two frames, then `channels_at`, "
            "which lays the stream out again), in the second half of a "
            f"{30 if not quick else 10} s stream: {_us(face, 0.5)} us median, "
            f"{_us(face, 0.99)} us p99.",
            "",
            "Streamed (20 ms chunks at the wire's rate) against the whole-audio track, "
            "RAVDESS files:",
            "",
            "| wire rate | files | largest weight difference | bytes that differ "
            "| largest byte difference |",
            "| --- | ---: | ---: | ---: | ---: |",
            *whole_rows,
        ]
    )


if __name__ == "__main__":  # pragma: no cover - a manual run
    print(run(quick=True))
