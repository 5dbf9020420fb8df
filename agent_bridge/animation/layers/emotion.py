"""The emotion layer: the five magnitudes as eased ramps, and the talking gate.

Each emotion channel follows *eased ramps*. An event sets a channel's target ``g`` at time
``t0``; from the value ``x0`` the channel has at ``t0`` it moves as
``x0 + (g - x0) * smoothstep((t - t0) / T)`` and reaches ``g`` exactly after ``T`` seconds. The
events of one utterance (times relative to its start):

- at 0, the handover: targets neutral, ``T = blend_s`` (an interrupted expression blends out);
- at each sentence start (or when the sentence became known, if later): targets that sentence's
  magnitudes, ``T = attack_s`` for a channel that rises, ``release_s`` for one that falls;
  between sentences the channels hold. A sentence the predictor is unsure of (``confidence``
  below ``confidence_full``) targets only that fraction of the way from where each channel is;
- at the end of the audio (no earlier than a stream's finish): targets neutral, ``T = relax_s``.

A smoothstep between two values in [0, 1] never leaves [0, 1] (no overshoot) and moves at most
``1.5 / T`` per second, so the per-frame change is bounded by ``1.5 * dt / min(T)``. The values at
event times are computed once per layout; a sample is a bisection and six closed-form ramps.

The talking gate is a sixth ramp, not a channel: it goes to 1 at the first sentence's start (once
known) and back to 0 at the last sentence's end, no earlier than a stream's finish
(``T = blend_s`` both ways). The engine turns it into the mouth-region limit.

Events of an utterance after its active period (from the next utterance's start on) are dropped.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

from agent_bridge.animation.layers.base import FaceDraft, Timeline
from agent_bridge.animation.tuning import EngineConfig
from schemas.channels import CHANNEL_INDEX
from schemas.messages import EMOTIONS

#: One eased ramp: (t0 seconds, value at t0, target, 1 / duration in 1/s; 0 for a constant).
Ramp = tuple[float, float, float, float]

_N = len(EMOTIONS)
#: Ramp channels: the five emotions, then the talking gate.
_N_RAMPS = _N + 1
_GATE = _N
_ALL_EMOTIONS = tuple(range(_N))
_SLOTS = tuple(CHANNEL_INDEX[e] for e in EMOTIONS)
#: The emotion channels are declared in a row: a settled state goes in as one slice.
_EMOTION_SLICE = slice(_SLOTS[0], _SLOTS[-1] + 1)
if tuple(range(_EMOTION_SLICE.start, _EMOTION_SLICE.stop)) != _SLOTS:  # pragma: no cover
    raise RuntimeError("the emotion channels must be declared one after another")
_NEUTRAL = (0.0,) * _N_RAMPS


#: A state's ramps once all have arrived: from when (caller's clock), the five emotion channels'
#: values then and the gate's (each as :meth:`EmotionLayer.sample` computes it from then on).
Settled = tuple[float, tuple[float, ...], float]


def _clamped(v: float) -> float:
    return 1.0 if v > 1.0 else (v if v > 0.0 else 0.0)


def _arrival(ramp: Ramp) -> float:
    """The first time ``t`` (a float) at which the ramp's ``(t - t0) * inv >= 1``: it holds its
    target from then on, since that product never decreases as ``t`` grows. ``-inf`` for a
    constant (``inv == 0``), whose value never changes; ``inf`` (never) when it is not within a
    few ulps of ``t0 + 1 / inv``."""
    t0, _, _, inv = ramp
    if inv == 0.0:
        return -math.inf
    t = t0 + 1.0 / inv
    for _ in range(64):
        if not math.isfinite(t):
            break
        earlier = math.nextafter(t, -math.inf)
        if (t - t0) * inv < 1.0:
            t = math.nextafter(t, math.inf)
        elif (earlier - t0) * inv >= 1.0:
            t = earlier
        else:
            return t
    return math.inf


def _settle(ramps: tuple[Ramp, ...]) -> Settled:
    """When all ``ramps`` have arrived, and the values :meth:`EmotionLayer.sample` gives then: a
    ramp's target, or a constant's value (its ``u`` is 0 at any time)."""
    values = [_clamped(g if inv > 0.0 else x0 + (g - x0) * 0.0) for _, x0, g, inv in ramps]
    return max(_arrival(r) for r in ramps), tuple(values[:_GATE]), values[_GATE]


def ease(ramp: Ramp, t: float) -> float:
    """A ramp's value at ``t``."""
    t0, x0, g, inv = ramp
    u = (t - t0) * inv
    if u >= 1.0:
        return g
    return x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))


class EmotionLayer:
    """Sentence magnitudes to the emotion channels, and the talking gate."""

    name = "emotion"
    channels: tuple[str, ...] = EMOTIONS
    living = False

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        # Tuned by EngineConfig (its fields predate per-layer settings); ``settings`` is unused.
        self.config = config
        self._times: list[float] = []
        self._ramps: list[tuple[Ramp, ...]] = []
        self._initial: tuple[Ramp, ...] = tuple((0.0, 0.0, 0.0, 0.0) for _ in range(_N_RAMPS))
        self._rest = -math.inf
        self._starts: list[float] = []
        # Per state, the initial one first: when all its ramps have arrived, and the values.
        self._settled: list[Settled] = [_settle(self._initial)]

    def layout(self, timeline: Timeline) -> None:
        cfg = self.config
        times: list[float] = []
        states: list[tuple[Ramp, ...]] = []
        self._times, self._ramps, self._starts = times, states, timeline.starts
        if not timeline.utts:
            self._initial = tuple((0.0, 0.0, 0.0, 0.0) for _ in range(_N_RAMPS))
            self._settled = [_settle(self._initial)]
            self._rest = -math.inf
            return
        carried = timeline.utts[0].carried(self.name)
        values = carried if isinstance(carried, tuple) else (0.0,) * _N_RAMPS
        initial = tuple((0.0, float(v), float(v), 0.0) for v in values)
        self._initial = initial
        ramps = list(initial)
        ends = [0.0] * _N_RAMPS

        def retarget(
            t0: float,
            targets: tuple[float, ...],
            which: tuple[int, ...],
            rise: float,
            fall: float,
            *,
            weight: float = 1.0,
        ) -> None:
            for c in which:
                x0 = ease(ramps[c], t0)
                # Exactly the target when certain (x0 + 1 * (g - x0) can miss it by an ulp).
                g = targets[c] if weight >= 1.0 else x0 + weight * (targets[c] - x0)
                duration = rise if g > x0 else fall
                ramps[c] = (t0, x0, g, 1.0 / duration)
                # Kept exactly: t0 + 1 / (1 / d) can land an ulp past t0 + d.
                ends[c] = t0 + duration

        everything = tuple(range(_N_RAMPS))
        for k, utt in enumerate(timeline.utts):
            begin, bound = timeline.starts[k], timeline.bounds[k]
            # (time, order at equal times, kind, payload)
            events: list[tuple[float, int, str, tuple[float, ...]]] = [(begin, 0, "handover", ())]
            known = utt.known or (-math.inf,) * len(utt.spans)
            sure = utt.confidences or (None,) * len(utt.spans)
            for (s0, _), mags, seen, conf in zip(
                utt.spans, utt.magnitudes, known, sure, strict=True
            ):
                # The sentence's weight rides after its five magnitudes.
                events.append((begin + max(s0, seen), 1, "sentence", (*mags, self._weight(conf))))
            if utt.spans:
                events.append((begin + max(utt.spans[0][0], known[0]), 2, "gate_on", ()))
                if not utt.open:
                    gate_off = max(utt.spans[-1][1], utt.closed)
                    events.append((begin + gate_off, 3, "gate_off", ()))
            if not utt.open:
                events.append((begin + max(utt.end, utt.closed), 4, "end", ()))
            events.sort(key=lambda e: (e[0], e[1]))
            for when, _, kind, payload in events:
                if when >= bound and kind != "handover":
                    continue
                if kind == "handover":
                    retarget(when, _NEUTRAL, everything, cfg.blend_s, cfg.blend_s)
                elif kind == "sentence":
                    targets, weight = (*payload[:_N], 0.0), payload[_N]
                    rise, fall = cfg.attack_s, cfg.release_s
                    retarget(when, targets, _ALL_EMOTIONS, rise, fall, weight=weight)
                elif kind == "gate_on":
                    retarget(when, (*_NEUTRAL[:_GATE], 1.0), (_GATE,), cfg.blend_s, cfg.blend_s)
                elif kind == "gate_off":
                    retarget(when, _NEUTRAL, (_GATE,), cfg.blend_s, cfg.blend_s)
                else:
                    retarget(when, _NEUTRAL, _ALL_EMOTIONS, cfg.relax_s, cfg.relax_s)
                times.append(when)
                states.append(tuple(ramps))
        self._settled = [_settle(r) for r in (initial, *states)]
        self._rest = max(ends)

    def _weight(self, confidence: float | None) -> float:
        """How far a sentence moves the face toward its magnitudes (1: all the way)."""
        full = self.config.confidence_full
        if confidence is None or full <= 0.0 or confidence >= full:
            return 1.0
        return max(0.0, confidence) / full

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        i = bisect_right(self._times, t) - 1
        arrived, emotions, gate = self._settled[i + 1]
        if t >= arrived:  # most of the time: every ramp holds its target
            face.values[_EMOTION_SLICE] = emotions
            face.gate = gate
            return
        ramps = self._ramps[i] if i >= 0 else self._initial
        values = face.values
        # The five emotions (zip stops after them), then the gate.
        for slot, (t0, x0, g, inv) in zip(_SLOTS, ramps, strict=False):
            u = (t - t0) * inv
            # Clamped: a smoothstep between values in [0, 1] may still round 1 ulp outside.
            v = g if u >= 1.0 else x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))
            values[slot] = 1.0 if v > 1.0 else (v if v > 0.0 else 0.0)
        t0, x0, g, inv = ramps[_GATE]
        u = (t - t0) * inv
        v = g if u >= 1.0 else x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))
        face.gate = 1.0 if v > 1.0 else (v if v > 0.0 else 0.0)

    def carry(self, index: int) -> object:
        begin = self._starts[index]
        # The ramp states just before the heir's handover event, as the full layout has them.
        i = bisect_left(self._times, begin) - 1
        before = self._ramps[i] if i >= 0 else self._initial
        return tuple(ease(r, begin) for r in before)

    def rest_time(self) -> float:
        return self._rest
