"""The heavy half of the predictor: audio to sentence features and the voice envelope.

:func:`extract_audio` (encoded bytes) and :func:`extract_samples` (float samples, e.g. streamed
PCM) return an :class:`Extraction` of plain data, cheap to send between processes; the bridge runs
these in worker processes and calls :func:`predictor.predict` on the result in its main process.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from predictor.audio import DEFAULT_LIMITS, Audio, AudioLimits, decode_audio, prepare_samples
from predictor.envelope import voice_envelope_db
from predictor.features import (
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    analyse,
    intensity_contour,
    sentence_features,
    voiced_frames,
)
from predictor.segment import clip_spans, pause_split

#: A sentence needs this many voiced 10 ms pitch frames to be analysed (30 ms of voicing);
#: fewer is a breath, a click or noise, and has no F0 to measure.
MIN_VOICED_FRAMES = 3
#: Audio kept around the sentences for the Praat analyses, seconds (one 25 ms formant window
#: plus the pitch window at a 75 Hz floor, 40 ms, so frames at the edges are complete).
ANALYSIS_MARGIN_S = 0.05


@dataclass(frozen=True)
class Extraction:
    """Features of one utterance, plain data.

    Attributes:
        duration: seconds of audio.
        spans: the analysed sentences, ``(start, end)`` in seconds, in time order.
        features: ``(len(spans), n_features)`` float64, finite.
        feature_set: the name of the feature order (see :data:`predictor.features.FEATURE_SETS`).
        envelope_db: voice RMS level at 100 Hz (:func:`predictor.envelope.voice_envelope_db`).
        no_speech: true when no sentence with speech was found (then ``spans`` is empty).
    """

    duration: float
    spans: tuple[tuple[float, float], ...]
    features: npt.NDArray[np.float64]
    feature_set: str
    envelope_db: npt.NDArray[np.float64]
    no_speech: bool

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the columns of :attr:`features`."""
        return FEATURE_SETS[self.feature_set]


def find_sentences(audio: Audio) -> tuple[tuple[float, float], ...]:
    """Pause-split sentence spans of decoded audio (no features)."""
    import parselmouth

    sound = parselmouth.Sound(audio.samples, sampling_frequency=audio.sample_rate)
    t, db = intensity_contour(sound)
    return pause_split(t, db, float(t[1] - t[0]) if len(t) > 1 else 0.008)


def extract(
    audio: Audio,
    *,
    spans: Sequence[tuple[float, float]] | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> Extraction:
    """Sentences and features of decoded audio (see :func:`extract_audio`)."""
    import parselmouth

    if feature_set not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {feature_set!r}")
    names = FEATURE_SETS[feature_set]
    envelope = voice_envelope_db(audio.samples, audio.sample_rate)
    sound = parselmouth.Sound(audio.samples, sampling_frequency=audio.sample_rate)
    intensity = intensity_contour(sound)
    if spans is not None:
        found = clip_spans(spans, audio.duration)
    else:
        t, db = intensity
        step = float(t[1] - t[0]) if len(t) > 1 else 0.008
        found = pause_split(t, db, step)
    kept: list[tuple[float, float]] = []
    rows: list[npt.NDArray[np.float64]] = []
    if found:
        region = (
            max(0.0, found[0][0] - ANALYSIS_MARGIN_S),
            min(audio.duration, found[-1][1] + ANALYSIS_MARGIN_S),
        )
        tracks = analyse(sound, intensity, region, feature_set)
        for span in found:
            if voiced_frames(tracks, span) >= MIN_VOICED_FRAMES:
                kept.append(span)
                rows.append(sentence_features(tracks, span, feature_set))
    features = np.vstack(rows) if rows else np.zeros((0, len(names)))
    return Extraction(
        audio.duration, tuple(kept), features, feature_set, envelope, no_speech=not kept
    )


def extract_audio(
    data: bytes,
    *,
    spans: Sequence[tuple[float, float]] | None = None,
    limits: AudioLimits | None = None,
    name: str = "utterance",
    feature_set: str = DEFAULT_FEATURE_SET,
) -> Extraction:
    """Decode encoded audio (WAV, FLAC, ...), find its sentences, compute their features.

    Args:
        data: the encoded file.
        spans: sentence spans in seconds when the sender knows them; else pauses split sentences.
        limits: security limits (default :data:`predictor.audio.DEFAULT_LIMITS`).
        name: the file or utterance named in errors.
        feature_set: feature order to compute (``extended`` serves every model).

    Raises:
        BadAudioError: not decodable audio, or unusable samples.
        AudioLimitError: over a limit.
    """
    audio = decode_audio(data, name=name, limits=limits or DEFAULT_LIMITS)
    return extract(audio, spans=spans, feature_set=feature_set)


def extract_samples(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    spans: Sequence[tuple[float, float]] | None = None,
    name: str = "utterance",
    limits: AudioLimits | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> Extraction:
    """As :func:`extract_audio` for float samples (full scale 1.0), ``(n,)`` or ``(n, ch)``.

    Raises:
        BadAudioError: no samples, NaN/inf, a rate outside 8-48 kHz.
        AudioLimitError: over a limit.
    """
    audio = prepare_samples(samples, sample_rate, name=name, limits=limits or DEFAULT_LIMITS)
    return extract(audio, spans=spans, feature_set=feature_set)
