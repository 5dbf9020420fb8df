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
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.audio import DEFAULT_LIMITS, Audio, AudioLimits, decode_audio, prepare_samples
from predictor.envelope import voice_envelope_db
from predictor.features import (
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    INTENSITY_MIN_PITCH_HZ,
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
        visemes: the viseme weights ``(frames, 15)`` at 100 Hz (:func:`predictor.visemes.
            viseme_track`) when the caller computed them, else ``None``.
    """

    duration: float
    spans: tuple[tuple[float, float], ...]
    features: npt.NDArray[np.float64]
    feature_set: str
    envelope_db: npt.NDArray[np.float64]
    no_speech: bool
    visemes: npt.NDArray[np.float64] | None = None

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


#: An open sentence followed by this much silence is analysed ahead (seconds): if it is still
#: the same when it closes or the stream ends, that work is done. It is the analysis margin, so
#: the features of the early analysis are exactly those of the late one.
AHEAD_AFTER_S = ANALYSIS_MARGIN_S


@dataclass(frozen=True)
class Ahead:
    """An open sentence analysed ahead of its closing.

    Attributes:
        span: the sentence as found, seconds from the start of the utterance.
        features: its feature row, or ``None`` when it has too little voicing to be analysed.
    """

    span: tuple[float, float]
    features: npt.NDArray[np.float64] | None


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
        ahead: the open sentence, analysed ahead once :data:`AHEAD_AFTER_S` of silence follows
            it, or ``None``; pass it to the next look, which reuses it if the sentence is unchanged.
    """

    extraction: Extraction
    resume_s: float
    peak_db: float
    peak_amplitude: float = 0.0
    ahead: Ahead | None = None


def _on_frame_grid(samples: npt.NDArray[np.float64], rate: int, offset_s: float) -> Any:
    """The samples as a Sound whose length puts Praat's intensity frames on a grid fixed to its
    start: Praat centres its frames in the sound, so two looks from the same start with
    different lengths would otherwise find an unchanged sentence a few milliseconds apart."""
    import parselmouth

    # Praat's To Intensity: window 6.4 / minimum pitch, step 0.8 / minimum pitch (64 and 8 ms).
    window = round(6.4 / INTENSITY_MIN_PITCH_HZ * rate)
    step = round(0.8 / INTENSITY_MIN_PITCH_HZ * rate)
    # Two samples over a whole number of steps, so rounding never drops a frame.
    frames = max(0, (len(samples) - window - 2) // step)
    n = min(len(samples), window + frames * step + 2)
    return parselmouth.Sound(samples[:n], sampling_frequency=rate, start_time=offset_s)


def _same_span(a: tuple[float, float], b: tuple[float, float]) -> bool:
    # Found on the same frames, so equal up to float rounding of the frame times.
    return abs(a[0] - b[0]) < 1e-6 and abs(a[1] - b[1]) < 1e-6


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
    ahead: Ahead | None = None,
) -> StreamScan:
    import parselmouth

    if feature_set not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {feature_set!r}")
    heard = offset_s + audio.duration
    nothing = StreamScan(
        _empty(heard, feature_set, np.zeros(0)), after_s, peak_db, peak_amplitude, ahead
    )
    if audio.duration < MIN_SCAN_S:
        return nothing
    sound = parselmouth.Sound(
        audio.samples, sampling_frequency=audio.sample_rate, start_time=offset_s
    )
    intensity = intensity_contour(_on_frame_grid(audio.samples, audio.sample_rate, offset_s))
    t, db = intensity
    if len(t) == 0:
        return nothing
    peak = max(peak_db, float(np.max(db)))
    still_open: tuple[float, float] | None = None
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
        n = closed_count(found, heard, final=final)
        closed = list(found[:n])
        if n < len(found) and heard - found[n][1] >= AHEAD_AFTER_S:
            still_open = found[n]

    def analysed(spans_here: list[tuple[float, float]]) -> tuple[list[Ahead], float]:
        """Features of consecutive spans (``None`` where too little voicing), and the
        reference amplitude used."""
        region = (
            max(offset_s, spans_here[0][0] - ANALYSIS_MARGIN_S),
            min(heard, spans_here[-1][1] + ANALYSIS_MARGIN_S),
        )
        # The whole-utterance analysis judges voicing against the loudest sample from its
        # first to its last sentence; the best a stream can do is the loudest so far.
        lo = max(0, round((region[0] - offset_s) * audio.sample_rate))
        hi = round((region[1] - offset_s) * audio.sample_rate)
        amp = max(peak_amplitude, float(np.max(np.abs(audio.samples[lo:hi]), initial=0.0)))
        if ahead is not None and len(spans_here) == 1 and _same_span(spans_here[0], ahead.span):
            return [ahead], amp  # analysed ahead, on the very same audio
        tracks = analyse(sound, intensity, region, feature_set, reference_peak=amp)
        out = []
        for span in spans_here:
            row = None
            if voiced_frames(tracks, span) >= MIN_VOICED_FRAMES:
                row = sentence_features(tracks, span, feature_set)
            out.append(Ahead(span, row))
        return out, amp

    amplitude = peak_amplitude
    kept: list[tuple[float, float]] = []
    rows: list[npt.NDArray[np.float64]] = []
    if closed:
        results, amplitude = analysed(closed)
        for result in results:
            if result.features is not None:
                kept.append(result.span)
                rows.append(result.features)
    next_ahead = None
    if still_open is not None:
        next_ahead = analysed([still_open])[0][0]
    features = np.vstack(rows) if rows else np.zeros((0, len(FEATURE_SETS[feature_set])))
    extraction = Extraction(heard, tuple(kept), features, feature_set, np.zeros(0), not kept)
    resume = max(after_s, closed[-1][1]) if closed else after_s
    return StreamScan(extraction, resume, peak, amplitude, next_ahead)


def scan_stream(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    offset_s: float,
    after_s: float | None = None,
    peak_db: float = -np.inf,
    peak_amplitude: float = 0.0,
    ahead: Ahead | None = None,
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

    Once :data:`AHEAD_AFTER_S` of silence follows the open sentence, it is analysed ahead
    (:attr:`StreamScan.ahead`); a later look or :func:`finish_stream` that finds it unchanged
    reuses those features, so the end of a stream seldom waits for a whole sentence's analysis.
    A sentence that then grows (a pause within it) was analysed once for nothing.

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
        ahead: the previous look's :attr:`StreamScan.ahead`.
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
        ahead=ahead,
    )


def finish_stream(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    resume_s: float = 0.0,
    peak_db: float = -np.inf,
    peak_amplitude: float = 0.0,
    ahead: Ahead | None = None,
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
        ahead: the last look's ``ahead``: when the trailing sentence is unchanged since, its
            features are not computed again (the end then costs the envelope and a look at
            the intensity).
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
    # Floored like the looks' starts (a sample frame), so an unchanged sentence is found again
    # on the same intensity frames and its features analysed ahead are reused.
    first = min(len(audio.samples), max(0, int(start_s * audio.sample_rate)))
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
        ahead=ahead,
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


def warm_up() -> None:
    """Import Praat and scipy and run every analysis once on a short tone, so the first real
    utterance of a fresh process does not pay for loading them (about a second)."""
    t = np.arange(int(0.6 * 16_000)) / 16_000
    tone = 0.3 * np.sin(2 * np.pi * 150 * t) * (t > 0.05) * (t < 0.55)
    extract_samples(tone, 16_000, name="warm-up")
