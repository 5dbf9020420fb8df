"""The output seam end to end: an output added from the test gets the same frames as viewers.

A toy output is registered beside the built-in ones through ``Bridge(outputs=...)``, exactly as
a new output module registers in ``agent_bridge.outputs.OUTPUTS``; real Mosquitto, real speech.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Sequence

import aiomqtt
import pytest
import websockets

from agent_bridge.config import load_config
from agent_bridge.outputs import OUTPUTS, Frame, OutputContext
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process
from schemas import SentenceAnalysis

pytestmark = [pytest.mark.broker, pytest.mark.asyncio]


class Recorder:
    """A toy output: records what it is given for every agent whose id starts with ``rec-``."""

    name = "recorder"

    def __init__(self, context: OutputContext) -> None:
        self.rig = context.rigs.rig("emotion")
        self.frames: list[tuple[str, int, tuple[float, ...]]] = []
        self.sentences_seen: list[tuple[str, str, int]] = []
        self.started = self.closed = False

    def wants(self, agent: str) -> bool:
        return agent.startswith("rec-")

    def watchers(self, agent: str) -> int:
        return 0

    def consume(self, frames: Sequence[Frame]) -> None:
        for f in frames:
            self.frames.append((f.agent, f.seq, f.weights(self.rig)))

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        self.sentences_seen += [(agent, utterance, s.index) for s in sentences]

    def counters(self) -> dict[str, int]:
        return {"frames": len(self.frames)}

    async def start(self) -> None:
        self.started = True

    async def close(self) -> None:
        self.closed = True


async def test_a_registered_output_gets_frames_and_sentences(module_mosquitto: Mosquitto) -> None:
    """Every tick brings the toy output one frame of its agent, with weights equal to the
    viewer's for the same rig and seq; sentences arrive as the viewer's do; its counters are
    in /healthz; it is started and closed with the bridge."""
    made: list[Recorder] = []

    def build(context: OutputContext) -> Recorder:
        made.append(Recorder(context))
        return made[-1]

    config = load_config(
        {
            "mqtt.broker_url": module_mosquitto.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
        },
        environ={},
    )
    clip = load_clips()[0]
    agent = f"rec-{time.monotonic_ns()}"
    async with bridge_in_process(config, outputs=(*OUTPUTS, build)) as bridge:
        recorder = made[0]
        assert recorder.started
        url = f"ws://127.0.0.1:{bridge.http_port}/ws/{agent}?profile=emotion"
        async with websockets.connect(url) as ws:
            assert json.loads(await ws.recv())["type"] == "rig"
            async with aiomqtt.Client("127.0.0.1", module_mosquitto.port) as client:
                await client.publish(f"eca/{agent}/utterance/u1/wav", clip.wav, qos=1)
            viewed: dict[int, list[float]] = {}
            sentences = 0
            async with asyncio.timeout(clip.duration + 30):
                while len(viewed) < 2 or sentences == 0 or max(viewed) < min(viewed) + 60:
                    msg = json.loads(await ws.recv())
                    if msg["type"] == "frame" and msg["utterance"] == "u1":
                        viewed[msg["seq"]] = msg["weights"]
                    elif msg["type"] == "sentence":
                        sentences += 1
        mine = {seq: w for a, seq, w in recorder.frames if a == agent}
        shared = sorted(set(mine) & set(viewed))
        assert len(shared) >= 50
        for seq in shared:
            assert mine[seq] == pytest.approx(viewed[seq], abs=1e-4)  # the viewer's are rounded
        seqs = sorted(mine)
        assert seqs == list(range(seqs[0], seqs[-1] + 1))  # one frame per tick, none missed
        assert (agent, "u1", 0) in recorder.sentences_seen
        health = bridge.health()
        assert health["outputs"]["recorder"]["frames"] == len(recorder.frames)
        assert health["outputs"]["websocket"]["frames_sent"] >= len(viewed)
    assert recorder.closed
