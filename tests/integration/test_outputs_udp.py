"""VMC and Live Link outputs against real receivers on loopback: a python-osc server decodes the
bundles, a UDP socket decodes Live Link packets by the published layout; real Mosquitto, real
speech. And a target that is gone costs the other outputs nothing."""

from __future__ import annotations

import asyncio
import itertools
import json
import socket
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import aiomqtt
import pytest
import websockets
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import AsyncIOOSCUDPServer

from agent_bridge.animation import Channels, load_profile
from agent_bridge.config import load_config
from agent_bridge.outputs.base import Frame
from agent_bridge.outputs.livelink import ARKIT_CURVES, LiveLinkOutput, LiveLinkSettings
from agent_bridge.outputs.pose import from_axis_angle, gltf_to_unity, power
from agent_bridge.outputs.vmc import NECK_SHARE, VmcOutput, VmcSettings
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process
from schemas.channels import Pose
from tests.unit.test_outputs_livelink import decode_packet

pytestmark = [pytest.mark.asyncio]


@dataclass
class OscReceiver:
    """Every OSC message python-osc's server decoded, with its arrival time."""

    messages: list[tuple[float, str, tuple[object, ...]]] = field(default_factory=list)
    arrived: asyncio.Event = field(default_factory=asyncio.Event)

    def handle(self, address: str, *args: object) -> None:
        self.messages.append((time.monotonic(), address, args))
        self.arrived.set()

    def bundles(self) -> Iterator[list[tuple[float, str, tuple[object, ...]]]]:
        """Messages grouped per bundle (each bundle opens with /VMC/Ext/OK)."""
        group: list[tuple[float, str, tuple[object, ...]]] = []
        for m in self.messages:
            if m[1] == "/VMC/Ext/OK" and group:
                yield group
                group = []
            group.append(m)
        if group:
            yield group


class DatagramSink(asyncio.DatagramProtocol):
    """A plain UDP socket: keeps each datagram and when it came."""

    def __init__(self) -> None:
        self.packets: list[tuple[float, bytes]] = []
        self.arrived = asyncio.Event()

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        self.packets.append((time.monotonic(), data))
        self.arrived.set()


async def _until(arrived: asyncio.Event, done: Callable[[], bool]) -> None:
    """Wait until ``done()``, looking again each time something arrives."""
    while not done():
        arrived.clear()
        await arrived.wait()


async def _osc_server() -> tuple[OscReceiver, asyncio.BaseTransport, int]:
    receiver = OscReceiver()
    dispatcher = Dispatcher()
    dispatcher.set_default_handler(receiver.handle)
    server = AsyncIOOSCUDPServer(("127.0.0.1", 0), dispatcher, asyncio.get_running_loop())
    transport, _ = await server.create_serve_endpoint()
    return receiver, transport, transport.get_extra_info("sockname")[1]


async def _udp_sink() -> tuple[DatagramSink, asyncio.BaseTransport, int]:
    loop = asyncio.get_running_loop()
    transport, sink = await loop.create_datagram_endpoint(DatagramSink, local_addr=("127.0.0.1", 0))
    return sink, transport, transport.get_extra_info("sockname")[1]


@pytest.mark.broker
async def test_speech_reaches_vmc_and_livelink_receivers(module_mosquitto: Mosquitto) -> None:
    """A spoken utterance: VMC bundles arrive at the frame rate, Blend/Val (in 0..1) then Apply
    then the Neck/Head/eye bones; Live Link packets hold 61 floats with JawOpen and the head
    moving; counters in /healthz."""
    osc, osc_transport, osc_port = await _osc_server()
    link, link_transport, link_port = await _udp_sink()
    agent = f"udp-{time.monotonic_ns()}"
    config = load_config(
        {
            "mqtt.broker_url": module_mosquitto.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "outputs.vmc.targets": (f"127.0.0.1:{osc_port}",),
            "outputs.vmc.agents": (agent,),
            "outputs.livelink.targets": (f"127.0.0.1:{link_port}",),
            "outputs.livelink.agents": (agent,),
        },
        environ={},
    )
    clip = load_clips()[0]
    try:
        async with bridge_in_process(config) as bridge:
            async with aiomqtt.Client("127.0.0.1", module_mosquitto.port) as client:
                await client.publish(f"eca/{agent}/utterance/u1/wav", clip.wav, qos=1)
            async with asyncio.timeout(clip.duration + 30):
                await _until(
                    osc.arrived,
                    lambda: any(
                        m[1] == "/VMC/Ext/Blend/Val" and m[2][0] == "aa" and m[2][1] > 0.2
                        for m in osc.messages[-30:]
                    ),
                )
            await asyncio.sleep(clip.duration)
            received = sum(1 for m in osc.messages if m[1] == "/VMC/Ext/OK")
            received_packets = len(link.packets)
            health = bridge.health()
    finally:
        osc_transport.close()
        link_transport.close()

    bundles = list(osc.bundles())
    assert len(bundles) > 60
    posed = 0
    for bundle in bundles:
        addresses = [m[1] for m in bundle]
        assert addresses[:2] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
        apply_at = addresses.index("/VMC/Ext/Blend/Apply")
        assert set(addresses[2:apply_at]) == {"/VMC/Ext/Blend/Val"}
        for _, _, (name, value) in (m for m in bundle if m[1] == "/VMC/Ext/Blend/Val"):
            assert isinstance(name, str)
            assert isinstance(value, float)
            assert 0.0 <= value <= 1.0
        bones = [m[2] for m in bundle[apply_at + 1 :]]
        assert {m[1] for m in bundle[apply_at + 1 :]} <= {"/VMC/Ext/Bone/Pos"}
        if bones:  # the living face drives the head and eyes: all four bones, unit rotations
            posed += 1
            assert [b[0] for b in bones] == ["Neck", "Head", "LeftEye", "RightEye"]
            for b in bones:
                assert sum(float(v) ** 2 for v in b[4:8]) == pytest.approx(1.0, abs=1e-4)
    assert posed == len(bundles)  # pose is on by default and the engine always has one
    head_turn = [
        m[2][4:8] for m in osc.messages if m[1] == "/VMC/Ext/Bone/Pos" and m[2][0] == "Head"
    ]
    assert max(abs(float(q[3])) for q in head_turn) < 1.0 - 1e-7  # the head moved off rest
    # One bundle per tick: consecutive bundles are one frame period apart in frame time (the
    # sender time is a float32 of seconds within the day: steps of 1/256 s). Judged on frame
    # time, not on arrival, which a starved machine bunches up.
    times = [float(m[2][0]) for m in osc.messages if m[1] == "/VMC/Ext/T"]
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert statistics.median(steps) == pytest.approx(1 / config.animation.fps, abs=0.005)
    assert min(steps) > 0

    packets = [decode_packet(data) for _, data in link.packets]
    assert len(packets) > 60
    assert {p["subject"] for p in packets} == {agent}
    assert all(len(p["values"]) == 61 for p in packets)
    jaw = [p["values"][ARKIT_CURVES.index("JawOpen")] for p in packets]
    assert max(jaw) > 0.2
    assert min(jaw) < 0.05
    assert len({round(j, 3) for j in jaw}) > 10  # it moves, not two levels
    frames = [p["frame"] for p in packets]
    assert frames == sorted(frames)
    assert statistics.median(b - a for a, b in itertools.pairwise(frames)) == 1
    head_yaw = [p["values"][52] for p in packets]
    assert max(abs(v) for v in head_yaw) > 0.0  # the head moves (degrees / 180)
    assert max(abs(v) for v in head_yaw) < 0.5

    outputs = health["outputs"]
    assert outputs["vmc"]["packets_sent"] >= received  # every bundle sent arrived so far
    assert outputs["vmc"]["send_failures"] == 0
    assert outputs["livelink"]["packets_sent"] >= received_packets


async def test_head_and_eye_bones_reach_a_vmc_receiver_and_livelink_angles() -> None:
    """With a pose on the frame, Neck/Head/LeftEye/RightEye arrive after Apply in Unity's frame,
    and Live Link's HeadYaw/eye pitch carry the same rotation."""
    osc, osc_transport, osc_port = await _osc_server()
    link, link_transport, link_port = await _udp_sink()
    head = from_axis_angle((0.0, 1.0, 0.0), -18.0)  # turns to its own right
    eyes = from_axis_angle((1.0, 0.0, 0.0), -9.0)  # looks up
    channels = Channels(mouthOpen=0.5, pose=Pose(head=head, eyes=eyes))
    vmc_rig = load_profile("vrm").rig()
    vmc = VmcOutput(VmcSettings(targets=(f"127.0.0.1:{osc_port}",)), vmc_rig)
    livelink = LiveLinkOutput(
        LiveLinkSettings(targets=(f"127.0.0.1:{link_port}",)), load_profile("arkit").rig(), 30.0
    )
    try:
        await vmc.start()
        await livelink.start()
        for seq in range(3):
            frames = [Frame("posed", 1000 + seq, (1000 + seq) / 30.0, channels)]
            vmc.consume(frames)
            livelink.consume(frames)
        async with asyncio.timeout(5):
            await _until(link.arrived, lambda: len(link.packets) >= 3)
            await _until(osc.arrived, lambda: len(list(osc.bundles())) >= 3)
    finally:
        await vmc.close()
        await livelink.close()
        osc_transport.close()
        link_transport.close()
    bundle = next(osc.bundles())
    addresses = [m[1] for m in bundle]
    apply_at = addresses.index("/VMC/Ext/Blend/Apply")
    bones = {m[2][0]: m[2][1:] for m in bundle[apply_at + 1 :]}
    assert list(bones) == ["Neck", "Head", "LeftEye", "RightEye"]
    assert all(len(v) == 7 for v in bones.values())
    assert bones["Neck"][3:] == pytest.approx(gltf_to_unity(power(head, NECK_SHARE)), abs=1e-6)
    assert bones["Head"][3:] == pytest.approx(gltf_to_unity(power(head, 1 - NECK_SHARE)), abs=1e-6)
    assert bones["LeftEye"][3:] == pytest.approx(gltf_to_unity(eyes), abs=1e-6)
    values = decode_packet(link.packets[0][1])["values"]
    assert values[52] == pytest.approx(0.1, abs=1e-5)  # HeadYaw = 18 / 180
    assert values[56] == pytest.approx(0.05, abs=1e-5)  # LeftEyePitch = 9 / 180
    assert values[ARKIT_CURVES.index("JawOpen")] == pytest.approx(0.35, abs=1e-5)  # 0.7 gain


def _closed_udp_port() -> int:
    """A loopback UDP port nobody listens on: bound to learn a free number, then closed, so
    sends to it are refused (ICMP port unreachable). Should another process take it meanwhile,
    sends would succeed and the failure assertions below say so."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


@pytest.mark.broker
async def test_unreachable_targets_cost_the_viewers_nothing(module_mosquitto: Mosquitto) -> None:
    """VMC and Live Link aimed at closed loopback ports (IPv4 and IPv6): every send that fails is
    counted, none raises, and a WebSocket viewer still gets every frame the ticker made. (Only
    loopback addresses: a test never sends to an address off this machine.)"""
    agent = f"gone-{time.monotonic_ns()}"
    closed = _closed_udp_port()
    config = load_config(
        {
            "mqtt.broker_url": module_mosquitto.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "outputs.vmc.targets": (f"127.0.0.1:{closed}", f"[::1]:{closed}"),
            "outputs.livelink.targets": (f"127.0.0.1:{closed}", f"[::1]:{closed}"),
        },
        environ={},
    )
    async with bridge_in_process(config) as bridge:
        url = f"ws://127.0.0.1:{bridge.http_port}/ws/{agent}"
        async with websockets.connect(url) as ws:
            assert json.loads(await ws.recv())["type"] == "rig"
            seqs: list[int] = []
            async with asyncio.timeout(20):
                while len(seqs) < 90:
                    msg = json.loads(await ws.recv())
                    if msg["type"] == "frame":
                        seqs.append(msg["seq"])
        health = bridge.health()
    assert seqs == sorted(set(seqs))
    assert health["frames_skipped"] == 0  # the viewer was never behind: it got every frame made
    vmc, livelink = health["outputs"]["vmc"], health["outputs"]["livelink"]
    assert vmc["frames"] >= 90
    assert livelink["frames"] >= 90
    # The closed loopback port refuses (ICMP, reported on the connected socket): most fail.
    assert vmc["send_failures"] > 0
    assert livelink["send_failures"] > 0
    assert "failures" not in vmc
    assert "failures" not in livelink
