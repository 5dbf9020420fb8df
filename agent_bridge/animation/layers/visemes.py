"""The viseme layer: the lips' shape from the analysis's viseme track (the 15 ``viseme_*``).

The analysis carries the predictor's viseme weights (posteriors, 100 Hz); this layer turns them
into coarticulated shape weights, once per utterance record (cached), and interpolates them at
query time. The jaw is not here: ``mouthOpen`` (the mouth layer, before this one) keeps
following loudness; rigs add the lip shapes on top (``docs/ANIMATION.md``, the mouth-region
rule).

Rules this file keeps:

- Closures are made, not averaged away: where ``PP`` is the top viseme (over 0.2) or at least
  0.5, its target is 1 (lips shut), held at least :data:`MIN_CLOSURE_S` (a bilabial closure
  lasts 40-100 ms; the estimator's is often one or two frames).
- Coarticulation: each channel is convolved with a Hann kernel :data:`KERNEL_S` wide (zero
  phase: the lips start to round before an /o/ as people's do, and ease out after it), so
  neighbouring shapes blend. The kernel's largest tap is a fifth of its sum, so no channel moves
  by more than 0.2 per 10 ms frame (no flicker), and every value stays in [0, 1].
- Pure: no clock; ``sample(t)`` depends only on the last layout. At a handover the lips
  cross-fade from what the previous utterance left over ``mouth_release_s``, as the mouth does;
  after the last frame they close over ``mouth_release_s``.
- An utterance without a track (an old analysis, no audio) shows no visemes; a stream shows
  them only from its finish (its track comes with the final analysis), eased in over
  ``mouth_release_s`` from then - nothing learnt at the finish changes an earlier frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent_bridge.animation.layers.base import FaceDraft, Timeline, Utterance
from agent_bridge.animation.tuning import EngineConfig
from schemas import VISEMES
from schemas.channels import CHANNEL_INDEX

#: The channels, :data:`schemas.VISEMES` order.
VISEME_CHANNELS: tuple[str, ...] = tuple(f"viseme_{v}" for v in VISEMES)
_INDEX = tuple(CHANNEL_INDEX[c] for c in VISEME_CHANNELS)
#: The channels are declared in a row, so a frame's 15 values go in as one slice.
_SLICE = slice(_INDEX[0], _INDEX[-1] + 1)
if tuple(range(_SLICE.start, _SLICE.stop)) != _INDEX:  # pragma: no cover - a declaration mistake
    raise RuntimeError("the viseme channels must be declared one after another")
_PP = VISEMES.index("PP")
#: Width of the coarticulation kernel, seconds (nine 10 ms taps, +-40 ms).
KERNEL_S = 0.1
#: Shortest closure shown, seconds.
MIN_CLOSURE_S = 0.04


def _hann(rate: float) -> tuple[float, ...]:
    """Hann taps spanning :data:`KERNEL_S` at ``rate``, normalised to sum 1 (zeros dropped)."""
    n = max(1, round(KERNEL_S * rate))
    taps = [0.5 - 0.5 * math.cos(2.0 * math.pi * k / n) for k in range(1, n)] or [1.0]
    total = sum(taps)
    return tuple(w / total for w in taps)


def coarticulate(frames: Sequence[Sequence[float]], rate: float) -> list[tuple[float, ...]]:
    """The shape weights of a viseme track: closures made, then each channel smoothed.

    Args:
        frames: per frame, the 15 viseme weights (0..1) in :data:`schemas.VISEMES` order.
        rate: frames per second.

    Returns:
        one tuple of 15 weights in [0, 1] per frame.
    """
    n = len(frames)
    if n == 0:
        return []
    track = np.array(frames, dtype=np.float64)[:, : len(VISEMES)]
    pp = track[:, _PP].tolist()
    # On top (above a floor, so a silent all-zero frame is no closure) or over half.
    closed = [pp[i] >= 0.5 or (pp[i] > 0.2 and pp[i] >= max(frames[i])) for i in range(n)]
    hold = max(1, round(MIN_CLOSURE_S * rate))
    i = 0
    while i < n:
        if closed[i]:
            j = i
            while j < n and closed[j]:
                j += 1
            for k in range(i, min(n, max(j, i + hold))):
                pp[k] = 1.0
            i = max(j, i + hold)
        else:
            i += 1
    track[:, _PP] = pp
    taps = _hann(rate)
    half = len(taps) // 2
    # Beyond the ends the track is what its edge frames say (no invented silence): edge padding.
    # Each frame's value is 0 + w0 * x[i - half] + w1 * x[i - half + 1] + ..., added in that
    # order, over every frame and channel at once (numpy's elementwise float64 arithmetic is
    # the same IEEE rounding as Python's floats, so the values are those of a loop over frames).
    padded = np.pad(track, ((half, len(taps) - 1 - half), (0, 0)), mode="edge")
    acc = np.zeros_like(track)
    for k, w in enumerate(taps):
        acc = acc + w * padded[k : k + n]
    clamped = np.where(acc > 1.0, 1.0, np.where(acc > 0.0, acc, 0.0))
    return [tuple(row) for row in clamped.tolist()]


@dataclass(eq=False)
class _Lips:
    """What the layer derived from one utterance record."""

    track: list[tuple[float, ...]]
    rate: float
    shown_from: float  # utterance time from which the track is shown (a stream: its finish)
    done: float  # utterance time from which the lips rest (before any handover)


_ZERO: tuple[float, ...] = (0.0,) * len(VISEMES)


def _smoothstep(u: float) -> float:
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


class VisemeLayer:
    """The analysis's viseme track to the 15 ``viseme_*`` channels, coarticulated."""

    name = "visemes"
    channels: tuple[str, ...] = VISEME_CHANNELS
    living = False

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        # Tuned by EngineConfig (mouth_release_s: the lips are as fast as the mouth).
        self.config = config
        self._lips: list[_Lips] = []
        self._starts: list[float] = []
        self._entry: list[tuple[float, ...]] = []
        self._rest = -math.inf

    def layout(self, timeline: Timeline) -> None:
        self._starts = timeline.starts
        self._lips = [self._derive(u) for u in timeline.utts]
        self._entry = []
        if not timeline.utts:
            self._rest = -math.inf
            return
        carried = timeline.utts[0].carried(self.name)
        entry = carried if isinstance(carried, tuple) else _ZERO
        for k in range(len(timeline.utts)):
            if k > 0:
                entry = tuple(self._value(k - 1, timeline.starts[k] - timeline.starts[k - 1]))
            self._entry.append(entry)
        last = len(timeline.utts) - 1
        release = self.config.mouth_release_s
        self._rest = timeline.starts[last] + max(self._lips[last].done, release)
        if timeline.utts[last].open:
            self._rest = math.inf

    def _derive(self, utt: Utterance) -> _Lips:
        cached = utt.cache.get(self.name)
        if isinstance(cached, _Lips):
            return cached
        release = self.config.mouth_release_s
        if utt.open or not utt.visemes:
            lips = _Lips([], utt.viseme_rate, math.inf, 0.0)
        else:
            shown_from = -math.inf
            if utt.streamed is not None:
                finished = utt.streamed.finished_at
                shown_from = math.inf if finished is None else finished
            track = coarticulate(utt.visemes, utt.viseme_rate)
            end = (len(track) - 1) / utt.viseme_rate + release
            lips = _Lips(track, utt.viseme_rate, shown_from, end if shown_from < end else 0.0)
        if not utt.open:
            utt.cache[self.name] = lips
        return lips

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        # The draft's viseme channels start at 0 (only this layer writes them), so lips at rest
        # (no track, or none shown yet) need no writing.
        if shown < 0:
            entry = self._entry[0] if self._entry else _ZERO
            if entry is not _ZERO:
                face.values[_SLICE] = entry
            return
        value = self._value(shown, t - self._starts[shown])
        if value is not _ZERO:
            face.values[_SLICE] = [1.0 if v > 1.0 else (v if v > 0.0 else 0.0) for v in value]

    def _value(self, k: int, tau: float) -> Sequence[float]:
        # Lists, not tuples, per frame (a list comprehension is cheaper than tuple(generator)).
        release = self.config.mouth_release_s
        lips = self._lips[k]
        value = self._track_value(lips, tau)
        if tau < release:
            entry = self._entry[k] if k < len(self._entry) else _ZERO
            if entry is _ZERO and value is _ZERO:
                return _ZERO  # 0 + (0 - 0) * s: the blend of rest with rest
            s = _smoothstep(tau / release)
            value = [e + (v - e) * s for e, v in zip(entry, value, strict=True)]
        return value

    def _track_value(self, lips: _Lips, tau: float) -> Sequence[float]:
        track = lips.track
        if not track or tau < lips.shown_from:
            return _ZERO
        release = self.config.mouth_release_s
        x = max(0.0, tau * lips.rate)
        last = len(track) - 1
        if x < last:
            i = int(x)
            u = x - i
            a, b = track[i], track[i + 1]
            value = [p + (q - p) * u for p, q in zip(a, b, strict=True)]
        else:
            fade = 1.0 - _smoothstep((x - last) / lips.rate / release)
            value = [p * fade for p in track[last]]
        if tau - lips.shown_from < release:
            gain = _smoothstep((tau - lips.shown_from) / release)
            value = [v * gain for v in value]
        return value

    def carry(self, index: int) -> object:
        return self._entry[index]

    def rest_time(self) -> float:
        return self._rest
