"""Lip-sync through a real bridge: a RAVDESS demo clip over a real Mosquitto, frames to a
viewer on the ``oculus`` rig; the lips close (viseme_PP) during "by"."""

from __future__ import annotations

import asyncio
import json
import time

import aiomqtt
import pytest
import websockets

from agent_bridge.config import load_config
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto, bridge_in_process
from schemas import VISEMES, Analysis

pytestmark = [pytest.mark.broker, pytest.mark.asyncio]


async def test_viewer_on_the_oculus_rig_sees_the_lips_close(module_mosquitto: Mosquitto) -> None:
    """The rig lists the 15 viseme_* targets; during the utterance viseme_PP rises over 0.5
    (a closure) while it is 0 before it; the analysis on MQTT carries the viseme track."""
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
    agent = f"lips-{time.monotonic_ns()}"
    async with (
        bridge_in_process(config) as bridge,
        aiomqtt.Client("127.0.0.1", module_mosquitto.port) as client,
    ):
        await client.subscribe(f"eca/{agent}/analysis", qos=1)
        url = f"ws://127.0.0.1:{bridge.http_port}/ws/{agent}?profile=oculus"
        async with websockets.connect(url) as ws:
            rig = json.loads(await ws.recv())
            assert rig["type"] == "rig" and rig["profile"] == "oculus"
            targets = rig["targets"]
            assert [f"viseme_{v}" for v in VISEMES] == [t for t in targets if "viseme" in t]
            pp = targets.index("viseme_PP")
            idle = [json.loads(await ws.recv()) for _ in range(5)]
            await client.publish(f"eca/{agent}/utterance/u1/wav", clip.wav, qos=1)
            during: list[float] = []
            async with asyncio.timeout(clip.duration + 30):
                async for raw in ws:
                    msg = json.loads(raw)
                    if msg["type"] != "frame":
                        continue
                    if msg["utterance"] == "u1":
                        during.append(msg["weights"][pp])
                    elif during:
                        break  # the utterance is over
            async with asyncio.timeout(10):
                async for published in client.messages:
                    analysis = Analysis.decode(bytes(published.payload))  # type: ignore[arg-type]
                    break
    assert all(f["weights"][pp] == 0.0 for f in idle if f["type"] == "frame")
    assert len(during) >= clip.duration * config.animation.fps * 0.8
    assert max(during) >= 0.5
    assert sum(1 for w in during if w >= 0.5) < len(during) / 4  # closures, not a shut mouth
    assert analysis.visemes is not None
    assert analysis.visemes.frames == pytest.approx(clip.duration * 100, abs=2)
