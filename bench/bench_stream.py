"""Streamed input: event-loop time per PCM chunk spent on the voice envelope, inline (what the
shell does) against a helper thread (tried, and not used).

Each chunk's envelope step converts the new audio and one window before it to floats, takes the
RMS per 10 ms and rounds. Inline, the step runs on the event loop as the chunk arrives (before
and after the stream core: the same numpy work). With the thread, the loop only runs
``StreamCore.grew`` (its decisions and a copy of the new bytes), submits the step and takes the
result back. The thread is not used: a chunk's first samples play ``start_delay_s`` after it
arrives, and on a loaded machine the extra loop iteration made the streamed mouth miss most of
each chunk (docs/BRIDGE.md). Both variants run the same chunks through a real
:class:`~agent_bridge.inputs.streams.StreamAssembler`; the face update (``Hub.extend``) costs the
same in both and is left out; looks are refused, so only the envelope is measured.

"Loop" is wall time on the event-loop thread per chunk; "thread" the step's own time in the
helper thread. Run: ``python -m bench stream [--quick]``.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from agent_bridge.core.stream import RunEnvelope, StreamCore, envelope_levels
from agent_bridge.inputs.streams import StreamAssembler
from bench.common import NoLooks
from predictor.envelope import envelope_db_between, settled_count, window_first_frame
from schemas import UtteranceStart

TITLE = "Streamed input: event-loop time per chunk for the voice envelope"
CASES = ((16_000, 1, 0.1), (16_000, 1, 0.02), (48_000, 2, 0.1), (48_000, 2, 0.02))


def _chunks(rate: int, channels: int, chunk_s: float, seconds: float) -> list[bytes]:
    rng = np.random.default_rng(0)
    n = round(chunk_s * rate) * channels
    return [rng.normal(0, 3000, n).astype("<i2").tobytes() for _ in range(round(seconds / chunk_s))]


def _assembler(rate: int, channels: int) -> StreamAssembler:
    asm = StreamAssembler(max_bytes=1 << 30, max_per_agent=4, max_total=4)
    asm.start("a", "u", UtteranceStart(rate, channels), 0.0)
    return asm


def _inline(rate: int, channels: int, chunks: list[bytes]) -> list[float]:
    """The step on the loop, as the shell runs it; seconds per chunk."""
    asm = _assembler(rate, channels)
    done, costs = 0, []
    for seq, pcm in enumerate(chunks):
        asm.chunk("a", "u", seq, pcm, 0.0)
        t0 = time.perf_counter()
        stop = settled_count(round(asm.heard_s("a", "u") * rate), rate)
        if stop > done:
            first = window_first_frame(done, rate)
            samples, offset_s = asm.samples_from("a", "u", first / rate)
            levels = envelope_db_between(samples, round(offset_s * rate), rate, done, stop)
            done = stop
            _ = [round(float(v), 2) for v in levels]
        costs.append(time.perf_counter() - t0)
    return costs


async def _threaded(
    rate: int, channels: int, chunks: list[bytes]
) -> tuple[list[float], list[float]]:
    """The core and its thread; loop seconds and thread seconds per chunk."""
    asm = _assembler(rate, channels)
    core = StreamCore(asm, NoLooks(), animates=True, start_delay_s=0.0)
    loop = asyncio.get_running_loop()
    pool = ThreadPoolExecutor(1)
    loop_costs, thread_costs = [], []
    arrived: asyncio.Queue[tuple[RunEnvelope, Future[tuple[tuple[float, ...], float]]]]
    arrived = asyncio.Queue()

    def timed(job: object) -> tuple[tuple[float, ...], float]:
        t0 = time.perf_counter()
        assert isinstance(job, RunEnvelope)
        levels = envelope_levels(job.job)
        return levels, time.perf_counter() - t0

    try:
        for seq, pcm in enumerate(chunks):
            asm.chunk("a", "u", seq, pcm, 0.0)
            t0 = time.perf_counter()
            steps = [a for a in core.grew("a", "u", 0.0) if isinstance(a, RunEnvelope)]
            for step in steps:  # as the shell hands a step over: submit, one call back
                pool.submit(timed, step).add_done_callback(
                    lambda done, step=step: loop.call_soon_threadsafe(
                        arrived.put_nowait, (step, done)
                    )
                )
            spent = time.perf_counter() - t0
            for _ in steps:
                step, done = await arrived.get()
                t1 = time.perf_counter()
                levels, in_thread = done.result()
                core.enveloped(step.stream, step.job, levels)
                spent += time.perf_counter() - t1
                thread_costs.append(in_thread)
            loop_costs.append(spent)
    finally:
        pool.shutdown()
    return loop_costs, thread_costs


def _us(values: list[float], q: float) -> str:
    if not values:
        return "-"
    return f"{float(np.quantile(np.asarray(values) * 1e6, q)):.0f}"


def run(quick: bool) -> str:
    seconds = 5.0 if quick else 30.0
    rows = []
    for rate, channels, chunk_s in CASES:
        chunks = _chunks(rate, channels, chunk_s, seconds)
        inline = _inline(rate, channels, chunks)
        on_loop, in_thread = asyncio.run(_threaded(rate, channels, chunks))
        ratio = statistics.median(inline) / statistics.median(on_loop)
        rows.append(
            f"| {rate // 1000} kHz x{channels}, {chunk_s * 1000:.0f} ms | {len(chunks)} "
            f"| {_us(inline, 0.5)} / {_us(inline, 0.99)} "
            f"| {_us(on_loop, 0.5)} / {_us(on_loop, 0.99)} "
            f"| {_us(in_thread, 0.5)} | {ratio:.1f}x |"
        )
    return "\n".join(
        [
            "Wall time per chunk on the event-loop thread, microseconds, median / p99 "
            "(`python -m bench stream`, single process, under the load of the machine).",
            "",
            "| stream, chunk | chunks | inline on the loop | loop with the thread "
            "| in the thread (median) | loop median, inline / thread |",
            "| --- | ---: | ---: | ---: | ---: | ---: |",
            *rows,
        ]
    )
