"""The voice envelope: RMS level in dB at 100 Hz."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.envelope import FLOOR_DB, voice_envelope_db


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
