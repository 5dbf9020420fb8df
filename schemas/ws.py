"""WebSocket messages between the bridge and viewers (``ws://HOST:PORT/ws/{agent}``).

Server to client: :class:`RigMessage` first, then :class:`FrameMessage` at the frame rate and
:class:`SentenceMessage` as magnitudes arrive. Client to server: :class:`HelloMessage`, which asks
for a rig retargeted to the client mesh's morph-target names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from schemas import rounding
from schemas._fields import Field
from schemas.channels import Pose
from schemas.errors import SchemaError
from schemas.messages import (
    JsonMessage,
    SentenceMagnitudes,
    parse_json,
)

#: Largest message a viewer may send (a security limit; a hello with 1,000 names fits easily).
MAX_CLIENT_MESSAGE_BYTES = 64 * 1024
#: Most target names in a rig or hello.
MAX_TARGETS = 1024
#: Longest morph-target name.
MAX_TARGET_NAME = 256
PROFILES: tuple[str, ...] = ("emotion", "arkit", "vrm", "oculus")


def _names(name: str, description: str, *, required: bool = True) -> Field:
    """A list of morph-target names."""
    return Field(
        name,
        "array",
        description,
        items=Field("name", "string", max_length=MAX_TARGET_NAME),
        max_items=MAX_TARGETS,
        required=required,
    )


# Fields every rig message has (the WebSocket rig, the retained MQTT rig): agent, profile, fps.
RIG_FIELDS: tuple[Field, ...] = (
    Field("agent", "id", "agent id"),
    Field("profile", "string", "rig profile name", max_length=100),
    Field("fps", "number", "frame rate, frames per second", minimum=1.0, maximum=240.0),
)
TARGET_NAMES = _names("targets", "morph-target names, in weight order")
# Fields of every frame message (WebSocket, MQTT) but its time, whose clock each one states.
FRAME_SEQ = Field("seq", "integer", "frame counter, increasing by 1 per frame", minimum=0)
FRAME_UTTERANCE = Field(
    "utterance", "id", "utterance being shown, or null when idle", nullable=True
)
FRAME_WEIGHTS = Field(
    "weights",
    "array",
    "weights in rig order, each 0..1",
    items=Field("w", "number", minimum=0.0, maximum=1.0),
    max_items=MAX_TARGETS,
)


@dataclass(frozen=True)
class RigMessage(JsonMessage):
    """The rig a viewer should drive: names of the weights every following frame carries."""

    TYPE: ClassVar[str] = "rig"
    FIELDS: ClassVar[tuple[Field, ...]] = (
        *RIG_FIELDS,
        TARGET_NAMES,
        _names("unmatched", "names from the client's hello this rig cannot drive", required=False),
        _names("missing", "profile targets the client's mesh lacks", required=False),
    )

    agent: str
    profile: str
    fps: float
    targets: tuple[str, ...]
    unmatched: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()

    def _to_json(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "profile": self.profile,
            "fps": self.fps,
            "targets": list(self.targets),
            "unmatched": list(self.unmatched),
            "missing": list(self.missing),
        }


_QUAT = Field(
    "q",
    "array",
    "unit quaternion [x, y, z, w], glTF frame (+Y up, +Z out of the face), relative to rest",
    items=Field("c", "number", minimum=-1.0, maximum=1.0),
    min_items=4,
    max_items=4,
)


@dataclass(frozen=True)
class FrameMessage(JsonMessage):
    """One frame of weights, in the order of the last rig message, and the pose if driven.

    Version 2 adds ``pose``. A frame without a pose is encoded exactly as version 1 (and says
    ``"version": 1``), so clients written for version 1 read every frame of a face whose head and
    eyes nothing drives; a viewer that asks for ``pose=0`` on ``/ws`` never gets one.
    """

    TYPE: ClassVar[str] = "frame"
    VERSION: ClassVar[int] = 2
    FIELDS: ClassVar[tuple[Field, ...]] = (
        FRAME_SEQ,
        Field("t", "number", "frame time, seconds on the bridge's clock"),
        FRAME_UTTERANCE,
        FRAME_WEIGHTS,
        Field(
            "pose",
            "object",
            "version 2: rotations of the head and the eyes; a part nothing drives is absent",
            required=False,
            sub=(
                dataclasses.replace(_QUAT, name="head", required=False),
                dataclasses.replace(_QUAT, name="eyes", required=False),
            ),
        ),
    )

    seq: int
    t: float
    utterance: str | None
    weights: tuple[float, ...]
    pose: Pose | None = None

    def _to_json(self) -> dict[str, Any]:
        body: dict[str, Any] = {
            "seq": self.seq,
            "t": rounding.seconds(self.t),
            "utterance": self.utterance,
            "weights": [rounding.weight(w) for w in self.weights],
        }
        if self.pose is not None and not self.pose.is_empty():
            body["pose"] = self.pose.to_json()
        return body

    def to_json(self) -> dict[str, Any]:
        body = super().to_json()
        if "pose" not in body:
            body["version"] = 1  # what a version-1 client expects, byte for byte
        return body

    @classmethod
    def _from_fields(cls, values: dict[str, Any]) -> FrameMessage:
        pose = values.pop("pose", None)
        values.pop("type", None)
        values.pop("version", None)
        values["weights"] = tuple(values["weights"])
        return cls(**values, pose=None if pose is None else Pose.from_json(pose))


@dataclass(frozen=True)
class SentenceMessage(SentenceMagnitudes):
    """A sentence's magnitudes, sent to viewers as soon as the analysis arrives."""

    TYPE: ClassVar[str] = "sentence"


@dataclass(frozen=True)
class HelloMessage(JsonMessage):
    """Client to server: the morph-target names of the viewer's mesh."""

    TYPE: ClassVar[str] = "hello"
    FIELDS: ClassVar[tuple[Field, ...]] = (TARGET_NAMES,)

    targets: tuple[str, ...]


def decode_client_message(payload: bytes | str) -> HelloMessage:
    """Decode a message from a viewer.

    Raises:
        SchemaError: too large, not JSON, or not a known client message type.
    """
    obj = parse_json(payload, limit=MAX_CLIENT_MESSAGE_BYTES)
    if not isinstance(obj, dict):
        raise SchemaError("client message must be a JSON object")
    kind = obj.get("type")
    if kind == HelloMessage.TYPE:
        return HelloMessage.from_json(obj)
    raise SchemaError(f"type: unknown client message type {str(kind)[:40]!r}", field="type")
