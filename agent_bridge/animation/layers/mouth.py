"""The mouth layer: the talking mouth (``mouthOpen``) from the voice envelope or the oscillator.

``mouth="envelope"`` (default): the voice envelope (RMS dB at ``envelope_rate`` Hz) is mapped to
0..1 under a noise floor, smoothed with attack/release time constants on the envelope's own
sample clock (once per utterance), and linearly interpolated at query time; after the last
sample it closes over ``mouth_release_s``. ``mouth="oscillator"``: the paper's triangle wave, a
step of ``oscillator_step`` per frame at ``fps`` expressed as a rate (0.05 x 30 = 1.5 per
second), reversing at 0 and 1, running during each sentence from the value the mouth has when it
starts, and closing at the same rate after it. At a handover the mouth cross-fades from the value
the previous utterance left over ``mouth_release_s`` (the mouth is a fast articulator: a longer
fade would damp the first syllable).

Streams. The mouth of a stream follows the envelope samples known so far: each sample's opening
is mapped against the loudest sample up to it or ``stream_peak_db``, whichever is louder (the
peak so far, not the whole utterance's peak); after the newest sample the mouth closes as after
the last one - it never invents speech - and when later samples arrive, or the final analysis
replaces the streamed track, the mouth moves to the new track through an offset that eases out
over ``mouth_release_s`` (a *view* of the track per moment something became known). With the
oscillator a stream's mouth stays closed until its finish (sentence spans are known only then).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field

from agent_bridge.animation.layers.base import FaceDraft, Streamed, Timeline, Utterance
from agent_bridge.animation.mouth import envelope_opening, smooth_attack_release, triangle
from agent_bridge.animation.tuning import EngineConfig
from schemas.channels import CHANNEL_INDEX

_MOUTH = CHANNEL_INDEX["mouthOpen"]


@dataclass(eq=False)
class _View:
    """The mouth track of a stream as known from utterance time ``known`` on.

    ``track`` None means the utterance's own (final) mouth; otherwise the first ``n`` samples of
    the streamed track. ``offset`` eases out over ``mouth_release_s`` from ``known``.
    """

    known: float
    track: list[float] | None
    n: int
    offset: float
    rate: float


@dataclass(eq=False)
class _StreamTrack:
    """A stream's mouth track, built sample by sample (peak so far), and its views."""

    track: list[float] = field(default_factory=list)
    peak: float = -math.inf
    y: float = 0.0
    steps_done: int = 0
    views: list[_View] = field(default_factory=list)
    view_times: list[float] = field(default_factory=list)


@dataclass(eq=False)
class _Mouth:
    """What the layer derived from one utterance record."""

    track: tuple[float, ...]
    rate: float
    oscillator: tuple[tuple[float, float, float, float], ...]
    views: list[_View]
    view_times: list[float]
    done: float  # utterance time from which this mouth stays closed (before any handover)


def _smoothstep(u: float) -> float:
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


def _track_value(
    track: Sequence[float], n: int, rate: float, tau: float, release_s: float
) -> float:
    """The first ``n`` samples of a mouth track at ``tau``: interpolated, then closing."""
    x = tau * rate
    x = x if x > 0.0 else 0.0
    last = n - 1
    if last < 0:
        return 0.0
    if x < last:
        i = int(x)
        return track[i] + (track[i + 1] - track[i]) * (x - i)
    after = (x - last) / rate / release_s
    return track[last] * (1.0 - _smoothstep(after))


class MouthLayer:
    """The voice envelope (or the paper's oscillator) to ``mouthOpen``."""

    name = "mouth"
    channels: tuple[str, ...] = ("mouthOpen",)
    living = False

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        # Tuned by EngineConfig (its fields predate per-layer settings); ``settings`` is unused.
        self.config = config
        self._mouths: list[_Mouth] = []
        self._starts: list[float] = []
        self._entry: list[float] = []
        self._rest = -math.inf

    # layout ---------------------------------------------------------------------------------
    def layout(self, timeline: Timeline) -> None:
        cfg = self.config
        self._starts = timeline.starts
        self._mouths = [self._derive(u) for u in timeline.utts]
        self._entry = []
        if not timeline.utts:
            self._rest = -math.inf
            return
        carried = timeline.utts[0].carried(self.name)
        entry = float(carried) if isinstance(carried, float) else 0.0
        for k in range(len(timeline.utts)):
            if k > 0:
                begin = timeline.starts[k] - timeline.starts[k - 1]
                entry = self._value(k - 1, begin)
            self._entry.append(entry)
        last = len(timeline.utts) - 1
        self._rest = timeline.starts[last] + max(self._mouths[last].done, cfg.mouth_release_s)
        if timeline.utts[last].open:
            self._rest = math.inf

    def _derive(self, utt: Utterance) -> _Mouth:
        cached = utt.cache.get(self.name)
        if isinstance(cached, _Mouth):
            return cached  # a closed record never changes what its mouth is
        streamed = utt.streamed
        if streamed is None:
            track, rate, oscillator = self._own_track(utt)
            mouth = _Mouth(track, rate, oscillator, [], [], 0.0)
        elif utt.open:
            # Grows with each extension: derived again at each layout, never cached.
            stream = self._stream_track(streamed)
            return _Mouth((), streamed.rate, (), stream.views, stream.view_times, math.inf)
        else:
            stream = self._stream_track(streamed)
            track, rate, oscillator = self._own_track(utt)
            mouth = _Mouth(
                track, rate, oscillator, list(stream.views), list(stream.view_times), 0.0
            )
            known = streamed.finished_at
            if known is not None:  # finished (an abandoned stream keeps its streamed views)
                final = _View(known, None, 0, 0.0, rate)
                if known > 0:
                    before = self._view_mouth(stream.views, stream.view_times, None, known)
                    final.offset = before - self._base_mouth(mouth, known)
                mouth.views.append(final)
                mouth.view_times.append(known)
        mouth.done = self._mouth_done(mouth)
        utt.cache[self.name] = mouth
        return mouth

    def _own_track(
        self, utt: Utterance
    ) -> tuple[tuple[float, ...], float, tuple[tuple[float, float, float, float], ...]]:
        cfg = self.config
        track: tuple[float, ...] = ()
        rate = float(utt.envelope_rate)
        if cfg.mouth == "envelope" and utt.envelope_db:
            opening = envelope_opening(
                utt.envelope_db, cfg.envelope_floor_db, cfg.envelope_range_db
            )
            track = tuple(
                smooth_attack_release(opening, rate, cfg.mouth_attack_s, cfg.mouth_release_s)
            )
        oscillator = []
        if cfg.mouth == "oscillator":
            speed = cfg.oscillator_rate
            closing_from, closed_at = 0.0, -math.inf
            for s0, e0 in utt.spans:
                # The mouth rises from whatever is left of the previous sentence's closing.
                rest = max(0.0, closing_from - speed * (s0 - closed_at))
                at_end = triangle(rest + speed * (e0 - s0))
                oscillator.append((s0, e0, rest, at_end))
                closing_from, closed_at = at_end, e0
        return track, rate, tuple(oscillator)

    def _stream_track(self, streamed: Streamed) -> _StreamTrack:
        """The stream's track and views, grown by the steps not yet seen (append-only)."""
        cfg = self.config
        state = streamed.cache.get(self.name)
        if not isinstance(state, _StreamTrack):
            state = _StreamTrack()
            streamed.cache[self.name] = state
        if cfg.mouth != "envelope":
            state.steps_done = len(streamed.steps)
            return state
        rate = streamed.rate
        for known, levels in streamed.steps[state.steps_done :]:
            before = self._view_mouth(state.views, state.view_times, None, known)
            self._grow(state, rate, levels)
            if state.views and state.views[-1].known >= known:
                state.views.pop()  # same moment: one view
                state.view_times.pop()
                before = self._view_mouth(state.views, state.view_times, None, known)
            track = state.track
            offset = before - _track_value(track, len(track), rate, known, cfg.mouth_release_s)
            # Known before playback: nothing was shown that the new track must join.
            state.views.append(_View(known, track, len(track), offset if known > 0 else 0.0, rate))
            state.view_times.append(known)
        state.steps_done = len(streamed.steps)
        return state

    def _grow(self, state: _StreamTrack, rate: float, levels: Sequence[float]) -> None:
        """Append mouth samples: opening against the peak so far (at least ``stream_peak_db``),
        then the one-pole filter."""
        cfg = self.config
        up = 1.0 - math.exp(-1.0 / (rate * cfg.mouth_attack_s))
        down = 1.0 - math.exp(-1.0 / (rate * cfg.mouth_release_s))
        peak, y = state.peak, state.y
        for v in levels:
            peak = max(peak, v)
            top = max(peak, cfg.stream_peak_db)
            low = max(top - cfg.envelope_range_db, cfg.envelope_floor_db)
            x = 0.0 if top <= low else min(1.0, max(0.0, (v - low) * (1.0 / (top - low))))
            y += (up if x > y else down) * (x - y)
            state.track.append(y)
        state.peak, state.y = peak, y

    # sampling -------------------------------------------------------------------------------
    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        if shown < 0:
            face.values[_MOUTH] = self._entry[0] if self._entry else 0.0
            return
        face.values[_MOUTH] = self._value(shown, t - self._starts[shown])

    def _value(self, k: int, tau: float) -> float:
        cfg = self.config
        mouth = self._mouths[k]
        entry = self._entry[k] if k < len(self._entry) else 0.0
        if mouth.views:
            value = self._view_mouth(mouth.views, mouth.view_times, mouth, tau)
        else:
            value = self._base_mouth(mouth, tau)
        if tau < cfg.mouth_release_s:
            value = entry + (value - entry) * _smoothstep(tau / cfg.mouth_release_s)
        # min(1, max(0, value)), without the calls (sampled on every frame).
        value = value if value > 0.0 else 0.0
        return value if value < 1.0 else 1.0

    def _view_mouth(
        self, views: list[_View], view_times: list[float], base: _Mouth | None, tau: float
    ) -> float:
        """A stream's mouth at utterance time ``tau`` from the views known by then; ``base``
        holds the final analysis's own mouth (the last view of a finished stream)."""
        j = bisect_right(view_times, tau) - 1
        if j < 0:
            return 0.0
        view = views[j]
        release = self.config.mouth_release_s
        if view.track is None:
            value = 0.0 if base is None else self._base_mouth(base, tau)
        else:
            value = _track_value(view.track, view.n, view.rate, tau, release)
        fade = (tau - view.known) / release
        if fade < 1.0:
            value += view.offset * (1.0 - _smoothstep(fade))
        return value

    def _base_mouth(self, mouth: _Mouth, tau: float) -> float:
        """The mouth of a fed (or finished) utterance at ``tau``, before any handover fade."""
        cfg = self.config
        if cfg.mouth == "envelope":
            return _track_value(mouth.track, len(mouth.track), mouth.rate, tau, cfg.mouth_release_s)
        spans = mouth.oscillator
        j = bisect_right(spans, (tau, math.inf)) - 1
        if j < 0:
            return 0.0
        s0, e0, rest, at_end = spans[j]
        if tau < e0:
            return triangle(rest + cfg.oscillator_rate * (tau - s0))
        return max(0.0, at_end - cfg.oscillator_rate * (tau - e0))

    def _mouth_done(self, mouth: _Mouth) -> float:
        """Utterance time from which the mouth stays closed (before any handover blend)."""
        cfg = self.config
        if mouth.views:
            view = mouth.views[-1]
            if view.track is not None:
                shown = (view.n - 1) / view.rate + cfg.mouth_release_s if view.n else 0.0
            else:
                shown = self._base_done(mouth)
            return max(view.known + cfg.mouth_release_s, shown)
        return self._base_done(mouth)

    def _base_done(self, mouth: _Mouth) -> float:
        cfg = self.config
        if cfg.mouth == "envelope":
            if not mouth.track:
                return 0.0
            return (len(mouth.track) - 1) / mouth.rate + cfg.mouth_release_s
        if not mouth.oscillator:
            return 0.0
        _, e0, _, at_end = mouth.oscillator[-1]
        return e0 + at_end / cfg.oscillator_rate

    # handover and rest ----------------------------------------------------------------------
    def carry(self, index: int) -> object:
        return self._entry[index]

    def rest_time(self) -> float:
        return self._rest
