"""The voice envelope: RMS level in dB re full scale at a fixed rate, what the mouth follows.

Pure numpy. 25 ms Hann-free (rectangular) windows centred every 10 ms, so sample ``i`` describes
the audio around ``t = i / rate``. Silence is floored at :data:`FLOOR_DB` so the value is always
finite.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from schemas import ENVELOPE_RATE_HZ

#: Level reported for digital silence, dB re full scale (finite, below any real noise floor).
FLOOR_DB = -100.0
#: RMS window, seconds (a syllable nucleus is 50-200 ms; 25 ms resolves it).
WINDOW_S = 0.025


def voice_envelope_db(
    samples: npt.NDArray[np.floating], sample_rate: float, rate: float = ENVELOPE_RATE_HZ
) -> npt.NDArray[np.float64]:
    """RMS level of mono ``samples`` (full scale = 1.0) in dB, one value per ``1/rate`` s.

    Returns:
        ``ceil(duration * rate)`` values, each in ``[FLOOR_DB, ~3]``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("samples must be mono (1-D)")
    n_out = int(np.ceil(len(x) * rate / sample_rate)) if len(x) else 0
    if n_out == 0:
        return np.zeros(0)
    return envelope_db_between(x, 0, sample_rate, 0, n_out, rate=rate)


def settled_count(frames: int, sample_rate: float, rate: float = ENVELOPE_RATE_HZ) -> int:
    """How many envelope samples ``frames`` audio frames settle: those whose whole window was
    heard, so more audio cannot change them (the stream's mouth uses only these)."""
    half = max(1, round(WINDOW_S * sample_rate / 2))
    if frames < half:
        return 0
    count = int((frames - half) * rate / sample_rate) + 1
    # Guard the float division at the edge: sample i settles when its centre + half <= frames.
    while count > 0 and round((count - 1) * sample_rate / rate) + half > frames:
        count -= 1
    return count


def envelope_db_between(
    samples: npt.NDArray[np.floating],
    offset: int,
    sample_rate: float,
    first: int,
    stop: int,
    *,
    rate: float = ENVELOPE_RATE_HZ,
) -> npt.NDArray[np.float64]:
    """Envelope samples ``first .. stop - 1`` of an utterance from part of its audio.

    ``samples`` are the utterance's mono frames from frame ``offset`` on; they must hold every
    settled window asked for (from ``round(first * sample_rate / rate) - half`` on). Values are
    those of :func:`voice_envelope_db` on the whole audio, up to float rounding.
    """
    x = np.asarray(samples, dtype=np.float64)
    if stop <= first:
        return np.zeros(0)
    half = max(1, round(WINDOW_S * sample_rate / 2))
    power = np.concatenate(([0.0], np.cumsum(x * x)))
    centres = np.round(np.arange(first, stop) * sample_rate / rate).astype(np.int64) - offset
    lo = np.clip(centres - half, 0, len(x))
    hi = np.clip(centres + half, 0, len(x))
    count = np.maximum(hi - lo, 1)
    mean_power = (power[hi] - power[lo]) / count
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(np.maximum(mean_power, 0.0))
    floored: npt.NDArray[np.float64] = np.maximum(
        np.nan_to_num(db, nan=FLOOR_DB, neginf=FLOOR_DB), FLOOR_DB
    )
    return floored


def window_first_frame(first: int, sample_rate: float, rate: float = ENVELOPE_RATE_HZ) -> int:
    """The first audio frame envelope sample ``first`` (and every later one) reads."""
    return max(0, round(first * sample_rate / rate) - max(1, round(WINDOW_S * sample_rate / 2)))
