"""The six animation channels the engine produces and every rig consumes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: Channel order of :meth:`Channels.as_array` and of the columns of every rig's gain matrix:
#: the five emotions of :data:`schemas.EMOTIONS`, then the talking mouth.
CHANNELS: tuple[str, ...] = ("happy", "sad", "angry", "afraid", "surprised", "mouthOpen")
#: Number of emotion channels (the first five of :data:`CHANNELS`).
N_EMOTIONS = 5


@dataclass(frozen=True, slots=True)
class Channels:
    """The face's abstract state at one instant.

    Attributes:
        happy: expression channel, 0..1.
        sad: expression channel, 0..1.
        angry: expression channel, 0..1.
        afraid: expression channel, 0..1.
        surprised: expression channel, 0..1.
        mouthOpen: talking mouth opening, 0 (closed) .. 1 (fully open).
        talking: the shown utterance is between its first sentence's start and its last
            sentence's end.
        utterance: id of the utterance being shown, or ``None`` when the face is at rest.
        mouth_limit: the most that emotion may add to any mouth-region target at this instant
            (1 = no limit). It eases from 1 to ``EngineConfig.mouth_region_limit`` while talking;
            :meth:`Rig.weights <agent_bridge.animation.rig.Rig.weights>` applies it.
    """

    happy: float = 0.0
    sad: float = 0.0
    angry: float = 0.0
    afraid: float = 0.0
    surprised: float = 0.0
    mouthOpen: float = 0.0  # noqa: N815 - the channel's public name (matches rig target names)
    talking: bool = False
    utterance: str | None = None
    mouth_limit: float = 1.0

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        """The six channel values in :data:`CHANNELS` order."""
        return (self.happy, self.sad, self.angry, self.afraid, self.surprised, self.mouthOpen)

    def as_array(self) -> npt.NDArray[np.float64]:
        """The six channel values in :data:`CHANNELS` order, as a new float64 array."""
        return np.array(self.as_tuple(), dtype=np.float64)


#: The face at rest.
NEUTRAL_CHANNELS = Channels()
