"""VMC protocol output: one OSC bundle per frame per agent, over UDP, to VSeeFace, VNyan, Warudo,
VMagicMirror or EVMC4U in Unity (``emomorph serve --vmc HOST:PORT``; docs/outputs/VMC.md).

A bundle (OSC 1.0, time tag "immediately") holds, in this order::

    /VMC/Ext/OK 1                                  a model is loaded (receivers show "connected")
    /VMC/Ext/T  (float) t                          sender time, seconds (frame time mod 1 day)
    /VMC/Ext/Blend/Val (string) name (float) v     one per driven shape, v in 0..1
    /VMC/Ext/Blend/Apply                           apply the values above at once
    /VMC/Ext/Bone/Pos (string) bone (float) px py pz qx qy qz qw     Neck, Head, LeftEye, RightEye

Bone messages come only when the frame has a pose and ``pose`` is on. Their rotations are local
(relative to the parent bone) in Unity's left-handed frame, converted from the engine's glTF
frame by :func:`~agent_bridge.outputs.pose.gltf_to_unity`; the head's rotation is shared between
Neck (:data:`NECK_SHARE`) and Head so the two compose to it. Positions are the local offsets of
:data:`BONE_OFFSETS` (a receiver that applies bone positions places the bones there).

Rules this file keeps:
- the encoder is pure: python-osc builds each message once (addresses, type tags, names), and a
  frame only writes its floats into a copy of that template, so the bytes equal python-osc's own
  bundle for the same content (a test checks) at a fraction of the cost;
- :meth:`VmcOutput.consume` never blocks and never raises for the network: each target is a
  :class:`~agent_bridge.outputs.udp.UdpTarget`.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pythonosc.osc_message_builder import OscMessageBuilder

from agent_bridge.config import (
    VMC_PORT,
    BridgeConfig,
    check_agents,
    check_profile,
    parse_target,
    register_output_settings,
)
from agent_bridge.outputs.base import Frame, RigLike
from agent_bridge.outputs.pose import (
    IDENTITY,
    Vec3,
    gltf_to_unity,
    normalised,
    power,
)
from agent_bridge.outputs.udp import UdpTarget
from schemas import SentenceAnalysis
from schemas.channels import Pose, Quat

if TYPE_CHECKING:
    from agent_bridge.outputs import OutputContext

log = logging.getLogger("emomorph.outputs.vmc")

#: Fraction of the head's rotation given to the Neck bone; the Head bone takes the rest.
NECK_SHARE = 0.4
#: Local bone positions sent with each rotation, metres in Unity's frame (character's right +X,
#: up +Y, forward +Z): typical adult VRM proportions. Neck from UpperChest, Head from Neck, eyes
#: from Head.
BONE_OFFSETS: dict[str, Vec3] = {
    "Neck": (0.0, 0.10, 0.0),
    "Head": (0.0, 0.08, 0.01),
    "LeftEye": (-0.032, 0.065, 0.055),
    "RightEye": (0.032, 0.065, 0.055),
}
BONES: tuple[str, ...] = ("Neck", "Head", "LeftEye", "RightEye")
#: Seconds in a day: ``/VMC/Ext/T`` is a float32, which keeps milliseconds only below ~4 hours of
#: epoch-free time, so the frame time is sent modulo one day.
_DAY_S = 86400.0

_BUNDLE_HEAD = b"#bundle\x00" + struct.pack(">Q", 1)  # time tag 1 = "immediately" (OSC 1.0)
_F32 = struct.Struct(">f")
_BONE = struct.Struct(">7f")


def _message(address: str, *args: str | float | int) -> bytes:
    builder = OscMessageBuilder(address)
    for arg in args:
        kind = "s" if isinstance(arg, str) else "i" if isinstance(arg, int) else "f"
        builder.add_arg(arg, kind)
    return bytes(builder.build().dgram)


@dataclass(frozen=True)
class VmcSettings:
    """``[outputs.vmc]``: where bundles go and what they carry.

    Attributes:
        targets: receivers, ``HOST[:PORT]`` each (port 39539 when left out).
        agents: agents sent to every target; empty: every agent. A receiver shows one avatar,
            so with several agents give each receiver its own bridge selection.
        profile: rig profile whose target names are sent (``vrm``: VRM presets).
        pose: send head and eye bones when the frame has a pose.
    """

    targets: tuple[str, ...] = ()
    agents: tuple[str, ...] = ()
    profile: str = "vrm"
    pose: bool = True

    def __post_init__(self) -> None:
        self.addresses()
        check_agents(self.agents, "outputs.vmc.agents")
        check_profile(self.profile, "outputs.vmc.profile")

    def addresses(self) -> list[tuple[str, int]]:
        """``targets`` as (host, port) pairs.

        Raises:
            ConfigError: a target is malformed.
        """
        return [parse_target(t, VMC_PORT, setting="outputs.vmc.targets") for t in self.targets]


class VmcEncoder:
    """Bundles for one list of shape names (pure: values and pose in, bytes out).

    Args:
        names: the shapes sent, in the order values are given.
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        elements = [_message("/VMC/Ext/OK", 1), _message("/VMC/Ext/T", 0.0)]
        elements += [_message("/VMC/Ext/Blend/Val", n, 0.0) for n in self.names]
        elements.append(_message("/VMC/Ext/Blend/Apply"))
        self._plain, offsets = self._layout(elements)
        self._time_offset = offsets[1] - 4
        self._value_offsets = [end - 4 for end in offsets[2 : 2 + len(self.names)]]
        bones = [_message("/VMC/Ext/Bone/Pos", b, *([0.0] * 7)) for b in BONES]
        self._posed, posed_offsets = self._layout(elements + bones)
        self._bone_offsets = [end - _BONE.size for end in posed_offsets[-len(BONES) :]]

    @staticmethod
    def _layout(elements: Iterable[bytes]) -> tuple[bytes, list[int]]:
        """The bundle of ``elements`` and, per element, the offset just past its end."""
        out = bytearray(_BUNDLE_HEAD)
        ends = []
        for element in elements:
            out += struct.pack(">i", len(element)) + element
            ends.append(len(out))
        return bytes(out), ends

    def encode(self, values: Sequence[float], t: float, pose: Pose | None = None) -> bytes:
        """One bundle: ``values`` (one per name, clipped to 0..1), sender time ``t`` (seconds)
        and, when ``pose`` is given, the four bones.

        Raises:
            ValueError: not one value per name.
        """
        if len(values) != len(self.names):
            raise ValueError(f"{len(self.names)} values expected, got {len(values)}")
        buf = bytearray(self._plain if pose is None else self._posed)
        _F32.pack_into(buf, self._time_offset, t % _DAY_S)
        for offset, value in zip(self._value_offsets, values, strict=True):
            _F32.pack_into(buf, offset, 0.0 if value < 0.0 else 1.0 if value > 1.0 else value)
        if pose is not None:
            for offset, bone, q in zip(
                self._bone_offsets, BONES, bone_rotations(pose), strict=True
            ):
                _BONE.pack_into(buf, offset, *BONE_OFFSETS[bone], *q)
        return bytes(buf)


def bone_rotations(pose: Pose) -> tuple[Quat, Quat, Quat, Quat]:
    """Local rotations of Neck, Head, LeftEye and RightEye in Unity's frame for ``pose``."""
    head = normalised(pose.head) if pose.head is not None else IDENTITY
    eyes = gltf_to_unity(normalised(pose.eyes)) if pose.eyes is not None else IDENTITY
    neck = gltf_to_unity(power(head, NECK_SHARE))
    head_local = gltf_to_unity(power(head, 1.0 - NECK_SHARE))
    return neck, head_local, eyes, eyes


def driven_indices(gains: Sequence[Sequence[float]]) -> tuple[int, ...]:
    """Rows of a rig's gain matrix that some channel drives (the shapes worth sending)."""
    return tuple(j for j, row in enumerate(gains) if any(g != 0.0 for g in row))


class VmcOutput:
    """Sends each wanted agent's frame as one bundle to every target.

    Args:
        settings: targets, agents, profile, pose.
        rig: the rig of ``settings.profile`` (shared with other outputs, so weights are
            computed once per frame).
        shapes: indices into ``rig.targets`` of the shapes sent (default: all).
    """

    name = "vmc"

    def __init__(
        self, settings: VmcSettings, rig: RigLike, shapes: Sequence[int] | None = None
    ) -> None:
        self.settings = settings
        self.rig = rig
        self._shapes = tuple(range(len(rig.targets))) if shapes is None else tuple(shapes)
        self.encoder = VmcEncoder([rig.targets[j] for j in self._shapes])
        self._agents = frozenset(settings.agents) or None
        self.targets = [
            UdpTarget(host, port, label=f"vmc {host}:{port}") for host, port in settings.addresses()
        ]
        self.bundles = 0

    def wants(self, agent: str) -> bool:
        return self._agents is None or agent in self._agents

    def watchers(self, agent: str) -> int:
        return 0  # fixed receivers: they keep no idle agent alive

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Not sent over VMC."""

    def consume(self, frames: Sequence[Frame]) -> None:
        """Encode and send this tick's frames; never blocks, never raises for the network."""
        shapes = self._shapes
        use_pose = self.settings.pose
        for frame in frames:
            if not self.wants(frame.agent):
                continue
            weights = frame.weights(self.rig)
            pose = frame.pose if use_pose else None
            packet = self.encoder.encode([weights[j] for j in shapes], frame.t, pose)
            self.bundles += 1
            for target in self.targets:
                target.send(packet)

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.bundles,
            "packets_sent": sum(t.sent for t in self.targets),
            "send_failures": sum(t.failed for t in self.targets),
        }

    async def start(self) -> None:
        for target in self.targets:
            await target.open()

    async def close(self) -> None:
        for target in self.targets:
            target.close()


register_output_settings("vmc", VmcSettings)


def settings_from(config: BridgeConfig) -> VmcSettings:
    """The VMC settings of the bridge's configuration (``[outputs.vmc]``)."""
    return config.outputs.get(VmcSettings)


def build(context: OutputContext) -> VmcOutput | None:
    """The VMC output, when some target is set (``--vmc``, ``[outputs.vmc] targets``)."""
    settings = settings_from(context.config)
    if not settings.targets:
        return None
    rig = context.rigs.rig(settings.profile)
    return VmcOutput(settings, rig, driven_indices(rig.gains.tolist()))
