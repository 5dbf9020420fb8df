"""Live Link Face output: the iPhone app's UDP packet, one per frame per agent, for Unreal
(``emomorph serve --livelink HOST:PORT``; docs/outputs/LIVELINK.md).

Packet layout (Unreal's AppleARKitFaceSupport remote publisher, packet version 6, written with
``FNboSerializeToBuffer``: network byte order throughout)::

    uint8    version = 6
    int32    length, then UTF-8 bytes     device id (a UUID string, stable per agent)
    int32    length, then UTF-8 bytes     subject name (= the agent id)
    int32    frame number                 FFrameTime: frames since midnight UTC at the rate below
    float32  sub-frame                    0..1
    int32    rate numerator               FFrameRate, e.g. 30 / 1
    int32    rate denominator
    uint8    curve count = 61
    float32  x 61                         the 52 ARKit curves in Live Link order (EyeBlinkLeft ...
                                          TongueOut), then HeadYaw HeadPitch HeadRoll, LeftEyeYaw
                                          LeftEyePitch LeftEyeRoll, RightEyeYaw RightEyePitch
                                          RightEyeRoll

The 52 curves are the ``arkit`` profile's weights (0..1). The nine angles are Unreal ``FRotator``
angles divided by 180, as the app sends them (so -1..1): yaw positive when the face turns to its
own right, pitch positive looking up, roll positive when the top of the head tilts to its right
(:func:`~agent_bridge.outputs.pose.unreal_yaw_pitch_roll`). Eyes are relative to the head; without
a pose the nine are 0.

Rules this file keeps: the encoder is pure; the header of each agent is built once and a packet
is one ``struct`` call, or, for a whole tick, the packets' fixed parts are one numpy record array
(:meth:`LiveLinkOutput.encode_batch`, the same bytes) and a packet is its agent's header joined to
its record; a send never blocks nor raises (:class:`~agent_bridge.outputs.udp.UdpTarget`).
"""

from __future__ import annotations

import struct
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import numpy.typing as npt

from agent_bridge.config import (
    LIVELINK_PORT,
    register_output_settings,
)
from agent_bridge.core.buffers import BoundedMap
from agent_bridge.outputs.base import Frame, FrameBatch, RigLike
from agent_bridge.outputs.pose import unreal_yaw_pitch_roll, unreal_yaw_pitch_roll_batch
from agent_bridge.outputs.udp import UdpOutput, UdpSettings
from schemas.channels import Pose

if TYPE_CHECKING:
    from agent_bridge.outputs import OutputContext

#: Packet version of the Live Link Face app this encoder writes (FQualifiedFrameTime timing).
PACKET_VERSION = 6
#: Curve names in the order the packet carries them (Unreal's ``EARFaceBlendShape``).
ARKIT_CURVES: tuple[str, ...] = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft",
    "EyeSquintLeft", "EyeWideLeft",
    "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight",
    "JawForward", "JawLeft", "JawRight", "JawOpen",
    "MouthClose", "MouthFunnel", "MouthPucker", "MouthLeft", "MouthRight",
    "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft", "MouthFrownRight",
    "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper",
    "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight",
    "MouthUpperUpLeft", "MouthUpperUpRight",
    "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight",
    "CheekPuff", "CheekSquintLeft", "CheekSquintRight",
    "NoseSneerLeft", "NoseSneerRight", "TongueOut",
)  # fmt: skip
ANGLE_CURVES: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)  # fmt: skip
CURVES: tuple[str, ...] = ARKIT_CURVES + ANGLE_CURVES
#: Longest subject name or device id sent: Unreal's receive buffer holds 256 characters of each.
MAX_NAME_BYTES = 256
#: Agents whose packet header is kept (built again, the same, for an agent past this many).
MAX_SUBJECTS = 4096
#: Namespace of the per-agent device ids (uuid5 of the agent id): stable across restarts.
DEVICE_NAMESPACE = uuid.UUID("5b0e4f0c-3c1e-4c47-9a57-6d6f6d6f7270")

#: After the header: frame number, sub-frame, rate numerator and denominator, count, curves.
_TIME_AND_VALUES = f"ifiiB{len(CURVES)}f"
#: The same fields as one packed big-endian record (261 bytes), for a tick's packets at once.
_TAIL = np.dtype(
    [
        ("frame", ">i4"),
        ("subframe", ">f4"),
        ("numerator", ">i4"),
        ("denominator", ">i4"),
        ("count", "u1"),
        ("curves", ">f4", (len(CURVES),)),
    ]
)
_SECONDS_PER_DAY = 86400
_NO_ANGLE = (0.0, 0.0, 0.0)


def _string(text: str) -> bytes:
    data = text.encode("utf-8")[:MAX_NAME_BYTES]
    return struct.pack(">i", len(data)) + data


def frame_rate(fps: float) -> tuple[int, int]:
    """``fps`` as Unreal's ``FFrameRate`` (numerator, denominator): 30 -> (30, 1),
    29.97 -> (30000, 1001)."""
    rate = Fraction(fps).limit_denominator(1001)
    return rate.numerator, rate.denominator


def device_id(agent: str) -> str:
    """The device id sent for ``agent``: a UUID derived from the agent id."""
    return str(uuid.uuid5(DEVICE_NAMESPACE, agent)).upper()


@dataclass(frozen=True)
class LiveLinkSettings(UdpSettings):
    """``[outputs.livelink]``: where packets go.

    Attributes:
        targets: receivers, ``HOST[:PORT]`` each (port 11111 when left out).
        agents: agents sent (each as its own subject); empty: every agent.
    """

    SECTION: ClassVar[str] = "outputs.livelink"
    DEFAULT_PORT: ClassVar[int] = LIVELINK_PORT


class LiveLinkEncoder:
    """Packets for one subject at one frame rate (pure).

    Args:
        subject: the Live Link subject name (the agent id).
        fps: frame rate of the frames encoded.
        arkit_names: names of the weights given to :meth:`encode`, in their order (ARKit
            names, any case); curves not among them are sent as 0.
    """

    def __init__(self, subject: str, fps: float, arkit_names: Sequence[str]) -> None:
        self.subject = subject
        self.fps = fps
        self.rate = frame_rate(fps)
        header = struct.pack(">B", PACKET_VERSION) + _string(device_id(subject)) + _string(subject)
        #: The whole packet in one call: the agent's header, the frame time, the curves.
        self._packet = struct.Struct(f">{len(header)}s{_TIME_AND_VALUES}")
        self._header = header
        by_key = {name.lower(): i for i, name in enumerate(ARKIT_CURVES)}
        #: (index into the weights, index into the 52 curves) of each weight that is a curve.
        self._map = tuple(
            (i, by_key[n.lower()]) for i, n in enumerate(arkit_names) if n.lower() in by_key
        )
        self._frames_per_day = round(_SECONDS_PER_DAY * self.rate[0] / self.rate[1])
        #: The weights are the 52 curves in order (the arkit profile): no mapping per frame.
        self._in_order = [n.lower() for n in arkit_names] == list(by_key)
        # The map as two index arrays, the last of a curve's sources winning as in encode().
        last = {dst: src for src, dst in self._map}
        self._dst = np.array(list(last), dtype=np.intp)
        self._src = np.array(list(last.values()), dtype=np.intp)

    @property
    def header(self) -> bytes:
        """The agent's part of every packet: version, device id, subject."""
        return self._header

    def frame_number(self, t: float) -> int:
        """The packet's frame number at ``t``: frames since midnight UTC at the frame rate."""
        numerator, denominator = self.rate
        return round(t * numerator / denominator) % self._frames_per_day

    def tails(
        self,
        frames: Sequence[int],
        weights: npt.NDArray[np.float64],
        poses: Sequence[Pose | None],
    ) -> memoryview:
        """The part of each packet after the header, back to back (:data:`_TAIL`, 261 bytes
        each): row ``i`` of ``weights`` (``len(frames) x`` the names given at construction)
        and ``poses[i]`` at frame number ``frames[i]``, the same bytes as :meth:`encode` writes
        after the header (any subject: the tail does not depend on it)."""
        n = len(frames)
        tail = np.zeros(n, dtype=_TAIL)
        tail["frame"] = frames
        tail["numerator"], tail["denominator"] = self.rate
        tail["count"] = len(CURVES)
        curves = tail["curves"]
        clipped = np.where(weights < 0.0, 0.0, np.where(weights > 1.0, 1.0, weights))
        if self._in_order:
            curves[:, : len(ARKIT_CURVES)] = clipped
        elif len(self._dst):
            curves[:, self._dst] = clipped[:, self._src]
        heads = [i for i, p in enumerate(poses) if p is not None and p.head is not None]
        if heads:
            rotations = [poses[i].head for i in heads]  # type: ignore[union-attr]
            angles = unreal_yaw_pitch_roll_batch(np.array(rotations, dtype=float)) / 180.0
            curves[heads, 52:55] = angles
        eyes = [i for i, p in enumerate(poses) if p is not None and p.eyes is not None]
        if eyes:
            rotations = [poses[i].eyes for i in eyes]  # type: ignore[union-attr]
            angles = unreal_yaw_pitch_roll_batch(np.array(rotations, dtype=float)) / 180.0
            curves[eyes, 55:58] = angles
            curves[eyes, 58:61] = angles
        return memoryview(tail.tobytes())

    def encode(self, seq: int, t: float, weights: Sequence[float], pose: Pose | None) -> bytes:
        """The packet of the frame ``seq`` (time ``t``, seconds since the epoch)."""
        if self._in_order:
            curves = weights
            if not (min(weights) >= 0.0 and max(weights) <= 1.0):
                curves = [0.0 if w < 0.0 else 1.0 if w > 1.0 else w for w in weights]
        else:
            curves = [0.0] * len(ARKIT_CURVES)
            for src, dst in self._map:
                w = weights[src]
                curves[dst] = 0.0 if w < 0.0 else 1.0 if w > 1.0 else w
        head = eyes = _NO_ANGLE
        if pose is not None:
            if pose.head is not None:
                yaw, pitch, roll = unreal_yaw_pitch_roll(pose.head)
                head = (yaw / 180.0, pitch / 180.0, roll / 180.0)
            if pose.eyes is not None:
                yaw, pitch, roll = unreal_yaw_pitch_roll(pose.eyes)
                eyes = (yaw / 180.0, pitch / 180.0, roll / 180.0)
        # Timecode-style frame number: frames since midnight UTC, so it fits an int32.
        numerator, denominator = self.rate
        frame = round(t * numerator / denominator) % self._frames_per_day
        return self._packet.pack(
            self._header,
            frame,
            0.0,
            numerator,
            denominator,
            len(CURVES),
            *curves,
            *head,
            *eyes,
            *eyes,
        )


class LiveLinkOutput(UdpOutput):
    """Sends each wanted agent's frame as one Live Link Face packet to every target.

    Args:
        settings: targets and agents.
        rig: the ``arkit`` profile's rig (shared with other outputs).
        fps: the bridge's frame rate (the packet's frame rate).
    """

    name = "livelink"

    def __init__(self, settings: LiveLinkSettings, rig: RigLike, fps: float) -> None:
        super().__init__(settings)
        self.settings = settings
        self.rig = rig
        self.fps = fps
        # Agents come and go (the hub forgets idle ones): the headers kept are bounded.
        self._encoders: BoundedMap[str, LiveLinkEncoder] = BoundedMap(MAX_SUBJECTS)

    def _encoder(self, agent: str) -> LiveLinkEncoder:
        encoder = self._encoders.get(agent)
        if encoder is None:
            encoder = LiveLinkEncoder(agent, self.fps, self.rig.targets)
            self._encoders.put(agent, encoder)
        return encoder

    def forget(self, agent: str) -> None:
        """Drop the agent's cached header (the hub forgot the agent)."""
        self._encoders.pop(agent)

    def encode(self, frame: Frame) -> bytes:
        return self._encoder(frame.agent).encode(
            frame.seq, frame.t, frame.weights(self.rig), frame.pose
        )

    def encode_batch(self, frames: FrameBatch) -> list[bytes]:
        encoders = [self._encoder(f.agent) for f in frames]
        numbers: dict[float, int] = {}
        for f in frames:
            if f.t not in numbers:
                numbers[f.t] = encoders[0].frame_number(f.t)
        data = encoders[0].tails(
            [numbers[f.t] for f in frames], frames.weights(self.rig), [f.pose for f in frames]
        )
        size = _TAIL.itemsize
        return [e.header + data[i * size : (i + 1) * size] for i, e in enumerate(encoders)]


register_output_settings("livelink", LiveLinkSettings)


def build(context: OutputContext) -> LiveLinkOutput | None:
    """The Live Link output, when some target is set (``--livelink``, ``[outputs.livelink]``)."""
    settings = context.config.outputs.get(LiveLinkSettings)
    if not settings.targets:
        return None
    return LiveLinkOutput(settings, context.rigs.rig("arkit"), context.config.animation.fps)
