"""Sentences: the spans of an utterance that the features are computed on.

Given spans (the dialogue system knows its sentences) are used as they are, clipped to the audio.
Otherwise the utterance is split on pauses, the way Praat's ``Sound: To TextGrid (silences)``
does it: a frame is *sounding* when its intensity is within :data:`SILENCE_THRESHOLD_DB` of the
utterance's loudest frame (Praat's default -25 dB), silent runs of at least ``min_pause_s``
(default 0.3 s, the issue's minimum pause) split sentences, leading and trailing silence is trimmed,
and sounding fragments shorter than ``min_sentence_s`` are merged into the nearest sentence.

Streamed audio (:func:`closed_count`): a sentence found on the audio heard so far is *closed*,
its span final, once a later sentence has begun or ``min_pause_s`` of silence follows it; the
threshold is then relative to the loudest frame heard so far (``reference_db``).

Pure numpy on an intensity contour; computing that contour (Praat) is the caller's job.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

#: Sounding = within this many dB of the loudest frame (Praat ``To TextGrid (silences)`` default).
SILENCE_THRESHOLD_DB = -25.0
#: Below this Praat intensity (dB re 2e-5 Pa, full-scale sine ~ 91 dB) nothing counts as speech:
#: -56 dB re full scale, under the noise floor of a quiet room recorded at a normal gain.
ABSOLUTE_FLOOR_DB = 35.0
#: Shortest pause that splits two sentences, seconds (the issue's default).
MIN_PAUSE_S = 0.3
#: Fragments shorter than this are merged into their nearest neighbour, seconds.
MIN_SENTENCE_S = 0.3
#: Less sounding audio than this in total is not speech, seconds.
MIN_SPEECH_S = 0.25

Span = tuple[float, float]


def clip_spans(spans: Sequence[tuple[float, float]], duration: float) -> tuple[Span, ...]:
    """Given spans clipped to ``[0, duration]``, in time order, empty ones dropped."""
    out = []
    for start, end in sorted((float(a), float(b)) for a, b in spans):
        a, b = max(0.0, start), min(duration, end)
        if b > a:
            out.append((a, b))
    return tuple(out)


def pause_split(
    times: npt.NDArray[np.float64],
    intensity_db: npt.NDArray[np.float64],
    frame_s: float,
    *,
    min_pause_s: float = MIN_PAUSE_S,
    min_sentence_s: float = MIN_SENTENCE_S,
    threshold_db: float = SILENCE_THRESHOLD_DB,
    floor_db: float = ABSOLUTE_FLOOR_DB,
    reference_db: float | None = None,
) -> tuple[Span, ...]:
    """Split an utterance into sentences from its intensity contour.

    Args:
        times: frame centres, seconds, increasing.
        intensity_db: Praat intensity per frame (-300 dB for digital silence).
        frame_s: frame step, seconds.
        min_pause_s: shortest silent run that separates two sentences.
        min_sentence_s: fragments shorter than this merge into the nearest sentence.
        threshold_db: sounding threshold relative to the loudest frame.
        floor_db: absolute floor below which no frame is sounding.
        reference_db: the loudest frame when the contour covers only part of the utterance
            (the part before it was louder); the threshold is relative to the larger of this
            and the contour's own maximum.

    Returns:
        Sentence spans in seconds; empty when there is no speech (all silence, or less than
        :data:`MIN_SPEECH_S` sounding).
    """
    if len(times) == 0:
        return ()
    peak = float(np.max(intensity_db))
    if reference_db is not None:
        peak = max(peak, reference_db)
    threshold = max(peak + threshold_db, floor_db)
    sounding = intensity_db >= threshold
    if not sounding.any():
        return ()
    # Runs of sounding frames as [first, last] frame indices.
    edges = np.diff(np.concatenate(([0], sounding.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    half = frame_s / 2
    runs = [[times[a] - half, times[b] + half] for a, b in zip(starts, ends, strict=True)]
    # Close pauses shorter than the minimum pause.
    merged = [runs[0]]
    for a, b in runs[1:]:
        if a - merged[-1][1] < min_pause_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    # Merge short fragments into the nearer neighbour (by gap), repeatedly.
    while len(merged) > 1:
        lengths = [b - a for a, b in merged]
        i = int(np.argmin(lengths))
        if lengths[i] >= min_sentence_s:
            break
        gap_left = merged[i][0] - merged[i - 1][1] if i > 0 else np.inf
        gap_right = merged[i + 1][0] - merged[i][1] if i + 1 < len(merged) else np.inf
        j = i - 1 if gap_left <= gap_right else i + 1
        lo, hi = min(i, j), max(i, j)
        merged[lo] = [merged[lo][0], merged[hi][1]]
        del merged[hi]
    total = sum(b - a for a, b in merged)
    if total < MIN_SPEECH_S:
        return ()
    t0, t1 = float(times[0] - half), float(times[-1] + half)
    return tuple((max(t0, float(a)), min(t1, float(b))) for a, b in merged)


def closed_count(
    spans: Sequence[Span], heard_s: float, *, final: bool, min_pause_s: float = MIN_PAUSE_S
) -> int:
    """How many of the leading ``spans`` found on the audio heard so far are final.

    Every span but the last is followed by a pause of at least ``min_pause_s`` (or it would have
    been merged) and stays as it is; the last one may still grow, unless ``min_pause_s`` of
    silence already follows it or the stream has ended (``final``).

    Args:
        spans: :func:`pause_split` of the audio heard so far, in time order.
        heard_s: end of the audio heard so far, seconds (same clock as ``spans``).
        final: the stream has ended.
        min_pause_s: the pause that closes a sentence.
    """
    if final or not spans:
        return len(spans)
    return len(spans) if heard_s - spans[-1][1] >= min_pause_s else len(spans) - 1
