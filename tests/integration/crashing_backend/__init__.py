"""The shipped predictor, except that analysing an utterance named ``…/poison`` really crashes
the worker process (SIGSEGV), as a Praat bug on one input would, and one named ``…/stuck``
never ends (as an analysis on a starved machine, seen from its deadline). For the crash and
timeout tests only."""

from __future__ import annotations

import os
import signal
import time

from agent_bridge.analysis.backend import Samples, ShippedPredictor, Spans
from predictor import Extraction

POISON = "/poison"
STUCK = "/stuck"
#: How long a stuck analysis sleeps: longer than any test waits.
STUCK_S = 600.0


def _maybe_crash(name: str) -> None:
    if name.endswith(POISON):
        os.kill(os.getpid(), signal.SIGSEGV)
    if name.endswith(STUCK):
        time.sleep(STUCK_S)


class CrashingPredictor(ShippedPredictor):
    """:class:`ShippedPredictor` that segfaults on the poison utterance, hangs on the stuck one."""

    def extract_audio(self, data: bytes, *, name: str) -> Extraction:
        _maybe_crash(name)
        return super().extract_audio(data, name=name)

    def extract_samples(
        self, samples: Samples, sample_rate: int, *, spans: Spans | None, name: str
    ) -> Extraction:
        _maybe_crash(name)
        return super().extract_samples(samples, sample_rate, spans=spans, name=name)
