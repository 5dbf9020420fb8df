"""The predictor, except that analysing an utterance named ``…/poison`` really crashes the worker
process (SIGSEGV), as a Praat bug on one input would. For the crash-attribution tests only."""

from __future__ import annotations

import os
import signal
from typing import Any

import predictor
from predictor import finish_stream, load_default_model, new_adapter, predict, scan_stream, warm_up

POISON = "/poison"

__all__ = [
    "extract_audio",
    "extract_samples",
    "finish_stream",
    "load_default_model",
    "new_adapter",
    "predict",
    "scan_stream",
    "warm_up",
]


def _maybe_crash(name: str) -> None:
    if name.endswith(POISON):
        os.kill(os.getpid(), signal.SIGSEGV)


def extract_audio(data: bytes, *, name: str = "utterance", **kwargs: Any) -> Any:
    """``predictor.extract_audio``, or a segfault for the poison utterance."""
    _maybe_crash(name)
    return predictor.extract_audio(data, name=name, **kwargs)


def extract_samples(
    samples: Any, sample_rate: int, *, name: str = "utterance", **kwargs: Any
) -> Any:
    """``predictor.extract_samples``, or a segfault for the poison utterance."""
    _maybe_crash(name)
    return predictor.extract_samples(samples, sample_rate, name=name, **kwargs)
