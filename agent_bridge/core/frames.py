"""The frame stream: once per tick, one frame per wanted agent, handed to every output.

Pure: the shell calls :meth:`FrameFanout.tick` with the frame number and its time
(``t = seq / fps`` seconds since the epoch), so two bridges that received the same analyses build
the same frames. Each agent's channels are computed once per tick however many outputs want it;
weights once per rig (:meth:`~agent_bridge.outputs.base.Frame.weights`). An output that raises is
a bug in that output: it is counted and logged, and the other outputs still get the tick.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from agent_bridge.core.hub import Hub
from agent_bridge.outputs.base import Frame, Output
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
        wanted: dict[str, list[Frame]] = {o.name: [] for o in self.outputs}
        built = 0
        for agent, state in self.hub.agents.items():
            takers = [o for o in self.outputs if o.wants(agent)]
            if not takers:
                continue
            frame = Frame(agent, seq, t, state.engine.channels_at(t))
            built += 1
            for output in takers:
                wanted[output.name].append(frame)
            if frame.utterance is not None:
                state.last_utterance = frame.utterance
        for output in self.outputs:
            frames = wanted[output.name]
            if frames:
                try:
                    output.consume(frames)
                except Exception:
                    self._failed(output, "consume")
        self.frames_built += built
        return built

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
