"""Code that runs inside the analysis processes (keep it light: it is imported there).

The pool's initializer builds this process's :class:`~agent_bridge.analysis.backend.Predictor`
from the factory it was given. Each function returns its value or a :class:`Failed` rather than
raising the predictor's errors: an exception object crosses the process boundary only if it can
be rebuilt from its arguments, and a small frozen dataclass always can.
"""

from __future__ import annotations

import contextlib
import os
import signal
from dataclasses import dataclass

from agent_bridge.analysis.backend import Predictor, PredictorFactory, Samples, Spans
from agent_bridge.inputs.incremental import Look
from predictor import Extraction, PredictorError, StreamScan

_predictor: Predictor | None = None
#: Added to the workers' nice value (lower scheduling priority than the event loop).
WORKER_NICENESS = 10


@dataclass(frozen=True)
class Failed:
    """The predictor refused the input: ``code`` (of :data:`schemas.ERROR_CODES`) and why."""

    code: str
    message: str


def init_worker(factory: PredictorFactory) -> None:
    """Pool initializer: build the predictor once, before the first utterance arrives."""
    global _predictor  # noqa: PLW0603 - one predictor per worker process, set once
    # Ctrl-C reaches the whole process group; the parent decides when workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Frames are real-time and analyses are batch work: on a busy machine the scheduler should
    # prefer the bridge's event loop over the workers.
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)
    # One BLAS thread per worker: the pool already uses every core.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _predictor = factory()
    # Loading Praat on the first utterance would add about a second to its latency.
    _predictor.warm_up()


def _loaded() -> Predictor:
    if _predictor is None:
        raise RuntimeError("init_worker() did not run in this process")  # a bug
    return _predictor


def _failed(exc: PredictorError) -> Failed:
    return Failed(exc.code, str(exc))


def ping() -> int:
    """Returns this worker's pid (used to warm the pool and in tests)."""
    return os.getpid()


def extract_wav(data: bytes, name: str) -> Extraction | Failed:
    """Decode and analyse a whole WAV."""
    try:
        return _loaded().extract_audio(data, name=name)
    except PredictorError as exc:
        return _failed(exc)


def extract_samples(
    samples: Samples, sample_rate: int, spans: Spans | None, name: str
) -> Extraction | Failed:
    """Analyse assembled stream samples."""
    try:
        return _loaded().extract_samples(
            samples, sample_rate, spans=list(spans) if spans else None, name=name
        )
    except PredictorError as exc:
        return _failed(exc)


def look_at_stream(look: Look) -> StreamScan | Failed:
    """One look at a stream: ``scan_stream`` on the open part, or at the end ``finish_stream``
    on the whole utterance."""
    backend = _loaded()
    spans = list(look.spans) if look.spans is not None else None
    name = f"{look.agent}/{look.utterance}"
    try:
        if look.final:
            return backend.finish_stream(
                look.samples,
                look.sample_rate,
                resume_s=look.after_s,
                peak_db=look.peak_db,
                peak_amplitude=look.peak_amplitude,
                ahead=look.ahead,
                spans=spans,
                name=name,
            )
        return backend.scan_stream(
            look.samples,
            look.sample_rate,
            offset_s=look.offset_s,
            after_s=look.after_s,
            peak_db=look.peak_db,
            peak_amplitude=look.peak_amplitude,
            ahead=look.ahead,
            spans=spans,
            name=name,
        )
    except PredictorError as exc:
        return _failed(exc)
