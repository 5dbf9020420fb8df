"""What the VMC, Live Link and MQTT-frames outputs need of a tick's frames and of a rig.

The shape of the output seam (one typed frame per agent per tick, ``Frame.weights(rig)`` memoised
per rig, ``channels.pose`` in glTF's frame), written as Protocols so these outputs depend on
behaviour, not on the module that builds the frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from agent_bridge.outputs.pose import Quat


class PoseLike(Protocol):
    """Head and eye rotations relative to the rest pose, glTF frame (+Y up, +Z out of the face).

    ``eyes`` is the gaze relative to the head (eye bones are children of the head bone).
    """

    @property
    def head(self) -> Quat | None: ...

    @property
    def eyes(self) -> Quat | None: ...


class ChannelsLike(Protocol):
    """The engine's output at the frame's time (only what these outputs read)."""

    @property
    def utterance(self) -> str | None: ...

    @property
    def pose(self) -> PoseLike | None: ...


class RigLike(Protocol):
    """A rig: target names in weight order."""

    @property
    def targets(self) -> Sequence[str]: ...


class FrameLike(Protocol):
    """One agent's frame of one tick."""

    @property
    def agent(self) -> str: ...

    @property
    def seq(self) -> int: ...

    @property
    def t(self) -> float: ...

    @property
    def channels(self) -> ChannelsLike: ...

    def weights(self, rig: RigLike) -> Sequence[float]:
        """Weights in ``rig.targets`` order, each 0..1 (computed once per rig per frame)."""
        ...


def select(agents: Sequence[str]) -> frozenset[str] | None:
    """An output's agent selection: ``None`` (every agent) for an empty list."""
    return frozenset(agents) if agents else None
