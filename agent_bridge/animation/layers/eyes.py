"""The eye layer: blinks, gaze and lids that follow the voice and the emotion; a living layer.

Blinks. Candidate blinks come from a renewal process drawn per block of :data:`BLOCK_S` seconds
(:mod:`.seeded`: a pure function of the agent's seed and the block), at least
``MIN_GAP_S`` apart, :data:`CANDIDATE_RATE` per minute. Each candidate is kept with probability
``rate / CANDIDATE_RATE``, where the rate is decided at the candidate's own time: ``rest_rate``
(17/min, the middle of the 15-20 people show at rest) while nothing is said, ``speaking_rate``
(7/min) inside a sentence, both lowered by the surprise of the sentence being said (surprise:
eyes wide, few blinks). After each sentence end a blink follows with probability
``sentence_end_p`` (0.25) unless one is near. A blink closes fast and opens slower (close 80 ms,
held 40 ms, open 160 ms, each scaled by 0.8-1.15 per blink), one in eight is a double blink. Since
candidates keep their gap and a double blink ends before the next can start, no blink begins
while the lids are closed.

Lids. Sad lids hang lower and angry ones narrow: ``eyeBlink = base + (1 - base) * blink`` with
``base = 0.25 sad + 0.12 angry`` from the emotion channels of this instant (surprise widens the
eyes through the rigs' eyeWide shapes).

Gaze. Fixations last 0.5-3 s, each a small shift (within 2.5 degrees sideways and 1.5 up or
down) reached by a 50 ms saccade; while talking the shifts shrink (the speaker holds the viewer's
eyes). At the start of each utterance the eyes glance away (6-12 degrees to one side, a little up
or down, for 0.6-1.2 s: drawn from the utterance id) and come back; sadness looks down (up to 12
degrees). The gaze goes out twice: as ``pose.eyes`` (for eye bones) and as the eyeLook channels
(for rigs that look with shapes; 1 = :data:`schemas.channels.EYE_LOOK_FULL_DEG`).

Every value is a pure function of the timeline, the seed and ``t``; nothing is kept per frame.
An utterance dropped from the timeline hands its recent sentences and its glance to the next one
(:meth:`EyesLayer.carry`), so pruning never changes a blink or a glance still to come.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from functools import lru_cache

from agent_bridge.animation.errors import ConfigError
from agent_bridge.animation.layers.base import FaceDraft, Timeline
from agent_bridge.animation.layers.rotation import quat_from_angles
from agent_bridge.animation.layers.seeded import exponential, smoothstep, uniforms
from agent_bridge.animation.tuning import EngineConfig
from schemas.channels import CHANNEL_INDEX, EYE_LOOK_FULL_DEG

#: Length of one block of drawn blinks and fixations, seconds.
BLOCK_S = 20.0
#: Candidate blinks per minute (the most any state keeps).
CANDIDATE_RATE = 24.0
#: Least time between two candidate blink onsets, seconds (longer than a double blink).
MIN_GAP_S = 0.8
#: Blink phases at scale 1, seconds: closing, closed, opening.
CLOSE_S, HOLD_S, OPEN_S = 0.08, 0.04, 0.16
#: Onset of a double blink's second closure after its first, seconds (at scale 1).
DOUBLE_AFTER_S = 0.3
#: A fixation's saccade, seconds.
SACCADE_S = 0.05
#: How long a glance takes to come back after its hold, seconds.
GLANCE_BACK_S = 0.25
#: How long a sentence still matters to the blinks after it ended, seconds: its sentence-end
#: blink (up to 0.3 s later, lasting up to 0.7 s) and the check that no kept blink is near it.
SPEECH_MEMORY_S = 2.0

_BLINK_L = CHANNEL_INDEX["eyeBlinkLeft"]
_BLINK_R = CHANNEL_INDEX["eyeBlinkRight"]
_UP, _DOWN = CHANNEL_INDEX["eyeLookUp"], CHANNEL_INDEX["eyeLookDown"]
_LEFT, _RIGHT = CHANNEL_INDEX["eyeLookLeft"], CHANNEL_INDEX["eyeLookRight"]
_SAD, _ANGRY = CHANNEL_INDEX["sad"], CHANNEL_INDEX["angry"]
_PER_DEG = 1.0 / EYE_LOOK_FULL_DEG


@dataclass(frozen=True)
class EyesSettings:
    """``[animation.eyes]``: blinks and gaze (rates per minute, angles in degrees).

    Attributes:
        enabled: off leaves lids open and eyes ahead (no eye channels, no ``pose.eyes``).
        rest_rate: blinks per minute while nothing is said.
        speaking_rate: blinks per minute inside a sentence.
        sentence_end_p: chance of a blink just after a sentence ends.
        gaze_scale: scales every gaze movement (0 keeps the eyes on the viewer).
        pose: also send the gaze as ``pose.eyes`` (for rigs with eye bones).
    """

    enabled: bool = True
    rest_rate: float = 17.0
    speaking_rate: float = 7.0
    sentence_end_p: float = 0.25
    gaze_scale: float = 1.0
    pose: bool = True

    def __post_init__(self) -> None:
        for name in ("rest_rate", "speaking_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= CANDIDATE_RATE:
                raise ConfigError(f"animation.eyes.{name} must be in 0..{CANDIDATE_RATE:g}")
        if not 0.0 <= self.sentence_end_p <= 1.0:
            raise ConfigError("animation.eyes.sentence_end_p must be in 0..1")
        if not 0.0 <= self.gaze_scale <= 3.0:
            raise ConfigError("animation.eyes.gaze_scale must be in 0..3")


@dataclass(frozen=True)
class _Candidate:
    onset: float
    keep: float  # uniform: kept when below rate / CANDIDATE_RATE
    scale: float  # duration scale
    double: bool


#: A glance away: begin (caller's clock), yaw and pitch (degrees), hold (seconds).
Glance = tuple[float, float, float, float]


@dataclass(frozen=True)
class _Handed:
    """What dropped utterances hand to their heir: sentence spans and glances (as laid out)."""

    speech: tuple[tuple[float, float, float], ...]
    glances: tuple[Glance, ...]


@dataclass(frozen=True)
class _Fixation:
    onset: float
    yaw: float
    pitch: float


@lru_cache(maxsize=64)
def _onsets(seed: int, block: int) -> tuple[float, ...]:
    return tuple(c.onset for c in _candidates(seed, block))


@lru_cache(maxsize=64)
def _fixation_onsets(seed: int, block: int) -> tuple[float, ...]:
    return tuple(f.onset for f in _fixations(seed, block))


@lru_cache(maxsize=64)
def _candidates(seed: int, block: int) -> tuple[_Candidate, ...]:
    """The candidate blinks of one block (pure; cached because every frame asks again)."""
    u = uniforms(seed, "blink", block, 4 * 64)
    start, end = block * BLOCK_S, (block + 1) * BLOCK_S
    mean = 60.0 / CANDIDATE_RATE - MIN_GAP_S
    out: list[_Candidate] = []
    t = start + MIN_GAP_S / 2 + exponential(u[0], mean)
    i = 1
    while t < end - MIN_GAP_S / 2 and i + 3 < len(u):
        out.append(_Candidate(t, u[i], 0.8 + 0.35 * u[i + 1], u[i + 2] < 0.125))
        t += MIN_GAP_S + exponential(u[i + 3], mean)
        i += 4
    return tuple(out)


@lru_cache(maxsize=64)
def _fixations(seed: int, block: int) -> tuple[_Fixation, ...]:
    """The fixations of one block: onset and target (degrees), the first at the block's start."""
    u = uniforms(seed, "gaze", block, 3 * 64)
    start, end = block * BLOCK_S, (block + 1) * BLOCK_S
    out: list[_Fixation] = []
    t, i = start, 0
    while t < end and i + 2 < len(u):
        out.append(_Fixation(t, 2.5 * (2 * u[i] - 1), 1.5 * (2 * u[i + 1] - 1)))
        t += 0.5 + 2.5 * u[i + 2]
        i += 3
    return tuple(out)


def _blink_shape(dt: float, scale: float) -> float:
    """One closure's lid value ``dt`` seconds after its onset."""
    close, hold, opening = CLOSE_S * scale, HOLD_S * scale, OPEN_S * scale
    if dt < 0.0:
        return 0.0
    if dt < close:
        return smoothstep(dt / close)
    if dt < close + hold:
        return 1.0
    return 1.0 - smoothstep((dt - close - hold) / opening)


def blink_duration(scale: float, double: bool) -> float:
    """How long a blink (a double one included) keeps the lids from rest, seconds."""
    one = (CLOSE_S + HOLD_S + OPEN_S) * scale
    return DOUBLE_AFTER_S * scale + one if double else one


class EyesLayer:
    """Blinks, gaze and lids (see the module docstring)."""

    name = "eyes"
    channels: tuple[str, ...] = (
        "eyeBlinkLeft",
        "eyeBlinkRight",
        "eyeLookUp",
        "eyeLookDown",
        "eyeLookLeft",
        "eyeLookRight",
    )
    living = True

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        if settings is not None and not isinstance(settings, EyesSettings):
            raise TypeError(f"eyes settings must be EyesSettings, got {type(settings).__name__}")
        self.settings = settings if settings is not None else EyesSettings()
        self._timeline = Timeline([], [], [])
        # Sentence spans on the caller's clock with their surprise, and the sentence-end blink
        # times; the glances (begin, yaw, pitch, hold) in time order. Each includes what dropped
        # utterances handed over.
        self._speech: list[tuple[float, float, float]] = []
        self._speech_starts: list[float] = []
        self._end_blinks: list[tuple[float, float]] = []
        self._glances: list[Glance] = []
        self._glance_starts: list[float] = []
        self._owned: list[tuple[int, int]] = []  # per utterance: counts of it and before it
        self._by_utterance: tuple[list[tuple[float, float, float]], list[Glance]] = ([], [])
        self._blocks: dict[int, tuple[list[float], list[tuple[float, float, float, bool]]]] = {}
        # Per block: the fixations' onsets, the fixations, and the last of the block before
        # (asked on every frame; the module's caches are shared by every agent's layer).
        self._gaze: dict[
            int, tuple[tuple[float, ...], tuple[_Fixation, ...], _Fixation | None]
        ] = {}

    # layout ---------------------------------------------------------------------------------
    def layout(self, timeline: Timeline) -> None:
        self._timeline = timeline
        self._blocks.clear()
        self._gaze.clear()
        speech: list[tuple[float, float, float]] = []
        glances: list[Glance] = []
        owned: list[tuple[int, int]] = []
        for k, utt in enumerate(timeline.utts):
            begin, bound = timeline.starts[k], timeline.bounds[k]
            handed = utt.carried(self.name)
            if isinstance(handed, _Handed):
                speech.extend(handed.speech)
                glances.extend(handed.glances)
            known = utt.known or (-math.inf,) * len(utt.spans)
            for (s0, e0), mags, seen in zip(utt.spans, utt.magnitudes, known, strict=True):
                a, b = begin + max(s0, seen), min(begin + e0, bound)
                if a < b:
                    speech.append((a, b, mags[4]))
            u = uniforms(timeline.seed, f"glance:{utt.utterance}", 0, 4)
            side = 1.0 if u[0] < 0.5 else -1.0
            glances.append(
                (begin, side * (6.0 + 6.0 * u[1]), 4.0 * (2 * u[2] - 1), 0.6 + 0.6 * u[3])
            )
            owned.append((len(speech), len(glances)))
        # In utterance order, for the handover: what belongs to the utterances before an heir.
        self._owned = owned
        self._by_utterance = (list(speech), list(glances))
        speech.sort()
        glances.sort()
        self._speech = speech
        self._speech_starts = [s for s, _, _ in speech]
        self._glances = glances
        self._glance_starts = [g[0] for g in glances]
        ends: list[tuple[float, float]] = []
        for _, e, _ in speech:
            u = uniforms(timeline.seed, "sentence-end", int(e * 1000), 2)
            if u[0] < self.settings.sentence_end_p:
                ends.append((e + 0.1 + 0.2 * u[1], 0.8 + 0.35 * u[1]))
        self._end_blinks = ends

    # blinks ---------------------------------------------------------------------------------
    def _surprise_and_talking(self, t: float) -> tuple[float, bool]:
        """The surprise of the sentence being said at ``t`` (0 between sentences)."""
        i = bisect_right(self._speech_starts, t) - 1
        if i < 0 or t >= self._speech[i][1]:
            return 0.0, False
        return self._speech[i][2], True

    def _kept(self, c: _Candidate) -> bool:
        cfg = self.settings
        surprise, talking = self._surprise_and_talking(c.onset)
        rate = cfg.speaking_rate if talking else cfg.rest_rate
        rate *= 1.0 - 0.6 * surprise
        return c.keep < rate / CANDIDATE_RATE

    def _lid_events(self, block: int) -> tuple[list[float], list[tuple[float, float, float, bool]]]:
        """The blinks that show in one block: (onset, end, scale, double), sorted, and their
        onsets; derived from the last layout once and kept until the next."""
        cached = self._blocks.get(block)
        if cached is None:
            seed = self._timeline.seed
            events = [
                (c.onset, c.onset + blink_duration(c.scale, c.double), c.scale, c.double)
                for c in _candidates(seed, block)
                if self._kept(c)
            ]
            lo, hi = block * BLOCK_S, (block + 1) * BLOCK_S
            for onset, scale in self._end_blinks:
                if lo <= onset < hi and self._end_blink_free(onset):
                    events.append((onset, onset + blink_duration(scale, False), scale, False))
            events.sort()
            if len(self._blocks) >= 16:
                self._blocks.clear()
            cached = ([e[0] for e in events], events)
            self._blocks[block] = cached
        return cached

    def blink_at(self, t: float) -> float:
        """The blink's lid value at ``t`` (0 open, 1 closed), before the emotional lids."""
        block = math.floor(t / BLOCK_S)
        cached = self._blocks.get(block)
        onsets, events = cached if cached is not None else self._lid_events(block)
        i = bisect_right(onsets, t) - 1
        # The two latest blinks begun by t; with fewer in this block, the block before's last
        # (it may still be closing).
        if i >= 1:
            near = events[i - 1 : i + 1]
        else:
            near = self._lid_events(block - 1)[1][-1:] + events[: i + 1]
        value = 0.0
        for onset, end, scale, double in near:
            if t < end:
                dt = t - onset
                v = _blink_shape(dt, scale)
                if double:
                    v = max(v, _blink_shape(dt - DOUBLE_AFTER_S * scale, scale))
                value = max(value, v)
        return value

    def _end_blink_free(self, onset: float) -> bool:
        """A sentence-end blink shows only where no kept candidate is within ``MIN_GAP_S``."""
        block = math.floor(onset / BLOCK_S)
        for b in (block - 1, block, block + 1):
            for c in _candidates(self._timeline.seed, b):
                if abs(c.onset - onset) < MIN_GAP_S and self._kept(c):
                    return False
        return True

    # gaze -----------------------------------------------------------------------------------
    def gaze_at(self, t: float, gate: float, sad: float) -> tuple[float, float]:
        """Gaze (degrees): to the face's left, and up, with the talking gate and sadness."""
        block = math.floor(t / BLOCK_S)
        fixations = self._gaze.get(block)
        if fixations is None:
            fixations = self._fixations(block)
        onsets, fixes, prior_last = fixations
        j = bisect_right(onsets, t) - 1
        current = fixes[j]
        if j > 0:
            previous = fixes[j - 1]
        elif prior_last is not None:
            previous = prior_last
        else:
            previous = current
        s = smoothstep((t - current.onset) / SACCADE_S)
        shrink = 1.0 - 0.5 * gate
        yaw = shrink * (previous.yaw + (current.yaw - previous.yaw) * s)
        pitch = shrink * (previous.pitch + (current.pitch - previous.pitch) * s)
        last = bisect_right(self._glance_starts, t) - 1
        for k in (last - 1, last):  # a glance outlasts its utterance only at a quick handover
            if k >= 0:
                begin, g_yaw, g_pitch, hold = self._glances[k]
                if t < begin + hold + GLANCE_BACK_S:
                    rise = smoothstep((t - begin) / 0.12)
                    w = rise * (1.0 - smoothstep((t - begin - hold) / GLANCE_BACK_S))
                    yaw += w * g_yaw
                    pitch += w * g_pitch
        pitch -= 12.0 * sad
        scale = self.settings.gaze_scale
        return scale * yaw, scale * pitch

    def _fixations(
        self, block: int
    ) -> tuple[tuple[float, ...], tuple[_Fixation, ...], _Fixation | None]:
        seed = self._timeline.seed
        prior = _fixations(seed, block - 1)
        found = (
            _fixation_onsets(seed, block),
            _fixations(seed, block),
            prior[-1] if prior else None,
        )
        if len(self._gaze) >= 16:
            self._gaze.clear()
        self._gaze[block] = found
        return found

    # sampling -------------------------------------------------------------------------------
    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        if not self.settings.enabled:
            return
        values = face.values
        base = 0.25 * values[_SAD] + 0.12 * values[_ANGRY]
        base = base if base < 0.6 else 0.6
        lid = base + (1.0 - base) * self.blink_at(t)
        values[_BLINK_L] = values[_BLINK_R] = lid
        yaw, up = self.gaze_at(t, face.gate, values[_SAD])
        # Gaze stays well inside EYE_LOOK_FULL_DEG (at most about 30 degrees), so one side is
        # 0 and the other below 1; the clamps only guard scaled settings.
        # The draft's eyeLook channels start at 0 (only this layer writes them): one of each
        # pair is written, clamped as min(x, 1) is.
        side, lift = yaw * _PER_DEG, up * _PER_DEG
        if side > 0:
            values[_LEFT] = 1.0 if side > 1.0 else side
        else:
            values[_RIGHT] = 1.0 if -side > 1.0 else -side
        if lift > 0:
            values[_UP] = 1.0 if lift > 1.0 else lift
        else:
            values[_DOWN] = 1.0 if -lift > 1.0 else -lift
        if self.settings.pose:
            face.eyes = quat_from_angles(yaw, -up)  # looking up is a negative pitch

    def carry(self, index: int) -> object:
        # What the utterances before the heir's start still decide from it on: their recent
        # sentences (blink rate, sentence-end blinks) and their glances not yet back.
        begin = self._timeline.starts[index]
        n_speech, n_glances = self._owned[index - 1]
        speech, glances = self._by_utterance
        return _Handed(
            tuple(s for s in speech[:n_speech] if s[1] > begin - SPEECH_MEMORY_S),
            tuple(g for g in glances[:n_glances] if g[0] + g[3] + GLANCE_BACK_S > begin),
        )

    def rest_time(self) -> float:
        # From here on the eyes are the seed's idle blinks and fixations alone.
        return max(
            max((e + SPEECH_MEMORY_S for _, e, _ in self._speech), default=-math.inf),
            max((g[0] + g[3] + GLANCE_BACK_S for g in self._glances), default=-math.inf),
        )
