"""The head layer: nods and turns on stressed syllables, posture from emotion, drift and
breathing; a living layer that drives ``pose.head`` only (no morph channel).

Stress. The voice envelope (RMS dB, 100 Hz) is smoothed over 50 ms; a local maximum within
:data:`STRESS_RANGE_DB` of the loudest sample so far, confirmed by the samples after it and at
least :data:`STRESS_GAP_S` after the previous one, is a stressed syllable. Each gives a nod
(the head tips down and back, up to ``nod_deg`` for the most prominent) and a smaller turn to a
side drawn from the syllable's time; both are *beats*: a quick stroke over :data:`RISE_S` centred
on the syllable's peak and a slow return over :data:`FALL_S`, so the head moves fastest while the
voice is loudest (beat gestures land on the stress). A stream's
syllables are found as its envelope arrives, so a bump never starts before the syllable was known
(it starts then instead): nothing fed at time ``at`` moves the head before ``at``.

Posture follows the emotion channels of this instant (so it eases with them): sadness lowers the
head, anger lowers it as it pushes forward, surprise lifts it back, happiness tilts it. Drift is
two slow sines per axis (periods of 5-17 s, phases from the agent's seed); breathing a small
pitch swing at 0.24 Hz. The sum is bounded softly (``limit * tanh(x / limit)``, ``limit`` at most
15 degrees), so no angle reaches the limit and the motion stays smooth.

Turn it off with ``enabled = false`` (the paper's morph-only face: no ``pose.head``).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field

from agent_bridge.animation.errors import ConfigError
from agent_bridge.animation.layers.base import FaceDraft, Streamed, Timeline, Utterance
from agent_bridge.animation.layers.rotation import quat_from_angles
from agent_bridge.animation.layers.seeded import uniforms
from agent_bridge.animation.tuning import EngineConfig
from schemas.channels import CHANNEL_INDEX

#: Loudest-so-far minus this is the least level of a stressed syllable, dB.
STRESS_RANGE_DB = 15.0
#: Least time between two stressed syllables, seconds.
STRESS_GAP_S = 0.2
#: Envelope samples after a peak that confirm it (and its smoothing half-width).
CONFIRM = 3
#: Length of a nod or turn, seconds; and how long before the syllable's peak it starts.
#: A beat: the head goes down over RISE_S, centred on the syllable's peak, and recovers over
#: FALL_S (a quick stroke on the stress, a slow return: the motion is fastest while loud).
RISE_S, FALL_S = 0.2, 0.5
LEAD_S = RISE_S / 2
BUMP_S = RISE_S + FALL_S
#: Hard bound of every angle, degrees.
MAX_DEG = 15.0
#: Breathing, rad/s (0.24 Hz: about 14 breaths a minute, a resting adult's rate).
_BREATH = 2 * math.pi * 0.24

_SAD, _ANGRY = CHANNEL_INDEX["sad"], CHANNEL_INDEX["angry"]
_HAPPY, _SURPRISED = CHANNEL_INDEX["happy"], CHANNEL_INDEX["surprised"]


@dataclass(frozen=True)
class HeadSettings:
    """``[animation.head]`` (angles in degrees).

    Attributes:
        enabled: off: no ``pose.head`` at all (the paper's morph-only face).
        nod_deg: the nod of the most prominent syllable.
        turn_deg: the side turn of the most prominent syllable.
        posture_scale: scales the emotional posture (0: none).
        drift_scale: scales the idle drift and breathing (0: a still head at rest).
        limit_deg: the soft bound of every angle, at most 15.
    """

    enabled: bool = True
    nod_deg: float = 4.0
    turn_deg: float = 2.0
    posture_scale: float = 1.0
    drift_scale: float = 1.0
    limit_deg: float = 12.0

    def __post_init__(self) -> None:
        for name in ("nod_deg", "turn_deg"):
            if not 0.0 <= getattr(self, name) <= MAX_DEG:
                raise ConfigError(f"animation.head.{name} must be in 0..{MAX_DEG:g}")
        for name in ("posture_scale", "drift_scale"):
            if not 0.0 <= getattr(self, name) <= 3.0:
                raise ConfigError(f"animation.head.{name} must be in 0..3")
        if not 0.0 < self.limit_deg <= MAX_DEG:
            raise ConfigError(f"animation.head.limit_deg must be in (0, {MAX_DEG:g}]")


@dataclass(eq=False)
class _Stress:
    """Stressed syllables found so far in one envelope: (bump start, prominence 0..1, side)."""

    beats: list[tuple[float, float, float]] = field(default_factory=list)
    levels: list[float] = field(default_factory=list)
    smooth: list[float] = field(default_factory=list)
    peak: float = -math.inf
    last_beat: float = -math.inf
    steps_done: int = 0
    checked: int = 0  # smoothed samples looked at for peaks


def _grow(stress: _Stress, levels: tuple[float, ...], rate: float, known: float, seed: int) -> None:
    """Append envelope samples and confirm the syllables they complete (known at ``known``)."""
    stress.levels.extend(levels)
    n = len(stress.levels)
    width = CONFIRM
    # Smoothed value i needs samples up to i + width; confirmation of i needs i + width more.
    for i in range(len(stress.smooth), max(0, n - width)):
        window = stress.levels[max(0, i - width) : i + width + 1]
        stress.smooth.append(sum(window) / len(window))
    sm, heard = stress.smooth, stress.levels
    peak, last_beat = stress.peak, stress.last_beat
    for i in range(max(1, stress.checked), len(sm) - width):
        v = sm[i]
        peak = max(peak, heard[i])
        floor = peak - STRESS_RANGE_DB
        # A local maximum: v is at least each neighbour (v itself is in the slice, which does
        # not change the comparison).
        if v > floor and v >= max(sm[i - 1 : i + width + 1]):
            when = i / rate
            if when - last_beat >= STRESS_GAP_S:
                prominence = min(1.0, (v - floor) / STRESS_RANGE_DB)
                side = 1.0 if uniforms(seed, "turn", int(when * 1000), 1)[0] < 0.5 else -1.0
                stress.beats.append((max(when - LEAD_S, known), prominence, side))
                last_beat = when
    stress.peak, stress.last_beat = peak, last_beat
    stress.checked = max(stress.checked, len(sm) - width)


def _beat(dt: float) -> float:
    """A beat's displacement ``dt`` seconds after it starts: 0 -> 1 over RISE_S, back over
    FALL_S (smoothsteps, so it starts and ends at rest with zero speed)."""
    if dt <= 0.0 or dt >= BUMP_S:
        return 0.0
    if dt < RISE_S:
        u = dt / RISE_S
        return u * u * (3.0 - 2.0 * u)
    u = (dt - RISE_S) / FALL_S
    return 1.0 - u * u * (3.0 - 2.0 * u)


class HeadLayer:
    """Head rotation from the voice and the emotion (see the module docstring)."""

    name = "head"
    channels: tuple[str, ...] = ()
    living = True

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        if settings is not None and not isinstance(settings, HeadSettings):
            raise TypeError(f"head settings must be HeadSettings, got {type(settings).__name__}")
        self.settings = settings if settings is not None else HeadSettings()
        self._beats: list[tuple[float, float, float]] = []  # caller's clock, sorted
        self._beat_starts: list[float] = []
        self._heir_starts: list[float] = []
        self._owned: list[int] = []  # per utterance: beats of it and those before it
        self._by_utterance: list[tuple[float, float, float]] = []
        self._drift: tuple[tuple[float, float, float], ...] = ()
        self._drift_seed = 0
        self._seed = 0

    def layout(self, timeline: Timeline) -> None:
        self._seed = timeline.seed
        beats: list[tuple[float, float, float]] = []
        self._owned = []
        for k, utt in enumerate(timeline.utts):
            begin, bound = timeline.starts[k], timeline.bounds[k]
            handed = utt.carried(self.name)
            if isinstance(handed, tuple):
                beats.extend(handed)
            for start, prominence, side in self._stress(utt).beats:
                at = begin + start
                if at < bound:  # a bump begun before the next utterance runs to its end
                    beats.append((at, prominence, side))
            self._owned.append(len(beats))
        # In utterance order, for the handover (a syllable's lead may start a beat before its
        # utterance does, so time alone does not say whose it is).
        self._by_utterance = list(beats)
        beats.sort()
        self._beats = beats
        self._beat_starts = [b[0] for b in beats]
        self._heir_starts = timeline.starts
        if not self._drift or self._drift_seed != timeline.seed:
            self._drift_seed = timeline.seed
            u = uniforms(timeline.seed, "drift", 0, 12)
            # Per axis (yaw, pitch, roll): two sines (amplitude degrees, rad/s, phase).
            amps = ((1.3, 0.6), (0.85, 0.4), (0.55, 0.25))
            drift = []
            for axis in range(3):
                for j in range(2):
                    period, phase = 5.0 + 12.0 * u[4 * axis + 2 * j], u[4 * axis + 2 * j + 1]
                    drift.append((amps[axis][j], 2 * math.pi / period, 2 * math.pi * phase))
            self._drift = tuple(drift)

    def _stress(self, utt: Utterance) -> _Stress:
        """The utterance's syllables: from its streamed envelope as it arrived, else whole."""
        streamed = utt.streamed
        if streamed is not None:
            return self._streamed(streamed)
        cached = utt.cache.get(self.name)
        if isinstance(cached, _Stress):
            return cached
        stress = _Stress()
        padded = utt.envelope_db + utt.envelope_db[-1:] * (2 * CONFIRM)  # confirms a last peak
        _grow(stress, padded, utt.envelope_rate, -math.inf, self._seed)
        utt.cache[self.name] = stress
        return stress

    def _streamed(self, streamed: Streamed) -> _Stress:
        state = streamed.cache.get(self.name)
        if not isinstance(state, _Stress):
            state = _Stress()
            streamed.cache[self.name] = state
        for known, levels in streamed.steps[state.steps_done :]:
            _grow(state, levels, streamed.rate, known, self._seed)
        state.steps_done = len(streamed.steps)
        return state

    def angles_at(self, t: float, face: FaceDraft) -> tuple[float, float, float]:
        """Yaw (to the face's left), pitch (down) and roll (to its right), degrees, at ``t``."""
        cfg = self.settings
        yaw = pitch = roll = 0.0
        beats = self._beats
        nod, turn = cfg.nod_deg, cfg.turn_deg
        j = bisect_right(self._beat_starts, t) - 1
        while j >= 0:
            start, prominence, side = beats[j]
            dt = t - start
            if dt >= BUMP_S:
                break
            b = _beat(dt) * prominence
            pitch += nod * b
            yaw += turn * b * side
            j -= 1
        v = face.values
        posture = cfg.posture_scale
        pitch += posture * (7.0 * v[_SAD] + 5.0 * v[_ANGRY] - 6.0 * v[_SURPRISED])
        roll += posture * 4.0 * v[_HAPPY]
        drift = cfg.drift_scale
        if drift:
            (a0, w0, p0), (a1, w1, p1), (a2, w2, p2), (a3, w3, p3), (a4, w4, p4), (a5, w5, p5) = (
                self._drift
            )
            sin = math.sin
            yaw += drift * (a0 * sin(w0 * t + p0) + a1 * sin(w1 * t + p1))
            pitch += drift * (a2 * sin(w2 * t + p2) + a3 * sin(w3 * t + p3))
            pitch += drift * 0.3 * sin(_BREATH * t)
            roll += drift * (a4 * sin(w4 * t + p4) + a5 * sin(w5 * t + p5))
        limit = cfg.limit_deg
        return (
            limit * math.tanh(yaw / limit),
            limit * math.tanh(pitch / limit),
            limit * math.tanh(roll / limit),
        )

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        if self.settings.enabled:
            face.head = quat_from_angles(*self.angles_at(t, face))

    def carry(self, index: int) -> object:
        # Beats of the dropped utterances (and what they were handed) still moving the head
        # at the heir's start or later.
        begin = self._heir_starts[index]
        mine = self._by_utterance[: self._owned[index - 1]]
        return tuple(b for b in mine if b[0] + BUMP_S > begin)

    def rest_time(self) -> float:
        # From here on the head is the seed's drift and breathing (and the emotion posture).
        return max((b[0] + BUMP_S for b in self._beats), default=-math.inf)
