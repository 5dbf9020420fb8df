"""Sentence-by-sentence analysis of a stream (``scan_stream`` + ``finish_stream``) against the
whole-utterance analysis of the same real RAVDESS speech."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictor import extract_samples, finish_stream, load_default_model, predict, scan_stream
from predictor.audio import read_audio

pytestmark = pytest.mark.data

RATE = 16_000


def joined(ravdess: Path, names: list[str], tail_s: float) -> np.ndarray:
    """RAVDESS files of Actor_02 trimmed to their speech, 0.5 s apart, ``tail_s`` after."""
    parts = []
    for name in names:
        path = ravdess / "Actor_02" / name
        x = read_audio(path).samples
        a, b = extract_samples(x, RATE).spans[0][0], extract_samples(x, RATE).spans[-1][1]
        parts += [x[int((a - 0.1) * RATE) : int((b + 0.1) * RATE)], np.zeros(int(0.5 * RATE))]
    return np.concatenate([*parts[:-1], np.zeros(int(tail_s * RATE))])


def streamed(x: np.ndarray, look_every: int = 1600) -> tuple[list, list, int]:
    """Looks every 0.1 s as the bridge takes them; returns the extractions, the sentences found
    before the end, and how many sentences the end had to analyse from scratch."""
    resume, peak, amp, ahead = 0.0, -np.inf, 0.0, None
    extractions, before_end = [], []
    for heard in range(3 * look_every, len(x) + 1, look_every):
        first = int(resume * RATE)
        scan = scan_stream(
            x[first:heard],
            RATE,
            offset_s=first / RATE,
            after_s=resume,
            peak_db=peak,
            peak_amplitude=amp,
            ahead=ahead,
        )
        resume, peak, amp, ahead = scan.resume_s, scan.peak_db, scan.peak_amplitude, scan.ahead
        extractions.append(scan.extraction)
        before_end += scan.extraction.spans
    last = finish_stream(x, RATE, resume_s=resume, peak_db=peak, peak_amplitude=amp, ahead=ahead)
    extractions.append(last.extraction)
    reused = ahead is not None and len(last.extraction.spans) == 1
    return extractions, before_end, 0 if reused else len(last.extraction.spans)


def test_streamed_sentences_match_the_whole_utterance(ravdess: Path) -> None:
    """Three sentences, loudest first: the same spans (within 0.1 s) and magnitudes (within 0.1)
    as the whole analysis; the first two close before the end, and the end computes no
    sentence (the last one closed too, or was analysed ahead); the envelope is the whole one."""
    x = joined(
        ravdess,
        ["03-01-05-02-01-01-02.flac", "03-01-03-01-02-01-02.flac", "03-01-02-01-01-02-02.flac"],
        0.05,
    )
    model = load_default_model()
    whole = extract_samples(x, RATE)
    extractions, before_end, computed_at_end = streamed(x)
    spans = [s for e in extractions for s in e.spans]
    assert len(whole.spans) == 3
    assert len(spans) == 3
    assert len(before_end) >= 2  # the last one closes before the end or was analysed ahead
    assert computed_at_end == 0
    np.testing.assert_allclose(spans, whole.spans, atol=0.1)
    mags = [
        s.magnitudes.as_tuple()
        for e in extractions
        if e.spans
        for s in predict(e, agent="a", utterance="u", model=model).sentences
    ]
    expected = [
        s.magnitudes.as_tuple()
        for s in predict(whole, agent="a", utterance="u", model=model).sentences
    ]
    diff = np.abs(np.subtract(mags, expected))
    assert diff.max() <= 0.1, diff
    assert diff.mean() <= 0.03, diff
    np.testing.assert_allclose(extractions[-1].envelope_db, whole.envelope_db)
    assert extractions[-1].duration == pytest.approx(len(x) / RATE)


def test_given_spans_close_when_heard() -> None:
    """With spans given, a span is analysed once its end and margin were heard, each once."""
    t = np.arange(3 * RATE) / RATE
    tone = 0.3 * np.sin(2 * np.pi * 160 * t) * ((t % 1.0) < 0.7)
    spans = [(0.0, 0.7), (1.0, 1.7), (2.0, 2.7)]
    early = scan_stream(tone[: int(1.2 * RATE)], RATE, offset_s=0.0, spans=spans)
    assert early.extraction.spans == ((0.0, 0.7),)
    assert early.resume_s == 0.7
    first = int((early.resume_s - 0.05) * RATE)
    later = scan_stream(
        tone[first : int(2.76 * RATE)],
        RATE,
        offset_s=first / RATE,
        after_s=early.resume_s,
        spans=spans,
    )
    assert later.extraction.spans == ((1.0, 1.7), (2.0, 2.7))
    done = finish_stream(tone, RATE, resume_s=later.resume_s, spans=spans)
    assert done.extraction.spans == ()
