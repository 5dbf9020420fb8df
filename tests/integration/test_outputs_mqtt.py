"""Frames over MQTT against a real Mosquitto: a retained rig, then one frame per tick."""

from __future__ import annotations

import asyncio
import itertools
import statistics
import time

import aiomqtt
import pytest

from agent_bridge.config import load_config
from agent_bridge.outputs.mqtt_frames import MAX_BATCHES_IN_FLIGHT, PENDING_PER_AGENT
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process
from schemas.frames import MqttFrame, MqttRig

pytestmark = [pytest.mark.broker, pytest.mark.asyncio]

#: mouthOpen's place in the emotion profile's targets (the living eyes' follow it).
MOUTH = 5


async def test_rig_retained_and_frames_each_tick(module_mosquitto: Mosquitto) -> None:
    """A subscriber that comes after the agent spoke gets the retained rig at once, then frames
    of that rig with consecutive seq at the frame rate; the mouth moves during speech."""
    agent = f"mf-{time.monotonic_ns()}"
    config = load_config(
        {
            "mqtt.broker_url": module_mosquitto.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "outputs.mqtt.enabled": True,
            "outputs.mqtt.agents": (agent,),
        },
        environ={},
    )
    clip = load_clips()[0]
    async with (
        bridge_in_process(config) as bridge,
        aiomqtt.Client("127.0.0.1", module_mosquitto.port) as client,
    ):
        if True:
            await client.publish(f"eca/{agent}/utterance/u1/wav", clip.wav, qos=1)
            async with asyncio.timeout(30):
                while bridge.health()["outputs"]["mqtt"]["rigs_sent"] == 0:  # noqa: ASYNC110
                    await asyncio.sleep(0.1)
            await client.subscribe(f"eca/{agent}/rig", qos=1)
            await client.subscribe(f"eca/{agent}/frames", qos=0)
            rig: MqttRig | None = None
            frames: list[tuple[float, MqttFrame]] = []
            async with asyncio.timeout(clip.duration + 30):
                async for message in client.messages:
                    payload = bytes(message.payload)  # type: ignore[arg-type]
                    if message.topic.matches(f"eca/{agent}/rig"):
                        assert message.retain
                        rig = MqttRig.decode(payload)
                    else:
                        frames.append((time.monotonic(), MqttFrame.decode(payload)))
                    mouth = [f.weights[MOUTH] for _, f in frames if f.utterance == "u1"]
                    if len(frames) > 200 and mouth and max(mouth) > 0.3:
                        break
        counts = bridge.health()["outputs"]["mqtt"]
        late = bridge.health()["frames_late"]
    assert rig is not None
    assert rig.targets[: MOUTH + 1] == ("happy", "sad", "angry", "afraid", "surprised", "mouthOpen")
    assert {f.rig for _, f in frames} == {rig.rig}
    seqs = [f.seq for _, f in frames]
    assert seqs == sorted(set(seqs))
    # Every frame the output was given is published or counted as dropped. On a starved machine
    # the ticker itself skips ticks (frames_late), which no output ever sees.
    dropped = sum(counts[k] for k in ("frames_replaced", "frames_offline", "frames_unconfirmed"))
    unaccounted = counts["frames"] - counts["frames_sent"] - dropped - counts["publish_failures"]
    assert 0 <= unaccounted <= MAX_BATCHES_IN_FLIGHT * PENDING_PER_AGENT, str(counts)  # in flight
    coverage = len(seqs) / (seqs[-1] - seqs[0] + 1)
    assert coverage > 0.5, str((coverage, counts, late))
    # One frame per tick: consecutive frames one period apart in frame time (arrival times on a
    # starved machine bunch up, frame times do not).
    steps = [b.t - a.t for (_, a), (_, b) in itertools.pairwise(frames)]
    assert statistics.median(steps) == pytest.approx(1 / config.animation.fps, abs=1e-3)
