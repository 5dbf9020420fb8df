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
  output that asks, or, for a whole tick at once, from :func:`batch_weights` (one numpy pass per
  rig over every frame, the same weights bit for bit);
- an output may also implement :class:`Staging`: the ticker then has it encode a tick's frames
  ahead of their due time (:meth:`Staging.stage`) and hand the packets to the network at it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol, overload, runtime_checkable

import numpy as np
import numpy.typing as npt

from agent_bridge.animation import Channels
from schemas import SentenceAnalysis
from schemas.channels import Pose


class RigLike(Protocol):
    """What an output needs of a rig (``agent_bridge.animation.Rig``)."""

    @property
    def targets(self) -> tuple[str, ...]: ...

    def weights(self, channels: Channels) -> Iterable[float]: ...


class BatchRig(RigLike, Protocol):
    """A rig that computes many frames' weights at once (``agent_bridge.animation.Rig``)."""

    def weights_batch(
        self, values: npt.NDArray[np.float64], limits: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]: ...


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


class FrameBatch(Sequence[Frame]):
    """One tick's frames for one output, whose weights can be taken for all of them at once.

    The ticker builds one for the agents of a tick and a view of it (:meth:`subset`) for an output
    that wants only some agents; views share the weights computed, so each rig's weights are
    computed once per tick.

    Args:
        frames: the frames, in the order outputs get them.
    """

    __slots__ = ("_cache", "_frames", "_parent", "_rows")

    def __init__(self, frames: Sequence[Frame]) -> None:
        self._frames = tuple(frames)
        self._cache: dict[int, tuple[RigLike, npt.NDArray[np.float64]]] = {}
        self._parent: FrameBatch | None = None
        self._rows: list[int] | None = None

    def subset(self, rows: Sequence[int]) -> FrameBatch:
        """The frames at ``rows`` (indices into this batch), sharing its weights."""
        view = FrameBatch([self._frames[i] for i in rows])
        view._parent, view._rows = self, list(rows)
        return view

    def __len__(self) -> int:
        return len(self._frames)

    @overload
    def __getitem__(self, index: int) -> Frame: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[Frame]: ...
    def __getitem__(self, index: int | slice) -> Frame | Sequence[Frame]:
        return self._frames[index]

    def __iter__(self) -> Iterator[Frame]:
        return iter(self._frames)

    def weights(self, rig: RigLike) -> npt.NDArray[np.float64]:
        """``len(self) x len(rig.targets)`` float64: row ``i`` is ``self[i].weights(rig)``."""
        if self._parent is not None and self._rows is not None:
            return self._parent.weights(rig)[self._rows]
        cached = self._cache.get(id(rig))
        if cached is not None and cached[0] is rig:
            return cached[1]
        batch = getattr(rig, "weights_batch", None)
        if batch is not None and self._frames:
            values = np.array([f.channels.values for f in self._frames], dtype=np.float64)
            limits = np.array([f.channels.mouth_limit for f in self._frames], dtype=np.float64)
            matrix: npt.NDArray[np.float64] = batch(values, limits)
        else:
            matrix = np.array([f.weights(rig) for f in self._frames], dtype=np.float64).reshape(
                len(self._frames), len(rig.targets)
            )
        self._cache[id(rig)] = (rig, matrix)
        return matrix


def batch_weights(frames: Sequence[Frame], rig: RigLike) -> npt.NDArray[np.float64]:
    """The weights of every frame, ``len(frames) x len(rig.targets)`` (one pass for a
    :class:`FrameBatch`; frame by frame for any other sequence)."""
    if isinstance(frames, FrameBatch):
        return frames.weights(rig)
    return FrameBatch(frames).weights(rig)


@runtime_checkable
class Staging(Protocol):
    """An output that can encode a tick ahead of its due time.

    :meth:`stage` does the work of :meth:`Output.consume` but the sending: it encodes the
    frames and returns a call that hands the packets to the network. The ticker calls
    :meth:`stage` for frame ``seq`` before its due time and the returned call at it, one tick
    after another (so packets stay in order); calling ``stage(frames)()`` is ``consume(frames)``.
    """

    def stage(self, frames: Sequence[Frame]) -> Callable[[], None]:
        """Encode ``frames``; the call returned sends them (never blocks, never raises for the
        network)."""
