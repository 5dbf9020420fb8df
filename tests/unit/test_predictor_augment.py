"""Training augmentation transforms on synthetic signals (pure code)."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.augment import (
    Augmentation,
    augment,
    augmentations_from_meta,
    change_gender,
    speed_perturb,
)

RATE = 16000


def _peak_hz(x: np.ndarray) -> float:
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return float(np.fft.rfftfreq(len(x), 1 / RATE)[int(np.argmax(spectrum))])


def _pulses(f0: float, seconds: float = 1.0) -> np.ndarray:
    """A voice-like harmonic tone (decaying harmonics of ``f0``)."""
    t = np.arange(int(seconds * RATE)) / RATE
    harmonics = np.vstack([np.sin(2 * np.pi * k * f0 * t) / k for k in range(1, 20)])
    return np.asarray(harmonics.sum(axis=0) * 0.1, np.float64)


def _median_f0(x: np.ndarray) -> float:
    import parselmouth

    f0 = parselmouth.Sound(x, sampling_frequency=RATE).to_pitch().selected_array["frequency"]
    return float(np.median(f0[f0 > 0]))


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_speed_perturb_scales_frequency_and_length(factor: float) -> None:
    """A 440 Hz tone played `factor` times faster: 440·factor Hz, 1/factor as long."""
    x = np.sin(2 * np.pi * 440.0 * np.arange(RATE) / RATE)
    y = speed_perturb(x, factor)
    assert abs(len(y) - RATE / factor) <= 2
    assert _peak_hz(y) == pytest.approx(440.0 * factor, abs=3.0)


def test_speed_perturb_identity_and_bad_factor() -> None:
    x = np.linspace(-1, 1, 100)
    y = speed_perturb(x, 1.0)
    assert np.array_equal(y, x) and y is not x
    with pytest.raises(ValueError, match="positive"):
        speed_perturb(x, 0.0)


def test_change_gender_moves_the_pitch_median_and_keeps_duration() -> None:
    """Pitch factor 1.2 on a 120 Hz voice: about 144 Hz, same length."""
    x = _pulses(120.0)
    y = change_gender(x, RATE, 1.0, 1.2)
    assert len(y) == len(x)
    assert _median_f0(x) == pytest.approx(120.0, rel=0.02)
    assert _median_f0(y) == pytest.approx(144.0, rel=0.04)


def test_augment_dispatch_and_names() -> None:
    x = np.sin(2 * np.pi * 300.0 * np.arange(RATE // 2) / RATE)
    speed = Augmentation("speed", 1.1)
    assert np.array_equal(augment(x, RATE, speed), speed_perturb(x, 1.1))
    assert speed.name == "speed1.1"
    assert Augmentation("gender", 1.1, 1.1).name == "gender1.1p1.1"
    assert speed.to_json() == {"kind": "speed", "factor": 1.1, "pitch_factor": 1.0}
    with pytest.raises(ValueError, match="unknown augmentation"):
        augment(x, RATE, Augmentation("echo", 1.0))


def test_augmentations_from_meta_round_trip_and_errors() -> None:
    augs = (Augmentation("gender", 0.9, 0.9), Augmentation("speed", 1.1))
    meta = {"augmentation": {"copies": [a.to_json() for a in augs]}}
    assert augmentations_from_meta(meta) == augs
    assert augmentations_from_meta({}) == ()
    with pytest.raises(ValueError, match="bad augmentation metadata"):
        augmentations_from_meta({"augmentation": {"copies": [{"kind": "speed"}]}})
