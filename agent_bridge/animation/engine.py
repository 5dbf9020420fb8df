"""The animation engine: utterance analyses in, the face's channels at any time t out.

Theory of operation
===================

The engine is a pure object. The caller feeds it analyses (:class:`schemas.Analysis`: sentences
with spans and magnitudes, and the voice envelope) with the time playback starts on the caller's
clock, and asks for the channels at any time ``t`` on that clock. It never reads a clock, sleeps or
does I/O, and it keeps no per-frame state: ``channels_at(t)`` is a pure function of what was fed
and when it starts, so any ``t`` in any order gives the same answer, 30 fps and 60 fps sample the
same trajectory, and every process fed the same analyses shows the same face.

Timeline. Fed utterances are ordered by (start, utterance id) - the id breaks ties so that
processes agree. With ``on_new_utterance="interrupt"`` each utterance is shown from its start until
the next one starts; with ``"queue"`` an utterance's effective start is pushed back to the end of
the audio of the one before it. The span during which an utterance is shown is its *active
period*; its events after that period are dropped.

Emotion channels (happy, sad, angry, afraid, surprised) follow *eased ramps*. An event sets a
channel's target ``g`` at time ``t0``; from the value ``x0`` the channel has at ``t0`` it moves as
``x0 + (g - x0) * smoothstep((t - t0) / T)`` and reaches ``g`` exactly after ``T`` seconds. The
events of one utterance (times relative to its start):

- at 0, the handover: targets neutral, ``T = blend_s`` (an interrupted expression blends out);
- at each sentence start: targets that sentence's magnitudes, ``T = attack_s`` for a channel that
  rises, ``release_s`` for one that falls; between sentences the channels hold;
- at the end of the audio: targets neutral, ``T = relax_s``.

A smoothstep between two values in [0, 1] never leaves [0, 1] (no overshoot) and moves at most
``1.5 / T`` per second, so the per-frame change is bounded by ``1.5 * dt / min(T)``. The values at
event times are computed once when the timeline is rebuilt (after a feed, a re-time or a prune);
a query is two bisections and six closed-form evaluations.

Talking gate. A sixth ramp channel, not shown as a channel of its own, goes to 1 at the first
sentence's start and back to 0 at the last sentence's end (``T = blend_s`` both ways). It sets
``Channels.mouth_limit = 1 - (1 - mouth_region_limit) * gate``: while the mouth talks, emotion may
add at most ``mouth_region_limit`` to a mouth-region target (a rig's jaw, lips, cheeks), in the
spirit of VRM 1.0's ``overrideMouth`` ("blend"): speech owns the mouth, emotion keeps the rest of
the face. Rigs apply the limit (:meth:`Rig.weights <agent_bridge.animation.rig.Rig.weights>`).

Mouth. ``mouth="envelope"`` (default): the voice envelope (RMS dB at ``envelope_rate`` Hz) is
mapped to 0..1 under a noise floor, smoothed with attack/release time constants on the
envelope's own sample clock when the utterance is fed, and linearly interpolated at query time;
after the last sample it closes over ``mouth_release_s``. ``mouth="oscillator"``: the paper's
triangle wave, a step of ``oscillator_step`` per frame at ``fps`` expressed as a rate (0.05 x 30 =
1.5 per second), reversing at 0 and 1, running during each sentence from the value the mouth has
when it starts, and closing at the same rate after it. At a handover the mouth cross-fades from the
value the previous utterance left over ``mouth_release_s`` (the mouth is a fast articulator:
a longer fade would damp the first syllable).

Streams. An utterance may also be fed while it arrives: ``begin(id, start)`` at its playback start,
``extend(id, at, sentences=..., envelope_db=...)`` as sentences close and envelope samples are
computed, ``finish(analysis, at)`` with the final analysis (or ``abandon(id, at)`` when the stream
failed). ``at`` is when the caller learnt the news; the engine stores it relative to the
utterance's start, so nothing fed at ``at`` changes any answer for a time before ``at`` and the
face never jumps. A sentence event fires at ``max(sentence start, known)``; the talking gate's off
and the end event of a stream fire at ``max(nominal time, finish)``; while the utterance is open it
has neither (the face holds its last expression) and it is never at rest. With ``"queue"`` an
utterance fed after an open one waits, unlaid, until that one finishes, and then starts no earlier
than the finish. The mouth of a stream follows the envelope samples known so far: each sample's
opening is mapped against the loudest sample up to it or ``stream_peak_db``, whichever is louder
(the peak so far, not the whole utterance's peak); after the newest sample the mouth closes as
after the last one (``mouth_release_s``) - it never invents speech - and when later samples arrive,
or the final analysis replaces the streamed track, the mouth moves to the new track through an
offset that eases out over ``mouth_release_s``. Everything fed before it is needed (sentences
before their start, samples before their time, the finish before the last sentence's end) gives
exactly the emotions and gate of ``feed(final, start)``; the mouth equals it from
``mouth_release_s`` after the finish on, and before that differs only where the peak so far (or
``stream_peak_db``) is not the utterance's peak.

Rest. When the last utterance's ramps and mouth are finished (:meth:`Engine.rest_time`) every
channel is exactly 0 and ``utterance`` is ``None``.

Memory. At most ``max_utterances`` utterances are kept; a feed beyond that drops the earliest in
the timeline. :meth:`Engine.prune` drops utterances that can no longer affect any time from ``t``
on. Either way the successor keeps the state it took over (and, in queue mode, its start), so
answers for later times do not change.

Rules this module keeps: no clock, no I/O, no asyncio; all state is what was fed; every public
value is finite and in [0, 1].
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent_bridge.animation.channels import N_EMOTIONS, NEUTRAL_CHANNELS, Channels
from agent_bridge.animation.errors import ConfigError
from agent_bridge.animation.mouth import envelope_opening, smooth_attack_release, triangle
from agent_bridge.animation.rig import Rig
from schemas import ENVELOPE_RATE_HZ, Analysis, SentenceAnalysis

#: Ramp channels: the five emotions, then the talking gate.
_N_RAMPS = N_EMOTIONS + 1
_GATE = N_EMOTIONS

#: One eased ramp: (t0 seconds, value at t0, target, 1 / duration in 1/s; 0 for a constant).
_Ramp = tuple[float, float, float, float]
_ALL_EMOTIONS = tuple(range(N_EMOTIONS))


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


@dataclass(frozen=True)
class _Carry:
    """State an utterance took over from predecessors that were pruned or dropped."""

    not_before: float
    ramps: tuple[float, ...]
    mouth: float


@dataclass(eq=False)
class _MouthView:
    """The mouth track of a stream as known from utterance time ``known`` on.

    ``track`` None means the utterance's own (final) mouth; otherwise the first ``n`` samples of
    the streamed track. ``offset`` eases out over ``mouth_release_s`` from ``known``.
    """

    known: float
    track: list[float] | None
    n: int
    offset: float
    rate: float = ENVELOPE_RATE_HZ


@dataclass(eq=False)
class _StreamMouth:
    """The streamed envelope's mouth track, built sample by sample (peak so far)."""

    rate: float
    track: list[float] = field(default_factory=list)
    peak: float = -math.inf
    y: float = 0.0
    #: Envelope samples received (the track holds them only with the envelope mouth).
    count: int = 0


@dataclass(eq=False)
class _Fed:
    """One fed utterance, with what the engine precomputes from it."""

    utterance: str
    start: float
    spans: tuple[tuple[float, float], ...]
    magnitudes: tuple[tuple[float, float, float, float, float], ...]
    end: float
    track: tuple[float, ...]
    track_rate: float
    oscillator: tuple[tuple[float, float, float, float], ...]
    carry: _Carry | None = None
    #: Per sentence (spans order), utterance time from which it is known; empty: always known.
    known: tuple[float, ...] = ()
    #: A stream that has not finished: no gate-off, no end event, never at rest.
    open: bool = False
    #: Utterance time the stream finished (its end and gate-off fire no earlier); -inf for feed.
    finished: float = -math.inf
    #: The stream's mouth views in time order; empty for a plain feed.
    views: list[_MouthView] = field(default_factory=list)
    #: ``known`` of each view, for bisection.
    view_times: list[float] = field(default_factory=list)
    stream: _StreamMouth | None = None


@dataclass(eq=False)
class _Timeline:
    """The fed utterances laid out on the caller's clock, with ramp states at event times."""

    utts: list[_Fed]
    starts: list[float]
    bounds: list[float]
    entry_mouth: list[float]
    initial: tuple[_Ramp, ...]
    event_times: list[float] = field(default_factory=list)
    event_ramps: list[tuple[_Ramp, ...]] = field(default_factory=list)
    rest: float = -math.inf


def _ease(ramp: _Ramp, t: float) -> float:
    t0, x0, g, inv = ramp
    u = (t - t0) * inv
    if u >= 1.0:
        return g
    return x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))


def _track_value(
    track: Sequence[float], n: int, rate: float, tau: float, cfg: EngineConfig
) -> float:
    """The first ``n`` samples of a mouth track at ``tau``: interpolated, then closing."""
    x = max(0.0, tau * rate)
    last = n - 1
    if last < 0:
        return 0.0
    if x < last:
        i = int(x)
        return track[i] + (track[i + 1] - track[i]) * (x - i)
    after = (x - last) / rate / cfg.mouth_release_s
    return track[last] * (1.0 - _smoothstep(after))


def _smoothstep(u: float) -> float:
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


class Engine:
    """Turns fed utterance analyses into the face's channels at any time.

    Args:
        config: tuning; the defaults suit a talking head at conversational pace.

    Typical use by a shell that owns the clock: ``feed(analysis, start)`` when an analysis arrives,
    ``set_start(id, t)`` when its playback event arrives, ``frame_at(now, rig)`` on each tick and
    ``prune(now)`` now and then; for a stream played as it arrives, ``begin(id, start)``, then
    ``extend(id, now, ...)`` with each piece and ``finish(analysis, now)``.
    """

    def __init__(self, config: EngineConfig | None = None) -> None:
        self.config = config if config is not None else EngineConfig()
        self._fed: dict[str, _Fed] = {}
        self._timeline: _Timeline | None = None
        self._limit_span = 1.0 - self.config.mouth_region_limit

    # ----------------------------------------------------------------------------------------
    # Feeding

    def feed(self, analysis: Analysis, start: float) -> None:
        """Add an utterance whose playback starts at ``start`` (seconds, the caller's clock).

        Feeding an utterance id again replaces it. When more than ``max_utterances`` are held, the
        earliest in the timeline is dropped (its successor keeps the state it took over).

        Raises:
            TypeError: ``analysis`` is not a :class:`schemas.Analysis`.
            ValueError: ``start`` is not finite.
        """
        if not isinstance(analysis, Analysis):
            raise TypeError(f"feed() takes a schemas.Analysis, got {type(analysis).__name__}")
        start = _finite(start, "start")
        previous = self._fed.get(analysis.utterance)
        fed = self._prepare(analysis, start)
        if previous is not None:
            fed.carry = previous.carry
        self._fed[analysis.utterance] = fed
        self._timeline = None
        while len(self._fed) > self.config.max_utterances:
            self._drop_leading(1)

    def set_start(self, utterance_id: str, start: float) -> bool:
        """Re-time a fed utterance, e.g. when its playback event arrives after the analysis.

        Returns:
            True if the utterance was re-timed; False if none with that id is held (never fed,
            or already pruned or dropped) - a late playback event is normal, not an error.

        Raises:
            ValueError: ``start`` is not finite.
        """
        start = _finite(start, "start")
        fed = self._fed.get(utterance_id)
        if fed is None:
            return False
        fed.start = start
        self._timeline = None
        return True

    # ----------------------------------------------------------------------------------------
    # Streams (see "Streams" in the module header)

    def begin(
        self, utterance_id: str, start: float, *, envelope_rate: float = ENVELOPE_RATE_HZ
    ) -> None:
        """Open a streamed utterance playing from ``start``, with nothing known of it yet.

        After calling this, call :meth:`extend` as sentences and envelope samples become known,
        then :meth:`finish` with the final analysis, or :meth:`abandon`. Beginning an id that is
        held replaces it, as :meth:`feed` does.

        Raises:
            ValueError: ``start`` or ``envelope_rate`` is not finite, or the rate is not > 0.
        """
        start = _finite(start, "start")
        rate = _finite(envelope_rate, "envelope_rate")
        if rate <= 0.0:
            raise ValueError(f"envelope_rate must be > 0, got {envelope_rate!r}")
        previous = self._fed.get(utterance_id)
        fed = _Fed(str(utterance_id), start, (), (), 0.0, (), rate, (), open=True)
        fed.stream = _StreamMouth(rate)
        if previous is not None:
            fed.carry = previous.carry
        self._fed[fed.utterance] = fed
        self._timeline = None
        while len(self._fed) > self.config.max_utterances:
            self._drop_leading(1)

    def extend(
        self,
        utterance_id: str,
        at: float,
        *,
        sentences: Sequence[SentenceAnalysis] = (),
        envelope_db: Sequence[float] = (),
    ) -> bool:
        """Add what became known of an open stream at ``at`` (the caller's clock).

        ``sentences`` are appended (closed sentences, in time order); ``envelope_db`` continues
        the stream's envelope (dB, at the rate given to :meth:`begin`). Answers for times before
        ``at`` are unchanged.

        Returns:
            False when no open stream with that id is held (never begun, finished, dropped).

        Raises:
            ValueError: ``at`` or an envelope sample is not finite.
        """
        at = _finite(at, "at")
        fed = self._fed.get(utterance_id)
        if fed is None or not fed.open or fed.stream is None:
            return False
        known = max(at - fed.start, fed.views[-1].known if fed.views else -math.inf)
        if sentences:
            ordered = sorted(sentences, key=lambda s: (s.start, s.end, s.index))
            fed.spans += tuple((float(s.start), float(max(s.end, s.start))) for s in ordered)
            fed.magnitudes += tuple(s.magnitudes.as_tuple() for s in ordered)
            fed.known += (known,) * len(ordered)
            fed.end = max(fed.end, fed.spans[-1][1])
        levels = [_finite(v, "envelope sample") for v in envelope_db]
        if levels and self.config.mouth == "envelope":
            before = self._view_mouth(fed, known)
            self._grow_track(fed.stream, levels)
            if fed.views and fed.views[-1].known >= known:
                fed.views.pop()  # same moment: one view
                fed.view_times.pop()
                before = self._view_mouth(fed, known)
            track = fed.stream.track
            offset = before - _track_value(track, len(track), fed.stream.rate, known, self.config)
            # Known before playback: nothing was shown that the new track must join.
            fed.views.append(
                _MouthView(known, track, len(track), offset if known > 0 else 0.0, fed.stream.rate)
            )
            fed.view_times.append(known)
        if levels:
            fed.stream.count += len(levels)
            fed.end = max(fed.end, fed.stream.count / fed.stream.rate)
        self._timeline = None
        return True

    def finish(self, analysis: Analysis, at: float) -> bool:
        """Finish an open stream with its final analysis, known at ``at``.

        Sentences equal (span and magnitudes) to extended ones, in the same place, keep the time
        they were known; any other is known at ``at``. The mouth moves from the streamed track to
        the analysis's own over ``mouth_release_s``. Answers before ``at`` are unchanged when the
        analysis's sentences begin with the extended ones (as the bridge's do).

        Returns:
            False when no open stream with that id is held; then :meth:`feed` it instead.

        Raises:
            TypeError: ``analysis`` is not a :class:`schemas.Analysis`.
            ValueError: ``at`` is not finite.
        """
        if not isinstance(analysis, Analysis):
            raise TypeError(f"finish() takes a schemas.Analysis, got {type(analysis).__name__}")
        at = _finite(at, "at")
        fed = self._fed.get(analysis.utterance)
        if fed is None or not fed.open:
            return False
        last = fed.views[-1].known if fed.views else -math.inf
        known = max(at - fed.start, last)
        done = self._prepare(analysis, fed.start)
        done.carry = fed.carry
        done.known = tuple(
            fed.known[i]
            if i < len(fed.spans) and fed.spans[i] == span and fed.magnitudes[i] == mags
            else known
            for i, (span, mags) in enumerate(zip(done.spans, done.magnitudes, strict=True))
        )
        done.finished = at - fed.start
        before = self._view_mouth(fed, known)
        done.views = [*fed.views, _MouthView(known, None, 0, 0.0)]
        done.view_times = [*fed.view_times, known]
        if known > 0:
            done.views[-1].offset = before - self._base_mouth(done, known)
        self._fed[done.utterance] = done
        self._timeline = None
        return True

    def abandon(self, utterance_id: str, at: float) -> bool:
        """End an open stream that will not finish (it failed) with what is known, at ``at``.

        Returns:
            False when no open stream with that id is held.
        """
        at = _finite(at, "at")
        fed = self._fed.get(utterance_id)
        if fed is None or not fed.open:
            return False
        fed.open = False
        fed.finished = at - fed.start
        self._timeline = None
        return True

    def prune(self, t: float) -> None:
        """Forget what cannot affect any time from ``t`` on, keeping memory bounded.

        Drops utterances whose active period ended by ``t``, and everything once the face is at rest
        at ``t``. Answers for times ``>= t`` are unchanged; after this, do not query earlier times.
        """
        timeline = self._get_timeline()
        if not timeline.utts:
            return
        if t >= timeline.rest:
            self._fed.clear()
            self._timeline = None
            return
        shown = bisect_right(timeline.starts, t) - 1
        if shown > 0:
            self._drop_leading(shown)

    def __contains__(self, utterance_id: object) -> bool:
        return utterance_id in self._fed

    def __len__(self) -> int:
        return len(self._fed)

    @property
    def utterances(self) -> tuple[str, ...]:
        """Ids of the held utterances in timeline order."""
        return tuple(u.utterance for u in self._get_timeline().utts)

    def start_of(self, utterance_id: str) -> float:
        """Effective start of a held utterance (later than its fed start when queued).

        Raises:
            KeyError: no utterance with that id is held.
        """
        timeline = self._get_timeline()
        for fed, start in zip(timeline.utts, timeline.starts, strict=True):
            if fed.utterance == utterance_id:
                return start
        raise KeyError(utterance_id)

    def rest_time(self) -> float | None:
        """Time from which the face is neutral until something new is fed; None when empty."""
        timeline = self._get_timeline()
        return timeline.rest if timeline.utts else None

    # ----------------------------------------------------------------------------------------
    # Querying

    def channels_at(self, t: float) -> Channels:
        """The channels at time ``t`` (seconds, the caller's clock); any order of calls.

        Raises:
            ValueError: ``t`` is NaN or infinite (a broken clock in the caller).
        """
        tl = self._timeline or self._get_timeline()
        t = float(t)
        if not -math.inf < t < math.inf:
            raise ValueError(f"t must be finite, got {t!r}")
        if not tl.utts or t >= tl.rest:
            return NEUTRAL_CHANNELS
        i = bisect_right(tl.event_times, t) - 1
        values = []
        for t0, x0, g, inv in tl.event_ramps[i] if i >= 0 else tl.initial:
            u = (t - t0) * inv
            # Clamped: a smoothstep between values in [0, 1] may still round 1 ulp outside.
            v = g if u >= 1.0 else x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))
            values.append(1.0 if v > 1.0 else (v if v > 0.0 else 0.0))
        k = bisect_right(tl.starts, t) - 1
        if k < 0:
            mouth, talking, shown = tl.entry_mouth[0], False, None
        else:
            fed = tl.utts[k]
            tau = t - tl.starts[k]
            mouth = self._mouth(fed, tau, tl.entry_mouth[k])
            spans = fed.spans
            talking = False
            if spans:
                # As the gate: on once the first sentence is known, off no earlier than a finish.
                on = max(spans[0][0], fed.known[0]) if fed.known else spans[0][0]
                talking = on <= tau and (fed.open or tau < max(spans[-1][1], fed.finished))
            shown = fed.utterance
        return Channels(
            values[0],
            values[1],
            values[2],
            values[3],
            values[4],
            mouth,
            talking,
            shown,
            1.0 - self._limit_span * values[_GATE],
        )

    def frame_at(self, t: float, rig: Rig) -> npt.NDArray[np.float64]:
        """Morph-target weights at time ``t`` in ``rig.targets`` order, float64, each in [0, 1]."""
        return rig.weights(self.channels_at(t))

    # ----------------------------------------------------------------------------------------
    # Internals

    def _prepare(self, analysis: Analysis, start: float) -> _Fed:
        cfg = self.config
        ordered = sorted(analysis.sentences, key=lambda s: (s.start, s.end, s.index))
        spans = tuple((float(s.start), float(max(s.end, s.start))) for s in ordered)
        magnitudes = tuple(s.magnitudes.as_tuple() for s in ordered)
        rate = float(analysis.envelope_rate)
        n = len(analysis.envelope_db)
        end = max([float(analysis.duration)] + [e for _, e in spans])
        track: tuple[float, ...] = ()
        if cfg.mouth == "envelope" and n:
            opening = envelope_opening(
                analysis.envelope_db, cfg.envelope_floor_db, cfg.envelope_range_db
            )
            track = tuple(
                smooth_attack_release(opening, rate, cfg.mouth_attack_s, cfg.mouth_release_s)
            )
        oscillator = []
        if cfg.mouth == "oscillator":
            speed = cfg.oscillator_rate
            closing_from, closed_at = 0.0, -math.inf
            for s0, e0 in spans:
                # The mouth rises from whatever is left of the previous sentence's closing.
                rest = max(0.0, closing_from - speed * (s0 - closed_at))
                at_end = triangle(rest + speed * (e0 - s0))
                oscillator.append((s0, e0, rest, at_end))
                closing_from, closed_at = at_end, e0
        return _Fed(
            analysis.utterance, start, spans, magnitudes, end, track, rate, tuple(oscillator)
        )

    def _mouth(self, fed: _Fed, tau: float, entry: float) -> float:
        cfg = self.config
        value = self._view_mouth(fed, tau) if fed.views else self._base_mouth(fed, tau)
        if tau < cfg.mouth_release_s:
            value = entry + (value - entry) * _smoothstep(tau / cfg.mouth_release_s)
        return min(1.0, max(0.0, value))

    def _view_mouth(self, fed: _Fed, tau: float) -> float:
        """A stream's mouth at utterance time ``tau`` from the views known by then."""
        views = fed.views
        j = bisect_right(fed.view_times, tau) - 1
        if j < 0:
            return 0.0
        view = views[j]
        if view.track is None:
            value = self._base_mouth(fed, tau)
        else:
            value = _track_value(view.track, view.n, view.rate, tau, self.config)
        fade = (tau - view.known) / self.config.mouth_release_s
        if fade < 1.0:
            value += view.offset * (1.0 - _smoothstep(fade))
        return value

    def _grow_track(self, stream: _StreamMouth, levels: list[float]) -> None:
        """Append mouth samples: opening against the peak so far (at least ``stream_peak_db``),
        then the one-pole filter."""
        cfg = self.config
        up = 1.0 - math.exp(-1.0 / (stream.rate * cfg.mouth_attack_s))
        down = 1.0 - math.exp(-1.0 / (stream.rate * cfg.mouth_release_s))
        peak, y = stream.peak, stream.y
        for v in levels:
            peak = max(peak, v)
            top = max(peak, cfg.stream_peak_db)
            low = max(top - cfg.envelope_range_db, cfg.envelope_floor_db)
            x = 0.0 if top <= low else min(1.0, max(0.0, (v - low) * (1.0 / (top - low))))
            y += (up if x > y else down) * (x - y)
            stream.track.append(y)
        stream.peak, stream.y = peak, y

    def _base_mouth(self, fed: _Fed, tau: float) -> float:
        """The mouth of a fed (or finished) utterance at ``tau``, before any handover fade."""
        cfg = self.config
        if cfg.mouth == "envelope":
            value = _track_value(fed.track, len(fed.track), fed.track_rate, tau, cfg)
        else:
            spans = fed.oscillator
            j = bisect_right(spans, (tau, math.inf)) - 1
            if j < 0:
                value = 0.0
            else:
                s0, e0, rest, at_end = spans[j]
                if tau < e0:
                    value = triangle(rest + cfg.oscillator_rate * (tau - s0))
                else:
                    value = max(0.0, at_end - cfg.oscillator_rate * (tau - e0))
        return value

    def _mouth_done(self, fed: _Fed) -> float:
        """Utterance time from which the mouth stays closed (before any handover blend)."""
        cfg = self.config
        if fed.open:
            return math.inf
        if fed.views:
            view = fed.views[-1]
            if view.track is not None:
                shown = (view.n - 1) / view.rate + cfg.mouth_release_s if view.n else 0.0
            else:
                shown = self._base_mouth_done(fed)
            return max(view.known + cfg.mouth_release_s, shown)
        return self._base_mouth_done(fed)

    def _base_mouth_done(self, fed: _Fed) -> float:
        cfg = self.config
        if cfg.mouth == "envelope":
            if not fed.track:
                return 0.0
            return (len(fed.track) - 1) / fed.track_rate + cfg.mouth_release_s
        if not fed.oscillator:
            return 0.0
        _, e0, _, at_end = fed.oscillator[-1]
        return e0 + at_end / cfg.oscillator_rate

    def _get_timeline(self) -> _Timeline:
        if self._timeline is None:
            self._timeline = self._build_timeline()
        return self._timeline

    def _build_timeline(self) -> _Timeline:
        cfg = self.config
        utts = sorted(self._fed.values(), key=lambda u: (u.start, u.utterance))
        if not utts:
            return _Timeline([], [], [], [], ())
        starts: list[float] = []
        previous_end = -math.inf
        waiting = False
        for k, fed in enumerate(utts):
            begin = fed.start
            if cfg.on_new_utterance == "queue":
                if k > 0 and utts[k - 1].open:
                    # Queued behind an open stream: not laid out until that one finishes.
                    utts, waiting = utts[:k], True
                    break
                begin = max(begin, previous_end)
                if fed.carry is not None:
                    begin = max(begin, fed.carry.not_before)
            starts.append(begin)
            previous_end = begin + max(fed.end, fed.finished)
        bounds = [*starts[1:], math.inf]
        carried = utts[0].carry
        initial_values = carried.ramps if carried is not None else (0.0,) * _N_RAMPS
        initial = tuple((0.0, v, v, 0.0) for v in initial_values)
        timeline = _Timeline(utts, starts, bounds, [], initial)

        ramps = list(initial)
        ramp_ends = [0.0] * _N_RAMPS
        neutral = (0.0,) * _N_RAMPS

        def retarget(
            t0: float,
            targets: tuple[float, ...],
            channels: tuple[int, ...],
            rise_s: float,
            fall_s: float,
        ) -> None:
            for c in channels:
                x0 = _ease(ramps[c], t0)
                g = targets[c]
                duration = rise_s if g > x0 else fall_s
                ramps[c] = (t0, x0, g, 1.0 / duration)
                # Kept exactly: t0 + 1 / (1 / d) can land an ulp past t0 + d.
                ramp_ends[c] = t0 + duration

        mouth_entry = carried.mouth if carried is not None else 0.0
        for k, fed in enumerate(utts):
            begin, bound = starts[k], bounds[k]
            if k > 0:
                mouth_entry = self._mouth(
                    utts[k - 1], begin - starts[k - 1], timeline.entry_mouth[k - 1]
                )
            timeline.entry_mouth.append(mouth_entry)
            # (time, order at equal times, kind, payload)
            events: list[tuple[float, int, str, tuple[float, ...]]] = [(begin, 0, "handover", ())]
            known = fed.known or (-math.inf,) * len(fed.spans)
            for (s0, _), mags, seen in zip(fed.spans, fed.magnitudes, known, strict=True):
                events.append((begin + max(s0, seen), 1, "sentence", mags))
            if fed.spans:
                events.append((begin + max(fed.spans[0][0], known[0]), 2, "gate_on", ()))
                if not fed.open:
                    gate_off = max(fed.spans[-1][1], fed.finished)
                    events.append((begin + gate_off, 3, "gate_off", ()))
            if not fed.open:
                events.append((begin + max(fed.end, fed.finished), 4, "end", ()))
            events.sort(key=lambda e: (e[0], e[1]))
            for when, _, kind, payload in events:
                if when >= bound and kind != "handover":
                    continue
                if kind == "handover":
                    retarget(when, neutral, tuple(range(_N_RAMPS)), cfg.blend_s, cfg.blend_s)
                elif kind == "sentence":
                    retarget(when, (*payload, 0.0), _ALL_EMOTIONS, cfg.attack_s, cfg.release_s)
                elif kind == "gate_on":
                    retarget(when, (*neutral[:_GATE], 1.0), (_GATE,), cfg.blend_s, cfg.blend_s)
                elif kind == "gate_off":
                    retarget(when, neutral, (_GATE,), cfg.blend_s, cfg.blend_s)
                else:
                    retarget(when, neutral, _ALL_EMOTIONS, cfg.relax_s, cfg.relax_s)
                timeline.event_times.append(when)
                timeline.event_ramps.append(tuple(ramps))
        last = len(utts) - 1
        ramp_done = max(ramp_ends)
        mouth_done = starts[last] + max(self._mouth_done(utts[last]), cfg.mouth_release_s)
        # The last handover's blend and the end event bound this from below as well.
        end = starts[last] + max(utts[last].end, utts[last].finished)
        timeline.rest = math.inf if waiting or utts[last].open else max(ramp_done, mouth_done, end)
        return timeline

    def _drop_leading(self, count: int) -> None:
        """Drop the first ``count`` utterances of the timeline; the next one keeps its state."""
        tl = self._get_timeline()
        if count >= len(tl.utts):
            # Only what is laid out; utterances queued behind an open stream stay.
            for fed in tl.utts:
                del self._fed[fed.utterance]
            self._timeline = None
            return
        heir = tl.utts[count]
        begin = tl.starts[count]
        # The ramp states just before the heir's handover event, as the full timeline has them.
        i = bisect_left(tl.event_times, begin) - 1
        before = tl.event_ramps[i] if i >= 0 else tl.initial
        heir.carry = _Carry(begin, tuple(_ease(r, begin) for r in before), tl.entry_mouth[count])
        for fed in tl.utts[:count]:
            del self._fed[fed.utterance]
        self._timeline = None


def _finite(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number
