"""Agents, their animation engines and their viewers; the frame fan-out.

The hub owns no clock and no task: the shell calls :meth:`Hub.tick` once per frame with the frame
time ``t = seq / fps`` (seconds since the epoch), so two bridges that received the same analysis
compute the same frames. Writes to viewers go through :func:`websockets.asyncio.server.broadcast`
style synchronous writes (no await per viewer), guarded by each connection's write buffer:

- frames: latest frame wins. A viewer whose unsent bytes exceed ``buffer_bytes`` skips this frame
  (counted); when it drains, it gets the newest frame, never a backlog. A stalled viewer therefore
  holds at most ``buffer_bytes`` plus one frame, and costs the others nothing;
- sentence messages: a per-viewer queue of ``sentence_queue`` messages, sent as soon as the
  buffer allows; when full, the oldest is dropped (counted);
- rig messages are written at once (they change the meaning of the frames that follow).
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from agent_bridge.core.buffers import BoundedMap
from schemas import (
    Analysis,
    FrameMessage,
    Magnitudes,
    RigMessage,
    SentenceAnalysis,
    SentenceMessage,
)

log = logging.getLogger("emomorph.hub")

#: Utterances whose playback time is remembered before their analysis arrives, per agent.
PENDING_PLAYBACKS = 64


class RigLike(Protocol):
    """What the hub needs of a rig (``agent_bridge.animation.Rig``)."""

    @property
    def targets(self) -> Any: ...

    def weights(self, channels: Any) -> Any: ...


class EngineLike(Protocol):
    """What the hub needs of an engine (``agent_bridge.animation.Engine``)."""

    def feed(self, analysis: Analysis, start: float) -> Any: ...

    def set_start(self, utterance_id: str, start: float) -> Any: ...

    def channels_at(self, t: float) -> Any: ...

    def prune(self, t: float) -> Any: ...

    def begin(self, utterance_id: str, start: float) -> Any: ...

    def extend(
        self,
        utterance_id: str,
        at: float,
        *,
        sentences: Sequence[SentenceAnalysis] = ...,
        envelope_db: Sequence[float] = ...,
    ) -> bool: ...

    def finish(self, analysis: Analysis, at: float) -> bool: ...

    def abandon(self, utterance_id: str, at: float) -> bool: ...


class Sink(Protocol):
    """A viewer connection: a sync write and its unsent byte count."""

    def write_text(self, text: bytes) -> None:
        """Send ``text`` (UTF-8 JSON) as one WebSocket text message, without waiting."""

    def buffered(self) -> int: ...


@dataclass(eq=False)
class Viewer:
    """One WebSocket viewer of one agent."""

    sink: Sink
    agent: str
    profile: str
    rig: RigLike
    sentences: deque[bytes]
    frames_sent: int = 0
    frames_skipped: int = 0
    sentences_dropped: int = 0


VIEWER_COUNTERS = ("frames_sent", "frames_skipped", "sentences_dropped")


def _viewer_counts(viewer: Viewer) -> dict[str, int]:
    return {name: getattr(viewer, name) for name in VIEWER_COUNTERS}


@dataclass(eq=False)
class AgentState:
    """An agent the hub animates."""

    engine: EngineLike
    viewers: set[Viewer] = field(default_factory=set)
    starts: BoundedMap[str, float] = field(default_factory=lambda: BoundedMap(256))
    pending_playback: BoundedMap[str, float] = field(
        default_factory=lambda: BoundedMap(PENDING_PLAYBACKS)
    )
    last_utterance: str | None = None
    last_active: float = 0.0


class Hub:
    """Agents and viewers.

    Args:
        engine_factory: makes a fresh engine for a new agent.
        fps: frame rate (only for rig messages; the shell keeps time).
        buffer_bytes: per-viewer unsent bytes above which frames are skipped.
        sentence_queue: sentence messages kept per viewer.
    """

    def __init__(
        self,
        engine_factory: Callable[[], EngineLike],
        *,
        fps: float,
        buffer_bytes: int,
        sentence_queue: int,
        max_agents: int = 1000,
    ) -> None:
        self.engine_factory = engine_factory
        self.max_agents = max_agents
        self.agents_evicted = 0
        self.fps = fps
        self.buffer_bytes = buffer_bytes
        self.sentence_queue = sentence_queue
        self.agents: dict[str, AgentState] = {}
        self.frames_built = 0
        # Counters of viewers that have left, so totals since start survive disconnects.
        self._departed: Counter[str] = Counter()

    # agents -------------------------------------------------------------------------------------
    def agent(self, agent: str, now: float | None = None) -> AgentState:
        state = self.agents.get(agent)
        if state is None:
            if len(self.agents) >= self.max_agents:
                self._evict_one()
            state = AgentState(self.engine_factory())
            self.agents[agent] = state
        if now is not None:
            state.last_active = now
        return state

    def _evict_one(self) -> None:
        # Past max_agents the least recently active agent without viewers is forgotten (agents
        # come from the network, so their number must be bounded); with viewers everywhere the
        # viewer limits bound the count instead.
        idle = [(s.last_active, a) for a, s in self.agents.items() if not s.viewers]
        if idle:
            del self.agents[min(idle)[1]]
            self.agents_evicted += 1

    def viewer_count(self) -> int:
        return sum(len(a.viewers) for a in self.agents.values())

    def feed(self, analysis: Analysis, start: float, now: float, *, announce: bool = True) -> float:
        """Animate ``analysis`` from ``start`` (epoch seconds); a playback event that came first
        wins over ``start``. Sends its sentence messages to the agent's viewers unless
        ``announce`` is false (they were sent with :meth:`announce` as each was ready).

        Returns:
            the start time used.
        """
        state = self.agent(analysis.agent, now)
        pending = state.pending_playback.pop(analysis.utterance)
        if pending is not None:
            start = pending
        state.engine.feed(analysis, start)
        state.starts.put(analysis.utterance, start)
        state.last_utterance = analysis.utterance
        if announce:
            self._send_sentences(state, analysis.agent, analysis.utterance, analysis.sentences)
        return start

    def begin(self, agent: str, utterance: str, start: float, now: float) -> float:
        """Start animating a stream that plays from ``start`` (epoch seconds) while it arrives;
        a playback event that came first wins over ``start``.

        Returns:
            the start time used.
        """
        state = self.agent(agent, now)
        pending = state.pending_playback.pop(utterance)
        if pending is not None:
            start = pending
        state.engine.begin(utterance, start)
        state.starts.put(utterance, start)
        state.last_utterance = utterance
        return start

    def extend(
        self,
        agent: str,
        utterance: str,
        now: float,
        *,
        sentences: Sequence[SentenceAnalysis] = (),
        envelope_db: Sequence[float] = (),
    ) -> bool:
        """Give a begun stream's engine what is known of it at ``now``: closed sentences (as
        published: rounded like the analysis codec, so the final analysis matches them) and
        envelope samples. False when the stream is no longer animated (a later one replaced it)."""
        state = self.agents.get(agent)
        if state is None:
            return False
        published = [_as_published(s) for s in sentences]
        return bool(
            state.engine.extend(utterance, now, sentences=published, envelope_db=envelope_db)
        )

    def finish(self, analysis: Analysis, now: float) -> bool:
        """Finish a begun stream with its final analysis; False when it is no longer held (then
        :meth:`feed` it)."""
        state = self.agents.get(analysis.agent)
        return state is not None and bool(state.engine.finish(analysis, now))

    def abandon(self, agent: str, utterance: str, now: float) -> None:
        """A begun stream failed: its face relaxes from what was known."""
        state = self.agents.get(agent)
        if state is not None:
            state.engine.abandon(utterance, now)

    def announce(
        self, agent: str, utterance: str, sentences: Iterable[SentenceAnalysis], now: float
    ) -> None:
        """Send sentence messages to the agent's viewers before the utterance's analysis is
        fed (a stream's sentences, as each closes)."""
        self._send_sentences(self.agent(agent, now), agent, utterance, sentences)

    def _send_sentences(
        self, state: AgentState, agent: str, utterance: str, sentences: Iterable[SentenceAnalysis]
    ) -> None:
        texts = [
            SentenceMessage(
                agent, utterance, s.index, s.start, s.end, s.magnitudes, confidence=s.confidence
            ).encode()
            for s in sentences
        ]
        for viewer in state.viewers:
            for text in texts:
                if len(viewer.sentences) == viewer.sentences.maxlen:
                    viewer.sentences_dropped += 1
                viewer.sentences.append(text)
            self._flush_sentences(viewer)

    def playback(self, agent: str, utterance: str, started_at: float, now: float) -> None:
        """The agent started playing ``utterance`` at ``started_at``: re-time its frames."""
        state = self.agent(agent, now)
        if utterance in state.starts:
            state.engine.set_start(utterance, started_at)
            state.starts.put(utterance, started_at)
        else:
            state.pending_playback.put(utterance, started_at)

    def forget_idle(self, now: float, idle_s: float) -> list[str]:
        """Forget agents with no viewer and nothing new for ``idle_s``."""
        gone = [a for a, s in self.agents.items() if not s.viewers and now - s.last_active > idle_s]
        for agent in gone:
            del self.agents[agent]
        return gone

    def prune(self, t: float) -> None:
        """Let every engine drop utterances that ended before ``t``."""
        for state in self.agents.values():
            state.engine.prune(t)

    # viewers ------------------------------------------------------------------------------------
    def add_viewer(self, sink: Sink, agent: str, profile: str, rig: RigLike, now: float) -> Viewer:
        """Register a viewer and write its rig message."""
        viewer = Viewer(sink, agent, profile, rig, deque(maxlen=self.sentence_queue))
        self.agent(agent, now).viewers.add(viewer)
        self.set_rig(viewer, rig)
        return viewer

    def remove_viewer(self, viewer: Viewer, now: float) -> None:
        state = self.agents.get(viewer.agent)
        if state is not None and viewer in state.viewers:
            state.viewers.discard(viewer)
            state.last_active = now
            self._departed.update(_viewer_counts(viewer))

    def viewer_totals(self) -> dict[str, int]:
        """Frames sent and skipped and sentences dropped, over every viewer since start
        (connected or gone)."""
        totals = Counter(self._departed)
        for state in self.agents.values():
            for viewer in state.viewers:
                totals.update(_viewer_counts(viewer))
        return {name: totals[name] for name in VIEWER_COUNTERS}

    def set_rig(
        self,
        viewer: Viewer,
        rig: RigLike,
        unmatched: Iterable[str] = (),
        missing: Iterable[str] = (),
    ) -> None:
        """Switch a viewer to ``rig`` and write the rig message before any further frame."""
        viewer.rig = rig
        message = RigMessage(
            viewer.agent,
            viewer.profile,
            self.fps,
            tuple(rig.targets),
            tuple(unmatched),
            tuple(missing),
        )
        viewer.sink.write_text(message.encode())

    def _flush_sentences(self, viewer: Viewer) -> None:
        while viewer.sentences and viewer.sink.buffered() <= self.buffer_bytes:
            viewer.sink.write_text(viewer.sentences.popleft())

    # frames -------------------------------------------------------------------------------------
    def tick(self, seq: int, t: float) -> int:
        """Build frame ``seq`` at time ``t`` for every watched agent and write it to each viewer
        that is not behind. Weights are computed once per distinct rig.

        Returns:
            frames written.
        """
        written = 0
        for state in self.agents.values():
            if not state.viewers:
                continue
            channels = state.engine.channels_at(t)
            utterance = getattr(channels, "utterance", None)
            by_rig: dict[int, bytes] = {}
            for viewer in state.viewers:
                if viewer.sentences:
                    self._flush_sentences(viewer)
                if viewer.sink.buffered() > self.buffer_bytes:
                    viewer.frames_skipped += 1
                    continue
                key = id(viewer.rig)
                text = by_rig.get(key)
                if text is None:
                    weights = tuple(float(w) for w in viewer.rig.weights(channels))
                    text = FrameMessage(seq, t, utterance, weights).encode()
                    by_rig[key] = text
                    self.frames_built += 1
                viewer.sink.write_text(text)
                viewer.frames_sent += 1
                written += 1
            if utterance is not None:
                state.last_utterance = utterance
        return written


def _as_published(s: SentenceAnalysis) -> SentenceAnalysis:
    """A sentence with the numbers the analysis message carries (4 decimals)."""
    magnitudes = Magnitudes(*(round(v, 4) for v in s.magnitudes.as_tuple()))
    confidence = None if s.confidence is None else round(s.confidence, 4)
    return SentenceAnalysis(
        s.index, round(s.start, 4), round(s.end, 4), magnitudes, confidence=confidence
    )
