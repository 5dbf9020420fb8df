"""The voice envelope: RMS level in dB at 100 Hz."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.envelope import (
    FLOOR_DB,
    envelope_db_between,
    settled_count,
    voice_envelope_db,
    window_first_frame,
)


def test_length_and_rate() -> None:
    """One value per 10 ms of audio."""
    x = np.zeros(16000)
    assert len(voice_envelope_db(x, 16000)) == 100


def test_full_scale_sine_is_minus_3_db() -> None:
    """A full-scale sine has RMS 1/sqrt(2), i.e. about -3.01 dB."""
    t = np.arange(16000) / 16000
    env = voice_envelope_db(np.sin(2 * np.pi * 200 * t), 16000)
    assert np.median(env) == pytest.approx(-3.01, abs=0.05)


def test_silence_is_floored_and_finite() -> None:
    """Digital silence gives the floor, never -inf."""
    env = voice_envelope_db(np.zeros(1600), 16000)
    assert np.all(env == FLOOR_DB)


def test_follows_a_burst() -> None:
    """A 200 ms burst in silence shows up in the right frames."""
    x = np.zeros(16000)
    x[4000:7200] = 0.5 * np.sin(np.arange(3200) * 0.1)
    env = voice_envelope_db(x, 16000)
    assert env[30] > -15 and env[10] == FLOOR_DB and env[80] == FLOOR_DB


def test_rejects_multichannel() -> None:
    """Stereo input must be mixed down first."""
    with pytest.raises(ValueError, match="mono"):
        voice_envelope_db(np.zeros((100, 2)), 16000)


def test_chunk_by_chunk_envelope_equals_the_whole() -> None:
    """Settled samples computed from each 100 ms chunk plus the window before it equal the
    whole audio's envelope, and every sample but the last window's settles by the end."""
    rng = np.random.default_rng(1)
    rate = 48000
    x = rng.normal(0, 0.1, rate * 2) * np.repeat(rng.uniform(0, 1, 20), rate // 10)
    whole = voice_envelope_db(x, rate)
    done, parts = 0, []
    for heard in range(4800, len(x) + 1, 4800):
        stop = settled_count(heard, rate)
        first_frame = window_first_frame(done, rate)
        parts.append(envelope_db_between(x[first_frame:heard], first_frame, rate, done, stop))
        done = stop
    streamed = np.concatenate(parts)
    assert len(whole) - 3 <= len(streamed) <= len(whole)
    np.testing.assert_allclose(streamed, whole[: len(streamed)], atol=1e-6)
