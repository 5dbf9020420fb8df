"""The viewer fed by a broker, not by the bridge: a bridge with ``--mqtt-frames`` publishes to a
real Mosquitto with a websockets listener, and real Chromium opened with ``?mqtt=ws://…`` shows
the face from those frames (the bridge's own ``/ws`` serves nobody)."""

from __future__ import annotations

import io
import json
import os
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from agent_bridge.pytest_plugin import require
from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import ComponentMissingError, Mosquitto
from tests.browser.harness import Bridge, Viewer

pytestmark = [pytest.mark.browser, pytest.mark.broker]

#: Where the documentation's screenshot of this mode goes (docs/outputs/MQTT_FRAMES.md).
SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "images" / "viewer-mqtt.png"
FREEZE_WHEN_EXPRESSIVE = """() => {
    const i = window.emomorph.influences();
    const moved = ["happy", "sad", "angry", "afraid", "surprised"].some((n) => (i[n] ?? 0) > 0.15)
        && (i.mouthOpen ?? 0) > 0.2;
    if (moved) window.emomorph.pause();
    return moved;
}"""


@pytest.fixture(scope="module")
def ws_broker() -> Iterator[Mosquitto]:
    """Mosquitto with an MQTT listener for the bridge and a websockets listener for browsers."""
    try:
        broker = Mosquitto(websockets=True)
    except ComponentMissingError as exc:
        require(str(exc))
    with broker:
        yield broker


@pytest.fixture(scope="module")
def frames_bridge(
    ws_broker: Mosquitto, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Bridge]:
    """``emomorph serve --mqtt-frames`` against that broker."""
    bridge = Bridge(
        ws_broker,
        log=tmp_path_factory.mktemp("bridge") / "bridge.log",
        extra_args=("--mqtt-frames",),
    )
    bridge.start(timeout=120)  # a loaded machine takes a while to import and bind
    try:
        bridge.warm_face()
        yield bridge
    finally:
        bridge.stop()


def _health(bridge: Bridge) -> Any:
    with urllib.request.urlopen(f"{bridge.url}/healthz", timeout=5) as reply:
        return json.load(reply)


@pytest.mark.timeout(300)
def test_face_moves_from_mqtt_frames(
    chromium: Any, frames_bridge: Bridge, ws_broker: Mosquitto, unique_id: str
) -> None:
    """Speech published on MQTT moves the face in a page that reads frames from the broker's
    websockets listener; the bridge served no WebSocket frame to it; no console error."""
    page = chromium.new_page(viewport={"width": 800, "height": 560})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    try:
        page.goto(f"{frames_bridge.url}/?agent={unique_id}&mqtt={ws_broker.ws_url}")
        viewer = Viewer(page, errors)
        clip = next(c for c in load_clips() if c.emotion == "angry")
        # The agent exists on the bridge (and its retained rig on the broker) once it speaks:
        # a first utterance makes the page live, the second is watched.
        frames_bridge.publish_wav(unique_id, "u1", clip.wav)
        viewer.wait_live(timeout_ms=120000)
        frames_bridge.publish_wav(unique_id, "u2", clip.wav)
        assert viewer.hook("e.rig.targets")[:6] == [
            "happy",
            "sad",
            "angry",
            "afraid",
            "surprised",
            "mouthOpen",
        ]
        page.wait_for_function(FREEZE_WHEN_EXPRESSIVE, timeout=120000, polling="raf")
        viewer.wait_drawn()
        held = viewer.hook("e.influences()")
        png = viewer.canvas_png()
        stats = viewer.hook("e.stats()")
        health = _health(frames_bridge)
    finally:
        page.close()
    assert stats["framesReceived"] > 10
    assert stats["droppedMalformed"] == 0
    assert max(held[n] for n in ("happy", "sad", "angry", "afraid", "surprised")) > 0.15
    face = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float32)
    assert face.std() > 10  # a drawn face, not a blank canvas
    assert health["outputs"]["mqtt"]["frames_sent"] > 10
    assert health["outputs"]["mqtt"]["connected"] == 1
    assert health["outputs"]["websocket"]["frames_sent"] == 0
    assert errors == []
    if os.environ.get("EMOMORPH_WRITE_SCREENSHOTS") == "1":
        SCREENSHOT.write_bytes(png)
