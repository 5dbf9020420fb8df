"""Plots what VMC and Live Link receivers of ours decode while a bridge speaks demo clips.

``python dev-tools/outputs_receivers_plot.py [OUT_DIR]`` starts a Mosquitto, a bridge with
``--vmc`` and ``--livelink`` aimed at two receivers of its own (python-osc's server decoding the
bundles, a UDP socket decoding Live Link packets by the published layout), publishes the angry
and then the happy demo clip, and writes one PNG per receiver (default docs/images/, for
docs/outputs/):

- ``outputs-vmc-receiver.png``: the ``/VMC/Ext/Blend/Val`` values, and the head's yaw and pitch
  from the Neck and Head bones (their rotations composed, read in Unity's frame);
- ``outputs-livelink-receiver.png``: mouth, brow, eye and smile curves, and the HeadYaw,
  HeadPitch and LeftEyeYaw angles (x 180: degrees).
"""

from __future__ import annotations

import asyncio
import math
import struct
import sys
import time
from pathlib import Path

import aiomqtt
import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import AsyncIOOSCUDPServer

from agent_bridge.config import load_config
from agent_bridge.outputs.livelink import CURVES
from agent_bridge.outputs.pose import rotate
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process

OUT = Path(__file__).resolve().parents[1] / "docs" / "images"
CLIPS = ("angry", "happy")
Series = list[tuple[float, float]]
Quat = tuple[float, float, float, float]


def _livelink_values(data: bytes) -> tuple[float, ...]:
    """The curves of one packet, read by the published layout (not by our encoder)."""
    pos = 1  # uint8 version
    for _ in range(2):  # device id, subject: int32 length + UTF-8
        (n,) = struct.unpack_from(">i", data, pos)
        pos += 4 + n
    pos += 16  # frame number, sub-frame, rate numerator and denominator
    (count,) = struct.unpack_from(">B", data, pos)
    return struct.unpack_from(f">{count}f", data, pos + 1)


def _multiply(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _yaw_pitch(q: Quat) -> tuple[float, float]:
    """Degrees of a rotation in Unity's frame (+X the character's right, +Y up, +Z forward):
    yaw positive toward the character's right, pitch positive looking up."""
    fx, fy, fz = rotate(q, (0.0, 0.0, 1.0))
    return math.degrees(math.atan2(fx, fz)), math.degrees(math.asin(max(-1.0, min(1.0, fy))))


class _Sink(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.packets: list[tuple[float, bytes]] = []

    def datagram_received(self, data: bytes, addr: object) -> None:
        self.packets.append((time.monotonic(), data))


class _VmcReceiver:
    """What python-osc's server dispatches: blend values and bone rotations, timed."""

    def __init__(self) -> None:
        self.blends: dict[str, Series] = {}
        self.bones: dict[str, list[tuple[float, Quat]]] = {}
        self.dispatcher = Dispatcher()
        self.dispatcher.map("/VMC/Ext/Blend/Val", self._blend)
        self.dispatcher.map("/VMC/Ext/Bone/Pos", self._bone)

    def _blend(self, address: str, name: str, value: float) -> None:
        self.blends.setdefault(name, []).append((time.monotonic(), value))

    def _bone(self, address: str, bone: str, *floats: float) -> None:
        qx, qy, qz, qw = floats[3:7]
        self.bones.setdefault(bone, []).append((time.monotonic(), (qx, qy, qz, qw)))


async def _capture() -> tuple[_VmcReceiver, list[tuple[float, bytes]]]:
    vmc = _VmcReceiver()
    loop = asyncio.get_running_loop()
    server = AsyncIOOSCUDPServer(("127.0.0.1", 0), vmc.dispatcher, loop)
    osc_transport, _ = await server.create_serve_endpoint()
    link_transport, sink = await loop.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 0))
    clips = {c.emotion: c for c in load_clips()}
    osc_port = osc_transport.get_extra_info("sockname")[1]
    link_port = link_transport.get_extra_info("sockname")[1]
    with Mosquitto() as broker:
        config = load_config(
            {
                "mqtt.broker_url": broker.url,
                "http.host": "127.0.0.1",
                "http.port": 0,
                "analysis.workers": 1,
                "outputs.vmc.targets": (f"127.0.0.1:{osc_port}",),
                "outputs.livelink.targets": (f"127.0.0.1:{link_port}",),
            },
            environ={},
        )
        async with bridge_in_process(config), aiomqtt.Client("127.0.0.1", broker.port) as client:
            for k, emotion in enumerate(CLIPS):
                clip = clips[emotion]
                await client.publish(f"eca/demo/utterance/u{k}/wav", clip.wav, qos=1)
                await asyncio.sleep(clip.duration + 2.5)
            await asyncio.sleep(3.0)
    osc_transport.close()
    link_transport.close()
    return vmc, sink.packets


def _lines(ax: Axes, series: dict[str, Series], t0: float) -> None:
    colours = plt.get_cmap("tab20").colors
    for k, (name, points) in enumerate(series.items()):
        ax.plot([t - t0 for t, _ in points], [v for _, v in points], label=name, color=colours[k])
    ax.legend(loc="upper right", fontsize=7, ncol=2)


def _vmc_png(vmc: _VmcReceiver, t0: float, out: Path) -> None:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.6), sharex=True, constrained_layout=True)
    moving = {n: s for n, s in sorted(vmc.blends.items()) if max(v for _, v in s) > 0.02}
    _lines(top, moving, t0)
    top.set_title(
        f"VMC receiver (python-osc server): /VMC/Ext/Blend/Val, clips {' then '.join(CLIPS)}"
    )
    top.set_ylabel("value")
    angles: dict[str, Series] = {"head yaw": [], "head pitch": [], "eye yaw": []}
    for (t, neck), (_, head) in zip(vmc.bones["Neck"], vmc.bones["Head"], strict=True):
        yaw, pitch = _yaw_pitch(_multiply(neck, head))
        angles["head yaw"].append((t, yaw))
        angles["head pitch"].append((t, pitch))
    for t, eye in vmc.bones["LeftEye"]:
        angles["eye yaw"].append((t, _yaw_pitch(eye)[0]))
    _lines(bottom, angles, t0)
    bottom.set_title("/VMC/Ext/Bone/Pos: Neck x Head and LeftEye, Unity frame (+ = right, up)")
    bottom.set_xlabel("seconds")
    bottom.set_ylabel("degrees")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def _livelink_png(packets: list[tuple[float, bytes]], t0: float, out: Path) -> None:
    decoded = [(t, _livelink_values(d)) for t, d in packets]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.6), sharex=True, constrained_layout=True)
    curves = (
        "JawOpen",
        "MouthSmileLeft",
        "BrowDownLeft",
        "BrowInnerUp",
        "EyeSquintLeft",
        "EyeWideLeft",
        "EyeBlinkLeft",
        "MouthPressLeft",
    )
    _lines(top, {c: [(t, v[CURVES.index(c)]) for t, v in decoded] for c in curves}, t0)
    clips = " then ".join(CLIPS)
    top.set_title(f"Live Link receiver (UDP socket, published layout), clips {clips}")
    top.set_ylabel("value")
    angles = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch")
    _lines(bottom, {a: [(t, 180.0 * v[CURVES.index(a)]) for t, v in decoded] for a in angles}, t0)
    bottom.set_title("angle curves x 180 (Unreal FRotator degrees)")
    bottom.set_xlabel("seconds")
    bottom.set_ylabel("degrees")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else OUT
    vmc, packets = asyncio.run(_capture())
    t0 = min(points[0][0] for points in vmc.blends.values())
    _vmc_png(vmc, t0, out / "outputs-vmc-receiver.png")
    _livelink_png(packets, t0, out / "outputs-livelink-receiver.png")
    values = sum(len(s) for s in vmc.blends.values())
    sys.stdout.write(f"wrote {out}: {values} VMC blend values, {len(vmc.bones.get('Head', []))} ")
    sys.stdout.write(f"Head bones, {len(packets)} Live Link packets\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
