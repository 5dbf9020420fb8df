"""Tuning of the animation engine and its built-in layers (times in seconds, levels in dB).

Validated once at construction, so the engine and its layers never re-check a value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from agent_bridge.animation.errors import ConfigError


@dataclass(frozen=True)
class EngineConfig:
    """Tuning of the engine. Times in seconds, levels in dB re full scale.

    Attributes:
        fps: frame rate the oscillator step is defined at (the paper's 30 fps); used only to
            derive :attr:`oscillator_rate`, never to step time. It is *not* the caller's tick
            rate: leave it at 30 for the paper's mouth speed whatever rate frames are taken at.
        oscillator_step: mouth change per frame of the oscillator at ``fps`` (the paper's 0.05).
        attack_s: time for an emotion channel to reach a higher sentence magnitude.
        release_s: time for an emotion channel to reach a lower sentence magnitude.
        relax_s: time to return to neutral after the end of an utterance's audio.
        mouth: ``"envelope"`` (mouth follows the voice level) or ``"oscillator"`` (the paper's
            triangle wave while speaking).
        envelope_floor_db: levels at or below this are silence and close the mouth.
        envelope_range_db: level span mapped to 0..1, measured down from the utterance's peak.
        mouth_attack_s: time constant of the mouth opening on a rising envelope.
        mouth_release_s: time constant of the mouth closing on a falling envelope; also how long
            it takes to close after the envelope ends, and the mouth's cross-fade at a handover.
        mouth_region_limit: while talking, the most emotion adds to a mouth-region target
            (0 = speech owns the mouth entirely, 1 = no limit).
        stream_peak_db: the least peak a stream's mouth assumes while its audio arrives (the
            RAVDESS median peak is about -31 dBFS): without it, breath or room noise before the
            first word would be the loudest so far and open the mouth fully.
        on_new_utterance: ``"interrupt"`` (a new utterance cuts the current one, with a blend) or
            ``"queue"`` (it waits until the current one's audio ends).
        blend_s: duration of the handover blend between utterances and of the talking gate.
        max_utterances: utterances kept at once; feeding more drops the earliest.
        confidence_full: a sentence whose ``confidence`` is at least this moves the emotion
            channels all the way to its magnitudes; a less certain one moves them only the
            fraction ``confidence / confidence_full`` of the way (from where they are), so a
            doubtful sentence barely changes the face. A sentence without a confidence counts
            as certain; 0 turns damping off. 0.35 is about the mean confidence of held-out
            sentences of the shipped model (docs/PREDICTOR.md).
    """

    fps: float = 30.0
    oscillator_step: float = 0.05
    attack_s: float = 0.3
    release_s: float = 0.5
    relax_s: float = 1.2
    mouth: Literal["envelope", "oscillator"] = "envelope"
    envelope_floor_db: float = -70.0
    envelope_range_db: float = 30.0
    mouth_attack_s: float = 0.03
    mouth_release_s: float = 0.08
    mouth_region_limit: float = 0.5
    stream_peak_db: float = -30.0
    on_new_utterance: Literal["interrupt", "queue"] = "interrupt"
    blend_s: float = 0.2
    max_utterances: int = 16
    confidence_full: float = 0.35

    def __post_init__(self) -> None:
        positive = (
            "fps",
            "oscillator_step",
            "attack_s",
            "release_s",
            "relax_s",
            "mouth_attack_s",
            "mouth_release_s",
            "blend_s",
            "envelope_range_db",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"EngineConfig.{name} must be a finite number > 0, got {value!r}")
        if not math.isfinite(self.envelope_floor_db):
            raise ConfigError("EngineConfig.envelope_floor_db must be finite")
        if not math.isfinite(self.stream_peak_db):
            raise ConfigError("EngineConfig.stream_peak_db must be finite")
        if not 0.0 <= self.mouth_region_limit <= 1.0:
            raise ConfigError("EngineConfig.mouth_region_limit must be in 0..1")
        if not 0.0 <= self.confidence_full <= 1.0:
            raise ConfigError("EngineConfig.confidence_full must be in 0..1")
        if self.oscillator_step > 1.0:
            raise ConfigError("EngineConfig.oscillator_step must be at most 1")
        if self.mouth not in ("envelope", "oscillator"):
            raise ConfigError(f"EngineConfig.mouth must be envelope or oscillator: {self.mouth!r}")
        if self.on_new_utterance not in ("interrupt", "queue"):
            raise ConfigError("EngineConfig.on_new_utterance must be interrupt or queue")
        if (
            isinstance(self.max_utterances, bool)
            or not isinstance(self.max_utterances, int)
            or self.max_utterances < 1
        ):
            raise ConfigError("EngineConfig.max_utterances must be an integer >= 1")

    @property
    def oscillator_rate(self) -> float:
        """Oscillator speed in mouth units per second (step x fps; the paper's 1.5/s)."""
        return self.oscillator_step * self.fps

    @property
    def max_emotion_rate(self) -> float:
        """Fastest an emotion channel or the talking gate can move, per second (1.5 / min T)."""
        return 1.5 / min(self.attack_s, self.release_s, self.relax_s, self.blend_s)
