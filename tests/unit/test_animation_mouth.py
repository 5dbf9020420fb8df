"""The talking mouth: the paper's triangle oscillator and the envelope mapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.animation import Engine, EngineConfig
from agent_bridge.animation.mouth import envelope_opening, smooth_attack_release, triangle
from schemas import Analysis, Magnitudes, SentenceAnalysis


def speaking(start: float, end: float, duration: float, envelope: list[float] | None = None):
    """One sentence from ``start`` to ``end`` seconds; a flat envelope unless given."""
    return Analysis(
        agent="agent",
        utterance="u",
        duration=duration,
        sentences=(SentenceAnalysis(0, start, end, Magnitudes()),),
        envelope_rate=100.0,
        envelope_db=tuple(envelope if envelope is not None else [-90.0] * int(duration * 100)),
        model="test",
    )


def test_oscillator_steps_005_per_frame_and_turns_at_0_and_1() -> None:
    """At 30 fps the oscillator moves 0.05 per frame: 0, 0.05, ..., 1, 0.95, ..., 0, 0.05."""
    engine = Engine.speech_only(EngineConfig(mouth="oscillator"))
    engine.feed(speaking(0.5, 4.5, 5.0), 0.0)
    frames = [engine.channels_at(0.5 + k / 30).mouthOpen for k in range(90)]
    expected = [
        k * 0.05 if k <= 20 else (2.0 - k * 0.05 if k <= 40 else (k - 40) * 0.05) for k in range(61)
    ]
    np.testing.assert_allclose(frames[:61], expected, atol=1e-9)
    steps = np.abs(np.diff(frames))
    np.testing.assert_allclose(steps, 0.05, atol=1e-9)
    assert max(frames) == pytest.approx(1.0)
    assert min(frames) == pytest.approx(0.0)
    turning = [
        k for k in range(1, 89) if (frames[k] - frames[k - 1]) * (frames[k + 1] - frames[k]) < 0
    ]
    assert turning == [20, 40, 60, 80]


@settings(max_examples=50, deadline=None)
@given(fps=st.sampled_from([24.0, 30.0, 50.0, 60.0, 144.0]), offset=st.floats(0.0, 1.0))
def test_oscillator_is_a_rate_not_a_per_frame_step(fps: float, offset: float) -> None:
    """At any frame rate the mouth moves 1.5 per second (0.05 x 30) and stays on the triangle."""
    engine = Engine.speech_only(EngineConfig(mouth="oscillator"))
    engine.feed(speaking(0.5, 4.5, 5.0), 0.0)
    times = 0.7 + offset + np.arange(int(2 * fps)) / fps
    values = np.array([engine.channels_at(t).mouthOpen for t in times])
    np.testing.assert_allclose(values, [triangle(1.5 * (t - 0.5)) for t in times], atol=1e-9)
    assert np.abs(np.diff(values)).max() <= 1.5 / fps + 1e-9


def test_oscillator_closes_after_the_sentence_and_is_still_before_it() -> None:
    """Outside sentences the oscillator does not run: closed before, closing at 1.5/s after."""
    engine = Engine.speech_only(EngineConfig(mouth="oscillator"))
    engine.feed(speaking(1.0, 1.5, 3.0), 0.0)
    assert engine.channels_at(0.9).mouthOpen == 0.0
    at_end = engine.channels_at(1.5).mouthOpen
    assert at_end == pytest.approx(0.75)
    assert engine.channels_at(1.7).mouthOpen == pytest.approx(0.45)
    assert engine.channels_at(2.1).mouthOpen == 0.0


def test_envelope_opening_maps_peak_relative_range_above_the_floor() -> None:
    """The peak opens fully, range_db below it (or the floor) closes, linear in dB between."""
    assert envelope_opening([-20.0, -35.0, -50.0, -80.0], -70.0, 30.0) == [1.0, 0.5, 0.0, 0.0]
    assert envelope_opening([-60.0, -65.0, -75.0], -70.0, 30.0) == [1.0, 0.5, 0.0]
    assert envelope_opening([-90.0, -95.0], -70.0, 30.0) == [0.0, 0.0]
    assert envelope_opening([], -70.0, 30.0) == []


def test_attack_release_smoothing_rises_faster_than_it_falls() -> None:
    """A step up is followed with the attack time constant, a step down with the release one."""
    rate = 100.0
    up = smooth_attack_release([1.0] * 10, rate, 0.02, 0.2)
    assert up[1] == pytest.approx(1 - math.exp(-2 * 1 / (rate * 0.02)))
    down = smooth_attack_release([1.0] * 50 + [0.0] * 10, rate, 0.02, 0.2)
    assert down[50] == pytest.approx(down[49] * math.exp(-1 / (rate * 0.2)))


def test_envelope_mouth_opens_on_loud_frames_and_closes_in_pauses() -> None:
    """Envelope mode: open where the voice is loud, closed in silence and after the end."""
    env = [-90.0] * 50 + [-20.0] * 50 + [-90.0] * 50 + [-25.0] * 50 + [-90.0] * 50
    engine = Engine.speech_only()
    engine.feed(speaking(0.5, 2.0, 2.5, env), 10.0)
    assert engine.channels_at(10.3).mouthOpen == 0.0
    assert engine.channels_at(10.95).mouthOpen > 0.95
    assert engine.channels_at(11.45).mouthOpen < 0.01
    assert 0.7 < engine.channels_at(11.95).mouthOpen < 0.9  # 5 dB below the peak of a 30 dB span
    assert engine.channels_at(12.6).mouthOpen == 0.0
