"""The predictor as the bridge uses it: one :class:`Predictor` protocol and the shipped default.

The analysis executor (bridge process) and its workers (pool processes) call the predictor only
through this protocol; swapping the model means one class that meets it, passed to
:class:`~agent_bridge.analysis.executor.AnalysisExecutor` (and to the ``Bridge``) as
``predictor=``.

Rules this file keeps:

- the audio half (:meth:`~Predictor.warm_up`, ``extract_*``, ``scan_stream``, ``finish_stream``)
  runs in worker processes; the model half (:meth:`~Predictor.load`, ``model_id``,
  ``new_adapter``, ``predict``) runs in the bridge's process, because speaker adapters are
  per-agent state there;
- bad input raises :class:`predictor.PredictorError` (its ``code`` becomes the error event's);
  anything else raised is a bug;
- a :data:`PredictorFactory` (a class, or a module-level function) builds one predictor per
  process; it reaches forkserver workers by reference, never as a module name in a string.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Protocol

import numpy as np
import numpy.typing as npt

import predictor
from predictor import Ahead, Extraction, Model, SpeakerAdapter, StreamScan
from predictor.audio import DEFAULT_LIMITS, decode_audio, prepare_samples
from predictor.extract import extract
from predictor.visemes import VisemeStream, load_default_viseme_model, viseme_track
from schemas import Analysis

Spans = Sequence[tuple[float, float]]
Samples = npt.NDArray[np.float32]


class Predictor(Protocol):
    """Speech to sentence magnitudes, in two halves (see the module rules)."""

    def warm_up(self) -> None:
        """Load what the first utterance would otherwise wait for (worker start)."""

    def extract_audio(self, data: bytes, *, name: str) -> Extraction:
        """Decode an encoded file (WAV, …) and compute its sentences' features."""

    def extract_samples(
        self, samples: Samples, sample_rate: int, *, spans: Spans | None, name: str
    ) -> Extraction:
        """The same for mono float samples (full scale 1.0)."""

    def scan_stream(
        self,
        samples: Samples,
        sample_rate: int,
        *,
        offset_s: float,
        after_s: float,
        peak_db: float,
        peak_amplitude: float,
        ahead: Ahead | None,
        spans: Spans | None,
        name: str,
    ) -> StreamScan:
        """One look at the open part of a stream (``predictor.scan_stream``)."""

    def finish_stream(
        self,
        samples: Samples,
        sample_rate: int,
        *,
        resume_s: float,
        peak_db: float,
        peak_amplitude: float,
        ahead: Ahead | None,
        spans: Spans | None,
        name: str,
    ) -> StreamScan:
        """The last look, on the whole streamed utterance (``predictor.finish_stream``)."""

    def load(self) -> None:
        """Read the model (blocking file I/O); call before the model half."""

    @property
    def model_id(self) -> str:
        """The loaded model's id (``unknown`` before :meth:`load`)."""

    def new_adapter(self) -> SpeakerAdapter:
        """An empty speaker adapter for the loaded model."""

    def predict(
        self, extraction: Extraction, *, agent: str, utterance: str, adapter: SpeakerAdapter | None
    ) -> Analysis:
        """Magnitudes of an extraction's sentences; updates ``adapter`` with them."""


PredictorFactory = Callable[[], Predictor]


class ShippedPredictor:
    """The :mod:`predictor` package with its shipped model (``predictor.load_default_model``).

    Each whole extraction (a file, or a stream's finish) also carries the utterance's viseme
    track (:func:`predictor.visemes.viseme_track`, about 0.01 of real time on one core beside
    the Praat analysis), so the analysis message animates lips on every bridge alike.
    """

    def __init__(self) -> None:
        self._model: Model | None = None

    def warm_up(self) -> None:
        predictor.warm_up()

    def extract_audio(self, data: bytes, *, name: str) -> Extraction:
        audio = decode_audio(data, name=name, limits=DEFAULT_LIMITS)
        return replace(extract(audio), visemes=viseme_track(audio.samples))

    def extract_samples(
        self, samples: Samples, sample_rate: int, *, spans: Spans | None, name: str
    ) -> Extraction:
        audio = prepare_samples(samples, sample_rate, name=name, limits=DEFAULT_LIMITS)
        return replace(extract(audio, spans=spans), visemes=viseme_track(audio.samples))

    def scan_stream(
        self,
        samples: Samples,
        sample_rate: int,
        *,
        offset_s: float,
        after_s: float,
        peak_db: float,
        peak_amplitude: float,
        ahead: Ahead | None,
        spans: Spans | None,
        name: str,
    ) -> StreamScan:
        return predictor.scan_stream(
            samples,
            sample_rate,
            offset_s=offset_s,
            after_s=after_s,
            peak_db=peak_db,
            peak_amplitude=peak_amplitude,
            ahead=ahead,
            spans=spans,
            name=name,
        )

    def finish_stream(
        self,
        samples: Samples,
        sample_rate: int,
        *,
        resume_s: float,
        peak_db: float,
        peak_amplitude: float,
        ahead: Ahead | None,
        spans: Spans | None,
        name: str,
    ) -> StreamScan:
        scan = predictor.finish_stream(
            samples,
            sample_rate,
            resume_s=resume_s,
            peak_db=peak_db,
            peak_amplitude=peak_amplitude,
            ahead=ahead,
            spans=spans,
            name=name,
        )
        # The whole utterance, checked and resampled by finish_stream already (so no error here).
        audio = prepare_samples(samples, sample_rate, name=name, limits=DEFAULT_LIMITS)
        whole = replace(scan.extraction, visemes=viseme_track(audio.samples))
        return replace(scan, extraction=whole)

    def load(self) -> None:
        self._model = predictor.load_default_model()

    @property
    def model_id(self) -> str:
        return "unknown" if self._model is None else self._model.id

    def _loaded(self) -> Model:
        if self._model is None:
            raise RuntimeError("ShippedPredictor.load() was not called")  # a bug
        return self._model

    def new_adapter(self) -> SpeakerAdapter:
        return predictor.new_adapter(self._loaded())

    def predict(
        self, extraction: Extraction, *, agent: str, utterance: str, adapter: SpeakerAdapter | None
    ) -> Analysis:
        return predictor.predict(
            extraction, agent=agent, utterance=utterance, model=self._loaded(), adapter=adapter
        )


def shipped_viseme_stream(sample_rate: int) -> VisemeStream:
    """A streamed utterance's viseme state with the shipped viseme model, at the stream's rate
    (a :data:`agent_bridge.core.stream.VisemeFactory`; it runs in the bridge's process, the
    model read on the first call)."""
    return VisemeStream(load_default_viseme_model(), sample_rate)
