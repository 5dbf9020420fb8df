"""The animation engine: utterance analyses in, the face's channels at any time t out.

Theory of operation
===================

The engine is a pure object. The caller feeds it analyses (:class:`schemas.Analysis`: sentences
with spans and magnitudes, and the voice envelope) with the time playback starts on the caller's
clock, and asks for the channels at any time ``t`` on that clock. It never reads a clock, sleeps or
does I/O, and it keeps no per-frame state: ``channels_at(t)`` is a pure function of what was fed
and when it starts, so any ``t`` in any order gives the same answer, 30 fps and 60 fps sample the
same trajectory, and every process fed the same analyses shows the same face.

The engine keeps the *timeline*; *layers* make the face. Timeline: fed utterances are ordered by
(start, utterance id) - the id breaks ties so that processes agree. With
``on_new_utterance="interrupt"`` each utterance is shown from its start until the next one
starts; with ``"queue"`` an utterance's effective start is pushed back to the end of the audio
of the one before it. The span during which an utterance is shown is its *active period*; its
events after that period are dropped. Layers (:mod:`agent_bridge.animation.layers`, one module
each, the interface in :mod:`~agent_bridge.animation.layers.base`) turn the timeline into
channels: :class:`~.layers.emotion.EmotionLayer` (the five magnitudes as eased ramps, and the
talking gate) and :class:`~.layers.mouth.MouthLayer` (the talking mouth), then any registered
after them.

Precedence. Layers are sampled in order (emotion, mouth, then eyes and head when registered);
each writes only its own channels and may read those written before it. Where two drive the same
morph target, the rig adds them, under one rule: the *mouth-region rule* of
:mod:`agent_bridge.animation.channels` - while talking, emotion adds at most
``mouth_limit = 1 - (1 - mouth_region_limit) * gate`` to a mouth-region target (jaw, lips,
cheeks) and the mouth's own channels add on top: speech owns the mouth, emotion keeps the rest
of the face. The engine computes ``mouth_limit`` from the emotion layer's talking gate; rigs
apply it (:meth:`Rig.weights <agent_bridge.animation.rig.Rig.weights>`).

Streams. An utterance may also be fed while it arrives: ``begin(id, start)`` at its playback start,
``extend(id, at, sentences=..., envelope_db=..., visemes=...)`` as sentences close and envelope
samples and viseme frames are computed, ``finish(analysis, at)`` with the final analysis (or
``abandon(id, at)`` when the stream failed). ``at`` is when the caller learnt the news; the
engine stores it relative to the utterance's start, so nothing fed at ``at`` changes any answer
for a time before ``at`` and the face never jumps. A sentence event fires at
``max(sentence start, known)``; the talking gate's off and the end event of a stream fire at
``max(nominal time, finish)``; while the utterance is open it has neither (the face holds its
last expression) and it is never at rest. With ``"queue"`` an utterance fed after an open one
waits, unlaid, until that one finishes, and then starts no earlier than the finish. Everything
fed before it is needed (sentences before their start, samples and frames before their time, the
finish before the last sentence's end) gives exactly the emotions and gate of
``feed(final, start)``, and the lips of its viseme track when the streamed frames are the
track's (see :mod:`~.layers.visemes`); the mouth equals it from ``mouth_release_s`` after the
finish on (see :mod:`~.layers.mouth` for what it shows before).

Rest. When the last utterance's layers are finished (:meth:`Engine.rest_time`) every channel the
utterance layers write is exactly 0 and ``utterance`` is ``None``; layers that live on their own
(``living``: blinks, breathing) keep moving.

Memory. At most ``max_utterances`` utterances are kept; a feed beyond that drops the earliest in
the timeline. :meth:`Engine.prune` drops utterances that can no longer affect any time from ``t``
on. Either way the successor keeps the state each layer says it took over (and, in queue mode,
its start), so answers for later times do not change.

Rules this module keeps: no clock, no I/O, no asyncio; all state is what was fed; every public
value is finite and in [0, 1].
"""

from __future__ import annotations

import hashlib
import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from math import isfinite
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agent_bridge.animation.channels import CHANNELS, NEUTRAL_CHANNELS, Channels
from agent_bridge.animation.layers import DEFAULT_LAYERS, SPEECH_LAYERS
from agent_bridge.animation.layers.base import (
    Carry,
    FaceDraft,
    Layer,
    Streamed,
    Timeline,
    Utterance,
)
from agent_bridge.animation.rig import Rig
from agent_bridge.animation.tuning import EngineConfig
from schemas import ENVELOPE_RATE_HZ, VISEMES, Analysis, SentenceAnalysis
from schemas.channels import CHANNEL_INDEX, Pose
from schemas.messages import VISEME_RATE_HZ

__all__ = ["Engine", "EngineConfig", "LayerFactory", "agent_seed"]


class LayerFactory(Protocol):
    """A layer class (or anything alike): its ``name``, and a constructor taking the engine's
    tuning and the layer's own settings (``None``: its defaults)."""

    name: str

    def __call__(self, config: EngineConfig, settings: object | None = None) -> Layer: ...


def agent_seed(agent: str) -> int:
    """A stable seed for an agent id: the same in every process and Python version (a hash of
    its UTF-8 bytes, never Python's randomised ``hash``)."""
    return int.from_bytes(hashlib.blake2b(agent.encode(), digest_size=8).digest(), "big")


class Engine:
    """Turns fed utterance analyses into the face's channels at any time.

    Args:
        config: tuning; the defaults suit a talking head at conversational pace.
        layers: factories of the layers, in precedence order (default: the registered ones,
            :data:`agent_bridge.animation.layers.DEFAULT_LAYERS`).
        settings: per layer name, that layer's settings (``[animation.NAME]``); absent: defaults.
        seed: what a layer's randomness is seeded with, besides time (:func:`agent_seed` of the
            agent id): every process that animates the agent shows the same blinks and nods.

    Raises:
        ValueError: a layer writes a channel that is not declared, or one another layer writes.

    Typical use by a shell that owns the clock: ``feed(analysis, start)`` when an analysis arrives,
    ``set_start(id, t)`` when its playback event arrives, ``frame_at(now, rig)`` on each tick and
    ``prune(now)`` now and then; for a stream played as it arrives, ``begin(id, start)``, then
    ``extend(id, now, ...)`` with each piece and ``finish(analysis, now)``.
    """

    def __init__(
        self,
        config: EngineConfig | None = None,
        *,
        layers: Sequence[LayerFactory] | None = None,
        settings: Mapping[str, object] | None = None,
        seed: int = 0,
    ) -> None:
        self.config = config if config is not None else EngineConfig()
        self.seed = int(seed)
        factories: Sequence[LayerFactory] = DEFAULT_LAYERS if layers is None else tuple(layers)
        given = settings or {}
        self.layers: tuple[Layer, ...] = tuple(
            make(self.config, given.get(make.name)) for make in factories
        )
        owner: dict[str, str] = {}
        for layer in self.layers:
            for name in layer.channels:
                if name not in CHANNEL_INDEX:
                    raise ValueError(f"layer {layer.name!r} writes an undeclared channel {name!r}")
                if name in owner:
                    raise ValueError(
                        f"channel {name!r} is written by {owner[name]} and {layer.name}"
                    )
                owner[name] = layer.name
        self._living = tuple(layer for layer in self.layers if layer.living)
        self._fed: dict[str, Utterance] = {}
        self._timeline: Timeline | None = None
        self._rest = -math.inf
        self._forget = -math.inf
        self._talking: list[tuple[float, float, bool]] = []
        self._limit_span = 1.0 - self.config.mouth_region_limit

    @classmethod
    def speech_only(cls, config: EngineConfig | None = None) -> Engine:
        """The paper's face: emotion and the talking mouth, no eyes or head (never moves at
        rest)."""
        return cls(config, layers=SPEECH_LAYERS)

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
        self._hold(_record(analysis, start))

    def set_start(self, utterance_id: str, start: float) -> bool:
        """Re-time a fed utterance, e.g. when its playback event arrives after the analysis.

        Returns:
            True if the utterance was re-timed; False if none with that id is held (never fed,
            or already pruned or dropped) - a late playback event is normal, not an error.

        Raises:
            ValueError: ``start`` is not finite.
        """
        start = _finite(start, "start")
        utt = self._fed.get(utterance_id)
        if utt is None:
            return False
        utt.start = start
        self._timeline = None
        return True

    # ----------------------------------------------------------------------------------------
    # Streams (see "Streams" in the module header)

    def begin(
        self,
        utterance_id: str,
        start: float,
        *,
        envelope_rate: float = ENVELOPE_RATE_HZ,
        viseme_rate: float = VISEME_RATE_HZ,
    ) -> None:
        """Open a streamed utterance playing from ``start``, with nothing known of it yet.

        After calling this, call :meth:`extend` as sentences, envelope samples and viseme frames
        become known, then :meth:`finish` with the final analysis, or :meth:`abandon`.
        Beginning an id that is held replaces it, as :meth:`feed` does.

        Raises:
            ValueError: ``start`` or a rate is not finite, or a rate is not > 0.
        """
        start = _finite(start, "start")
        rate = _finite(envelope_rate, "envelope_rate")
        lips = _finite(viseme_rate, "viseme_rate")
        if rate <= 0.0 or lips <= 0.0:
            raise ValueError(f"rates must be > 0, got {envelope_rate!r} and {viseme_rate!r}")
        utt = Utterance(
            str(utterance_id), start, (), (), 0.0, (), rate, open=True, viseme_rate=lips
        )
        utt.streamed = Streamed(rate, viseme_rate=lips)
        self._hold(utt)

    def extend(
        self,
        utterance_id: str,
        at: float,
        *,
        sentences: Sequence[SentenceAnalysis] = (),
        envelope_db: Sequence[float] = (),
        visemes: Sequence[Sequence[float]] = (),
    ) -> bool:
        """Add what became known of an open stream at ``at`` (the caller's clock).

        ``sentences`` are appended (closed sentences, in time order); ``envelope_db`` continues
        the stream's envelope (dB, at the rate given to :meth:`begin`); ``visemes`` continues its
        viseme track (frames of 15 weights in 0..1, :data:`schemas.VISEMES` order, at the
        ``viseme_rate`` given to :meth:`begin`). Answers for times before ``at`` are unchanged.

        Returns:
            False when no open stream with that id is held (never begun, finished, dropped).

        Raises:
            ValueError: ``at``, an envelope sample or a viseme weight is not finite, or a
                viseme frame does not have 15 weights.
        """
        at = _finite(at, "at")
        utt = self._fed.get(utterance_id)
        if utt is None or not utt.open or utt.streamed is None:
            return False
        stream = utt.streamed
        known = max(at - utt.start, stream.last_known)
        if sentences:
            ordered = sorted(sentences, key=lambda s: (s.start, s.end, s.index))
            utt.spans += tuple((float(s.start), float(max(s.end, s.start))) for s in ordered)
            utt.magnitudes += tuple(_magnitudes(s) for s in ordered)
            utt.confidences += tuple(_confidence(s) for s in ordered)
            utt.known += (known,) * len(ordered)
            utt.end = max(utt.end, utt.spans[-1][1])
        levels = tuple(_finite(v, "envelope sample") for v in envelope_db)
        if levels:
            stream.steps.append((known, levels))
            stream.last_known = known
            stream.count += len(levels)
            utt.end = max(utt.end, stream.count / stream.rate)
        frames = tuple(_viseme_frame(f) for f in visemes)
        if frames:
            stream.viseme_steps.append((known, frames))
            stream.last_known = known
            stream.viseme_count += len(frames)
            utt.end = max(utt.end, stream.viseme_count / stream.viseme_rate)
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
        utt = self._fed.get(analysis.utterance)
        if utt is None or not utt.open or utt.streamed is None:
            return False
        known = max(at - utt.start, utt.streamed.last_known)
        done = _record(analysis, utt.start)
        done.carry = utt.carry
        done.known = tuple(
            utt.known[i]
            if i < len(utt.spans) and utt.spans[i] == span and utt.magnitudes[i] == mags
            else known
            for i, (span, mags) in enumerate(zip(done.spans, done.magnitudes, strict=True))
        )
        done.finished = at - utt.start
        done.streamed = utt.streamed
        done.streamed.finished_at = known
        self._fed[done.utterance] = done
        self._timeline = None
        return True

    def abandon(self, utterance_id: str, at: float) -> bool:
        """End an open stream that will not finish (it failed) with what is known, at ``at``.

        Returns:
            False when no open stream with that id is held.
        """
        at = _finite(at, "at")
        utt = self._fed.get(utterance_id)
        if utt is None or not utt.open:
            return False
        utt.open = False
        utt.finished = at - utt.start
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
        if t >= self._forget:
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
        for utt, start in zip(timeline.utts, timeline.starts, strict=True):
            if utt.utterance == utterance_id:
                return start
        raise KeyError(utterance_id)

    def rest_time(self) -> float | None:
        """Time from which the utterance layers are neutral until something new is fed; None
        when nothing is held."""
        timeline = self._get_timeline()
        return self._rest if timeline.utts else None

    def forget_time(self) -> float | None:
        """Time from which nothing held changes any answer, the living layers' included (a
        prune there frees everything); None when nothing is held."""
        timeline = self._get_timeline()
        return self._forget if timeline.utts else None

    # ----------------------------------------------------------------------------------------
    # Querying

    def channels_at(self, t: float) -> Channels:
        """The channels at time ``t`` (seconds, the caller's clock); any order of calls.

        Raises:
            ValueError: ``t`` is NaN or infinite (a broken clock in the caller).
        """
        tl = self._timeline or self._get_timeline()
        t = float(t)
        if not isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if not tl.utts or t >= self._rest:
            if not self._living:
                return NEUTRAL_CHANNELS
            face = FaceDraft(len(CHANNELS))
            k = bisect_right(tl.starts, t) - 1
            for layer in self._living:
                layer.sample(t, k, face)
            return _channels(face, False, None, 1.0)
        k = bisect_right(tl.starts, t) - 1
        face = FaceDraft(len(CHANNELS))
        for layer in self.layers:
            layer.sample(t, k, face)
        if k < 0:
            talking, shown = False, None
        else:
            # The gate's window, laid out once (see _talking_window).
            on, off, still_open = self._talking[k]
            tau = t - tl.starts[k]
            talking = on <= tau and (still_open or tau < off)
            shown = tl.utts[k].utterance
        return _channels(face, talking, shown, 1.0 - self._limit_span * face.gate)

    def frame_at(self, t: float, rig: Rig) -> npt.NDArray[np.float64]:
        """Morph-target weights at time ``t`` in ``rig.targets`` order, float64, each in [0, 1]."""
        return rig.weights(self.channels_at(t))

    # ----------------------------------------------------------------------------------------
    # Internals

    def _hold(self, utt: Utterance) -> None:
        previous = self._fed.get(utt.utterance)
        if previous is not None:
            utt.carry = previous.carry
        self._fed[utt.utterance] = utt
        self._timeline = None
        while len(self._fed) > self.config.max_utterances:
            self._drop_leading(1)

    def _get_timeline(self) -> Timeline:
        if self._timeline is None:
            self._timeline = self._layout()
        return self._timeline

    def _layout(self) -> Timeline:
        queue = self.config.on_new_utterance == "queue"
        utts = sorted(self._fed.values(), key=lambda u: (u.start, u.utterance))
        starts: list[float] = []
        previous_end = -math.inf
        waiting = False
        for k, utt in enumerate(utts):
            begin = utt.start
            if queue:
                if k > 0 and utts[k - 1].open:
                    # Queued behind an open stream: not laid out until that one finishes.
                    utts, waiting = utts[:k], True
                    break
                begin = max(begin, previous_end)
                if utt.carry is not None:
                    begin = max(begin, utt.carry.not_before)
            starts.append(begin)
            previous_end = begin + max(utt.end, utt.closed)
        timeline = Timeline(utts, starts, [*starts[1:], math.inf], waiting, self.seed)
        for layer in self.layers:
            layer.layout(timeline)
        self._talking = [_talking_window(utt) for utt in utts]
        if not utts:
            self._rest = self._forget = -math.inf
        elif waiting or utts[-1].open:
            self._rest = self._forget = math.inf
        else:
            # The last handover's blend and the end event bound this from below as well.
            end = starts[-1] + max(utts[-1].end, utts[-1].closed)
            still = [layer.rest_time() for layer in self.layers if not layer.living]
            self._rest = max([end, *still])
            # A living layer moves on at rest, but what the utterances gave it (a glance, a
            # sentence-end blink, a nod) may outlast the rest of the face.
            moving = [layer.rest_time() for layer in self._living]
            self._forget = max([self._rest, *moving])
        return timeline

    def _drop_leading(self, count: int) -> None:
        """Drop the first ``count`` utterances of the timeline; the next one keeps its state."""
        tl = self._get_timeline()
        if count >= len(tl.utts):
            # Only what is laid out; utterances queued behind an open stream stay.
            for utt in tl.utts:
                del self._fed[utt.utterance]
            self._timeline = None
            return
        heir = tl.utts[count]
        states = {layer.name: layer.carry(count) for layer in self.layers}
        heir.carry = Carry(tl.starts[count], states)
        for utt in tl.utts[:count]:
            del self._fed[utt.utterance]
        self._timeline = None


def _talking_window(utt: Utterance) -> tuple[float, float, bool]:
    """When an utterance talks, utterance time: (on, off, open); it talks from ``on`` until
    ``off``, or on and on while ``open``. Never, without sentences."""
    spans = utt.spans
    if not spans:
        return math.inf, -math.inf, False
    # As the gate: on once the first sentence is known, off no earlier than a finish.
    on = max(spans[0][0], utt.known[0]) if utt.known else spans[0][0]
    return on, max(spans[-1][1], utt.closed), utt.open


#: Builds a Pose from its two parts without the named tuple's Python-level ``__new__`` (once per
#: frame; the same tuple).
_new_pose = tuple.__new__


def _channels(face: FaceDraft, talking: bool, shown: str | None, limit: float) -> Channels:
    head, eyes = face.head, face.eyes
    pose = None if head is None and eyes is None else _new_pose(Pose, (head, eyes))
    return Channels.built(tuple(face.values), talking, shown, limit, pose)


def _record(analysis: Analysis, start: float) -> Utterance:
    ordered = sorted(analysis.sentences, key=lambda s: (s.start, s.end, s.index))
    spans = tuple((float(s.start), float(max(s.end, s.start))) for s in ordered)
    end = max([float(analysis.duration)] + [e for _, e in spans])
    track = analysis.visemes
    return Utterance(
        analysis.utterance,
        start,
        spans,
        tuple(_magnitudes(s) for s in ordered),
        end,
        tuple(float(v) for v in analysis.envelope_db),
        float(analysis.envelope_rate),
        visemes=() if track is None else tuple(track.weights()),
        viseme_rate=100.0 if track is None else float(track.rate),
        confidences=tuple(_confidence(s) for s in ordered),
    )


# Numbers from outside as plain floats: a numpy scalar (a float subclass, e.g. from
# ``Magnitudes(*array)``) has the same value but makes every operation on it in every frame
# several times slower, and it would spread through the channels into the rigs.
def _magnitudes(sentence: SentenceAnalysis) -> tuple[float, float, float, float, float]:
    happy, sad, angry, afraid, surprised = sentence.magnitudes.as_tuple()
    return float(happy), float(sad), float(angry), float(afraid), float(surprised)


def _confidence(sentence: SentenceAnalysis) -> float | None:
    return None if sentence.confidence is None else float(sentence.confidence)


def _viseme_frame(frame: Sequence[float]) -> tuple[float, ...]:
    if len(frame) != len(VISEMES):
        raise ValueError(f"a viseme frame has {len(VISEMES)} weights, got {len(frame)}")
    return tuple(min(1.0, max(0.0, _finite(w, "viseme weight"))) for w in frame)


def _finite(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number
