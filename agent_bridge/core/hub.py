"""Agents and their animation engines: what each agent shows, fed from analyses and streams.

The hub owns no clock and no task: times come in as arguments. Frames are taken from its engines
by :class:`~agent_bridge.core.frames.FrameFanout` once per tick; sentence messages go to the
outputs through the ``on_sentences`` callback as soon as they are known. Agents come from the
network, so their number is bounded (``max_agents``); an agent nobody watches and nothing
happens to is forgotten after an idle time.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from agent_bridge.animation import Channels
from agent_bridge.core.buffers import BoundedMap
from schemas import Analysis, SentenceAnalysis, VisemeTrack
from schemas.messages import VISEME_RATE_HZ

log = logging.getLogger("emomorph.hub")

#: Utterances whose playback time is remembered before their analysis arrives, per agent.
PENDING_PLAYBACKS = 64

#: Called with (agent, utterance, sentences) when sentence magnitudes become known.
SentenceListener = Callable[[str, str, Sequence[SentenceAnalysis]], None]


class EngineLike(Protocol):
    """What the hub needs of an engine (``agent_bridge.animation.Engine``)."""

    def feed(self, analysis: Analysis, start: float) -> None: ...

    def set_start(self, utterance_id: str, start: float) -> bool: ...

    def channels_at(self, t: float) -> Channels: ...

    def prune(self, t: float) -> None: ...

    def begin(self, utterance_id: str, start: float) -> None: ...

    def extend(
        self,
        utterance_id: str,
        at: float,
        *,
        sentences: Sequence[SentenceAnalysis] = ...,
        envelope_db: Sequence[float] = ...,
        visemes: Sequence[Sequence[float]] = ...,
    ) -> bool: ...

    def finish(self, analysis: Analysis, at: float) -> bool: ...

    def abandon(self, utterance_id: str, at: float) -> bool: ...


@dataclass(eq=False)
class AgentState:
    """An agent the hub animates."""

    engine: EngineLike
    starts: BoundedMap[str, float] = field(default_factory=lambda: BoundedMap(256))
    pending_playback: BoundedMap[str, float] = field(
        default_factory=lambda: BoundedMap(PENDING_PLAYBACKS)
    )
    last_utterance: str | None = None
    last_active: float = 0.0


class Hub:
    """Agents and their engines.

    Args:
        engine_factory: makes a fresh engine for a new agent (given its id, which seeds it).
        max_agents: agents held at once (the least recently active unwatched one goes first).
        watched: whether some output's client watches an agent (watched agents are kept).
        on_sentences: where sentence magnitudes go as they become known (the outputs).
    """

    def __init__(
        self,
        engine_factory: Callable[[str], EngineLike],
        *,
        max_agents: int = 1000,
        watched: Callable[[str], bool] = lambda agent: False,
        on_sentences: SentenceListener | None = None,
    ) -> None:
        self.engine_factory = engine_factory
        self.max_agents = max_agents
        self.agents_evicted = 0
        self.watched = watched
        self.on_sentences = on_sentences
        self.agents: dict[str, AgentState] = {}

    # agents -------------------------------------------------------------------------------------
    def agent(self, agent: str, now: float | None = None) -> AgentState:
        state = self.agents.get(agent)
        if state is None:
            if len(self.agents) >= self.max_agents:
                self._evict_one()
            state = AgentState(self.engine_factory(agent))
            self.agents[agent] = state
        if now is not None:
            state.last_active = now
        return state

    def _evict_one(self) -> None:
        # Past max_agents the least recently active agent without viewers is forgotten (agents
        # come from the network, so their number must be bounded); with viewers everywhere the
        # viewer limits bound the count instead.
        idle = [(s.last_active, a) for a, s in self.agents.items() if not self.watched(a)]
        if idle:
            del self.agents[min(idle)[1]]
            self.agents_evicted += 1

    def feed(self, analysis: Analysis, start: float, now: float, *, announce: bool = True) -> float:
        """Animate ``analysis`` from ``start`` (epoch seconds); a playback event that came first
        wins over ``start``. Announces its sentences to the outputs unless ``announce`` is false
        (they were announced with :meth:`announce` as each was ready).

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
            self.announce(analysis.agent, analysis.utterance, analysis.sentences, now)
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
        visemes: bytes = b"",
    ) -> bool:
        """Give a begun stream's engine what is known of it at ``now``: closed sentences (as
        published: rounded like the analysis codec, so the final analysis matches them),
        envelope samples and viseme frames (15 bytes each, decoded as the analysis message's
        track is, so the final track matches them). False when the stream is no longer animated
        (a later one replaced it).

        Raises:
            SchemaError: ``visemes`` is not a whole number of 15-byte frames.
        """
        state = self.agents.get(agent)
        if state is None:
            return False
        published = [s.published() for s in sentences]
        frames = VisemeTrack(VISEME_RATE_HZ, visemes).weights() if visemes else []
        return bool(
            state.engine.extend(
                utterance, now, sentences=published, envelope_db=envelope_db, visemes=frames
            )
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
        self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis], now: float
    ) -> None:
        """Sentence magnitudes are known (a stream's as each closes, a fed analysis's at once):
        tell the outputs."""
        self.agent(agent, now)
        if self.on_sentences is not None and sentences:
            self.on_sentences(agent, utterance, sentences)

    def playback(self, agent: str, utterance: str, started_at: float, now: float) -> None:
        """The agent started playing ``utterance`` at ``started_at``: re-time its frames."""
        state = self.agent(agent, now)
        if utterance in state.starts:
            state.engine.set_start(utterance, started_at)
            state.starts.put(utterance, started_at)
        else:
            state.pending_playback.put(utterance, started_at)

    def touch(self, agent: str, now: float) -> None:
        """Something happened to ``agent`` (a viewer left): its idle time starts again."""
        state = self.agents.get(agent)
        if state is not None:
            state.last_active = now

    def forget_idle(self, now: float, idle_s: float) -> list[str]:
        """Forget agents nobody watches with nothing new for ``idle_s``."""
        gone = [
            a
            for a, s in self.agents.items()
            if now - s.last_active > idle_s and not self.watched(a)
        ]
        for agent in gone:
            del self.agents[agent]
        return gone

    def prune(self, t: float) -> None:
        """Let every engine drop utterances that ended before ``t``."""
        for state in self.agents.values():
            state.engine.prune(t)
