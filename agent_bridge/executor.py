"""The analysis executor: audio work in a process pool, never on the event loop.

Decoding, segmentation, Praat features and the envelope (``predictor.extract_*``) are C-heavy and
run in a :class:`~concurrent.futures.ProcessPoolExecutor` of ``forkserver`` processes (not
``fork``: the bridge's own threads and sockets must not be copied into workers), one per core by
default. The cheap SVR prediction and the per-agent speaker adaptation run in the main process,
because the adapter is per-agent state.

Bounds and policies:

- admission (:class:`~agent_bridge.buffers.AdmissionCounter`): at most ``max_queue_per_agent``
  utterances of one agent and ``max_queue_total`` in all are waiting or in analysis; one more is
  refused with an ``overloaded`` error event, never dropped silently;
- a worker that dies (segfault, OOM kill) breaks the pool: every utterance in flight in it gets a
  ``worker_crashed`` event and a fresh pool takes the next utterance;
- an analysis running past ``analysis_timeout_s`` gets a ``timeout`` event;
- on shutdown, utterances in flight get ``shutdown`` events and the workers are terminated.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import multiprocessing
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from agent_bridge import worker
from agent_bridge.buffers import AdmissionCounter
from agent_bridge.errors import InputRejected
from agent_bridge.mqtt_in import AnalyzeSamples, AnalyzeWav
from schemas import ERROR_CODES, Analysis

log = logging.getLogger("emomorph.executor")

Job = AnalyzeWav | AnalyzeSamples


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
        backend: module name of the predictor (``predictor``).
    """

    def __init__(
        self,
        *,
        workers: int,
        max_per_agent: int,
        max_total: int,
        timeout_s: float,
        adapt: bool = True,
        backend: str = "predictor",
    ) -> None:
        self.workers = workers
        self.timeout_s = timeout_s
        self.adapt = adapt
        self.backend = backend
        self.admission = AdmissionCounter(per_agent=max_per_agent, total=max_total)
        self._pool: ProcessPoolExecutor | None = None
        self._generation = 0
        self._inflight: set[Future[Any]] = set()
        self._predictor: ModuleType | None = None
        self._model: Any = None
        self._adapters: dict[str, Any] = {}
        self.crashes = 0
        self.closing = False

    @property
    def model_id(self) -> str:
        return str(getattr(self._model, "id", "unknown"))

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("forkserver")
        return ProcessPoolExecutor(
            self.workers, mp_context=ctx, initializer=worker.init_worker, initargs=(self.backend,)
        )

    async def start(self) -> None:
        """Load the model and start (and warm) the workers."""
        self._predictor = importlib.import_module(self.backend)
        # Reading the model file is blocking I/O: keep it off the event loop.
        self._model = await asyncio.to_thread(self._predictor.load_default_model)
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
        self._generation += 1
        self._pool = self._new_pool()
        log.warning("analysis worker died; pool replaced (%d crashes so far)", self.crashes)
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)

    def adapter_for(self, agent: str) -> Any:
        """The agent's speaker adapter (created on first use), or ``None`` without adaptation."""
        if not self.adapt or self._predictor is None:
            return None
        adapter = self._adapters.get(agent)
        if adapter is None:
            adapter = self._predictor.new_adapter(self._model)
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
        if self._pool is None or self._predictor is None:
            raise RuntimeError("AnalysisExecutor.start() was not called")  # a bug
        t0 = time.perf_counter()
        generation = self._generation
        name = f"{job.agent}/{job.utterance}"
        if isinstance(job, AnalyzeWav):
            fut = self._pool.submit(worker.extract_wav, self.backend, job.wav, name)
        else:
            fut = self._pool.submit(
                worker.extract_samples, self.backend, job.samples, job.sample_rate, job.spans, name
            )
        self._inflight.add(fut)
        try:
            result = await asyncio.wait_for(asyncio.wrap_future(fut), self.timeout_s)
        except BrokenProcessPool:
            if self.closing:
                raise InputRejected(
                    "shutdown",
                    job.agent,
                    job.utterance,
                    "the bridge stopped before this utterance was analysed",
                ) from None
            self._replace_pool(generation)
            raise InputRejected(
                "worker_crashed",
                job.agent,
                job.utterance,
                "an analysis worker died while analysing this utterance",
            ) from None
        except TimeoutError:
            raise InputRejected(
                "timeout",
                job.agent,
                job.utterance,
                f"analysis took longer than {self.timeout_s:g} s",
            ) from None
        except asyncio.CancelledError:
            fut.cancel()
            raise
        finally:
            self._inflight.discard(fut)
        if result[0] != "ok":
            code = result[1] if result[1] in ERROR_CODES else "bad_audio"
            raise InputRejected(code, job.agent, job.utterance, str(result[2]))
        errors = importlib.import_module(f"{self.backend}.errors")
        try:
            analysis = self._predictor.predict(
                result[1],
                agent=job.agent,
                utterance=job.utterance,
                model=self._model,
                adapter=self.adapter_for(job.agent),
            )
        except errors.PredictorError as exc:
            code = getattr(exc, "code", "bad_audio")
            raise InputRejected(
                code if code in ERROR_CODES else "bad_audio", job.agent, job.utterance, str(exc)
            ) from None
        if not isinstance(analysis, Analysis):
            raise TypeError(f"predict() returned {type(analysis).__name__}")  # a bug
        return Outcome(analysis, (time.perf_counter() - t0) * 1000.0)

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
