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

Rules this file keeps: the encoder is pure; the header of each agent is built once; a send never
blocks nor raises (:class:`~agent_bridge.outputs.udp.UdpTarget`).
"""

from __future__ import annotations

import struct
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

from agent_bridge.config import (
    LIVELINK_PORT,
    BridgeConfig,
    check_agents,
    parse_target,
    register_output_settings,
)
from agent_bridge.outputs.base import Frame, RigLike
from agent_bridge.outputs.pose import unreal_yaw_pitch_roll
from agent_bridge.outputs.udp import UdpTarget
from schemas import SentenceAnalysis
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
#: Namespace of the per-agent device ids (uuid5 of the agent id): stable across restarts.
DEVICE_NAMESPACE = uuid.UUID("5b0e4f0c-3c1e-4c47-9a57-6d6f6d6f7270")

_TIME = struct.Struct(">ifii")
_VALUES = struct.Struct(f">B{len(CURVES)}f")
_SECONDS_PER_DAY = 86400
_NO_ANGLES = [0.0] * len(ANGLE_CURVES)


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
class LiveLinkSettings:
    """``[outputs.livelink]``: where packets go.

    Attributes:
        targets: receivers, ``HOST[:PORT]`` each (port 11111 when left out).
        agents: agents sent (each as its own subject); empty: every agent.
    """

    targets: tuple[str, ...] = ()
    agents: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.addresses()
        check_agents(self.agents, "outputs.livelink.agents")

    def addresses(self) -> list[tuple[str, int]]:
        """``targets`` as (host, port) pairs.

        Raises:
            ConfigError: a target is malformed.
        """
        return [
            parse_target(t, LIVELINK_PORT, setting="outputs.livelink.targets") for t in self.targets
        ]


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
        self._header = (
            struct.pack(">B", PACKET_VERSION) + _string(device_id(subject)) + _string(subject)
        )
        by_key = {name.lower(): i for i, name in enumerate(ARKIT_CURVES)}
        #: (index into the weights, index into the 52 curves) of each weight that is a curve.
        self._map = tuple(
            (i, by_key[n.lower()]) for i, n in enumerate(arkit_names) if n.lower() in by_key
        )
        self._frames_per_day = round(_SECONDS_PER_DAY * self.rate[0] / self.rate[1])
        #: The weights are the 52 curves in order (the arkit profile): no mapping per frame.
        self._in_order = [n.lower() for n in arkit_names] == list(by_key)

    def encode(self, seq: int, t: float, weights: Sequence[float], pose: Pose | None) -> bytes:
        """The packet of the frame ``seq`` (time ``t``, seconds since the epoch)."""
        if self._in_order:
            curves = [0.0 if w < 0.0 else 1.0 if w > 1.0 else w for w in weights]
            curves += _NO_ANGLES
        else:
            curves = [0.0] * len(CURVES)
            for src, dst in self._map:
                w = weights[src]
                curves[dst] = 0.0 if w < 0.0 else 1.0 if w > 1.0 else w
        if pose is not None:
            base = len(ARKIT_CURVES)
            if pose.head is not None:
                curves[base : base + 3] = [a / 180.0 for a in unreal_yaw_pitch_roll(pose.head)]
            if pose.eyes is not None:
                eyes = [a / 180.0 for a in unreal_yaw_pitch_roll(pose.eyes)]
                curves[base + 3 : base + 9] = eyes + eyes
        # Timecode-style frame number: frames since midnight UTC, so it fits an int32.
        numerator, denominator = self.rate
        frame = round(t * numerator / denominator) % self._frames_per_day
        return (
            self._header
            + _TIME.pack(frame, 0.0, numerator, denominator)
            + _VALUES.pack(len(CURVES), *curves)
        )


class LiveLinkOutput:
    """Sends each wanted agent's frame as one Live Link Face packet to every target.

    Args:
        settings: targets and agents.
        rig: the ``arkit`` profile's rig (shared with other outputs).
        fps: the bridge's frame rate (the packet's frame rate).
    """

    name = "livelink"

    def __init__(self, settings: LiveLinkSettings, rig: RigLike, fps: float) -> None:
        self.settings = settings
        self.rig = rig
        self.fps = fps
        self._agents = frozenset(settings.agents) or None
        self._encoders: dict[str, LiveLinkEncoder] = {}
        self.targets = [
            UdpTarget(host, port, label=f"livelink {host}:{port}")
            for host, port in settings.addresses()
        ]
        self.packets = 0

    def wants(self, agent: str) -> bool:
        return self._agents is None or agent in self._agents

    def watchers(self, agent: str) -> int:
        return 0  # fixed receivers: they keep no idle agent alive

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Not sent over Live Link."""

    def _encoder(self, agent: str) -> LiveLinkEncoder:
        encoder = self._encoders.get(agent)
        if encoder is None:
            encoder = LiveLinkEncoder(agent, self.fps, self.rig.targets)
            self._encoders[agent] = encoder
        return encoder

    def forget(self, agent: str) -> None:
        """Drop the agent's cached header (the hub forgot the agent)."""
        self._encoders.pop(agent, None)

    def consume(self, frames: Sequence[Frame]) -> None:
        """Encode and send this tick's frames; never blocks, never raises for the network."""
        for frame in frames:
            if not self.wants(frame.agent):
                continue
            packet = self._encoder(frame.agent).encode(
                frame.seq, frame.t, frame.weights(self.rig), frame.pose
            )
            self.packets += 1
            for target in self.targets:
                target.send(packet)

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.packets,
            "packets_sent": sum(t.sent for t in self.targets),
            "send_failures": sum(t.failed for t in self.targets),
        }

    async def start(self) -> None:
        for target in self.targets:
            await target.open()

    async def close(self) -> None:
        for target in self.targets:
            target.close()


register_output_settings("livelink", LiveLinkSettings)


def settings_from(config: BridgeConfig) -> LiveLinkSettings:
    """The Live Link settings of the bridge's configuration."""
    return config.outputs.get(LiveLinkSettings)


def build(context: OutputContext) -> LiveLinkOutput | None:
    """The Live Link output, when some target is set (``--livelink``, ``[outputs.livelink]``)."""
    settings = settings_from(context.config)
    if not settings.targets:
        return None
    return LiveLinkOutput(settings, context.rigs.rig("arkit"), context.config.animation.fps)
