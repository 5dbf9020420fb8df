"""Plots what loopback VMC and Live Link receivers get while the bridge animates a demo clip.

``python dev-tools/outputs_receivers_plot.py [OUT.png]`` starts a Mosquitto, a bridge with
``--vmc`` and ``--livelink`` aimed at two receivers of its own (python-osc's server decoding the
bundles, a UDP socket decoding Live Link packets by the published layout), publishes the angry
demo clip, and plots the received VMC shapes and Live Link curves against time
(default docs/images/outputs-receivers.png, for docs/outputs/).
"""

from __future__ import annotations

import asyncio
import struct
import sys
import time
from pathlib import Path

import aiomqtt
import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import AsyncIOOSCUDPServer

from agent_bridge.config import load_config
from agent_bridge.outputs.livelink import CURVES
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process

OUT = Path(__file__).resolve().parents[1] / "docs" / "images" / "outputs-receivers.png"


def _livelink_values(data: bytes) -> tuple[float, ...]:
    pos = 1
    for _ in range(2):  # device id, subject: int32 length + UTF-8
        (n,) = struct.unpack_from(">i", data, pos)
        pos += 4 + n
    pos += 16  # FQualifiedFrameTime
    (count,) = struct.unpack_from(">B", data, pos)
    return struct.unpack_from(f">{count}f", data, pos + 1)


class _Sink(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.packets: list[tuple[float, bytes]] = []

    def datagram_received(self, data: bytes, addr: object) -> None:
        self.packets.append((time.monotonic(), data))


async def _capture() -> tuple[dict[str, list[tuple[float, float]]], list[tuple[float, bytes]]]:
    vmc: dict[str, list[tuple[float, float]]] = {}

    def on_blend(address: str, name: str, value: float) -> None:
        vmc.setdefault(name, []).append((time.monotonic(), value))

    dispatcher = Dispatcher()
    dispatcher.map("/VMC/Ext/Blend/Val", on_blend)
    loop = asyncio.get_running_loop()
    server = AsyncIOOSCUDPServer(("127.0.0.1", 0), dispatcher, loop)
    osc_transport, _ = await server.create_serve_endpoint()
    link_transport, sink = await loop.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 0))
    clip = next(c for c in load_clips() if c.emotion == "angry")
    with Mosquitto() as broker:
        config = load_config(
            {
                "broker_url": broker.url,
                "http": "127.0.0.1:0",
                "workers": 1,
                "vmc": (f"127.0.0.1:{osc_transport.get_extra_info('sockname')[1]}",),
                "livelink": (f"127.0.0.1:{link_transport.get_extra_info('sockname')[1]}",),
            },
            environ={},
        )
        async with bridge_in_process(config), aiomqtt.Client("127.0.0.1", broker.port) as client:
            await client.publish("eca/demo/utterance/u1/wav", clip.wav, qos=1)
            await asyncio.sleep(clip.duration + 6)
    osc_transport.close()
    link_transport.close()
    return vmc, sink.packets


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else OUT
    vmc, packets = asyncio.run(_capture())
    t0 = min(t for series in vmc.values() for t, _ in series)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
    for name, series in sorted(vmc.items()):
        if max(v for _, v in series) > 0.02:
            top.plot([t - t0 for t, _ in series], [v for _, v in series], label=name)
    top.set_title("VMC receiver (python-osc server): /VMC/Ext/Blend/Val per bundle")
    top.set_ylabel("value")
    top.legend(loc="upper right", fontsize=8)
    decoded = [(t - t0, _livelink_values(d)) for t, d in packets]
    for curve in ("JawOpen", "BrowDownLeft", "EyeSquintLeft", "MouthPressLeft", "EyeWideLeft"):
        i = CURVES.index(curve)
        bottom.plot([t for t, _ in decoded], [v[i] for _, v in decoded], label=curve)
    bottom.set_title("Live Link receiver (UDP socket, published layout): 61 curves per packet")
    bottom.set_xlabel("seconds")
    bottom.set_ylabel("value")
    bottom.legend(loc="upper right", fontsize=8)
    fig.savefig(out, dpi=100)
    sys.stdout.write(f"wrote {out}: {sum(len(s) for s in vmc.values())} VMC values, ")
    sys.stdout.write(f"{len(packets)} Live Link packets\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
