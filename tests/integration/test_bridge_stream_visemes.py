"""Streamed lips through a real bridge and a real Mosquitto: a RAVDESS utterance streamed at the
wire's own rate (48 kHz) at real-time pace moves the lips (viseme_PP on the ``oculus`` rig,
mouthClose on ``arkit``) before its ``end``; the frames the face was given are the final
analysis's track."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
import websockets

from agent_bridge.config import load_config
from agent_bridge.testing import Mosquitto, bridge_in_process
from predictor.audio import read_audio, resample
from predictor.visemes import LOOKAHEAD_S
from schemas import VISEMES, Analysis
from tests.integration.test_bridge_service import Listener

pytestmark = [pytest.mark.broker, pytest.mark.data, pytest.mark.asyncio]

RATE = 48_000
CHUNK_S = 0.02
#: Actor 1, "Kids are talking by the door" (the first demo clip): closures on "by".
CLIP = ("Actor_01", "03-01-03-02-01-01-01.flac")


async def _stream(broker: Mosquitto, agent: str, utterance: str, pcm: bytes) -> list[float]:
    """Publish ``pcm`` (s16le mono at RATE) in CHUNK_S chunks at real-time pace; the epoch
    time each chunk was published, and last the time ``end`` was."""
    base = f"eca/{agent}/utterance/{utterance}"
    step = int(CHUNK_S * RATE) * 2
    pieces = [pcm[i : i + step] for i in range(0, len(pcm), step)]
    sent: list[float] = []
    start = json.dumps({"sample_rate": RATE, "channels": 1}).encode()
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.publish(f"{base}/start", start, qos=1)
        t0 = time.monotonic()
        for i, piece in enumerate(pieces):
            sent.append(time.time())
            await client.publish(f"{base}/pcm/{i}", piece, qos=1)
            await asyncio.sleep(max(0.0, t0 + (i + 1) * CHUNK_S - time.monotonic()))
        sent.append(time.time())
        await client.publish(f"{base}/end", json.dumps({"chunks": len(pieces)}).encode(), qos=1)
    return sent


async def _frames(
    url: str, utterance: str, out: list[tuple[float, list[float]]], ready: asyncio.Event
) -> None:
    """Collect ``(t, weights)`` of the frames showing ``utterance``; the rig's targets first
    (then ``ready`` is set)."""
    async with websockets.connect(url) as ws:
        rig = json.loads(await ws.recv())
        out.append((-1.0, rig["targets"]))
        ready.set()
        async for raw in ws:
            msg = json.loads(raw)
            if msg["type"] == "frame" and msg["utterance"] == utterance:
                out.append((float(msg["t"]), msg["weights"]))


async def test_a_streamed_utterance_moves_the_lips_before_its_end(
    module_mosquitto: Mosquitto, ravdess: Path, unique_id: str
) -> None:
    """Before ``end``: viseme_PP over 0.5 (the closure of "by") on the oculus rig and the
    viseme channels moving, mouthClose rising on arkit; the viseme frames given to the face
    while the audio arrived are the final analysis's (as many, each within one quantisation
    step); the first frame reached the face within a second of the audio it needs."""
    config = load_config(
        {
            "mqtt.broker_url": module_mosquitto.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "animation.fps": 60.0,
        },
        environ={},
    )
    speech = read_audio(ravdess.joinpath(*CLIP))
    wire = resample(speech.samples, speech.sample_rate, RATE)
    pcm = (np.clip(wire, -1.0, 1.0) * 32767).astype("<i2").tobytes()
    given: list[tuple[float, bytes]] = []
    oculus: list[tuple[float, list[float]]] = []
    arkit: list[tuple[float, list[float]]] = []
    async with bridge_in_process(config) as bridge, Listener(module_mosquitto, unique_id) as out:
        extend = bridge.hub.extend

        def spy(agent: str, utterance: str, now: float, **parts: Any) -> bool:
            """The real Hub.extend, noting when each batch of viseme frames reached it."""
            if parts.get("visemes"):
                given.append((time.time(), parts["visemes"]))
            return extend(agent, utterance, now, **parts)

        bridge.hub.extend = spy  # type: ignore[method-assign]
        base = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}"
        ready = [asyncio.Event(), asyncio.Event()]
        watchers = [
            asyncio.create_task(_frames(f"{base}?profile=oculus", "u", oculus, ready[0])),
            asyncio.create_task(_frames(f"{base}?profile=arkit", "u", arkit, ready[1])),
        ]
        async with asyncio.timeout(10):
            await asyncio.gather(*(r.wait() for r in ready))
        sent = await _stream(module_mosquitto, unique_id, "u", pcm)
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        await asyncio.sleep(0.3)
        for task in watchers:
            task.cancel()
        assert out.errors() == []
    ended = sent[-1]
    targets = oculus[0][1]
    lips = [targets.index(f"viseme_{v}") for v in VISEMES]
    pp = targets.index("viseme_PP")
    early = np.array([w for t, w in oculus[1:] if t < ended])
    # Frames came while the audio arrived, not held to its end: half the 60 fps a loaded
    # machine may not keep (at a load of 4 one run drew 200 of the 202 a full rate gives).
    assert len(early) >= 30 * (len(wire) / RATE - 0.3)
    assert early[:, pp].max() >= 0.5
    moving = early[:, lips].std(axis=0)
    print("before end: viseme_PP max", early[:, pp].max(), "std per viseme", moving.round(3))
    assert np.count_nonzero(moving > 0.05) >= 4  # several shapes, not one held
    close = arkit[0][1].index("mouthClose")
    early_arkit = np.array([w for t, w in arkit[1:] if t < ended])
    assert early_arkit[:, close].max() >= 0.3

    streamed = np.frombuffer(b"".join(b for _, b in given), np.uint8).astype(int)
    assert analysis.visemes is not None
    final = np.frombuffer(analysis.visemes.data, np.uint8).astype(int)
    assert len(streamed) == len(final)
    assert np.max(np.abs(streamed - final)) <= 1
    before_end = sum(len(b) for t, b in given if t < ended) // len(VISEMES)
    assert before_end >= analysis.visemes.frames - 10  # all but the end's last frames
    # Frame 0 needs LOOKAHEAD_S of audio (0.6 ms more through the resampler): the chunk that
    # completes it was published at sent[k]; the face had it long before the utterance's end
    # (how soon is bench/bench_stream_visemes.py's first-frame figure).
    k = int(LOOKAHEAD_S / CHUNK_S + 1e-9)
    first_latency = given[0][0] - sent[k]
    print(f"first viseme frame {first_latency * 1000:.1f} ms after its audio was published")
    assert first_latency <= 1.0
