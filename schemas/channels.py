"""The face's channels and pose: what the animation produces, before any rig names it.

A *channel* is one abstract degree of freedom of the face, 0..1 unless stated (``happy``,
``mouthOpen``, ...). Channels are grouped by the part of the face that owns them:

- ``emotion``: the five predicted magnitudes, smoothed (the paper's per-emotion morph weights);
- ``mouth``: speech articulation (the talking mouth; visemes join this group);
- ``eyes``: lids and gaze as morph weights (blinks, looks);
- ``head``: head gestures expressed as morph weights (most rigs move the head by ``pose``).

Rig profiles map channels to morph targets by these names, so a channel's name is a contract:
declare it once here, in :data:`CHANNELS`. Its index is its position in that tuple; frames of
channel values are tuples in this order.

The *pose* holds what is not a morph weight: rotations of the head and of the eyes, each a unit
quaternion ``(x, y, z, w)`` in glTF's frame (+Y up, +Z out of the face, right-handed) relative to
the rest pose. A part nothing drives is absent.

Rules this file keeps: standard library only; adding a channel is one line in :data:`CHANNELS`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

from schemas import rounding
from schemas.errors import SchemaError
from schemas.messages import EMOTIONS, VISEMES

ChannelGroup = Literal["emotion", "mouth", "eyes", "head"]
#: The groups in precedence order (see ``agent_bridge.animation.engine``).
GROUPS: tuple[ChannelGroup, ...] = ("emotion", "mouth", "eyes", "head")


@dataclass(frozen=True)
class Channel:
    """One channel of the face.

    Attributes:
        name: the name rig profiles use (camelCase, like the target names it usually drives).
        group: the part of the face that owns it.
        doc: what 0 and 1 mean.
        low: least value (0 unless stated).
        high: greatest value (1 unless stated).
    """

    name: str
    group: ChannelGroup
    doc: str
    low: float = 0.0
    high: float = 1.0


_EMOTION_DOCS = {
    "happy": "smiling: 0 neutral, 1 the strongest happiness the predictor gives",
    "sad": "sadness: inner brows up, mouth corners down",
    "angry": "anger: brows down and together, lips pressed",
    "afraid": "fear: brows up and together, eyes wide, mouth stretched",
    "surprised": "surprise: brows up, eyes wide, jaw dropped",
}

_VISEME_DOCS = {
    "sil": "viseme sil: the mouth at rest between words",
    "PP": "viseme PP (p b m): lips closed and pressed",
    "FF": "viseme FF (f v): lower lip under the upper teeth",
    "TH": "viseme TH (th): tongue tip between the teeth",
    "DD": "viseme DD (t d): tongue behind the upper teeth, lips apart",
    "kk": "viseme kk (k g): back of the tongue raised, lips apart",
    "CH": "viseme CH (ch j sh): lips pushed forward, teeth together",
    "SS": "viseme SS (s z): teeth together, lips slightly spread",
    "nn": "viseme nn (n l): tongue up, jaw slightly open",
    "RR": "viseme RR (r): lips slightly rounded",
    "aa": "viseme aa (as in car): jaw and lips open",
    "E": "viseme E (as in bed): lips spread, jaw half open",
    "I": "viseme I (as in tip): lips spread, jaw nearly closed",
    "O": "viseme O (as in toe): lips rounded, open",
    "U": "viseme U (as in boot): lips rounded and pushed forward",
}

#: Every channel, in index order. Add a channel here (one line) and map it in rig profiles.
CHANNELS: tuple[Channel, ...] = (
    *(Channel(e, "emotion", _EMOTION_DOCS[e]) for e in EMOTIONS),
    Channel("mouthOpen", "mouth", "talking mouth opening: 0 closed, 1 fully open"),
    Channel("eyeBlinkLeft", "eyes", "the face's left upper lid: 0 open at rest, 1 closed"),
    Channel("eyeBlinkRight", "eyes", "the face's right upper lid: 0 open at rest, 1 closed"),
    # Gaze as weights, for rigs that look with shapes; 1 is EYE_LOOK_FULL_DEG (pose.eyes has
    # the same gaze as a rotation, for rigs with eye bones). Left/right: the face's own.
    Channel("eyeLookUp", "eyes", "both eyes look up: 0 ahead, 1 fully up"),
    Channel("eyeLookDown", "eyes", "both eyes look down: 0 ahead, 1 fully down"),
    Channel("eyeLookLeft", "eyes", "both eyes look to the face's left: 0 ahead, 1 fully"),
    Channel("eyeLookRight", "eyes", "both eyes look to the face's right: 0 ahead, 1 fully"),
    # The 15 Oculus / Ready Player Me visemes (schemas.messages.VISEMES order): how much the
    # lips show that shape, coarticulated; the jaw's opening stays mouthOpen's.
    *(Channel(f"viseme_{v}", "mouth", _VISEME_DOCS[v]) for v in VISEMES),
)

#: The gaze angle (degrees) an eyeLook channel at 1 stands for (ARKit's eyeLook* shapes at 1
#: turn the eye by about this much).
EYE_LOOK_FULL_DEG = 30.0

#: Channel names in index order.
CHANNEL_NAMES: tuple[str, ...] = tuple(c.name for c in CHANNELS)
#: Channel name -> index.
CHANNEL_INDEX: Mapping[str, int] = {c.name: i for i, c in enumerate(CHANNELS)}

if len(CHANNEL_INDEX) != len(CHANNELS):  # pragma: no cover - a declaration mistake
    raise RuntimeError("schemas.channels: duplicate channel names")


def channel(name: str) -> Channel:
    """The channel called ``name``.

    Raises:
        KeyError: no such channel (the message lists the known names).
    """
    index = CHANNEL_INDEX.get(name)
    if index is None:
        raise KeyError(f"unknown channel {name!r}; channels: {', '.join(CHANNEL_NAMES)}")
    return CHANNELS[index]


def channels_in(group: ChannelGroup) -> tuple[str, ...]:
    """Names of the channels of one group, in index order."""
    return tuple(c.name for c in CHANNELS if c.group == group)


# --------------------------------------------------------------------------------------------
# Pose

#: A rotation: unit quaternion ``(x, y, z, w)``, glTF's frame, relative to the rest pose.
Quat = tuple[float, float, float, float]
#: The parts a pose may rotate.
POSE_PARTS: tuple[str, ...] = ("head", "eyes")
#: The rest rotation.
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
#: How far from unit length a received quaternion may be (4 decimals on the wire).
UNIT_TOLERANCE = 1e-3


def _quat(value: Any, where: str) -> Quat:
    if not isinstance(value, Sequence) or isinstance(value, str | bytes) or len(value) != 4:
        raise SchemaError(f"{where}: a quaternion is [x, y, z, w]", field=where)
    items = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise SchemaError(f"{where}: quaternion components are finite numbers", field=where)
        items.append(float(v))
    norm = math.sqrt(sum(v * v for v in items))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise SchemaError(f"{where}: not a unit quaternion (norm {norm:.4f})", field=where)
    x, y, z, w = items
    return (x, y, z, w)


class Pose(NamedTuple):
    """Rotations of the head and the eyes (``None``: nothing drives that part).

    Built by the engine on every frame (a named tuple: cheap to build, immutable), so the
    constructor does not re-check what the engine computed; :meth:`from_json` validates what
    comes from the network.

    Attributes:
        head: the head's rotation relative to rest (neck and head bones share it as the
            receiver sees fit).
        eyes: both eyes' rotation relative to rest (gaze; the eyes move together).
    """

    head: Quat | None = None
    eyes: Quat | None = None

    def is_empty(self) -> bool:
        """Whether no part is driven."""
        return self.head is None and self.eyes is None

    def to_json(self) -> dict[str, list[float]]:
        """``{"head": [x, y, z, w], "eyes": [...]}`` with the driven parts, rounded."""
        out: dict[str, list[float]] = {}
        for part in POSE_PARTS:
            value = getattr(self, part)
            if value is not None:
                out[part] = [rounding.quaternion_component(v) for v in value]
        return out

    @classmethod
    def from_json(cls, obj: Any, where: str = "pose") -> Pose:
        """Validate a decoded ``pose`` object.

        Raises:
            SchemaError: not an object, an unknown part, or a part that is not a unit quaternion.
        """
        if not isinstance(obj, dict):
            raise SchemaError(f"{where}: must be an object", field=where)
        unknown = set(obj) - set(POSE_PARTS)
        if unknown:
            name = sorted(unknown)[0][:40]
            raise SchemaError(f"{where}: unknown part {name!r}", field=where)
        return cls(
            **{p: _quat(obj[p], f"{where}.{p}") for p in POSE_PARTS if obj.get(p) is not None}
        )
