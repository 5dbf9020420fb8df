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
- An utterance without a track (an old analysis, no audio) shows no visemes.
- Streams. Frames given by ``extend`` are coarticulated as they come, with the same arithmetic
  as a whole track (closures are made causally, frame by frame; a smoothed frame is final once
  the kernel's later half has arrived, and until then reads the newest frame as the track's
  edge, as a whole track's last frames do). Each extension is a *view* of the track, shown from
  the moment it became known; where it differs from what was shown then, the difference eases
  out over ``mouth_release_s`` (no jump at a seam); after its newest frame the lips hold it
  :data:`STREAM_HOLD_S`, then close as after a whole track's last. The final analysis's own
  track is the last view, joined the same way (the streamed frames are its frames, quantised
  alike, so the join is within a rounding step). Fed before it is needed, a stream shows
  exactly the lips of the whole track. A stream given no frames shows its track only from its
  finish, eased in over ``mouth_release_s`` from then; nothing learnt at ``at`` changes a frame
  before ``at``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from agent_bridge.animation.layers.base import FaceDraft, Streamed, Timeline, Utterance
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
#: How long a stream's lips hold their newest frame before closing, seconds. At real-time pace
#: a frame comes 47.5 ms before its time (the bridge's 100 ms start delay less the estimator's
#: 52.5 ms lookahead), but a sender's jitter or a busy bridge can make it late; closing while
#: waiting for it would make the lips flutter at the chunk rate.
STREAM_HOLD_S = 0.06


def _hann(rate: float) -> tuple[float, ...]:
    """Hann taps spanning :data:`KERNEL_S` at ``rate``, normalised to sum 1 (zeros dropped)."""
    n = max(1, round(KERNEL_S * rate))
    taps = [0.5 - 0.5 * math.cos(2.0 * math.pi * k / n) for k in range(1, n)] or [1.0]
    total = sum(taps)
    return tuple(w / total for w in taps)


class _Closures:
    """Closures made frame by frame (causal: a frame's value reads no later frame).

    A closed frame (``PP`` top over 0.2, or at least 0.5) starts a closure unless it is inside
    the hold of the one before; every frame of a run of closed frames, and the first ``hold``
    frames from a closure's start, get ``PP`` 1.
    """

    def __init__(self, rate: float) -> None:
        self.hold = max(1, round(MIN_CLOSURE_S * rate))
        self.frame = 0  # frames seen
        self.in_run = False  # the frames since the last closure's start were all closed
        self.hold_until = 0

    def apply(self, track: np.ndarray, frames: Sequence[Sequence[float]]) -> None:
        """Set ``track[:, PP]`` (the rows of ``frames``, in order) to the closures' values."""
        pp = track[:, _PP].tolist()
        for i, frame in enumerate(frames):
            k = self.frame + i
            v = pp[i]
            # On top (above a floor, so a silent all-zero frame is no closure) or over half.
            closed = v >= 0.5 or (v > 0.2 and v >= max(frame))
            if self.in_run and closed:
                pp[i] = 1.0
                continue
            self.in_run = False
            if k < self.hold_until:
                pp[i] = 1.0
            elif closed:
                self.in_run, self.hold_until = True, k + self.hold
                pp[i] = 1.0
        self.frame += len(frames)
        track[:, _PP] = pp


def _smoothed(track: np.ndarray, first: int, stop: int, taps: Sequence[float]) -> np.ndarray:
    """Frames ``first .. stop - 1`` of ``track`` through the kernel, clamped to 0..1; frames
    beyond the track's ends are its edge frames (no invented silence)."""
    half = len(taps) // 2
    n = len(track)
    rows = np.arange(first, stop)
    # Each frame's value is 0 + w0 * x[i - half] + w1 * x[i - half + 1] + ..., added in that
    # order (numpy's elementwise float64 arithmetic is the same IEEE rounding as Python's
    # floats, so the values are those of a loop over frames, whatever the slice).
    acc = np.zeros((len(rows), track.shape[1]))
    for k, w in enumerate(taps):
        acc = acc + w * track[np.clip(rows - half + k, 0, n - 1)]
    out: np.ndarray = np.where(acc > 1.0, 1.0, np.where(acc > 0.0, acc, 0.0))
    return out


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
    _Closures(rate).apply(track, frames)
    return [tuple(row) for row in _smoothed(track, 0, n, _hann(rate)).tolist()]


@dataclass(eq=False)
class _View:
    """The lips of a stream as known from utterance time ``known`` on: frames ``0 .. n_final
    - 1`` of the shared final track, then ``tail`` (frames that read the newest frame as the
    edge); ``offset`` (15 values, or ``None``) eases out over ``mouth_release_s`` from
    ``known``; after the last frame the lips hold it ``hold`` seconds, then close."""

    known: float
    rate: float
    track: list[tuple[float, ...]]
    n_final: int
    tail: list[tuple[float, ...]]
    offset: list[float] | None
    hold: float = 0.0  # seconds the last frame is held before the lips close

    @property
    def n(self) -> int:
        return self.n_final + len(self.tail)

    def frame(self, i: int) -> tuple[float, ...]:
        return self.track[i] if i < self.n_final else self.tail[i - self.n_final]


@dataclass(eq=False)
class _StreamLips:
    """A stream's lips, coarticulated extension by extension, and its views (append-only)."""

    rate: float
    closures: _Closures
    raw: np.ndarray  # every frame so far, closures made
    final: list[tuple[float, ...]] = field(default_factory=list)
    steps_done: int = 0
    views: list[_View] = field(default_factory=list)
    view_times: list[float] = field(default_factory=list)


@dataclass(eq=False)
class _Lips:
    """What the layer derived from one utterance record."""

    track: list[tuple[float, ...]]
    rate: float
    shown_from: float  # utterance time from which the track is shown (a stream: its finish)
    done: float  # utterance time from which the lips rest (before any handover)
    views: list[_View] = field(default_factory=list)  # a stream's, when it was given frames
    view_times: list[float] = field(default_factory=list)


_ZERO: tuple[float, ...] = (0.0,) * len(VISEMES)


def _smoothstep(u: float) -> float:
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


def _view_track(view: _View, tau: float, release: float) -> Sequence[float]:
    """A view's frames at utterance time ``tau``: interpolated, then held and closing after the
    last."""
    last = view.n - 1
    if last < 0:
        return _ZERO
    x = max(0.0, tau * view.rate)
    if x < last:
        i = int(x)
        u = x - i
        a, b = view.frame(i), view.frame(i + 1)
        return [p + (q - p) * u for p, q in zip(a, b, strict=True)]
    after = (x - last) / view.rate - view.hold
    if after <= 0.0:
        return list(view.frame(last))
    fade = 1.0 - _smoothstep(after / release)
    return [p * fade for p in view.frame(last)]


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
        streamed = utt.streamed
        if streamed is not None and streamed.viseme_steps:
            lips = self._streamed_lips(utt, streamed)
        elif utt.open or not utt.visemes:
            lips = _Lips([], utt.viseme_rate, math.inf, 0.0)
        else:
            shown_from = -math.inf
            if streamed is not None:
                finished = streamed.finished_at
                shown_from = math.inf if finished is None else finished
            track = coarticulate(utt.visemes, utt.viseme_rate)
            end = (len(track) - 1) / utt.viseme_rate + release
            lips = _Lips(track, utt.viseme_rate, shown_from, end if shown_from < end else 0.0)
        if not utt.open:
            utt.cache[self.name] = lips
        return lips

    def _streamed_lips(self, utt: Utterance, streamed: Streamed) -> _Lips:
        """A stream's lips from its views; once finished, the final track is the last view."""
        release = self.config.mouth_release_s
        state = self._stream_state(streamed)
        views, times = list(state.views), list(state.view_times)
        lips = _Lips([], state.rate, -math.inf, math.inf, views, times)
        if utt.open:
            return lips
        known = streamed.finished_at
        if known is not None:  # finished (an abandoned stream keeps its streamed views)
            track = coarticulate(utt.visemes, utt.viseme_rate) if utt.visemes else []
            final = _View(known, utt.viseme_rate, track, len(track), [], None)
            if known > 0:
                before = self._view_value(views, times, known)
                after = _view_track(final, known, release)
                final.offset = [b - a for b, a in zip(before, after, strict=True)]
            views.append(final)
            times.append(known)
            lips.rate = utt.viseme_rate
        last = views[-1]
        shown = (last.n - 1) / lips.rate + last.hold + release if last.n else 0.0
        lips.done = max(last.known + release, shown)
        return lips

    def _stream_state(self, streamed: Streamed) -> _StreamLips:
        """The stream's coarticulated frames and views, grown by the steps not yet seen."""
        rate = streamed.viseme_rate
        state = streamed.cache.get(self.name)
        if not isinstance(state, _StreamLips):
            state = _StreamLips(rate, _Closures(rate), np.zeros((0, len(VISEMES))))
            streamed.cache[self.name] = state
        taps = _hann(rate)
        # A frame is final once the kernel's later taps have frames under them.
        later = len(taps) - 1 - len(taps) // 2
        release = self.config.mouth_release_s
        for known, frames in streamed.viseme_steps[state.steps_done :]:
            before = self._view_value(state.views, state.view_times, known)
            new = np.array(frames, dtype=np.float64)
            state.closures.apply(new, frames)
            state.raw = np.concatenate((state.raw, new))
            n = len(state.raw)
            n_final = max(0, n - later)
            if n_final > len(state.final):
                done = _smoothed(state.raw, len(state.final), n_final, taps)
                state.final.extend(tuple(row) for row in done.tolist())
            tail = [tuple(row) for row in _smoothed(state.raw, n_final, n, taps).tolist()]
            if state.views and state.views[-1].known >= known:
                state.views.pop()  # same moment: one view
                state.view_times.pop()
                before = self._view_value(state.views, state.view_times, known)
            view = _View(known, rate, state.final, n_final, tail, None, STREAM_HOLD_S)
            if known > 0:  # known before playback: nothing was shown that it must join
                after = _view_track(view, known, release)
                view.offset = [b - a for b, a in zip(before, after, strict=True)]
            state.views.append(view)
            state.view_times.append(known)
        state.steps_done = len(streamed.viseme_steps)
        return state

    def _view_value(
        self, views: list[_View], view_times: list[float], tau: float
    ) -> Sequence[float]:
        """A stream's lips at utterance time ``tau`` from the views known by then."""
        j = bisect_right(view_times, tau) - 1
        if j < 0:
            return _ZERO
        view = views[j]
        release = self.config.mouth_release_s
        value = _view_track(view, tau, release)
        offset = view.offset
        if offset is not None:
            fade = (tau - view.known) / release
            if fade < 1.0:
                keep = 1.0 - _smoothstep(fade)
                value = [v + o * keep for v, o in zip(value, offset, strict=True)]
        return value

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
        if lips.views:
            return self._view_value(lips.views, lips.view_times, tau)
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
