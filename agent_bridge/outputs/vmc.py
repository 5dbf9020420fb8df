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
- the encoder is pure: python-osc builds each message once (addresses, type tags, names, bone
  positions), and a frame only packs its floats between that template's constant bytes in one
  ``struct`` call, so the bytes equal python-osc's own bundle for the same content (a test
  checks) at a fraction of the cost; a tick's bundles are the same templates filled for every
  frame at once (:meth:`VmcEncoder.encode_batch`: one numpy assignment into a copy of the
  template per frame, the same bytes as :meth:`VmcEncoder.encode`);
- :meth:`VmcOutput.consume` never blocks and never raises for the network: each target is a
  :class:`~agent_bridge.outputs.udp.UdpTarget`.
"""

from __future__ import annotations

import logging
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import numpy.typing as npt
from pythonosc.osc_message_builder import OscMessageBuilder

from agent_bridge.config import (
    VMC_PORT,
    check_profile,
    register_output_settings,
)
from agent_bridge.outputs.base import Frame, FrameBatch, RigLike
from agent_bridge.outputs.pose import (
    IDENTITY,
    Vec3,
    gltf_to_unity,
    gltf_to_unity_batch,
    normalised,
    normalised_batch,
    split,
    split_batch,
)
from agent_bridge.outputs.udp import UdpOutput, UdpSettings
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


def _message(address: str, *args: str | float | int) -> bytes:
    builder = OscMessageBuilder(address)
    for arg in args:
        kind = "s" if isinstance(arg, str) else "i" if isinstance(arg, int) else "f"
        builder.add_arg(arg, kind)
    return bytes(builder.build().dgram)


@dataclass(frozen=True)
class VmcSettings(UdpSettings):
    """``[outputs.vmc]``: where bundles go and what they carry.

    Attributes:
        targets: receivers, ``HOST[:PORT]`` each (port 39539 when left out).
        agents: agents sent to every target; empty: every agent. A receiver shows one avatar,
            so with several agents give each receiver its own bridge selection.
        profile: rig profile whose target names are sent (``vrm``: VRM presets).
        pose: send head and eye bones when the frame has a pose.
    """

    SECTION: ClassVar[str] = "outputs.vmc"
    DEFAULT_PORT: ClassVar[int] = VMC_PORT

    profile: str = "vrm"
    pose: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        check_profile(self.profile, "outputs.vmc.profile")


class _Template:
    """A bundle whose only variable bytes are float32s: its constant runs and the float slots
    between them, packed by one ``struct`` call (a frame never rebuilds a message).

    Args:
        elements: the bundle's messages, floats written as 0.
        slots: per element, the offsets (within it) of its variable floats.
    """

    def __init__(self, elements: Sequence[bytes], slots: Sequence[Sequence[int]]) -> None:
        out = bytearray(_BUNDLE_HEAD)
        floats: list[int] = []
        for element, offsets in zip(elements, slots, strict=True):
            out += struct.pack(">i", len(element))
            floats += [len(out) + k for k in offsets]
            out += element
        chunks, fmt, pos = [], [">"], 0
        for offset in floats:
            chunks.append(bytes(out[pos:offset]))
            fmt.append(f"{offset - pos}sf")
            pos = offset + 4
        chunks.append(bytes(out[pos:]))
        fmt.append(f"{len(out) - pos}s")
        self.chunks = chunks
        self.struct = struct.Struct("".join(fmt))
        self.size = len(out)
        # The same bundle as 32-bit words, for pack_batch: OSC pads every element to 4 bytes,
        # so every float sits on a word.
        if any(offset % 4 for offset in floats) or len(out) % 4:
            raise ValueError("an OSC float off a 4-byte boundary")
        self.words = np.frombuffer(bytes(out), dtype=">u4")
        self.slots = np.array([offset // 4 for offset in floats], dtype=np.intp)

    def pack(self, floats: Sequence[float]) -> bytes:
        """The bundle with ``floats`` in its slots, in order (one per slot)."""
        args: list[bytes | float] = [b""] * (2 * len(floats) + 1)
        args[0::2] = self.chunks
        args[1::2] = floats
        return self.struct.pack(*args)

    def pack_batch(self, floats: npt.NDArray[np.float64]) -> memoryview:
        """Bundles back to back, one per row of ``floats`` (``rows x slots``), each
        :attr:`size` bytes: row ``i`` is ``pack(floats[i])``, bit for bit (float64 to float32
        rounds to nearest in both)."""
        words = np.empty((len(floats), len(self.words)), dtype=">u4")
        words[:] = self.words
        words.view(">f4")[:, self.slots] = floats
        return memoryview(words.tobytes())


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
        # The time and each value are their message's last 4 bytes.
        slots = [(), (len(elements[1]) - 4,)]
        slots += [(len(e) - 4,) for e in elements[2:-1]]
        slots.append(())
        self._plain = _Template(elements, slots)
        # A bone's position is constant (BONE_OFFSETS): only its quaternion, the last 16 bytes.
        bones = [_message("/VMC/Ext/Bone/Pos", b, *BONE_OFFSETS[b], *IDENTITY) for b in BONES]
        quat = [tuple(len(b) - 16 + 4 * k for k in range(4)) for b in bones]
        self._posed = _Template(elements + bones, slots + quat)

    def encode(self, values: Sequence[float], t: float, pose: Pose | None = None) -> bytes:
        """One bundle: ``values`` (one per name, clipped to 0..1), sender time ``t`` (seconds)
        and, when ``pose`` is given, the four bones.

        Raises:
            ValueError: not one value per name.
        """
        if len(values) != len(self.names):
            raise ValueError(f"{len(self.names)} values expected, got {len(values)}")
        if values and not (min(values) >= 0.0 and max(values) <= 1.0):
            values = [0.0 if v < 0.0 else 1.0 if v > 1.0 else v for v in values]
        floats = [t % _DAY_S, *values]
        if pose is None:
            return self._plain.pack(floats)
        neck, head, eyes, _ = bone_rotations(pose)
        floats += (*neck, *head, *eyes, *eyes)
        return self._posed.pack(floats)

    def encode_batch(
        self,
        values: npt.NDArray[np.float64],
        times: Sequence[float],
        poses: Sequence[Pose | None] | None = None,
    ) -> list[memoryview]:
        """:meth:`encode` of many frames: row ``i`` of ``values`` (``frames x names``, finite),
        ``times[i]`` and ``poses[i]`` (no bones when ``poses`` is None), the same bytes.

        Raises:
            ValueError: not one value per name, or not one time per row.
        """
        n = len(values)
        if values.shape != (n, len(self.names)) or len(times) != n:
            raise ValueError(f"{len(self.names)} values and one time per frame expected")
        floats = np.empty((n, 1 + len(self.names)), dtype=np.float64)
        floats[:, 0] = [t % _DAY_S for t in times]
        floats[:, 1:] = np.where(values < 0.0, 0.0, np.where(values > 1.0, 1.0, values))
        given = poses if poses is not None else [None] * n
        plain = [i for i, p in enumerate(given) if p is None]
        posed = [i for i, p in enumerate(given) if p is not None]
        out: list[memoryview] = [memoryview(b"")] * n
        if plain:
            block = floats if len(plain) == n else floats[plain]
            self._spread(self._plain, block, plain, out)
        if posed:
            bones = bone_rotations_batch([p for p in given if p is not None])
            self._spread(self._posed, np.hstack([floats[posed], bones]), posed, out)
        return out

    @staticmethod
    def _spread(
        template: _Template, block: npt.NDArray[np.float64], rows: list[int], out: list[memoryview]
    ) -> None:
        data, size = template.pack_batch(block), template.size
        for k, i in enumerate(rows):
            out[i] = data[k * size : (k + 1) * size]


def bone_rotations(pose: Pose) -> tuple[Quat, Quat, Quat, Quat]:
    """Local rotations of Neck, Head, LeftEye and RightEye in Unity's frame for ``pose``."""
    head = pose.head if pose.head is not None else IDENTITY
    eyes = gltf_to_unity(normalised(pose.eyes)) if pose.eyes is not None else IDENTITY
    neck, head_local = split(head, NECK_SHARE)
    return gltf_to_unity(neck), gltf_to_unity(head_local), eyes, eyes


def bone_rotations_batch(poses: Sequence[Pose]) -> npt.NDArray[np.float64]:
    """:func:`bone_rotations` of every pose, flattened: ``poses x 16`` (Neck, Head, LeftEye,
    RightEye, each ``x y z w``), bit for bit."""
    heads = np.array([p.head if p.head is not None else IDENTITY for p in poses], dtype=float)
    eyes = np.array([p.eyes if p.eyes is not None else IDENTITY for p in poses], dtype=float)
    eyes = gltf_to_unity_batch(normalised_batch(eyes))
    # Without eyes, the identity as it is (not mirrored: no negative zeros).
    eyes[[i for i, p in enumerate(poses) if p.eyes is None]] = IDENTITY
    neck, head = split_batch(heads.reshape(-1, 4), NECK_SHARE)
    return np.hstack([gltf_to_unity_batch(neck), gltf_to_unity_batch(head), eyes, eyes])


def driven_indices(gains: Sequence[Sequence[float]]) -> tuple[int, ...]:
    """Rows of a rig's gain matrix that some channel drives (the shapes worth sending)."""
    return tuple(j for j, row in enumerate(gains) if any(g != 0.0 for g in row))


class VmcOutput(UdpOutput):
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
        super().__init__(settings)
        self.settings = settings
        self.rig = rig
        self._shapes = tuple(range(len(rig.targets))) if shapes is None else tuple(shapes)
        self.encoder = VmcEncoder([rig.targets[j] for j in self._shapes])
        # The shapes sent, picked from a frame's weights in one call (a tuple for any count).
        if len(self._shapes) == len(rig.targets):
            self._pick: Callable[[Sequence[float]], Sequence[float]] = tuple
        else:
            pick_items = operator.itemgetter(*self._shapes, 0)
            self._pick = lambda weights: pick_items(weights)[:-1]

    def encode(self, frame: Frame) -> bytes:
        pose = frame.pose if self.settings.pose else None
        return self.encoder.encode(self._pick(frame.weights(self.rig)), frame.t, pose)

    def encode_batch(self, frames: FrameBatch) -> list[memoryview]:
        weights = frames.weights(self.rig)
        if len(self._shapes) != len(self.rig.targets):
            weights = weights[:, self._shapes]
        poses = [f.pose for f in frames] if self.settings.pose else None
        return self.encoder.encode_batch(weights, [f.t for f in frames], poses)


register_output_settings("vmc", VmcSettings)


def build(context: OutputContext) -> VmcOutput | None:
    """The VMC output, when some target is set (``--vmc``, ``[outputs.vmc] targets``)."""
    settings = context.config.outputs.get(VmcSettings)
    if not settings.targets:
        return None
    rig = context.rigs.rig(settings.profile)
    return VmcOutput(settings, rig, driven_indices(rig.gains.tolist()))
