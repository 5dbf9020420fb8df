"""The analysis executor: audio work in worker processes, never on the event loop.

Decoding, segmentation, Praat features and the envelope (``predictor.extract_*``) are C-heavy and
run in ``forkserver`` processes (not ``fork``: the bridge's own threads and sockets must not be
copied into workers), one per core by default. Each worker is its own one-process
:class:`~concurrent.futures.ProcessPoolExecutor` (a *slot*), so one worker can be stopped and
replaced without touching the others. The cheap SVR prediction and the per-agent speaker
adaptation run in the main process, because the adapter is per-agent state.

Bounds and policies:

- admission (:class:`~agent_bridge.core.buffers.AdmissionCounter`): at most ``max_queue_per_agent``
  utterances of one agent and ``max_queue_total`` in all are waiting or in analysis; one more is
  refused with an ``overloaded`` error event, never dropped silently;
- the queue is served within a bound: an utterance is refused at the door (``overloaded``) when
  the queue ahead of it would take longer than ``max_wait_s`` to reach a worker (the jobs ahead
  per worker times the recent mean analysis time), and one that still waits ``max_wait_s`` for
  a worker is refused then, without running;
- jobs wait here, not in a pool: a job goes to a worker only when that worker is idle, so the
  ``timeout_s`` clock starts when a worker takes the job and measures the analysis alone. A job
  running past it gets a ``timeout`` event and its worker is killed and replaced (its result
  would come too late for anyone), so a slow analysis does not hold the worker for the jobs
  behind it;
- a worker that dies (segfault, OOM kill, killed from outside) fails only the job it held; a
  fresh worker replaces it. A job that was alone in analysis is the culprit and gets a
  ``worker_crashed`` event; one that ran beside others is a *suspect* and runs once more, one
  suspect at a time, so a suspect that crashes again is the culprit, and one that finishes was
  innocent. No job runs more than twice;
- on shutdown, utterances in flight get ``shutdown`` events and the workers are terminated.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import multiprocessing
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import TypeVar

from agent_bridge.analysis import worker
from agent_bridge.analysis.backend import Predictor, PredictorFactory, ShippedPredictor
from agent_bridge.analysis.worker import Failed
from agent_bridge.core.buffers import AdmissionCounter
from agent_bridge.errors import InputRejected
from agent_bridge.inputs.incremental import Look
from agent_bridge.inputs.mqtt import AnalyzeSamples, AnalyzeWav
from predictor import Extraction, PredictorError, SpeakerAdapter, StreamScan
from schemas import ERROR_CODES, Analysis, SentenceAnalysis

log = logging.getLogger("emomorph.executor")

Job = AnalyzeWav | AnalyzeSamples
T = TypeVar("T")
#: Weight of the newest analysis in the mean analysis time that admission estimates waits with.
MEAN_WEIGHT = 0.3
#: Pause between tries to start a replacement worker that failed to start.
RESTART_PAUSE_S = 1.0
#: Longest wait at close for terminated workers to exit (all together) before they are killed.
CLOSE_WAIT_S = 0.3


@dataclass(frozen=True)
class Outcome:
    """A finished analysis and what it cost.

    Attributes:
        analysis: the predictor's result.
        analysis_ms: wall time from admission to the prediction, milliseconds.
    """

    analysis: Analysis
    analysis_ms: float


@dataclass(eq=False)
class _Slot:
    """One worker: a one-process pool, replaced whole when its worker must go."""

    pool: ProcessPoolExecutor
    renewals: int = field(default=0)

    def processes(self) -> list[multiprocessing.process.BaseProcess]:
        return list((getattr(self.pool, "_processes", None) or {}).values())


class AnalysisExecutor:
    """Runs analyses; call :meth:`start` before :meth:`analyze`, :meth:`close` at the end.

    Args:
        workers: worker processes.
        max_per_agent: admitted utterances per agent.
        max_total: admitted utterances in all.
        timeout_s: longest analysis, counted from the moment a worker takes it.
        max_wait_s: longest wait for a worker; a job expected to wait longer is refused at
            :meth:`admit`.
        adapt: keep a speaker adapter per agent.
        predictor: builds the predictor, once in this process and once in each worker.
    """

    def __init__(
        self,
        *,
        workers: int,
        max_per_agent: int,
        max_total: int,
        timeout_s: float,
        max_wait_s: float = math.inf,
        adapt: bool = True,
        predictor: PredictorFactory = ShippedPredictor,
    ) -> None:
        self.workers = workers
        self.timeout_s = timeout_s
        self.max_wait_s = max_wait_s
        self.adapt = adapt
        self.predictor_factory = predictor
        self.admission = AdmissionCounter(per_agent=max_per_agent, total=max_total)
        self._slots: list[_Slot] = []
        self._idle: deque[_Slot] = deque()
        # Jobs waiting for a worker, oldest first; each is handed a slot (or None: closing).
        self._waiters: deque[asyncio.Future[_Slot | None]] = deque()
        self._running = 0  # jobs in a worker now (tells a lone culprit from suspects)
        self._restarts: set[asyncio.Task[None]] = set()
        self._suspects = asyncio.Lock()
        self._predictor: Predictor | None = None
        self._adapters: dict[str, SpeakerAdapter] = {}
        self.mean_analysis_s: float | None = None
        self.crashes = 0
        self.timeouts = 0
        self.refused_waits = 0
        self.closing = False

    @property
    def model_id(self) -> str:
        return "unknown" if self._predictor is None else self._predictor.model_id

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("forkserver")
        return ProcessPoolExecutor(
            1,
            mp_context=ctx,
            initializer=worker.init_worker,
            initargs=(self.predictor_factory,),
        )

    async def start(self) -> None:
        """Load the model and start (and warm) the workers."""
        backend = self.predictor_factory()
        # Reading the model file is blocking I/O: keep it off the event loop.
        await asyncio.to_thread(backend.load)
        self._predictor = backend
        self._slots = [_Slot(self._new_pool()) for _ in range(self.workers)]
        # One call per worker starts its process (and imports the predictor) now rather than
        # on the first utterance.
        loop = asyncio.get_running_loop()
        await asyncio.gather(
            *(loop.run_in_executor(slot.pool, worker.ping) for slot in self._slots)
        )
        self._idle.extend(self._slots)

    # workers ------------------------------------------------------------------------------------
    def _replace(self, slot: _Slot, why: str) -> None:
        """Kill ``slot``'s worker, give the slot a fresh one, and hand it out once it is warm."""
        old, procs = slot.pool, slot.processes()
        old.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.kill()
        if self.closing:
            return
        slot.pool = self._new_pool()
        slot.renewals += 1
        log.warning("analysis worker replaced (%s)", why)
        task = asyncio.get_running_loop().create_task(self._warm(slot), name="worker-restart")
        self._restarts.add(task)
        task.add_done_callback(self._restarts.discard)

    async def _warm(self, slot: _Slot) -> None:
        loop = asyncio.get_running_loop()
        while not self.closing:
            try:
                await loop.run_in_executor(slot.pool, worker.ping)
            except BrokenProcessPool:
                log.warning("a replacement analysis worker died while starting; trying again")
                await asyncio.sleep(RESTART_PAUSE_S)
                if not self.closing:
                    slot.pool.shutdown(wait=False, cancel_futures=True)
                    slot.pool = self._new_pool()
                continue
            except RuntimeError:  # the pool was shut down under us: closing
                return
            self._release(slot)
            return

    async def _acquire(self) -> _Slot | None:
        """An idle worker, in arrival order; ``None`` when the executor closes meanwhile."""
        if self._idle and not self._waiters:
            return self._idle.popleft()
        waiter: asyncio.Future[_Slot | None] = asyncio.get_running_loop().create_future()
        self._waiters.append(waiter)
        try:
            return await waiter
        except asyncio.CancelledError:
            if waiter.done() and not waiter.cancelled():
                handed = waiter.result()  # handed a worker as it was cancelled: pass it on
                if handed is not None:
                    self._release(handed)
            else:
                with contextlib.suppress(ValueError):
                    self._waiters.remove(waiter)
            raise

    def _release(self, slot: _Slot) -> None:
        if self.closing:
            return
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(slot)
                return
        self._idle.append(slot)

    def expected_wait_s(self) -> float:
        """How long one more job would wait for a worker: the admitted jobs ahead of it, per
        worker, times the recent mean analysis time (0 until one analysis has been timed)."""
        mean = self.mean_analysis_s
        if mean is None or self.admission.total < self.workers:
            return 0.0
        return (self.admission.total // max(1, self.workers)) * mean

    def _timed(self, seconds: float) -> None:
        mean = self.mean_analysis_s
        self.mean_analysis_s = (
            seconds if mean is None else MEAN_WEIGHT * seconds + (1 - MEAN_WEIGHT) * mean
        )

    # admission ----------------------------------------------------------------------------------
    def adapter_for(self, agent: str) -> SpeakerAdapter | None:
        """The agent's speaker adapter (created on first use), or ``None`` without adaptation."""
        if not self.adapt or self._predictor is None:
            return None
        adapter = self._adapters.get(agent)
        if adapter is None:
            adapter = self._predictor.new_adapter()
            self._adapters[agent] = adapter
        return adapter

    def admit(self, job: Job) -> None:
        """Reserve room for ``job``.

        Raises:
            InputRejected: ``overloaded`` (the queue of its agent or the total is full, or it
                would wait longer than ``max_wait_s`` for a worker) or ``shutdown``.
        """
        if self.closing:
            raise InputRejected("shutdown", job.agent, job.utterance, "the bridge is stopping")
        wait = self.expected_wait_s()
        if wait > self.max_wait_s:
            self.refused_waits += 1
            raise InputRejected(
                "overloaded",
                job.agent,
                job.utterance,
                f"analysis queue would take about {wait:.0f} s to reach a worker"
                f" (limit {self.max_wait_s:g} s)",
            )
        refused = self.admission.try_admit(job.agent)
        if refused is not None:
            raise InputRejected("overloaded", job.agent, job.utterance, refused)

    def try_admit(self, agent: str) -> bool:
        """Reserve room for optional work of ``agent`` (a look); ``False`` when full or when it
        would wait longer than ``max_wait_s``."""
        if self.closing or self.expected_wait_s() > self.max_wait_s:
            return False
        return self.admission.try_admit(agent) is None

    # work ---------------------------------------------------------------------------------------
    async def analyze(self, job: Job) -> Outcome:
        """Analyse an admitted job (see :meth:`admit`); releases its admission when done.

        Raises:
            InputRejected: the audio is bad, a worker crashed, it timed out, it waited too long
                for a worker, or the bridge is shutting down.
        """
        try:
            return await self._analyze(job)
        finally:
            self.admission.release(job.agent)

    async def _analyze(self, job: Job) -> Outcome:
        if self._predictor is None:
            raise RuntimeError("AnalysisExecutor.start() was not called")  # a bug
        t0 = time.perf_counter()
        name = f"{job.agent}/{job.utterance}"
        if isinstance(job, AnalyzeWav):
            extraction = await self._call(
                job.agent, job.utterance, worker.extract_wav, job.wav, name
            )
        else:
            extraction = await self._call(
                job.agent,
                job.utterance,
                worker.extract_samples,
                job.samples,
                job.sample_rate,
                job.spans,
                name,
            )
        analysis = self._predict(extraction, job.agent, job.utterance)
        return Outcome(analysis, (time.perf_counter() - t0) * 1000.0)

    async def look(self, look: Look) -> StreamScan:
        """Run one look at a stream (:mod:`~agent_bridge.inputs.incremental`); the caller admitted
        it with :meth:`try_admit`, and its admission is released when done.

        Returns:
            the ``predictor.StreamScan``; pass its extraction to :meth:`predict_sentences`.

        Raises:
            InputRejected: as :meth:`analyze`.
        """
        try:
            return await self._call(
                look.agent,
                look.utterance,
                worker.look_at_stream,
                look,
            )
        finally:
            self.admission.release(look.agent)

    def predict_sentences(
        self, extraction: Extraction, agent: str, utterance: str
    ) -> tuple[SentenceAnalysis, ...]:
        """Magnitudes of an extraction's sentences (numbered from 0), updating the agent's
        speaker adapter with them.

        Raises:
            InputRejected: the predictor refused the features.
        """
        return self._predict(extraction, agent, utterance).sentences

    def _predict(self, extraction: Extraction, agent: str, utterance: str) -> Analysis:
        if self._predictor is None:
            raise RuntimeError("AnalysisExecutor.start() was not called")  # a bug
        try:
            analysis = self._predictor.predict(
                extraction, agent=agent, utterance=utterance, adapter=self.adapter_for(agent)
            )
        except PredictorError as exc:
            code = exc.code
            raise InputRejected(
                code if code in ERROR_CODES else "bad_audio", agent, utterance, str(exc)
            ) from None
        if not isinstance(analysis, Analysis):
            raise TypeError(f"predict() returned {type(analysis).__name__}")  # a bug
        return analysis

    async def _call(
        self, agent: str, utterance: str, fn: Callable[..., T | Failed], *args: object
    ) -> T:
        """Run ``fn(*args)`` in a worker and return its value.

        Raises:
            InputRejected: the worker reported bad input, crashed on it, or took too long, or
                no worker was free within ``max_wait_s``.
        """
        suspect = False
        while True:
            if suspect:
                async with self._suspects:  # suspects run again one at a time
                    crashed, result = await self._submit(agent, utterance, fn, args)
            else:
                crashed, result = await self._submit(agent, utterance, fn, args)
            if not crashed:
                break
            if suspect or crashed == 1:
                raise InputRejected(
                    "worker_crashed",
                    agent,
                    utterance,
                    "an analysis worker died while analysing this utterance",
                )
            suspect = True  # in analysis beside others: run once more to find out
        if isinstance(result, Failed):
            code = result.code if result.code in ERROR_CODES else "bad_audio"
            raise InputRejected(code, agent, utterance, result.message)
        if result is None:
            raise RuntimeError("a worker call ended with no result")  # a bug
        return result

    def _shutdown(self, agent: str, utterance: str) -> InputRejected:
        return InputRejected(
            "shutdown", agent, utterance, "the bridge stopped before this utterance was analysed"
        )

    async def _take_worker(self, agent: str, utterance: str) -> _Slot:
        bound = self.max_wait_s if math.isfinite(self.max_wait_s) else None
        try:
            async with asyncio.timeout(bound):
                slot = await self._acquire()
        except TimeoutError:
            self.refused_waits += 1
            raise InputRejected(
                "overloaded",
                agent,
                utterance,
                f"no analysis worker was free within {self.max_wait_s:g} s",
            ) from None
        if slot is None:
            raise self._shutdown(agent, utterance)
        return slot

    async def _submit(
        self, agent: str, utterance: str, fn: Callable[..., T | Failed], args: tuple[object, ...]
    ) -> tuple[int, T | Failed | None]:
        """One run on an idle worker: ``(0, result)``, or ``(n, None)`` when the worker died with
        ``n`` jobs in analysis (its own included)."""
        if self.closing:
            raise self._shutdown(agent, utterance)
        if not self._slots:
            raise RuntimeError("AnalysisExecutor.start() was not called")  # a bug
        while True:
            slot = await self._take_worker(agent, utterance)
            try:
                fut: Future[T | Failed] = slot.pool.submit(fn, *args)
            except BrokenProcessPool:
                # Its worker died while it held nothing (killed from outside while idle): nothing
                # was lost; replace it and take the next free worker.
                self.crashes += 1
                self._replace(slot, f"found dead while idle; {self.crashes} crashes so far")
                continue
            except RuntimeError:  # shut down under us
                raise self._shutdown(agent, utterance) from None
            break
        # The worker was idle, so it takes the job now: the clock measures the analysis alone.
        self._running += 1
        started = time.perf_counter()
        try:
            result = await asyncio.wait_for(asyncio.wrap_future(fut), self.timeout_s)
        except BrokenProcessPool:
            if self.closing:
                raise self._shutdown(agent, utterance) from None
            beside = self._running  # this job and any still in analysis elsewhere
            self.crashes += 1
            self._replace(slot, f"died in analysis; {self.crashes} crashes so far")
            return beside, None
        except TimeoutError:
            self.timeouts += 1
            self._timed(time.perf_counter() - started)
            # Its result would come too late for anyone: free the worker for the jobs behind.
            self._replace(slot, f"analysis of {agent}/{utterance} ran past {self.timeout_s:g} s")
            raise InputRejected(
                "timeout",
                agent,
                utterance,
                f"analysis took longer than {self.timeout_s:g} s",
            ) from None
        except asyncio.CancelledError:
            # Nobody wants the result (shutdown, or a stream look that was overtaken): the
            # worker finishes it and is handed out again then (killing it would cost a restart).
            if not fut.cancel():
                loop = asyncio.get_running_loop()
                fut.add_done_callback(lambda done: self._call_soon(loop, slot, done))
            else:
                self._release(slot)
            raise
        finally:
            self._running -= 1
        self._timed(time.perf_counter() - started)
        self._release(slot)
        return 0, result

    def _call_soon(self, loop: asyncio.AbstractEventLoop, slot: _Slot, done: Future[T]) -> None:
        # In the pool's thread: hand over to the loop (gone if the bridge already stopped).
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._finished, slot, done)

    def _finished(self, slot: _Slot, done: Future[T]) -> None:
        """A cancelled job's worker is done with it: idle again, or dead and replaced."""
        if self.closing:
            return
        if not done.cancelled() and isinstance(done.exception(), BrokenProcessPool):
            self.crashes += 1
            self._replace(slot, f"died in a cancelled analysis; {self.crashes} crashes so far")
        else:
            self._release(slot)

    def worker_pids(self) -> list[int]:
        """Pids of the live worker processes (for health reports, tests and memory figures)."""
        return [p.pid for slot in self._slots for p in slot.processes() if p.pid is not None]

    def close(self) -> None:
        """Stop the workers now: waiting work is refused, running work is terminated."""
        self.closing = True
        for task in self._restarts:
            task.cancel()
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
        self._idle.clear()
        slots, self._slots = self._slots, []
        procs = [proc for slot in slots for proc in slot.processes()]
        for slot in slots:
            slot.pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        # Bounded as a whole, so shutdown does not wait on a starved worker's exit.
        deadline = time.monotonic() + CLOSE_WAIT_S
        for proc in procs:
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
        for proc in procs:
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=0.1)
