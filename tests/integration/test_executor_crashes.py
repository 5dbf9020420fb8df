"""The analysis pool with real worker processes: crash attribution (workers that really die),
timeouts that measure the analysis and not the queue, the bound on the wait for a worker, and
the queue places of stream looks."""

from __future__ import annotations

import asyncio
import io
import math
import os
import signal
import time

import numpy as np
import psutil
import pytest
import soundfile

from agent_bridge.analysis.executor import AnalysisExecutor, Outcome
from agent_bridge.errors import InputRejected
from agent_bridge.inputs.incremental import Look
from agent_bridge.inputs.mqtt import AnalyzeWav
from agent_bridge.shell.demo import load_clips
from tests.integration.crashing_backend import STUCK_S, CrashingPredictor

pytestmark = pytest.mark.asyncio

CLIP = load_clips()[0]


def executor() -> AnalysisExecutor:
    return AnalysisExecutor(
        workers=2,
        max_per_agent=8,
        max_total=8,
        timeout_s=60.0,
        adapt=False,
        predictor=CrashingPredictor,
    )


def job(utterance: str, wav: bytes = CLIP.wav) -> AnalyzeWav:
    return AnalyzeWav("crashy", utterance, wav, 0.0)


async def test_only_the_culprit_gets_worker_crashed() -> None:
    """A poison utterance crashes its worker while two others are in flight or queued: it gets
    worker_crashed, the others are analysed, and the pool works afterwards."""
    ex = executor()
    await ex.start()
    try:
        jobs = [job("good-1"), job("poison"), job("good-2")]
        for j in jobs:
            ex.admit(j)
        results = await asyncio.gather(*(ex.analyze(j) for j in jobs), return_exceptions=True)
        assert isinstance(results[1], InputRejected), results[1]
        assert results[1].code == "worker_crashed"
        assert isinstance(results[0], Outcome), results[0]
        assert isinstance(results[2], Outcome), results[2]
        assert results[0].analysis.utterance == "good-1"
        assert ex.crashes == 2  # once beside the others, once again alone
        ex.admit(job("after"))
        assert (await ex.analyze(job("after"))).analysis.utterance == "after"
        assert ex.admission.total == 0
    finally:
        ex.close()


@pytest.mark.timeout(300)
async def test_a_worker_killed_from_outside_loses_no_utterance() -> None:
    """SIGKILL one worker while two long utterances are analysed: both were only suspects, run
    again one at a time, and are analysed."""
    rng = np.random.default_rng(1)
    buf = io.BytesIO()
    audio, rate = soundfile.read(io.BytesIO(CLIP.wav), dtype="float32")
    # Three clips end to end: long enough that both are still running at the kill. The kill
    # costs three analyses, two of them one after the other; on a loaded machine that is most of
    # the default 120 s test limit (six clips: 81 s at load 15; four: 119 s at load 17, which
    # is how this test failed once in four loaded runs), hence its own limit below.
    long_audio = np.tile(audio, 3) + rng.normal(0, 1e-3, 3 * len(audio)).astype(np.float32)
    soundfile.write(buf, long_audio, rate, format="WAV", subtype="PCM_16")
    wav = buf.getvalue()
    ex = executor()
    await ex.start()
    try:
        workers = [psutil.Process(pid) for pid in ex.worker_pids()]
        idle = [sum(w.cpu_times()[:2]) for w in workers]
        jobs = [job("long-1", wav), job("long-2", wav)]
        for j in jobs:
            ex.admit(j)
        tasks = [asyncio.create_task(ex.analyze(j)) for j in jobs]

        # Both are running, one per worker, once both burn CPU (not after a fixed wait: on a
        # loaded machine the second may start late).
        def both_busy() -> bool:
            return all(
                sum(w.cpu_times()[:2]) - c >= 0.05 for w, c in zip(workers, idle, strict=True)
            )

        async with asyncio.timeout(60):
            while not both_busy():  # noqa: ASYNC110 - polls other processes
                await asyncio.sleep(0.01)
        os.kill(workers[0].pid, signal.SIGKILL)
        results = await asyncio.gather(*tasks, return_exceptions=True)
        assert [r.analysis.utterance for r in results if isinstance(r, Outcome)] == [
            "long-1",
            "long-2",
        ], results
        assert ex.crashes == 1
    finally:
        ex.close()


async def test_a_stream_look_holds_a_place_in_the_agent_queue() -> None:
    """A look counts toward the agent's queue while it runs (one more utterance is then
    refused with overloaded) and gives its place back when done."""
    ex = AnalysisExecutor(workers=1, max_per_agent=2, max_total=8, timeout_s=60.0, adapt=False)
    await ex.start()
    try:
        audio, rate = soundfile.read(io.BytesIO(CLIP.wav), dtype="float32")
        waiting = job("waiting")
        ex.admit(waiting)
        assert ex.try_admit("crashy")  # the look's place
        # A look at the whole clip, as one that ends after its trailing silence.
        look = Look("crashy", "streamed", audio, rate, 0.0, 0.0, -math.inf, 0.0, None)
        running = asyncio.create_task(ex.look(look))
        assert not ex.try_admit("crashy")
        with pytest.raises(InputRejected) as refused:
            ex.admit(job("one-too-many"))
        assert refused.value.code == "overloaded"
        scan = await running
        assert scan.extraction.spans  # the clip's sentence closed on its trailing silence
        assert ex.admission.depths() == {"crashy": 1}
        sentences = ex.predict_sentences(scan.extraction, "crashy", "streamed")
        assert len(sentences) == len(scan.extraction.spans)
        assert (await ex.analyze(waiting)).analysis.utterance == "waiting"
        assert ex.admission.total == 0
    finally:
        ex.close()


async def test_a_worker_killed_while_idle_costs_nothing() -> None:
    """SIGKILL a worker while nothing runs: the pool is broken, so the next utterance finds it
    refusing work; it is replaced there and the utterance analysed, with nothing reported (the
    chaos soak found every later utterance failing as ``internal`` before)."""
    ex = executor()
    await ex.start()
    try:
        victim = psutil.Process(ex.worker_pids()[0])
        pool = next(s.pool for s in ex._slots if victim.pid in [p.pid for p in s.processes()])
        victim.kill()
        await asyncio.to_thread(victim.wait, 30)
        # The pool's own thread marks it broken once it sees the dead process.
        async with asyncio.timeout(30):
            while not getattr(pool, "_broken", False):  # noqa: ASYNC110 - a thread sets it
                await asyncio.sleep(0.01)
        after = job("after-idle-kill")
        ex.admit(after)
        outcome = await ex.analyze(after)
        assert outcome.analysis.utterance == "after-idle-kill"
        assert ex.crashes == 1
        assert len(ex.worker_pids()) >= 1
    finally:
        ex.close()


async def test_a_stuck_analysis_times_out_alone_and_frees_its_worker() -> None:
    """One worker; an analysis that never ends is in front of a good one. The stuck one gets
    ``timeout`` after ``timeout_s`` of analysis and its worker is replaced; the good one, which
    waited that long in the queue, is then analysed (before, its timeout clock ran while it
    waited, and the stuck worker held the pool: it timed out too, the cascade of the soak)."""
    ex = AnalysisExecutor(
        workers=1,
        max_per_agent=8,
        max_total=8,
        timeout_s=8.0,
        adapt=False,
        predictor=CrashingPredictor,
    )
    await ex.start()
    try:
        first_pid = ex.worker_pids()[0]
        stuck, good = job("stuck"), job("good")
        ex.admit(stuck)
        ex.admit(good)
        t0 = time.monotonic()
        results = await asyncio.gather(ex.analyze(stuck), ex.analyze(good), return_exceptions=True)
        elapsed = time.monotonic() - t0
        assert isinstance(results[0], InputRejected), results[0]
        assert results[0].code == "timeout"
        assert isinstance(results[1], Outcome), results[1]
        assert results[1].analysis.utterance == "good"
        assert ex.timeouts == 1
        assert ex.crashes == 0
        assert elapsed < STUCK_S / 2  # the stuck worker was not waited for
        assert not psutil.pid_exists(first_pid) or psutil.Process(first_pid).status() == "zombie"
        assert ex.worker_pids() and ex.worker_pids()[0] != first_pid
        assert ex.admission.total == 0
        print(f"stuck then good, timeout 8 s: both answered in {elapsed:.1f} s")
    finally:
        ex.close()


async def test_a_queue_that_cannot_be_served_in_time_refuses_at_the_door() -> None:
    """Once an analysis has been timed, a job whose queue ahead would take longer than
    ``max_wait_s`` to reach a worker is refused at :meth:`admit` with ``overloaded``; a job
    admitted while the queue looked short but still waiting after ``max_wait_s`` (its worker
    stuck) is refused then, without running."""
    ex = AnalysisExecutor(
        workers=1,
        max_per_agent=8,
        max_total=8,
        timeout_s=60.0,
        max_wait_s=60.0,
        adapt=False,
        predictor=CrashingPredictor,
    )
    await ex.start()
    try:
        warm = job("warm")
        ex.admit(warm)
        await ex.analyze(warm)
        assert ex.mean_analysis_s is not None
        mean = ex.mean_analysis_s
        ex.max_wait_s = 1.5 * mean  # room for one job ahead per worker, not two
        first, second = job("first"), job("second")
        ex.admit(first)  # a worker is free
        ex.admit(second)  # one ahead: about one mean
        with pytest.raises(InputRejected) as refused:
            ex.admit(job("third"))  # two ahead: about two means
        assert refused.value.code == "overloaded"
        assert "reach a worker" in refused.value.reason
        assert ex.admission.total == 2
        # The door is what this part checks: with the bound still at 1.5 means, the second job's
        # wait (the first's whole analysis) overran it on an idle machine when the first took
        # longer than the warm-up (refused after 0.087 s). The wait's own bound is the next part.
        ex.max_wait_s = 60.0
        done = await asyncio.gather(ex.analyze(first), ex.analyze(second))
        assert [o.analysis.utterance for o in done] == ["first", "second"]

        # The door's estimate can be wrong (a stuck worker): the wait itself is bounded too.
        ex.max_wait_s = 2.0
        ex.mean_analysis_s = None  # no estimate: everything passes the door
        stuck, late = job("stuck"), job("late")
        ex.admit(stuck)
        ex.admit(late)
        running = asyncio.create_task(ex.analyze(stuck))
        async with asyncio.timeout(30):
            while ex._running == 0:  # noqa: ASYNC110 - until the stuck one holds the worker
                await asyncio.sleep(0.01)
        t0 = time.monotonic()
        with pytest.raises(InputRejected) as waited:
            await ex.analyze(late)
        assert waited.value.code == "overloaded"
        assert 1.9 <= time.monotonic() - t0 < 10.0
        assert ex.refused_waits == 2
        running.cancel()
        with pytest.raises(asyncio.CancelledError):
            await running
        assert ex.admission.total == 0
    finally:
        ex.close()
