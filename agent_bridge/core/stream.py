"""The life of every streamed utterance, from its first chunk to its one outcome; pure, no clock.

A stream's audio is assembled by :class:`~agent_bridge.inputs.streams.StreamAssembler` (which this
core reads, never writes except to drop a failed stream) and analysed sentence by sentence by
:class:`~agent_bridge.inputs.incremental.StreamProgress`. This core decides everything else: when
its face begins, when a look or an envelope step runs, what is announced, published or cancelled,
and how it ends. The shell tells it what happened (:meth:`StreamCore.grew`, ``ended``,
``rejected``, the results of the work it asked for, ``shutdown``) with times as arguments, and
performs the actions it gets back, in order; it never decides.

::

    grew ──▶ growing ──ended──▶ ending ──final look──▶ finished
               │                   │
               └──┬────────────────┘
                  ├── rejected / expired (its error went out already) ─────▶ failed
                  ├── a look fails or crashes, the end is refused ─────────▶ failed
                  └── shutdown ───▶ abandoned (open; the assembler reports it)
                                    or failed (ended; a ``shutdown`` error)

Rules this file keeps:

- every stream ends with exactly one :class:`Closed` action, its last; after it nothing more is
  done for that stream, and results of its work that arrive later are ignored;
- a stream that fails gets at most one :class:`Reject` from here, and none when its error was sent
  by whoever called :meth:`~StreamCore.rejected`; a finished stream gets :class:`Finish` and never
  :class:`AbandonFace`; a failed or abandoned stream whose face was begun gets
  :class:`AbandonFace` once;
- at most one look per stream is in flight (the :mod:`~agent_bridge.inputs.incremental` rule); a
  look takes a place in the agent's analysis queue, or is not taken; at the end a look in flight
  is cancelled and the final look starts at once, holding the end's place;
- at most one envelope step per stream is in flight, and it covers all settled audio not given
  to the face yet; so if steps are slow, they grow, they do not queue. The shell runs them at
  once (:func:`envelope_levels` is the work); their results reach the face in audio order;
- with a viseme state factory, a begun face also gets viseme frames as audio arrives: at most
  one viseme step per stream is in flight, feeding the stream's own
  :class:`~predictor.visemes.VisemeStream` every sample heard since the last step (the end's
  step also finishes it); the shell runs it off the event loop (:func:`viseme_frames` is the
  work) and the frames reach the face in audio order, quantised as the analysis message
  quantises them (15 bytes a frame), at most :data:`~schemas.messages.MAX_VISEME_FRAMES`; a step
  that fails ends the stream's streamed lips (its state is spent) and the final analysis still
  brings the whole track;
- a new stream with the id of one still finishing is a new stream.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np
import numpy.typing as npt

from agent_bridge.errors import InputRejected
from agent_bridge.inputs.incremental import Look, StreamProgress
from agent_bridge.inputs.mqtt import AnalyzeSamples
from agent_bridge.inputs.streams import StreamAssembler, s16le_to_mono
from predictor.api import quantised_viseme_bytes
from predictor.envelope import envelope_db_between, settled_count, window_first_frame
from schemas import VISEMES, Analysis, SentenceAnalysis, rounding
from schemas.messages import MAX_VISEME_FRAMES

if TYPE_CHECKING:
    from predictor import StreamScan

StreamId = int
Outcome = Literal["finished", "failed", "abandoned"]


class Admission(Protocol):
    """Places in the analysis queue (:class:`~agent_bridge.analysis.executor.AnalysisExecutor`)."""

    def try_admit(self, agent: str) -> bool:
        """Take a place for optional work of ``agent`` (a look); ``False`` when full. The look's
        runner gives it back when the look is done."""

    def admit(self, job: AnalyzeSamples) -> None:
        """Take a place for ``job``, given back by the look that finishes it.

        Raises:
            InputRejected: no room (``overloaded``) or stopping (``shutdown``).
        """


@dataclass(frozen=True)
class EnvelopeJob:
    """Envelope samples ``first .. stop - 1`` of a stream, from part of its audio.

    Attributes:
        audio: interleaved s16le bytes (a copy, so it may go to another thread), or mono float
            samples, from frame ``offset``.
        channels: channels of ``audio`` when it is bytes.
        sample_rate: Hz.
        offset: the utterance frame ``audio`` starts at.
        first: first envelope sample to compute.
        stop: one past the last.
    """

    audio: bytes | npt.NDArray[np.float32]
    channels: int
    sample_rate: int
    offset: int
    first: int
    stop: int


def envelope_levels(job: EnvelopeJob) -> tuple[float, ...]:
    """The envelope samples of ``job`` in dB, rounded as the analysis message rounds them (so
    the streamed track matches the final one). Pure numpy."""
    audio = job.audio
    samples = s16le_to_mono(audio, job.channels) if isinstance(audio, bytes) else audio
    levels = envelope_db_between(samples, job.offset, job.sample_rate, job.first, job.stop)
    return tuple(rounding.level_db(v) for v in levels)


class VisemeState(Protocol):
    """One stream's incremental viseme estimator (:class:`predictor.visemes.VisemeStream`)."""

    @property
    def emitted(self) -> int:
        """Frames returned so far."""

    def feed(self, samples: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Add mono samples at the stream's rate; the frames now final, ``(k, 15)``."""

    def finish(self) -> npt.NDArray[np.float64]:
        """The remaining frames; closes the state."""


#: Makes the viseme state of a stream at the given sample rate (Hz).
VisemeFactory = Callable[[int], VisemeState]


@dataclass(frozen=True)
class VisemeJob:
    """Feed a stream's viseme state the audio heard since its last step.

    Attributes:
        state: the stream's viseme state; only the one step in flight touches it.
        audio: interleaved s16le bytes (a copy, so it may go to another thread), or mono float
            samples.
        channels: channels of ``audio`` when it is bytes.
        final: the stream ended: finish the state after ``audio``.
        first_frame: the stream's first viseme frame this step can give (frames so far).
    """

    state: VisemeState
    audio: bytes | npt.NDArray[np.float32]
    channels: int
    final: bool
    first_frame: int


def viseme_frames(job: VisemeJob) -> bytes:
    """Feed ``job`` to its state: the frames now final, 15 bytes each (``round(255 * w)``,
    :data:`schemas.VISEMES` order; what the analysis message carries). Pure numpy; mutates
    the state, so run one per stream at a time."""
    audio = job.audio
    samples = s16le_to_mono(audio, job.channels) if isinstance(audio, bytes) else audio
    frames = job.state.feed(samples)
    if job.final:
        frames = np.concatenate((frames, job.state.finish()))
    return quantised_viseme_bytes(frames)


# actions -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BeginFace:
    """Start animating the stream from ``start`` (epoch seconds); tell :meth:`StreamCore.begun`
    the start the face really uses."""

    stream: StreamId
    agent: str
    utterance: str
    start: float


@dataclass(frozen=True)
class ExtendFace:
    """Give the begun face what became known: closed sentences, envelope samples (dB) and
    viseme frames (15 bytes each, ``round(255 * w)`` in :data:`schemas.VISEMES` order, 100 Hz,
    continuing the stream's frames: the analysis message's quantisation)."""

    agent: str
    utterance: str
    sentences: tuple[SentenceAnalysis, ...] = ()
    envelope_db: tuple[float, ...] = ()
    visemes: bytes = b""


@dataclass(frozen=True)
class AbandonFace:
    """The stream will not finish: its face relaxes from what was known."""

    agent: str
    utterance: str


@dataclass(frozen=True)
class RunLook:
    """Run ``look`` (its queue place is taken), then report :meth:`StreamCore.looked`,
    :meth:`~StreamCore.look_failed` or :meth:`~StreamCore.look_crashed` with ``look_id``."""

    look_id: int
    look: Look


@dataclass(frozen=True)
class CancelLook:
    """Cancel look ``look_id``; its result is no longer wanted."""

    look_id: int


@dataclass(frozen=True)
class RunEnvelope:
    """Compute :func:`envelope_levels` of ``job``, then report :meth:`StreamCore.enveloped`."""

    stream: StreamId
    job: EnvelopeJob


@dataclass(frozen=True)
class RunVisemes:
    """Compute :func:`viseme_frames` of ``job`` off the event loop, then report
    :meth:`StreamCore.visemed` (with ``None`` if it raised)."""

    stream: StreamId
    job: VisemeJob


@dataclass(frozen=True)
class Announce:
    """Sentences closed: an emotion event each, and a sentence message to viewers."""

    agent: str
    utterance: str
    sentences: tuple[SentenceAnalysis, ...]
    model: str


@dataclass(frozen=True)
class Reject:
    """Publish the error event of ``error``."""

    error: InputRejected


@dataclass(frozen=True)
class KeepAudio:
    """The ended stream's audio, for the audio cache."""

    agent: str
    utterance: str
    wav: bytes


@dataclass(frozen=True)
class Finish:
    """Publish and animate the utterance's analysis, its first ``announced`` sentences already
    announced; ``begun`` is its face's start when the face was begun while it arrived."""

    job: AnalyzeSamples
    analysis: Analysis
    announced: int
    begun: float | None


@dataclass(frozen=True)
class Closed:
    """The stream's one outcome; nothing follows it."""

    stream: StreamId
    agent: str
    utterance: str
    outcome: Outcome


StreamAction = (
    BeginFace
    | ExtendFace
    | AbandonFace
    | RunLook
    | CancelLook
    | RunEnvelope
    | RunVisemes
    | Announce
    | Reject
    | KeepAudio
    | Finish
    | Closed
)


@dataclass
class _Stream:
    id: StreamId
    progress: StreamProgress
    channels: int
    start: float | None = None  # its face's start, once begun
    job: AnalyzeSamples | None = None  # set at the end
    look: int | None = None  # the look in flight
    announced: int = 0  # sentences announced before the end
    envelope_busy: bool = False
    envelope_done: int = 0  # envelope samples given to the face
    visemes: VisemeState | None = None  # while more viseme steps may come
    visemes_busy: bool = False
    visemes_fed: int = 0  # audio frames given to the viseme state
    actions: list[StreamAction] = field(default_factory=list)

    @property
    def agent(self) -> str:
        return self.progress.agent

    @property
    def utterance(self) -> str:
        return self.progress.utterance


class StreamCore:
    """Every stream from its first chunk (or its end) to its :class:`Closed` action.

    Args:
        assembler: the open streams' audio (read here; a stream whose look fails is dropped).
        admission: places in the analysis queue.
        animates: whether streams get a face while they arrive.
        start_delay_s: a face plays this long after the first chunk arrives.
        visemes: makes a begun face's viseme state (``None``: the lips of a stream come only
            with its final analysis).
    """

    def __init__(
        self,
        assembler: StreamAssembler,
        admission: Admission,
        *,
        animates: bool,
        start_delay_s: float,
        visemes: VisemeFactory | None = None,
    ) -> None:
        self.assembler = assembler
        self.admission = admission
        self.animates = animates
        self.start_delay_s = start_delay_s
        self.visemes = visemes
        self._streams: dict[StreamId, _Stream] = {}
        self._growing: dict[tuple[str, str], StreamId] = {}
        self._looks: dict[int, StreamId] = {}
        self._ids = itertools.count(1)

    def __len__(self) -> int:
        """Streams not closed yet."""
        return len(self._streams)

    def __contains__(self, key: object) -> bool:
        """Whether a stream of this ``(agent, utterance)`` is not closed yet."""
        return any((s.agent, s.utterance) == key for s in self._streams.values())

    # events --------------------------------------------------------------------------------------
    def grew(self, agent: str, utterance: str, now: float) -> list[StreamAction]:
        """A chunk was added to the open stream (``now``: epoch seconds)."""
        stream = self._growing_stream(agent, utterance, now)
        if stream is None:
            return []
        self._envelope(stream)
        self._visemes(stream)
        self._maybe_look(stream)
        return self._take(stream)

    def begun(self, stream: StreamId, start: float) -> None:
        """The face of ``stream`` began at ``start`` (a playback event may have moved it)."""
        s = self._streams.get(stream)
        if s is not None and s.start is not None:
            s.start = start

    def ended(self, job: AnalyzeSamples) -> list[StreamAction]:
        """The stream's ``end`` arrived and its audio is whole."""
        key = (job.agent, job.utterance)
        sid = self._growing.pop(key, None)
        s = self._streams.get(sid) if sid is not None else None
        if s is None:  # no chunk came first (cannot happen with audio; kept well defined)
            progress = StreamProgress(job.agent, job.utterance, job.sample_rate, job.spans)
            s = self._new(progress, channels=1)
        try:
            self.admission.admit(job)
        except InputRejected as exc:
            self._close(s, "failed", exc)
            return self._take(s)
        s.actions.append(KeepAudio(job.agent, job.utterance, job.wav))
        s.job = job
        self._cancel_look(s)
        # The end's place in the queue goes to the final look; no look starts from the
        # cancelled one's point later, so a burst of audio is not looked at twice in a row.
        self._run_look(s, s.progress.final_look(job.samples))
        self._envelope(s)
        self._visemes(s)
        return self._take(s)

    def rejected(self, agent: str, utterance: str) -> list[StreamAction]:
        """An input of this stream was rejected and its error sent (by the router, or the
        janitor's expiry). If that killed the open stream, it fails quietly."""
        sid = self._growing.get((agent, utterance))
        if sid is None or self.assembler.state(agent, utterance) == "open":
            return []  # an ended stream, or a stray input that left the stream open
        s = self._streams[sid]
        self._close(s, "failed")
        return self._take(s)

    def looked(
        self,
        look_id: int,
        scan: StreamScan,
        sentences: Sequence[SentenceAnalysis],
        model: str,
    ) -> list[StreamAction]:
        """Look ``look_id`` found ``scan`` and these sentences (numbered from 0)."""
        s = self._look_done(look_id)
        if s is None:
            return []
        new = tuple(s.progress.took(scan, tuple(sentences)))
        if s.job is not None:
            analysis = s.progress.analysis(scan.extraction, model)
            s.actions.append(Finish(s.job, analysis, s.announced, s.start))
            self._close(s, "finished")
            return self._take(s)
        if new:
            s.actions.append(Announce(s.agent, s.utterance, new, model))
            if s.start is not None:
                s.actions.append(ExtendFace(s.agent, s.utterance, sentences=new))
        s.announced = len(s.progress.sentences)
        self._maybe_look(s)  # audio that came during the look
        return self._take(s)

    def look_failed(self, look_id: int, error: InputRejected) -> list[StreamAction]:
        """Look ``look_id`` (or the prediction on it) rejected the audio: the stream fails with
        ``error``, and its remaining chunks are dropped quietly. A look at a stream still
        growing that found no worker free in time (``overloaded``) is only skipped: looks are
        optional, and its audio waits for a later look or the final one."""
        s = self._look_done(look_id)
        if s is None:
            return []
        if s.job is None and error.code == "overloaded":
            s.progress.look_failed()
            return self._take(s)
        return self._fail(s, error)

    def look_crashed(self, look_id: int, kind: str) -> list[StreamAction]:
        """Look ``look_id`` raised ``kind`` (a bug, logged by the shell): the stream fails with
        an ``internal`` error."""
        s = self._look_done(look_id)
        if s is None:
            return []
        reason = f"internal error ({kind}); see bridge log"
        return self._fail(s, InputRejected("internal", s.agent, s.utterance, reason))

    def enveloped(
        self, stream: StreamId, job: EnvelopeJob, levels: Sequence[float] | None
    ) -> list[StreamAction]:
        """The envelope step of ``job`` is done: ``levels`` (``None`` when it failed; the next
        chunk tries again)."""
        s = self._streams.get(stream)
        if s is None or not s.envelope_busy:
            return []
        s.envelope_busy = False
        if levels is not None:
            s.envelope_done = job.stop
            s.actions.append(ExtendFace(s.agent, s.utterance, envelope_db=tuple(levels)))
            self._envelope(s)  # audio that came during the step
        return self._take(s)

    def visemed(self, stream: StreamId, job: VisemeJob, frames: bytes | None) -> list[StreamAction]:
        """The viseme step of ``job`` is done: ``frames`` (15 bytes each; ``None`` when it
        failed: the stream's streamed lips end there)."""
        s = self._streams.get(stream)
        if s is None or not s.visemes_busy:
            return []
        s.visemes_busy = False
        if frames is None:
            s.visemes = None
        else:
            room = max(0, MAX_VISEME_FRAMES - job.first_frame) * len(VISEMES)
            if frames[:room]:
                s.actions.append(ExtendFace(s.agent, s.utterance, visemes=frames[:room]))
            self._visemes(s)  # audio that came during the step
        return self._take(s)

    def shutdown(self) -> list[StreamAction]:
        """The bridge stops: open streams are abandoned quietly (the assembler reports them),
        ended ones get a ``shutdown`` error."""
        actions: list[StreamAction] = []
        for s in list(self._streams.values()):
            if s.job is None:
                self._close(s, "abandoned")
            else:
                reason = "the bridge stopped before this utterance was analysed"
                self._close(s, "failed", InputRejected("shutdown", s.agent, s.utterance, reason))
            actions += self._take(s)
        return actions

    # decisions -----------------------------------------------------------------------------------
    def _growing_stream(self, agent: str, utterance: str, now: float) -> _Stream | None:
        sid = self._growing.get((agent, utterance))
        if sid is not None:
            return self._streams[sid]
        start = self.assembler.start_of(agent, utterance)
        if start is None:
            return None
        s = self._new(
            StreamProgress(agent, utterance, start.sample_rate, start.sentences), start.channels
        )
        self._growing[(agent, utterance)] = s.id
        if self.animates:
            # A stream plays from its first chunk's arrival (plus start_delay_s, as an analysis
            # from the moment it is ready), unless a playback event says otherwise.
            s.start = now + self.start_delay_s
            s.actions.append(BeginFace(s.id, agent, utterance, s.start))
            if self.visemes is not None:
                s.visemes = self.visemes(start.sample_rate)
        return s

    def _new(self, progress: StreamProgress, channels: int) -> _Stream:
        s = _Stream(next(self._ids), progress, channels)
        self._streams[s.id] = s
        return s

    def _maybe_look(self, s: _Stream) -> None:
        if s.job is not None or s.look is not None:
            return
        if self.assembler.state(s.agent, s.utterance) != "open":
            return
        heard = self.assembler.heard_s(s.agent, s.utterance)
        if not s.progress.wants_look(heard) or not self.admission.try_admit(s.agent):
            return  # a look later; with the queue full, the work waits for the end
        samples, offset = self.assembler.samples_from(
            s.agent, s.utterance, s.progress.look_from_s()
        )
        self._run_look(s, s.progress.next_look(samples, offset))

    def _run_look(self, s: _Stream, look: Look) -> None:
        look_id = next(self._ids)
        s.look = look_id
        self._looks[look_id] = s.id
        s.actions.append(RunLook(look_id, look))

    def _look_done(self, look_id: int) -> _Stream | None:
        sid = self._looks.pop(look_id, None)
        s = self._streams.get(sid) if sid is not None else None
        if s is None or s.look != look_id:
            return None  # cancelled, or its stream is closed
        s.look = None
        return s

    def _cancel_look(self, s: _Stream) -> None:
        if s.look is not None:
            self._looks.pop(s.look, None)
            s.actions.append(CancelLook(s.look))
            s.look = None
            s.progress.look_failed()

    def _envelope(self, s: _Stream) -> None:
        if s.start is None or s.envelope_busy:
            return
        rate = s.progress.sample_rate
        if s.job is not None:
            frames = len(s.job.samples)
        elif self.assembler.state(s.agent, s.utterance) == "open":
            frames = round(self.assembler.heard_s(s.agent, s.utterance) * rate)
        else:
            return
        stop = settled_count(frames, rate)
        if stop <= s.envelope_done:
            return
        first_frame = window_first_frame(s.envelope_done, rate)
        audio: bytes | npt.NDArray[np.float32]
        if s.job is not None:
            audio, offset = s.job.samples[first_frame:], first_frame
        else:
            audio, offset = self.assembler.pcm_from(s.agent, s.utterance, first_frame)
        s.envelope_busy = True
        job = EnvelopeJob(audio, s.channels, rate, offset, s.envelope_done, stop)
        s.actions.append(RunEnvelope(s.id, job))

    def _visemes(self, s: _Stream) -> None:
        state = s.visemes
        if state is None or s.visemes_busy or s.start is None:
            return
        if state.emitted >= MAX_VISEME_FRAMES:
            s.visemes = None  # the analysis message's bound: no more frames to give
            return
        audio: bytes | npt.NDArray[np.float32]
        if s.job is not None:
            audio, final = s.job.samples[s.visemes_fed :], True
            s.visemes = None  # the end's step is the last
            s.visemes_fed = len(s.job.samples)
        elif self.assembler.state(s.agent, s.utterance) == "open":
            audio, first = self.assembler.pcm_from(s.agent, s.utterance, s.visemes_fed)
            if not audio:
                return
            final = False
            s.visemes_fed = first + len(audio) // (2 * s.channels)
        else:
            return
        s.visemes_busy = True
        job = VisemeJob(state, audio, s.channels, final, state.emitted)
        s.actions.append(RunVisemes(s.id, job))

    def _fail(self, s: _Stream, error: InputRejected) -> list[StreamAction]:
        self.assembler.drop(s.agent, s.utterance)
        self._close(s, "failed", error)
        return self._take(s)

    def _close(self, s: _Stream, outcome: Outcome, error: InputRejected | None = None) -> None:
        self._cancel_look(s)
        if error is not None:
            s.actions.append(Reject(error))
        if outcome != "finished" and s.start is not None:
            s.actions.append(AbandonFace(s.agent, s.utterance))
        s.actions.append(Closed(s.id, s.agent, s.utterance, outcome))
        del self._streams[s.id]
        if self._growing.get((s.agent, s.utterance)) == s.id:
            del self._growing[(s.agent, s.utterance)]

    @staticmethod
    def _take(s: _Stream) -> list[StreamAction]:
        actions, s.actions = s.actions, []
        return actions
