"""The analysis executor: audio work in a process pool, never on the event loop.

Decoding, segmentation, Praat features and the envelope (``predictor.extract_*``) are C-heavy and
run in a :class:`~concurrent.futures.ProcessPoolExecutor` of ``forkserver`` processes (not
``fork``: the bridge's own threads and sockets must not be copied into workers), one per core by
default. The cheap SVR prediction and the per-agent speaker adaptation run in the main process,
because the adapter is per-agent state.

Bounds and policies:

- admission (:class:`~agent_bridge.core.buffers.AdmissionCounter`): at most ``max_queue_per_agent``
  utterances of one agent and ``max_queue_total`` in all are waiting or in analysis; one more is
  refused with an ``overloaded`` error event, never dropped silently;
- a worker that dies (segfault, OOM kill) breaks the pool, and every job in flight in it fails;
  a fresh pool replaces it. Only the culprit gets a ``worker_crashed`` event: a job that was
  alone in the broken pool is the culprit; the others are *suspects* and run once more, one
  suspect at a time, so a suspect in flight at the next crash is the culprit too, and a suspect
  that finishes was innocent. No job runs more than twice;
- an analysis running past ``analysis_timeout_s`` gets a ``timeout`` event;
- on shutdown, utterances in flight get ``shutdown`` events and the workers are terminated.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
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
#: Broken pools whose in-flight count is remembered (their jobs are still being told apart).
BROKEN_POOLS_REMEMBERED = 16


@dataclass(frozen=True)
class Outcome:
    """A finished analysis and what it cost.

    Attributes:
        analysis: the predictor's result.
        analysis_ms: wall time from admission to the prediction, milliseconds.
    """

    analysis: Analysis
    analysis_ms: float


class AnalysisExecutor:
    """Runs analyses; call :meth:`start` before :meth:`analyze`, :meth:`close` at the end.

    Args:
        workers: worker processes.
        max_per_agent: admitted utterances per agent.
        max_total: admitted utterances in all.
        timeout_s: longest analysis.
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
        adapt: bool = True,
        predictor: PredictorFactory = ShippedPredictor,
    ) -> None:
        self.workers = workers
        self.timeout_s = timeout_s
        self.adapt = adapt
        self.predictor_factory = predictor
        self.admission = AdmissionCounter(per_agent=max_per_agent, total=max_total)
        self._pool: ProcessPoolExecutor | None = None
        self._generation = 0
        # Every submission in flight and the pool generation it runs in; when a pool breaks,
        # the submissions in flight in it are remembered, to tell a lone culprit from suspects.
        self._inflight: dict[object, int] = {}  # futures of any result type
        self._broken_with: dict[int, int] = {}
        self._suspects = asyncio.Lock()
        self._predictor: Predictor | None = None
        self._adapters: dict[str, SpeakerAdapter] = {}
        self.crashes = 0
        self.closing = False

    @property
    def model_id(self) -> str:
        return "unknown" if self._predictor is None else self._predictor.model_id

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("forkserver")
        return ProcessPoolExecutor(
            self.workers,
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
        self._pool = self._new_pool()
        await self._warm(self._pool)

    async def _warm(self, pool: ProcessPoolExecutor) -> None:
        # One call per worker makes the pool start every process (and import the predictor)
        # now rather than on the first utterance.
        loop = asyncio.get_running_loop()
        await asyncio.gather(
            *(loop.run_in_executor(pool, worker.ping) for _ in range(self.workers))
        )

    def _replace_pool(self, generation: int) -> None:
        if generation != self._generation or self.closing:
            return  # another caller already replaced it
        self.crashes += 1
        old = self._pool
        self._broken_with[generation] = sum(1 for g in self._inflight.values() if g == generation)
        self._broken_with.pop(generation - BROKEN_POOLS_REMEMBERED, None)
        self._generation += 1
        self._pool = self._new_pool()
        log.warning("analysis worker died; pool replaced (%d crashes so far)", self.crashes)
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)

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
            InputRejected: ``overloaded`` (the queue of its agent or the total is full) or
                ``shutdown``.
        """
        if self.closing:
            raise InputRejected("shutdown", job.agent, job.utterance, "the bridge is stopping")
        refused = self.admission.try_admit(job.agent)
        if refused is not None:
            raise InputRejected("overloaded", job.agent, job.utterance, refused)

    async def analyze(self, job: Job) -> Outcome:
        """Analyse an admitted job (see :meth:`admit`); releases its admission when done.

        Raises:
            InputRejected: the audio is bad, a worker crashed, it timed out, or the bridge is
                shutting down.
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

    def try_admit(self, agent: str) -> bool:
        """Reserve room for optional work of ``agent`` (a look); ``False`` when full."""
        return not self.closing and self.admission.try_admit(agent) is None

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
        """Run ``fn(*args)`` in the pool and return its value.

        Raises:
            InputRejected: the worker reported bad input, crashed on it, or took too long.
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
            suspect = True  # in flight beside others: run once more to find out
        if isinstance(result, Failed):
            code = result.code if result.code in ERROR_CODES else "bad_audio"
            raise InputRejected(code, agent, utterance, result.message)
        if result is None:
            raise RuntimeError("a pool submission ended with no result")  # a bug
        return result

    async def _submit(
        self, agent: str, utterance: str, fn: Callable[..., T | Failed], args: tuple[object, ...]
    ) -> tuple[int, T | Failed | None]:
        """One submission: ``(0, result)``, or ``(n, None)`` when the pool broke with ``n``
        submissions in flight."""
        if self._pool is None:
            if self.closing:
                raise InputRejected(
                    "shutdown", agent, utterance, "the bridge stopped before this was analysed"
                )
            raise RuntimeError("AnalysisExecutor.start() was not called")  # a bug
        generation = self._generation
        try:
            fut: Future[T | Failed] = self._pool.submit(fn, *args)
        except BrokenProcessPool:
            # A worker died while it held nothing of ours (killed from outside while idle):
            # the pool refuses new work until it is replaced; nothing was lost, so submit again.
            if self.closing:
                raise InputRejected(
                    "shutdown", agent, utterance, "the bridge stopped before this was analysed"
                ) from None
            self._replace_pool(generation)
            assert self._pool is not None  # just replaced
            generation = self._generation
            fut = self._pool.submit(fn, *args)
        self._inflight[fut] = generation
        try:
            result = await asyncio.wait_for(asyncio.wrap_future(fut), self.timeout_s)
        except BrokenProcessPool:
            if self.closing:
                raise InputRejected(
                    "shutdown",
                    agent,
                    utterance,
                    "the bridge stopped before this utterance was analysed",
                ) from None
            self._replace_pool(generation)
            return max(1, self._broken_with.get(generation, 1)), None
        except TimeoutError:
            raise InputRejected(
                "timeout",
                agent,
                utterance,
                f"analysis took longer than {self.timeout_s:g} s",
            ) from None
        except asyncio.CancelledError:
            fut.cancel()
            raise
        finally:
            self._inflight.pop(fut, None)
        return 0, result

    def worker_pids(self) -> list[int]:
        """Pids of the live worker processes (for health reports, tests and memory figures)."""
        pool = self._pool
        if pool is None:
            return []
        procs = getattr(pool, "_processes", None) or {}
        return [p.pid for p in procs.values() if p.pid is not None]

    def close(self) -> None:
        """Stop the workers now: queued work is cancelled, running work is terminated."""
        self.closing = True
        pool, self._pool = self._pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        for proc in procs:
            proc.join(timeout=2.0)
