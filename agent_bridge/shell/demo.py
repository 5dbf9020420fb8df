"""The embedded demo: a private Mosquitto broker, the bridge, and sample utterances.

The broker is the system's ``mosquitto`` binary, started as our own process on 127.0.0.1 with its
own config (:mod:`agent_bridge.shell.mosquitto`, the same broker the tests use), so the demo runs
exactly what ``emomorph serve`` runs against a real broker: MQTT 5, shared subscriptions,
persistent sessions, retained status and last will. Without ``mosquitto`` installed the demo
says how to install it and exits (docs/BRIDGE.md says why it is not a Python broker). The sample
clips in ``agent_bridge/demo_clips/`` are RAVDESS recordings (CC BY-NC-SA 4.0, see the README
there), one per emotion at strong intensity.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import aiomqtt

from agent_bridge.analysis.backend import PredictorFactory, ShippedPredictor
from agent_bridge.config import BridgeConfig
from agent_bridge.shell.mosquitto import Mosquitto
from agent_bridge.shell.service import Bridge
from schemas import Playback, Topics

log = logging.getLogger("emomorph.demo")

CLIPS_DIR = Path(__file__).resolve().parents[1] / "demo_clips"
#: RAVDESS emotion codes (third field of the file name) to our names.
RAVDESS_EMOTIONS = {
    "01": "neutral",
    "02": "calm",
    "03": "happy",
    "04": "sad",
    "05": "angry",
    "06": "afraid",
    "07": "disgust",
    "08": "surprised",
}
DEMO_AGENT = "demo"
#: Pause between sample utterances, seconds (the face relaxes to neutral in between).
GAP_S = 1.5


@dataclass(frozen=True)
class Clip:
    """A demo utterance: its emotion label and WAV bytes."""

    name: str
    emotion: str
    wav: bytes
    duration: float


def load_clips(folder: Path = CLIPS_DIR) -> list[Clip]:
    """The shipped clips as 16-bit WAV, in file-name order."""
    import soundfile

    clips = []
    for path in sorted(folder.glob("*.flac")):
        samples, rate = soundfile.read(path, dtype="int16")
        buf = io.BytesIO()
        soundfile.write(buf, samples, rate, format="WAV", subtype="PCM_16")
        code = path.stem.split("-")[2] if path.stem.count("-") >= 2 else ""
        clips.append(
            Clip(
                path.stem,
                RAVDESS_EMOTIONS.get(code, "unknown"),
                buf.getvalue(),
                len(samples) / rate,
            )
        )
    return clips


#: Where the demo broker listens: the MQTT port, else the next free one of these.
BROKER_PORTS = (1883, *range(1884, 1904))


async def start_broker(ports: Sequence[int] = BROKER_PORTS) -> Mosquitto:
    """Start a private Mosquitto on the first free port of ``ports`` (127.0.0.1).

    Raises:
        ComponentMissingError: ``mosquitto`` is not installed (the message says how to get it).
        OSError: no port of ``ports`` was free.
    """
    broker = Mosquitto()
    try:
        return await asyncio.to_thread(broker.start_first_free, ports)
    except BaseException:
        broker.close()
        raise


async def publish_loop(
    broker_url_host: str,
    port: int,
    topics: Topics,
    clips: list[Clip],
    stop: asyncio.Event,
    *,
    agent: str = DEMO_AGENT,
) -> None:
    """Publish the clips in a loop, one every clip length + :data:`GAP_S`, each followed by a
    playback event (as a dialogue system would send when its audio starts)."""
    n = 0
    while not stop.is_set():
        try:
            async with aiomqtt.Client(
                broker_url_host, port, identifier="emomorph-demo-speaker"
            ) as client:
                while not stop.is_set():
                    clip = clips[n % len(clips)]
                    n += 1
                    utterance = f"{clip.emotion}-{n}"
                    await client.publish(topics.wav(agent, utterance), clip.wav, qos=1)
                    await client.publish(
                        topics.playback(agent, utterance),
                        Playback(time.time() + 0.3).encode(),
                        qos=1,
                    )
                    log.info("published %s (%s, %.1f s)", utterance, clip.name, clip.duration)
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), clip.duration + GAP_S)
        except aiomqtt.MqttError as exc:
            log.warning("demo publisher: %s; retrying", exc)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)


def demo_config(base: BridgeConfig, port: int) -> BridgeConfig:
    """The bridge settings for the demo broker."""
    return base.updated(
        {
            "mqtt.broker_url": f"mqtt://127.0.0.1:{port}",
            "bridge.role": "all",
            "mqtt.client_id": "emomorph-demo-bridge",
            "http.prebuild_face": True,
        }
    )


async def run_demo(
    base: BridgeConfig,
    *,
    loop_clips: bool = True,
    predictor: PredictorFactory = ShippedPredictor,
) -> None:
    """Broker, bridge and sample publisher until SIGINT/SIGTERM."""
    from agent_bridge.shell.runner import serve_until_signal

    broker = await start_broker()
    port = broker.port
    if port != BROKER_PORTS[0]:
        log.warning(
            "port %d is taken; the demo broker listens on 127.0.0.1:%d instead",
            BROKER_PORTS[0],
            port,
        )
    config = demo_config(base, port)
    bridge = Bridge(config, predictor=predictor)
    topics = bridge.topics
    clips = load_clips()
    stop = bridge.stopping

    async def on_ready(b: Bridge) -> None:
        await b.ready.wait()
        url = f"http://{config.http.host}:{b.http_port}/"
        lines = [
            "",
            f"  emomorph demo: open {url}",
            f"  MQTT broker (Mosquitto, MQTT 5): mqtt://127.0.0.1:{port}",
            f"  publish a WAV:   mosquitto_pub -p {port} -t '{topics.wav('AGENT', 'ID')}' "
            "-f speech.wav",
            f'  playback start:  {topics.playback("AGENT", "ID")}  {{"started_at": <epoch s>}}',
            f"  emotion out:     {topics.output_filter('emotion')}, emotionml, analysis, error",
            f"  viewer socket:   ws://{config.http.host}:{b.http_port}/ws/{DEMO_AGENT}"
            "?profile=emotion|arkit|vrm",
            f"  sample agent '{DEMO_AGENT}' speaks {len(clips)} RAVDESS clips in a loop; "
            "Ctrl-C stops.",
            "",
        ]
        print("\n".join(lines), flush=True)  # noqa: T201 - the demo's message to its user
        if loop_clips and clips:
            await publish_loop("127.0.0.1", port, topics, clips, stop)

    try:
        await serve_until_signal(bridge, on_ready)
    finally:
        await asyncio.to_thread(broker.close)
