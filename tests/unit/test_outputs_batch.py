"""A tick encoded whole: batch weights and the VMC and Live Link packets of a tick are the frame
by frame ones, bit for bit, for real engines with every layer (pose included)."""

from __future__ import annotations

import math

import numpy as np

from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs.base import Frame, FrameBatch, batch_weights
from agent_bridge.outputs.livelink import LiveLinkOutput, LiveLinkSettings
from agent_bridge.outputs.vmc import VmcOutput, VmcSettings, driven_indices
from agent_bridge.shell.service import default_engine
from schemas import Analysis, Magnitudes, SentenceAnalysis


def speech(agent: str, utterance: str, seed: int) -> Analysis:
    """A 3 s utterance of two sentences and a syllable-like envelope."""
    rng = np.random.default_rng(seed)
    t = np.arange(300) / 100
    env = np.clip(-50 + 25 * np.sin(2 * np.pi * 4 * t) + rng.normal(0, 2, len(t)), -100, 0)
    sentences = (
        SentenceAnalysis(0, 0.1, 1.4, Magnitudes(*rng.uniform(0, 1, 5))),
        SentenceAnalysis(1, 1.6, 2.9, Magnitudes(*rng.uniform(0, 1, 5))),
    )
    return Analysis(agent, utterance, 3.0, sentences, 100.0, tuple(env.tolist()), "test")


def tick_frames(agents: int, t: float) -> list[Frame]:
    """One tick's frames of ``agents`` engines, each talking (or at rest for every fourth)."""
    frames = []
    for i in range(agents):
        engine = default_engine(f"a{i}")
        if i % 4:
            engine.feed(speech(f"a{i}", f"u{i}", i), t - 0.2 * i)
        frames.append(Frame(f"a{i}", 100, t, engine.channels_at(t)))
    return frames


def test_batch_weights_are_each_frames_weights() -> None:
    """FrameBatch.weights and a subset of it give Frame.weights' values exactly."""
    rigs = RigProvider()
    frames = tick_frames(12, 1000.5)
    batch = FrameBatch(frames)
    for profile in ("emotion", "vrm", "arkit"):
        rig = rigs.rig(profile)
        matrix = batch.weights(rig)
        assert matrix.shape == (12, len(rig.targets))
        for row, frame in zip(matrix.tolist(), frames, strict=True):
            assert tuple(row) == frame.weights(rig)
        assert batch.weights(rig) is matrix  # once per rig
        sub = batch.subset([3, 7])
        assert sub.weights(rig).tolist() == [matrix[3].tolist(), matrix[7].tolist()]
        assert batch_weights(frames, rig).tolist() == matrix.tolist()


async def test_vmc_and_livelink_batch_packets_are_the_frame_by_frame_packets() -> None:
    """encode_batch writes, frame for frame, the bytes encode() writes: values, time, bones and
    Live Link angles (poses from the head and eye layers), posed and unposed frames mixed."""
    rigs = RigProvider()
    vrm = rigs.rig("vrm")
    frames = tick_frames(16, 1_800_000_000.0 + 2.5)
    assert any(f.pose is not None for f in frames)
    outputs = [
        VmcOutput(VmcSettings(targets=("127.0.0.1:9",)), vrm, driven_indices(vrm.gains.tolist())),
        VmcOutput(VmcSettings(targets=("127.0.0.1:9",), pose=False), vrm),
        LiveLinkOutput(LiveLinkSettings(targets=("127.0.0.1:9",)), rigs.rig("arkit"), 30.0),
        LiveLinkOutput(LiveLinkSettings(targets=("127.0.0.1:9",)), rigs.rig("vrm"), 30.0),
    ]
    for output in outputs:
        packets = output.encode_batch(FrameBatch(frames))
        assert [bytes(p) for p in packets] == [output.encode(f) for f in frames]


async def test_staged_tick_sends_what_consume_sends() -> None:
    """stage() then its call sends the tick's packets once, to every target, in frame order;
    an agent the output does not send is left out."""
    import socket

    rigs = RigProvider()
    frames = tick_frames(6, 2000.0)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as one,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as two,
    ):
        for s in (one, two):
            s.bind(("127.0.0.1", 0))
            s.settimeout(5)
        settings = LiveLinkSettings(
            targets=tuple(f"127.0.0.1:{s.getsockname()[1]}" for s in (one, two)),
            agents=("a1", "a2", "a4"),
        )
        output = LiveLinkOutput(settings, rigs.rig("arkit"), 30.0)
        await output.start()
        send = output.stage(frames)
        assert output.counters()["packets_sent"] == 0  # nothing leaves before the call
        send()
        expected = [output.encode(f) for f in frames if f.agent in settings.agents]
        for s in (one, two):
            assert [s.recv(1000) for _ in expected] == expected
        await output.close()
    assert output.counters() == {"frames": 3, "packets_sent": 6, "send_failures": 0}


def test_fanout_in_slices_gives_the_frames_of_one_tick() -> None:
    """Building a tick a few agents at a time stages, and sends at the call, the same packets
    as tick() on a hub fed the same analyses before it."""
    rigs = RigProvider()

    class Recorder:
        name = "recorder"

        def __init__(self) -> None:
            self.packets: list[list[bytes]] = []
            self.vmc = VmcOutput(VmcSettings(targets=("127.0.0.1:9",)), rigs.rig("vrm"))

        def wants(self, agent: str) -> bool:
            return agent != "a3"

        def watchers(self, agent: str) -> int:
            return 0

        def stage(self, frames: FrameBatch) -> object:
            packets = [bytes(p) for p in self.vmc.encode_batch(frames)]
            return lambda: self.packets.append(packets)

        def consume(self, frames: FrameBatch) -> None:
            self.stage(frames)()  # type: ignore[operator]

        def sentences(self, *_: object) -> None:
            return None

        def counters(self) -> dict[str, int]:
            return {}

    def hub() -> Hub:
        h = Hub(default_engine, max_agents=32)
        for i in range(9):
            h.feed(speech(f"a{i}", f"u{i}", i), 100.0 + 0.1 * i, 100.0)
        return h

    seq = 3030
    plain, sliced = Recorder(), Recorder()
    FrameFanout(hub(), [plain]).tick(seq, seq / 30)  # type: ignore[list-item]
    builder = FrameFanout(hub(), [sliced]).begin(seq, seq / 30)  # type: ignore[list-item]
    steps = 0
    while not builder.step(2):
        steps += 1
    prepared = builder.finish()
    assert steps == math.ceil(9 / 2) - 1
    assert sliced.packets == []
    assert prepared.send() == 8
    assert sliced.packets == plain.packets
    assert len(plain.packets[0]) == 8
