"""Pause splitting on intensity contours (pure numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.segment import clip_spans, closed_count, pause_split

STEP = 0.01


def contour(*bursts: tuple[float, float], total: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Times and dB: 70 dB inside the bursts, 30 dB elsewhere."""
    t = np.arange(0, total, STEP) + STEP / 2
    db = np.full_like(t, 30.0)
    for a, b in bursts:
        db[(t >= a) & (t <= b)] = 70.0
    return t, db


def test_a_long_pause_splits_two_sentences() -> None:
    """A 0.5 s pause separates two sentences; silence around them is trimmed."""
    spans = pause_split(*contour((0.5, 1.5), (2.0, 3.0)), STEP)
    assert len(spans) == 2
    assert spans[0] == pytest.approx((0.5, 1.5), abs=0.02)
    assert spans[1] == pytest.approx((2.0, 3.0), abs=0.02)


def test_a_short_pause_does_not_split() -> None:
    """A 0.2 s pause is inside one sentence (minimum pause 0.3 s)."""
    spans = pause_split(*contour((0.5, 1.5), (1.7, 2.5)), STEP)
    assert spans == pytest.approx([(0.5, 2.5)], abs=0.02)


def test_a_short_fragment_merges_into_its_nearest_neighbour() -> None:
    """A 0.1 s fragment after a 0.4 s pause merges into the sentence before it."""
    spans = pause_split(*contour((0.5, 1.5), (1.9, 2.0), (3.0, 3.8)), STEP)
    assert len(spans) == 2
    assert spans[0] == pytest.approx((0.5, 2.0), abs=0.02)


def test_silence_and_too_little_speech_give_no_spans() -> None:
    """All silence, digital silence, and 0.2 s of sound are no speech."""
    t, _ = contour()
    assert pause_split(t, np.full_like(t, -300.0), STEP) == ()
    assert pause_split(t, np.full_like(t, 20.0), STEP) == ()
    assert pause_split(*contour((1.0, 1.2)), STEP) == ()
    assert pause_split(np.zeros(0), np.zeros(0), STEP) == ()


def test_clip_spans_orders_clips_and_drops_empty() -> None:
    """Given spans are sorted, clipped to the audio and empty ones dropped."""
    assert clip_spans([(2.0, 5.0), (-1.0, 1.0), (3.5, 3.5)], 3.0) == ((0.0, 1.0), (2.0, 3.0))


def test_a_reference_level_raises_the_threshold_of_a_quiet_part() -> None:
    """Given the louder level heard earlier, a quiet stretch is judged against it (70 dB here
    is 30 dB under a 100 dB reference, so it is silence)."""
    t, db = contour((0.5, 1.5))
    assert len(pause_split(t, db, STEP)) == 1
    assert pause_split(t, db, STEP, reference_db=100.0) == ()


def test_a_sentence_closes_after_a_pause_or_a_later_sentence() -> None:
    """All but the last span are closed; the last once min_pause of silence follows it or the
    stream has ended."""
    spans = ((0.5, 1.5), (2.0, 3.0))
    assert closed_count(spans, 3.1, final=False) == 1
    assert closed_count(spans, 3.31, final=False) == 2
    assert closed_count(spans, 3.1, final=True) == 2
    assert closed_count((), 3.0, final=False) == 0
