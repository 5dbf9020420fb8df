"""The frame stream: once per tick, one frame per wanted agent, handed to every output.

Pure: the shell calls :meth:`FrameFanout.tick` with the frame number and its time
(``t = seq / fps`` seconds since the epoch), so two bridges that received the same analyses build
the same frames. Each agent's channels are computed once per tick however many outputs want it;
weights once per rig (:meth:`~agent_bridge.outputs.base.FrameBatch.weights`). An output that raises
is a bug in that output: it is counted and logged, and the other outputs still get the tick.

A tick can also be built ahead of its due time and in slices (:meth:`FrameFanout.begin`): the
shell builds the frames a few agents at a time, letting other tasks run between slices, has the
outputs that can (:class:`~agent_bridge.outputs.base.Staging`) encode them, and at the due time
only hands packets to the network (:meth:`PreparedTick.send`); outputs that cannot stage consume
their frames then. The frames are the same either way: they depend on ``seq`` and ``t`` only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from agent_bridge.core.hub import AgentState, Hub
from agent_bridge.outputs.base import Frame, FrameBatch, Output, Staging
from schemas import SentenceAnalysis

log = logging.getLogger("emomorph.frames")


class FrameFanout:
    """Frames and sentences from the hub to the outputs.

    Args:
        hub: agents and their engines.
        outputs: the outputs, each a consumer of the stream.
    """

    def __init__(self, hub: Hub, outputs: Sequence[Output]) -> None:
        self.hub = hub
        self.outputs = tuple(outputs)
        #: Agent frames built (channels computed), since start.
        self.frames_built = 0
        #: Calls into an output that raised, by output name.
        self.failures: dict[str, int] = {o.name: 0 for o in self.outputs}

    def tick(self, seq: int, t: float) -> int:
        """Build frame ``seq`` at time ``t`` for every agent some output wants, and give each
        output the frames it wants.

        Returns:
            agent frames built.
        """
        builder = self.begin(seq, t)
        builder.step()
        return builder.finish().send()

    def begin(self, seq: int, t: float) -> TickBuilder:
        """Start building frame ``seq`` (time ``t``) for the agents held now; call
        :meth:`TickBuilder.step` until it returns True, then :meth:`TickBuilder.finish`, and
        :meth:`PreparedTick.send` at the due time."""
        return TickBuilder(self, seq, t)

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Sentence magnitudes became known: to every output."""
        for output in self.outputs:
            try:
                output.sentences(agent, utterance, sentences)
            except Exception:
                self._failed(output, "sentences")

    def watched(self, agent: str) -> bool:
        """Whether a client of some output watches ``agent``."""
        return any(o.watchers(agent) for o in self.outputs)

    def watchers(self, agent: str) -> int:
        """Clients watching ``agent``, over every output."""
        return sum(o.watchers(agent) for o in self.outputs)

    def counters(self) -> dict[str, dict[str, int]]:
        """Each output's counters by name, with the calls into it that raised."""
        out = {}
        for o in self.outputs:
            counts = o.counters()
            if self.failures[o.name]:
                counts = {**counts, "failures": self.failures[o.name]}
            out[o.name] = counts
        return out

    def _failed(self, output: Output, call: str) -> None:
        self.failures[output.name] += 1
        count = self.failures[output.name]
        if count == 1 or count % 1000 == 0:
            log.exception("output %s failed in %s (%d times)", output.name, call, count)


class TickBuilder:
    """One tick's frames, built a slice of agents at a time (see :meth:`FrameFanout.begin`)."""

    def __init__(self, fanout: FrameFanout, seq: int, t: float) -> None:
        self.fanout = fanout
        self.seq = seq
        self.t = t
        self._todo: list[tuple[str, AgentState]] = list(fanout.hub.agents.items())
        self._next = 0
        self._frames: list[Frame] = []
        self._takers: list[list[int]] = [[] for _ in fanout.outputs]

    @property
    def remaining(self) -> int:
        """Agents whose frame is not built yet."""
        return len(self._todo) - self._next

    def step(self, count: int | None = None) -> bool:
        """Build the frames of the next ``count`` agents (all when ``None``); True when every
        agent's frame is built."""
        outputs, seq, t = self.fanout.outputs, self.seq, self.t
        stop = len(self._todo) if count is None else min(len(self._todo), self._next + count)
        frames, takers = self._frames, self._takers
        for agent, state in self._todo[self._next : stop]:
            wanted = [i for i, o in enumerate(outputs) if o.wants(agent)]
            if not wanted:
                continue
            frame = Frame(agent, seq, t, state.engine.channels_at(t))
            row = len(frames)
            frames.append(frame)
            for i in wanted:
                takers[i].append(row)
            if frame.utterance is not None:
                state.last_utterance = frame.utterance
        self._next = stop
        return self._next >= len(self._todo)

    def finish(self) -> PreparedTick:
        """Build what is left and stage each output that can stage (it encodes now)."""
        self.step()
        fanout = self.fanout
        batch = FrameBatch(self._frames)
        staged: list[tuple[Output, Callable[[], None]]] = []
        later: list[tuple[Output, FrameBatch]] = []
        for output, rows in zip(fanout.outputs, self._takers, strict=True):
            if not rows:
                continue
            frames = batch if len(rows) == len(batch) else batch.subset(rows)
            if isinstance(output, Staging):
                try:
                    staged.append((output, output.stage(frames)))
                except Exception:
                    fanout._failed(output, "stage")
            else:
                later.append((output, frames))
        fanout.frames_built += len(batch)
        return PreparedTick(fanout, self.seq, len(batch), staged, later)


class PreparedTick:
    """A tick whose frames are built and staged: :meth:`send` at its due time, once."""

    def __init__(
        self,
        fanout: FrameFanout,
        seq: int,
        built: int,
        staged: list[tuple[Output, Callable[[], None]]],
        later: list[tuple[Output, FrameBatch]],
    ) -> None:
        self.fanout = fanout
        self.seq = seq
        self.built = built
        self._staged = staged
        self._later = later

    def send(self) -> int:
        """Hand the staged packets to the network, then give the other outputs their frames.

        Returns:
            agent frames built for this tick.
        """
        for output, send in self._staged:
            try:
                send()
            except Exception:
                self.fanout._failed(output, "send")
        for output, frames in self._later:
            try:
                output.consume(frames)
            except Exception:
                self.fanout._failed(output, "consume")
        self._staged, self._later = [], []
        return self.built
