"""The output seam: typed frames once per tick, and what every output is.

One ticker (:class:`agent_bridge.core.frames.FrameFanout`) builds, once per tick, one
:class:`Frame` for each agent that some output wants, and hands the tick's frames to every
output. An output encodes them (JSON, JPEG, OSC, UDP packets) itself - once per rig or per agent,
never per client - and sends them without blocking the tick.

Rules every output keeps:

- :meth:`Output.consume` and :meth:`Output.sentences` are synchronous and never block: a client
  or a peer that is behind skips frames or drops the oldest messages, and says so in
  :meth:`Output.counters`;
- an output never raises into the tick for a peer's fault (a refused UDP send, a closed
  socket): it counts it;
- weights come from :meth:`Frame.weights`, which computes them once per rig per frame for every
  output that asks.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from agent_bridge.animation import Channels
from schemas import SentenceAnalysis
from schemas.channels import Pose


class RigLike(Protocol):
    """What an output needs of a rig (``agent_bridge.animation.Rig``)."""

    @property
    def targets(self) -> tuple[str, ...]: ...

    def weights(self, channels: Channels) -> Iterable[float]: ...


@dataclass(eq=False, slots=True)
class Frame:
    """One agent's face at one tick, before any output encodes it.

    Attributes:
        agent: the agent id.
        seq: frame number: ``t * fps`` (the same on every bridge).
        t: frame time, seconds since the epoch.
        channels: the engine's channels at ``t``.
    """

    agent: str
    seq: int
    t: float
    channels: Channels
    _weights: dict[int, tuple[RigLike, tuple[float, ...]]] = field(default_factory=dict)

    @property
    def utterance(self) -> str | None:
        """The utterance shown, or ``None``."""
        return self.channels.utterance

    @property
    def pose(self) -> Pose | None:
        """Head and eye rotations, or ``None`` when nothing drives them."""
        return self.channels.pose

    def weights(self, rig: RigLike) -> tuple[float, ...]:
        """The rig's weights for this frame (in ``rig.targets`` order), computed once per rig."""
        cached = self._weights.get(id(rig))
        if cached is not None and cached[0] is rig:
            return cached[1]
        weights = rig.weights(self.channels)
        # A numpy array converts to Python floats in one call (a rig's usual answer).
        tolist = getattr(weights, "tolist", None)
        values = tuple(tolist()) if tolist is not None else tuple(float(w) for w in weights)
        self._weights[id(rig)] = (rig, values)
        return values


class Output(Protocol):
    """A consumer of the frame stream (see the module docstring for its rules)."""

    #: Its name: the key of its settings (``[outputs.NAME]``) and of its counters.
    name: str

    def wants(self, agent: str) -> bool:
        """Whether it needs frames of ``agent`` now (someone watches it, or it sends all)."""

    def watchers(self, agent: str) -> int:
        """Clients watching ``agent`` through it now (0 for an output with fixed peers): a
        watched agent is never forgotten while idle."""

    def consume(self, frames: Sequence[Frame]) -> None:
        """This tick's frames of the agents it wants; synchronous, never blocks."""

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Sentence magnitudes as they are known (most outputs ignore them)."""

    def counters(self) -> dict[str, int]:
        """Totals since start (frames sent, skipped, failed ...), for ``/healthz``."""

    async def start(self) -> None:
        """Open sockets, start workers; raise when it cannot run (before the bridge serves)."""

    async def close(self) -> None:
        """Stop; idempotent."""
