"""The face's state at one instant: every channel's value, the talking facts, the pose.

Channels are declared once, in :mod:`schemas.channels`; this module holds the engine's output
type. :data:`CHANNELS` (names, index order) is re-exported for the rigs and profiles.

The mouth-region rule, stated once: while the mouth talks, the channels of the groups in
:data:`MOUTH_LIMITED_GROUPS` (emotion) may add at most :attr:`Channels.mouth_limit` to a
mouth-region target (jaw, lips, cheeks), and every other channel (the mouth's own) adds on top.
Speech owns the mouth, emotion keeps the rest of the face, in the spirit of VRM 1.0's
``overrideMouth`` ("blend"). The engine computes the limit; :class:`~.rig.Rig` applies it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from schemas.channels import CHANNEL_INDEX, CHANNEL_NAMES, ChannelGroup, Pose
from schemas.channels import CHANNELS as CHANNEL_SPECS

#: Channel names in index order: the columns of every rig's gain matrix.
CHANNELS: tuple[str, ...] = CHANNEL_NAMES
#: Number of emotion channels (the first five of :data:`CHANNELS`).
N_EMOTIONS = sum(1 for c in CHANNEL_SPECS if c.group == "emotion")
#: Groups whose channels the mouth-region limit applies to (see the module docstring).
MOUTH_LIMITED_GROUPS: frozenset[ChannelGroup] = frozenset({"emotion"})
#: Per channel (index order), whether the mouth-region limit applies to it.
MOUTH_LIMITED: tuple[bool, ...] = tuple(c.group in MOUTH_LIMITED_GROUPS for c in CHANNEL_SPECS)

_ZEROS = (0.0,) * len(CHANNELS)


class Channels:
    """The face's abstract state at one instant (immutable by contract: every frame builds a new
    one, and nothing may change one after it is built; the attributes are plain for speed, as
    an engine builds one per agent per frame).

    Args:
        values: every channel's value in :data:`CHANNELS` order (zeros when omitted).
        talking: the shown utterance is between its first sentence's start and its last
            sentence's end.
        utterance: id of the utterance being shown, or ``None`` when none is.
        mouth_limit: the most that emotion may add to any mouth-region target at this instant
            (1 = no limit); it eases to ``EngineConfig.mouth_region_limit`` while talking.
        pose: head and eye rotations, or ``None`` when no layer drives them.
        **named: channel values by name (``Channels(happy=1.0)``), over ``values``.

    Raises:
        KeyError: a name in ``named`` is not a channel.
        ValueError: ``values`` does not have one value per channel.
    """

    __slots__ = ("mouth_limit", "pose", "talking", "utterance", "values")

    values: tuple[float, ...]
    talking: bool
    utterance: str | None
    mouth_limit: float
    pose: Pose | None

    def __init__(
        self,
        values: Sequence[float] | None = None,
        *,
        talking: bool = False,
        utterance: str | None = None,
        mouth_limit: float = 1.0,
        pose: Pose | None = None,
        **named: float,
    ) -> None:
        vals = _ZEROS if values is None else tuple(values)
        if len(vals) != len(CHANNELS):
            raise ValueError(f"Channels needs {len(CHANNELS)} values, got {len(vals)}")
        if named:
            listed = list(vals)
            for name, value in named.items():
                index = CHANNEL_INDEX.get(name)
                if index is None:
                    raise KeyError(f"unknown channel {name!r}")
                listed[index] = float(value)
            vals = tuple(listed)
        self.values = vals
        self.talking = talking
        self.utterance = utterance
        self.mouth_limit = mouth_limit
        self.pose = pose

    @classmethod
    def built(
        cls,
        values: tuple[float, ...],
        talking: bool,
        utterance: str | None,
        mouth_limit: float,
        pose: Pose | None,
    ) -> Channels:
        """The engine's constructor: ``values`` already one per channel, nothing checked."""
        face = cls.__new__(cls)
        face.values = values
        face.talking = talking
        face.utterance = utterance
        face.mouth_limit = mouth_limit
        face.pose = pose
        return face

    def __getitem__(self, name: str) -> float:
        """The value of channel ``name``.

        Raises:
            KeyError: not a channel.
        """
        return self.values[CHANNEL_INDEX[name]]

    def items(self) -> Iterator[tuple[str, float]]:
        """(name, value) for every channel, in index order."""
        return zip(CHANNELS, self.values, strict=True)

    def as_dict(self) -> Mapping[str, float]:
        """Channel values by name."""
        return dict(self.items())

    def as_tuple(self) -> tuple[float, ...]:
        """Every channel value in :data:`CHANNELS` order."""
        return self.values

    def as_array(self) -> npt.NDArray[np.float64]:
        """Every channel value in :data:`CHANNELS` order, as a new float64 array."""
        return np.array(self.values, dtype=np.float64)

    # The five emotions and the talking mouth by attribute, as before channels were open.
    @property
    def happy(self) -> float:
        return self.values[0]

    @property
    def sad(self) -> float:
        return self.values[1]

    @property
    def angry(self) -> float:
        return self.values[2]

    @property
    def afraid(self) -> float:
        return self.values[3]

    @property
    def surprised(self) -> float:
        return self.values[4]

    @property
    def mouthOpen(self) -> float:  # noqa: N802 - the channel's public name
        return self.values[_MOUTH_OPEN]

    def _key(self) -> tuple[object, ...]:
        return (self.values, self.talking, self.utterance, self.mouth_limit, self.pose)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Channels):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        shown = ", ".join(f"{n}={v:.3f}" for n, v in self.items() if v)
        extra = f", utterance={self.utterance!r}" if self.utterance is not None else ""
        return f"Channels({shown}{extra}, talking={self.talking}, mouth_limit={self.mouth_limit})"


_MOUTH_OPEN = CHANNEL_INDEX["mouthOpen"]

#: The face at rest.
NEUTRAL_CHANNELS = Channels()
