"""The heavy half of the predictor: audio to sentence features and the voice envelope.

:func:`extract_audio` (encoded bytes) and :func:`extract_samples` (float samples, e.g. streamed
PCM) return an :class:`Extraction` of plain data, cheap to send between processes; the bridge runs
these in worker processes and calls :func:`predictor.predict` on the result in its main process.

Streamed audio is analysed while it arrives: :func:`scan_stream` looks at the part heard since
the last closed sentence and analyses the sentences that can no longer change (see
:func:`predictor.segment.closed_count`); :func:`finish_stream` does the rest when the stream ends
(the trailing sentence and the voice envelope of the whole utterance). Each sentence is analysed
with the same Praat settings, margins and features as in :func:`extract`; what differs from a
whole-utterance analysis is listed on :func:`scan_stream`.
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
from predictor.segment import clip_spans, closed_count, pause_split

#: A sentence needs this many voiced 10 ms pitch frames to be analysed (30 ms of voicing);
#: fewer is a breath, a click or noise, and has no F0 to measure.
MIN_VOICED_FRAMES = 3
#: Audio kept around the sentences for the Praat analyses, seconds (one 25 ms formant window
#: plus the pitch window at a 75 Hz floor, 40 ms, so frames at the edges are complete).
ANALYSIS_MARGIN_S = 0.05
#: Shortest stretch of stream audio worth a look, seconds: Praat's intensity analysis at a
#: 100 Hz minimum pitch needs a 64 ms window, and a sentence is longer than this anyway.
MIN_SCAN_S = 0.1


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


@dataclass(frozen=True)
class StreamScan:
    """What one look at the open part of a streamed utterance found.

    Attributes:
        extraction: the sentences that closed in this look, spans in seconds from the start of
            the utterance; ``duration`` is the audio heard so far; ``envelope_db`` is empty, except
            from :func:`finish_stream`, where it covers the whole utterance.
        resume_s: sentences starting before this are done; the next look starts here (the end of
            the last closed sentence, or the previous ``resume_s`` when none closed).
        peak_db: the loudest Praat intensity frame heard so far (``-inf`` before any); pass it to
            the next look.
        peak_amplitude: the loudest sample of the sentences analysed so far, with their margins
            (full scale 1.0; 0 before any); pass it to the next look.
    """

    extraction: Extraction
    resume_s: float
    peak_db: float
    peak_amplitude: float = 0.0


def _empty(duration: float, feature_set: str, envelope: npt.NDArray[np.float64]) -> Extraction:
    names = FEATURE_SETS[feature_set]
    return Extraction(duration, (), np.zeros((0, len(names))), feature_set, envelope, True)


def _scan(
    audio: Audio,
    *,
    offset_s: float,
    after_s: float,
    peak_db: float,
    peak_amplitude: float,
    final: bool,
    spans: Sequence[tuple[float, float]] | None,
    feature_set: str,
) -> StreamScan:
    import parselmouth

    if feature_set not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {feature_set!r}")
    heard = offset_s + audio.duration
    nothing = StreamScan(_empty(heard, feature_set, np.zeros(0)), after_s, peak_db, peak_amplitude)
    if audio.duration < MIN_SCAN_S:
        return nothing
    sound = parselmouth.Sound(
        audio.samples, sampling_frequency=audio.sample_rate, start_time=offset_s
    )
    intensity = intensity_contour(sound)
    t, db = intensity
    if len(t) == 0:
        return nothing
    peak = max(peak_db, float(np.max(db)))
    if spans is not None:
        closed = []
        for span in clip_spans(spans, heard):
            if span[0] < after_s - 1e-9:
                continue  # analysed in an earlier look
            if not final and span[1] + ANALYSIS_MARGIN_S > heard:
                break  # its end (and the margin after it) has not been heard yet
            closed.append(span)
    else:
        step = float(t[1] - t[0]) if len(t) > 1 else 0.008
        found = pause_split(t, db, step, reference_db=peak_db if peak_db > -np.inf else None)
        closed = list(found[: closed_count(found, heard, final=final)])
    if not closed:
        return StreamScan(nothing.extraction, after_s, peak, peak_amplitude)
    region = (
        max(offset_s, closed[0][0] - ANALYSIS_MARGIN_S),
        min(heard, closed[-1][1] + ANALYSIS_MARGIN_S),
    )
    # The whole-utterance analysis judges voicing against the loudest sample from its first to
    # its last sentence; the best a stream can do is the loudest of the sentences so far.
    lo = max(0, round((region[0] - offset_s) * audio.sample_rate))
    hi = round((region[1] - offset_s) * audio.sample_rate)
    amplitude = max(peak_amplitude, float(np.max(np.abs(audio.samples[lo:hi]), initial=0.0)))
    tracks = analyse(sound, intensity, region, feature_set, reference_peak=amplitude)
    kept: list[tuple[float, float]] = []
    rows: list[npt.NDArray[np.float64]] = []
    for span in closed:
        if voiced_frames(tracks, span) >= MIN_VOICED_FRAMES:
            kept.append(span)
            rows.append(sentence_features(tracks, span, feature_set))
    features = np.vstack(rows) if rows else np.zeros((0, len(FEATURE_SETS[feature_set])))
    extraction = Extraction(heard, tuple(kept), features, feature_set, np.zeros(0), not kept)
    return StreamScan(extraction, max(after_s, closed[-1][1]), peak, amplitude)


def scan_stream(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    offset_s: float,
    after_s: float | None = None,
    peak_db: float = -np.inf,
    peak_amplitude: float = 0.0,
    final: bool = False,
    spans: Sequence[tuple[float, float]] | None = None,
    name: str = "utterance",
    limits: AudioLimits | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> StreamScan:
    """Analyse the sentences of a stream's open part that can no longer change.

    Pass the samples heard from ``offset_s`` on (the previous look's ``resume_s``; with given
    ``spans`` :data:`ANALYSIS_MARGIN_S` earlier, so the next sentence has its margin) and the
    previous look's ``peak_db``. Without ``spans``, pauses split sentences as in :func:`extract`
    and a sentence closes once :data:`~predictor.segment.MIN_PAUSE_S` of silence or a later
    sentence follows it; with ``spans`` (given by the sender for the whole utterance), a span
    closes once its end plus the margin has been heard.

    Differences from :func:`extract` on the whole utterance, all at sentence edges:

    - the sounding threshold is relative to the loudest frame heard *so far*: a later, louder
      sentence does not trim or split an earlier one;
    - a fragment shorter than :data:`~predictor.segment.MIN_SENTENCE_S` that follows a closed
      sentence after a pause starts the next sentence (or is dropped when no speech follows),
      instead of merging back into the closed one;
    - each sentence's Praat tracks (pitch path, formants, MFCC) are computed on that sentence
      with its margins rather than on the stretch from the first to the last sentence, and
      pitch voicing is judged against the loudest sentence so far rather than the loudest of
      the utterance (see :func:`predictor.features.analyse`).

    Args:
        samples: float samples (full scale 1.0), ``(n,)`` or ``(n, ch)``, from ``offset_s`` on.
        sample_rate: Hz.
        offset_s: where ``samples`` start in the utterance, seconds.
        after_s: sentences starting before this were analysed already (default ``offset_s``).
        peak_db: the previous look's :attr:`StreamScan.peak_db`.
        peak_amplitude: the previous look's :attr:`StreamScan.peak_amplitude`.
        final: the stream has ended: every sentence left is closed.
        spans: sentence spans the sender gave for the utterance, seconds.
        name: named in errors.
        limits: security limits (default :data:`predictor.audio.DEFAULT_LIMITS`).
        feature_set: feature order to compute.

    Raises:
        BadAudioError: unusable samples (NaN, a rate outside 8-48 kHz, ...).
        AudioLimitError: over a limit.
    """
    audio = prepare_samples(samples, sample_rate, name=name, limits=limits or DEFAULT_LIMITS)
    after = offset_s if after_s is None else after_s
    return _scan(
        audio,
        offset_s=offset_s,
        after_s=after,
        peak_db=peak_db,
        peak_amplitude=peak_amplitude,
        final=final,
        spans=spans,
        feature_set=feature_set,
    )


def finish_stream(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    resume_s: float = 0.0,
    peak_db: float = -np.inf,
    peak_amplitude: float = 0.0,
    spans: Sequence[tuple[float, float]] | None = None,
    name: str = "utterance",
    limits: AudioLimits | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> StreamScan:
    """The end of a streamed utterance: its trailing sentences and its voice envelope.

    Args:
        samples: the whole utterance (float, full scale 1.0).
        sample_rate: Hz.
        resume_s: the last :func:`scan_stream` look's ``resume_s`` (0 when there was none).
        peak_db: the last look's ``peak_db``.
        peak_amplitude: the last look's ``peak_amplitude``.
        spans: as for :func:`scan_stream`.
        name: named in errors.
        limits: security limits, checked on the whole utterance.
        feature_set: feature order to compute.

    Returns:
        the sentences after ``resume_s``, with ``duration`` and ``envelope_db`` of the whole
        utterance.

    Raises:
        BadAudioError: unusable samples.
        AudioLimitError: over a limit.
    """
    audio = prepare_samples(samples, sample_rate, name=name, limits=limits or DEFAULT_LIMITS)
    envelope = voice_envelope_db(audio.samples, audio.sample_rate)
    start_s = resume_s if spans is None else max(0.0, resume_s - ANALYSIS_MARGIN_S)
    first = min(len(audio.samples), max(0, round(start_s * audio.sample_rate)))
    tail = Audio(audio.samples[first:], audio.sample_rate, audio.source_rate)
    scan = _scan(
        tail,
        offset_s=first / audio.sample_rate,
        after_s=resume_s,
        peak_db=peak_db,
        peak_amplitude=peak_amplitude,
        final=True,
        spans=spans,
        feature_set=feature_set,
    )
    whole = Extraction(
        audio.duration,
        scan.extraction.spans,
        scan.extraction.features,
        feature_set,
        envelope,
        scan.extraction.no_speech,
    )
    return StreamScan(whole, scan.resume_s, scan.peak_db, scan.peak_amplitude)
