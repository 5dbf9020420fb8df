"""Training-data augmentation for speaker variety (pure signal transforms, no I/O).

A model trained on a few actors learns their voices along with their emotions. Transformed copies
of each training file (a shorter or longer vocal tract, a higher or lower voice, faster or slower
speech) widen the range of voices it sees. Copies keep their source's labels, are only ever made
of training speakers and stay with their speaker: :mod:`predictor.train` normalises them with that
speaker's own files, so the shift survives the per-speaker z-scores (normalising each copy as a
speaker of its own screened worse; docs/PREDICTOR.md).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Largest denominator of the rational resampling ratio (keeps the polyphase filter small).
MAX_RATIO_DENOMINATOR = 100


@dataclass(frozen=True)
class Augmentation:
    """One transform: ``kind`` ``"speed"`` (resampling: pitch, formants and tempo scale together
    by ``factor``) or ``"gender"`` (Praat Change gender: formants scaled by ``factor``, pitch
    median by ``pitch_factor``, duration kept)."""

    kind: str
    factor: float
    pitch_factor: float = 1.0

    @property
    def name(self) -> str:
        """Short name (``"speed1.1"``), used in cache file names and reports."""
        if self.kind == "speed":
            return f"speed{self.factor:g}"
        return f"gender{self.factor:g}p{self.pitch_factor:g}"

    def to_json(self) -> dict[str, object]:
        """Plain JSON for model metadata."""
        return {"kind": self.kind, "factor": self.factor, "pitch_factor": self.pitch_factor}


#: The shipped recipe's copies (screened on grouped CV, see docs/PREDICTOR.md).
DEFAULT_AUGMENTATIONS: tuple[Augmentation, ...] = (
    Augmentation("gender", 0.9, 0.9),
    Augmentation("gender", 1.1, 1.1),
)


def speed_perturb(samples: FloatArray, factor: float) -> FloatArray:
    """Play ``samples`` ``factor`` times faster at the same rate (all frequencies x ``factor``,
    duration / ``factor``), by polyphase resampling with a rational ratio."""
    if not factor > 0:
        raise ValueError(f"factor must be positive, not {factor!r}")
    x = np.asarray(samples, np.float64)
    ratio = Fraction(factor).limit_denominator(MAX_RATIO_DENOMINATOR)
    if ratio == 1:
        return x.copy()
    from scipy.signal import resample_poly

    # new length = old / factor: upsample by the denominator, downsample by the numerator
    return np.asarray(resample_poly(x, ratio.denominator, ratio.numerator), np.float64)


def change_gender(
    samples: FloatArray, sample_rate: int, formant_factor: float, pitch_factor: float
) -> FloatArray:
    """Praat ``Change gender`` (pitch 75-600 Hz; duration and pitch range kept): formants scaled
    by ``formant_factor``, the pitch median by ``pitch_factor``.

    The same input always gives the same copy: Praat's overlap-add draws random numbers (for the
    unvoiced stretches), so its generator is seeded from the samples and factors first. Unseeded,
    one file's voiced F3 ratio for a 0.9 copy ranged from 0.97 to 1.00 between runs.
    """
    import parselmouth
    from parselmouth.praat import call, run

    x = np.ascontiguousarray(samples, np.float64)
    sound = parselmouth.Sound(x, sampling_frequency=sample_rate)
    seed = _seed(x, formant_factor, pitch_factor)
    run(f"random_initializeWithSeedUnsafelyButPredictably ({seed})")
    median = 0.0
    if pitch_factor != 1.0:
        pitch = sound.to_pitch(time_step=0.01, pitch_floor=75.0, pitch_ceiling=600.0)
        median = float(call(pitch, "Get quantile", 0.0, 0.0, 0.5, "Hertz"))
        median = median * pitch_factor if np.isfinite(median) else 0.0
    out = call(sound, "Change gender", 75.0, 600.0, formant_factor, median, 1.0, 1.0)
    y = np.asarray(out.values[0], np.float64)
    return y[: len(samples)] if len(y) > len(samples) else y


def _seed(x: FloatArray, *factors: float) -> int:
    """A seed for Praat's generator that depends only on ``x`` and ``factors``."""
    digest = hashlib.blake2b(x.tobytes(), digest_size=8)
    digest.update(np.asarray(factors, np.float64).tobytes())
    return int.from_bytes(digest.digest(), "little") % (2**31 - 1) + 1


def augment(samples: FloatArray, sample_rate: int, aug: Augmentation) -> FloatArray:
    """``samples`` transformed by ``aug`` (same sample rate)."""
    if aug.kind == "speed":
        return speed_perturb(samples, aug.factor)
    if aug.kind == "gender":
        return change_gender(samples, sample_rate, aug.factor, aug.pitch_factor)
    raise ValueError(f"unknown augmentation kind {aug.kind!r}")


def augmentations_from_meta(meta: dict[str, Any]) -> tuple[Augmentation, ...]:
    """The training copies a model's metadata records (none for a model trained without)."""
    copies = meta.get("augmentation", {}).get("copies", [])
    try:
        return tuple(
            Augmentation(str(c["kind"]), float(c["factor"]), float(c.get("pitch_factor", 1.0)))
            for c in copies
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"bad augmentation metadata: {copies!r}") from exc
