"""Weight frames over MQTT (``--mqtt-frames``): a broker fans them out to any number of viewers.

Two topics per agent (:meth:`schemas.topics.Topics.rig` and :meth:`~schemas.topics.Topics.frames`):

- ``{prefix}/{agent}/rig``: :class:`MqttRig`, retained, QoS 1. Names the weights every frame
  carries and gives the rig an id; a subscriber gets it at once on subscribing.
- ``{prefix}/{agent}/frames``: :class:`MqttFrame`, QoS 0, not retained, one message per tick. Its
  ``rig`` names the rig it is in; a subscriber drops frames of a rig it has not got (the rig
  changed and its retained message is still on the way).

Frames are compact JSON (no spaces, weights to 4 decimals): the six `emotion` weights make about
170 bytes, 18 `vrm` weights about 250.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, ClassVar

from schemas import rounding
from schemas._fields import Field
from schemas.messages import JsonMessage
from schemas.ws import FRAME_SEQ, FRAME_UTTERANCE, FRAME_WEIGHTS, RIG_FIELDS, TARGET_NAMES

#: Length of a rig id (hex digits of a SHA-256 of the profile and target names).
RIG_ID_CHARS = 12


def rig_id(profile: str, targets: tuple[str, ...]) -> str:
    """The id of the rig with these target names: the same names give the same id everywhere."""
    digest = hashlib.sha256("\n".join((profile, *targets)).encode("utf-8")).hexdigest()
    return digest[:RIG_ID_CHARS]


_RIG_FIELD = Field(
    "rig",
    "string",
    f"rig id ({RIG_ID_CHARS} hex digits): the rig message this frame's weights follow",
    max_length=64,
)


@dataclass(frozen=True)
class MqttRig(JsonMessage):
    """The rig of an agent's MQTT frames: target names in weight order (retained)."""

    TYPE: ClassVar[str] = "mqtt_rig"
    FIELDS: ClassVar[tuple[Field, ...]] = (*RIG_FIELDS, _RIG_FIELD, TARGET_NAMES)

    agent: str
    profile: str
    fps: float
    rig: str
    targets: tuple[str, ...]

    @classmethod
    def build(cls, agent: str, profile: str, fps: float, targets: tuple[str, ...]) -> MqttRig:
        """The rig message with its id computed from ``profile`` and ``targets``."""
        return cls(agent, profile, fps, rig_id(profile, targets), targets)

    def _to_json(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "profile": self.profile,
            "fps": self.fps,
            "rig": self.rig,
            "targets": list(self.targets),
        }


@dataclass(frozen=True)
class MqttFrame(JsonMessage):
    """One frame of weights for an agent, in the order of its rig message (QoS 0)."""

    TYPE: ClassVar[str] = "mqtt_frame"
    FIELDS: ClassVar[tuple[Field, ...]] = (
        _RIG_FIELD,
        FRAME_SEQ,
        Field("t", "number", "frame time, seconds since the epoch on the bridge's clock"),
        FRAME_UTTERANCE,
        FRAME_WEIGHTS,
    )

    rig: str
    seq: int
    t: float
    utterance: str | None
    weights: tuple[float, ...]

    def _to_json(self) -> dict[str, Any]:
        return {
            "rig": self.rig,
            "seq": self.seq,
            "t": rounding.seconds(self.t),
            "utterance": self.utterance,
            "weights": [rounding.weight(w) for w in self.weights],
        }
