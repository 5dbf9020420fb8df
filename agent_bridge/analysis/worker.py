"""Code that runs inside the analysis processes (imported there by name, so keep it light).

Each function returns a plain result tuple rather than raising the predictor's errors: an
exception object crosses the process boundary only if it can be rebuilt from its arguments, and a
result tuple always can. ``("ok", extraction)`` or ``("error", code, message)``.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt

from agent_bridge.inputs.incremental import Look

_backend: ModuleType | None = None
#: Added to the workers' nice value (lower scheduling priority than the event loop).
WORKER_NICENESS = 10

WorkerResult = tuple[Any, ...]


def init_worker(backend: str) -> None:
    """Pool initializer: import the predictor once, before the first utterance arrives."""
    global _backend  # noqa: PLW0603 - one module per worker process, set once
    # Ctrl-C reaches the whole process group; the parent decides when workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Frames are real-time and analyses are batch work: on a busy machine the scheduler should
    # prefer the bridge's event loop over the workers.
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)
    # One BLAS thread per worker: the pool already uses every core.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _backend = importlib.import_module(backend)
    # Loading Praat on the first utterance would add about a second to its latency.
    warm_up = getattr(_backend, "warm_up", None)
    if callable(warm_up):
        warm_up()


def _module(backend: str) -> ModuleType:
    global _backend  # noqa: PLW0603
    if _backend is None or _backend.__name__ != backend:
        _backend = importlib.import_module(backend)
    return _backend


def _predictor_error(backend: str) -> type[Exception]:
    errors = importlib.import_module(f"{backend}.errors")
    cls: type[Exception] = errors.PredictorError
    return cls


def _error_code(exc: Exception) -> str:
    code = getattr(exc, "code", None)
    return code if isinstance(code, str) else "bad_audio"


def ping() -> int:
    """Returns this worker's pid (used to warm the pool and in tests)."""
    return os.getpid()


def extract_wav(backend: str, data: bytes, name: str, limits: Any = None) -> WorkerResult:
    """Decode and analyse a whole WAV (``predictor.extract_audio``)."""
    mod = _module(backend)
    try:
        return ("ok", mod.extract_audio(data, name=name, limits=limits))
    except _predictor_error(backend) as exc:
        return ("error", _error_code(exc), str(exc))


def extract_samples(
    backend: str,
    samples: npt.NDArray[np.float32],
    sample_rate: int,
    spans: tuple[tuple[float, float], ...] | None,
    name: str,
) -> WorkerResult:
    """Analyse assembled stream samples (``predictor.extract_samples``)."""
    mod = _module(backend)
    try:
        return (
            "ok",
            mod.extract_samples(
                samples, sample_rate, spans=list(spans) if spans else None, name=name
            ),
        )
    except _predictor_error(backend) as exc:
        return ("error", _error_code(exc), str(exc))


def look_at_stream(backend: str, look: Look) -> WorkerResult:
    """One look at a stream: ``predictor.scan_stream`` on the open part, or at the end
    ``predictor.finish_stream`` on the whole utterance."""
    mod = _module(backend)
    spans = list(look.spans) if look.spans is not None else None
    name = f"{look.agent}/{look.utterance}"
    try:
        if look.final:
            scan = mod.finish_stream(
                look.samples,
                look.sample_rate,
                resume_s=look.after_s,
                peak_db=look.peak_db,
                peak_amplitude=look.peak_amplitude,
                ahead=look.ahead,
                spans=spans,
                name=name,
            )
        else:
            scan = mod.scan_stream(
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
    except _predictor_error(backend) as exc:
        return ("error", _error_code(exc), str(exc))
    return ("ok", scan)
