"""Streamed utterances analysed sentence by sentence while their audio arrives, against a real
Mosquitto, on real RAVDESS speech: three clips of one actor joined with pauses into one stream."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path

import aiomqtt
import numpy as np
import pytest
import pytest_asyncio
import websockets

from agent_bridge.config import load_config
from agent_bridge.inputs.streams import pcm_to_wav
from agent_bridge.shell.service import Bridge
from agent_bridge.testing import Mosquitto, bridge_in_process
from predictor import extract_audio
from predictor.audio import read_audio
from schemas import EMOTIONS, Analysis, ErrorEvent, SentenceEmotion
from tests.integration.test_bridge_service import Listener

pytestmark = [pytest.mark.broker, pytest.mark.data, pytest.mark.asyncio(loop_scope="module")]

RATE = 16_000
CHUNK_S = 0.1
START = json.dumps({"sample_rate": RATE, "channels": 1}).encode()


@pytest.fixture(scope="module")
def broker(module_mosquitto: Mosquitto) -> Mosquitto:
    """One Mosquitto for the module."""
    return module_mosquitto


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def bridge(broker: Mosquitto) -> AsyncIterator[Bridge]:
    """A bridge without speaker adaptation, so a WAV and a stream of the same audio must agree."""
    config = load_config(
        {
            "mqtt.broker_url": broker.url,
            "http.host": "127.0.0.1",
            "http.port": 0,
            "analysis.workers": 1,
            "mqtt.client_id": "itest-streaming",
            "analysis.adapt": False,
            "inputs.stream_idle_s": 2.0,
        },
        environ={},
    )
    async with bridge_in_process(config) as service:
        yield service


@pytest.fixture(scope="module")
def speech(ravdess: Path) -> bytes:
    """Three sentences of Actor_01 (angry, happy, sad; each trimmed to its speech), 0.5 s pauses,
    0.6 s of silence at the end; s16le at 16 kHz. The loudest (angry) comes first: a stream
    judges sounding frames against the loudest frame so far, the whole WAV against its loudest
    (with the happy sentence first, its start moves by 58 ms and its magnitudes by up to 0.2)."""
    files = [
        ravdess / "Actor_01" / name
        for name in (
            "03-01-05-02-02-01-01.flac",
            "03-01-03-02-01-01-01.flac",
            "03-01-04-02-01-02-01.flac",
        )
    ]
    pause = np.zeros(int(0.5 * RATE))
    parts: list[np.ndarray] = []
    for path in files:
        audio = read_audio(path)
        ex = extract_audio(path.read_bytes(), name=str(path))
        a, b = ex.spans[0][0], ex.spans[-1][1]
        parts += [audio.samples[int((a - 0.15) * RATE) : int((b + 0.15) * RATE)], pause]
    x = np.concatenate([*parts[:-1], np.zeros(int(0.6 * RATE))])
    return (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()


async def _stream(broker: Mosquitto, agent: str, utterance: str, pcm: bytes) -> float:
    """Publish ``pcm`` as a stream at real-time pace; returns when ``end`` was published."""
    base = f"eca/{agent}/utterance/{utterance}"
    step = int(CHUNK_S * RATE) * 2
    pieces = [pcm[i : i + step] for i in range(0, len(pcm), step)]
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.publish(f"{base}/start", START, qos=1)
        t0 = time.monotonic()
        for i, piece in enumerate(pieces):
            await client.publish(f"{base}/pcm/{i}", piece, qos=1)
            await asyncio.sleep(max(0.0, t0 + (i + 1) * CHUNK_S - time.monotonic()))
        await client.publish(f"{base}/end", json.dumps({"chunks": len(pieces)}).encode(), qos=1)
        return time.monotonic()


async def test_sentences_arrive_before_the_end_and_match_the_whole_wav(
    bridge: Bridge, broker: Mosquitto, unique_id: str, speech: bytes
) -> None:
    """Each sentence's sentence message and emotion event come as it closes, before ``end``;
    the streamed analysis agrees with the same audio sent as one WAV."""
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}"
    arrivals: list[tuple[float, dict[str, object]]] = []

    async def watch(ws: websockets.ClientConnection) -> None:
        async for raw in ws:
            msg = json.loads(raw)
            if msg["type"] == "sentence":
                arrivals.append((time.monotonic(), msg))

    async with Listener(broker, unique_id) as out, websockets.connect(url) as ws:
        watcher = asyncio.create_task(watch(ws))
        ended = await _stream(broker, unique_id, "streamed", speech)
        streamed = Analysis.decode((await out.wait_for("analysis"))[0])
        await publish_wav(broker, unique_id, "whole", pcm_to_wav(speech, RATE, 1))
        await out.wait_for("analysis", 2)
        whole = Analysis.decode(out.of("analysis")[1])
        watcher.cancel()
        assert out.errors() == []

    assert len(streamed.sentences) == 3
    mine = [m for _, m in arrivals if m["utterance"] == "streamed"]
    assert [m["sentence"] for m in mine] == [0, 1, 2]
    early = [m for t, m in arrivals if m["utterance"] == "streamed" and t < ended]
    # The first two close on the pause after them, the last on the trailing silence.
    assert len(early) >= 2, [t - ended for t, _ in arrivals]
    events = [SentenceEmotion.decode(p) for p in out.of("emotion")]
    streamed_events = [e for e in events if e.utterance == "streamed"]
    assert [e.sentence for e in streamed_events] == [0, 1, 2]
    for event, sentence in zip(streamed_events, streamed.sentences, strict=True):
        assert event.magnitudes.as_tuple() == pytest.approx(
            sentence.magnitudes.as_tuple(), abs=1e-4
        )
    assert streamed.duration == pytest.approx(whole.duration, abs=1e-3)
    assert len(whole.sentences) == 3
    diffs = []
    for s, w in zip(streamed.sentences, whole.sentences, strict=True):
        # Edges move a little: the sounding threshold is relative to the loudest frame so far.
        assert (s.start, s.end) == pytest.approx((w.start, w.end), abs=0.1)
        diffs.append(np.abs(np.subtract(s.magnitudes.as_tuple(), w.magnitudes.as_tuple())))
    print("streamed - whole, per sentence:", np.round(diffs, 3).tolist())
    # The shipped model's calibration is an isotonic (step) map, so the small feature changes
    # that moved edges bring can move one magnitude by a step of up to about 0.13; on average
    # the two analyses still agree within 0.03.
    assert np.max(diffs) <= 0.15, diffs
    assert np.mean(diffs) <= 0.03, diffs
    assert streamed.envelope_db == pytest.approx(whole.envelope_db, abs=0.02)


async def publish_wav(broker: Mosquitto, agent: str, utterance: str, wav: bytes) -> None:
    async with aiomqtt.Client("127.0.0.1", broker.port) as client:
        await client.publish(f"eca/{agent}/utterance/{utterance}/wav", wav, qos=1)


async def test_a_gap_after_sentences_cancels_the_stream_with_one_error(
    bridge: Bridge, broker: Mosquitto, unique_id: str, speech: bytes
) -> None:
    """Sentences already published stay; a gap then gives one stream_gap event, no analysis,
    and the stream's later chunks and its end are dropped quietly."""
    base = f"eca/{unique_id}/utterance/gappy"
    step = int(CHUNK_S * RATE) * 2
    pieces = [speech[i : i + step] for i in range(0, len(speech), step)]
    half = len(pieces) * 2 // 3
    async with Listener(broker, unique_id) as out:
        async with aiomqtt.Client("127.0.0.1", broker.port) as client:
            await client.publish(f"{base}/start", START, qos=1)
            for i, piece in enumerate(pieces[:half]):
                await client.publish(f"{base}/pcm/{i}", piece, qos=1)
                await asyncio.sleep(0.02)
            await out.wait_for("emotion", 1, within=20)
            await client.publish(f"{base}/pcm/{half + 1}", pieces[half + 1], qos=1)
            for i in range(half + 2, len(pieces)):
                await client.publish(f"{base}/pcm/{i}", pieces[i], qos=1)
            await client.publish(f"{base}/end", json.dumps({"chunks": len(pieces)}).encode(), qos=1)
        await out.wait_for("error", 1)
        await asyncio.sleep(1.0)  # a duplicate event or a late analysis would arrive by now
        assert [(e.code, e.utterance) for e in out.errors()] == [("stream_gap", "gappy")]
        assert out.of("analysis") == []
        assert (unique_id, "gappy") not in bridge.streams
        assert bridge.executor is not None
        assert bridge.executor.admission.total == 0


async def test_stream_with_given_spans_publishes_each_span_once_heard(
    bridge: Bridge, broker: Mosquitto, unique_id: str, speech: bytes
) -> None:
    """With ``sentences`` in ``start``, each given span is analysed once its end was heard."""
    del unique_id  # the agent id comes from the stream below
    agent = f"spans-{time.monotonic_ns()}"
    spans = [[0.1, 1.6], [2.0, 3.5]]
    base = f"eca/{agent}/utterance/given"
    step = int(CHUNK_S * RATE) * 2
    pcm = speech[: int(4.0 * RATE) * 2]
    pieces = [pcm[i : i + step] for i in range(0, len(pcm), step)]
    start = json.dumps({"sample_rate": RATE, "channels": 1, "sentences": spans}).encode()
    async with Listener(broker, agent) as out:
        async with aiomqtt.Client("127.0.0.1", broker.port) as client:
            await client.publish(f"{base}/start", start, qos=1)
            for i, piece in enumerate(pieces):
                await client.publish(f"{base}/pcm/{i}", piece, qos=1)
                await asyncio.sleep(0.03)
            await out.wait_for("emotion", 1, within=20)
            assert out.of("analysis") == []  # the first span came before the end
            await client.publish(f"{base}/end", json.dumps({"chunks": len(pieces)}).encode(), qos=1)
        analysis = Analysis.decode((await out.wait_for("analysis"))[0])
        assert [(s.start, s.end) for s in analysis.sentences] == pytest.approx(
            [tuple(s) for s in spans]
        )
        events = [SentenceEmotion.decode(p) for p in out.of("emotion")]
        assert [e.sentence for e in events] == [0, 1]
        assert all(e.code != "bad_audio" for e in [ErrorEvent.decode(p) for p in out.of("error")])


async def test_the_face_talks_and_emotes_while_the_stream_arrives(
    bridge: Bridge, broker: Mosquitto, unique_id: str, speech: bytes
) -> None:
    """Frames before ``end`` follow the stream: the mouth moves with the audio received, the
    first closed sentence's strongest emotion rises, and no frame jumps at the end."""
    url = f"ws://127.0.0.1:{bridge.http_port}/ws/{unique_id}?profile=emotion"
    frames: list[tuple[float, dict[str, object]]] = []
    targets: list[str] = []
    first_sentence: list[dict[str, object]] = []

    async def watch(ws: websockets.ClientConnection) -> None:
        async for raw in ws:
            msg = json.loads(raw)
            if msg["type"] == "rig":
                targets[:] = msg["targets"]
            elif msg["type"] == "frame" and msg["utterance"] == "live":
                frames.append((time.monotonic(), msg))
            elif msg["type"] == "sentence" and msg["sentence"] == 0:
                first_sentence.append(msg)

    async with Listener(broker, unique_id) as out, websockets.connect(url) as ws:
        watcher = asyncio.create_task(watch(ws))
        ended = await _stream(broker, unique_id, "live", speech)
        await out.wait_for("analysis")
        await asyncio.sleep(2.0)  # the face relaxes after the end
        watcher.cancel()
        assert out.errors() == []

    mouth = targets.index("mouthOpen")
    magnitudes = first_sentence[0]["magnitudes"]
    assert isinstance(magnitudes, dict)
    strongest = max(magnitudes, key=magnitudes.__getitem__)
    channel = targets.index(strongest)
    early = [m for t, m in frames if t < ended]
    assert len(early) > 60  # the face showed the stream for seconds before its end
    opening = [float(m["weights"][mouth]) for m in early]
    assert max(opening) > 0.5 and np.std(opening) > 0.1, (max(opening), np.std(opening))
    emotion = [float(m["weights"][channel]) for m in early]
    assert max(emotion) >= 0.8 * float(magnitudes[strongest]), (strongest, max(emotion))
    rise = next(t for (t, _), e in zip(frames, emotion, strict=False) if e > 0.0)
    print(
        f"before end: {len(early)} frames, mouth max {max(opening):.2f} sd {np.std(opening):.2f},"
        f" {strongest} max {max(emotion):.2f} of {magnitudes[strongest]},"
        f" rising {ended - rise:.2f} s before end"
    )
    # The ramp bound holds across the whole utterance, the finish included (frames may skip).
    rate = bridge.hub.agent(unique_id).engine.config.max_emotion_rate
    fps = bridge.config.animation.fps
    for (_, a), (_, b) in itertools.pairwise(frames):
        steps = int(b["seq"]) - int(a["seq"])
        for i, name in enumerate(targets):
            if name in EMOTIONS:  # (the mouth and the lids move faster by design)
                change = abs(float(b["weights"][i]) - float(a["weights"][i]))
                assert change <= rate * steps / fps + 2e-3, (name, change, steps)
