"""``<img src="/render/{agent}.mjpeg">`` in real Chromium: the server-rendered face shows and
moves with real speech (a real ``emomorph serve --render`` process, a real broker)."""

from __future__ import annotations

import io
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from agent_bridge.shell.demo import load_clips
from agent_bridge.testing import Mosquitto
from tests.browser.harness import Bridge

pytestmark = [pytest.mark.browser, pytest.mark.broker, pytest.mark.gl]

SIDE = 256
#: Where a run may leave its screenshots, to look at (unset: nowhere).
SHOTS_DIR = os.environ.get("EMOMORPH_RENDER_FRAMES")


@pytest.fixture(scope="module")
def render_bridge(
    module_mosquitto: Mosquitto, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Bridge]:
    """``emomorph serve --render`` at 256 x 256, 10 fps."""
    server = Bridge(
        module_mosquitto,
        log=tmp_path_factory.mktemp("render-bridge") / "bridge.log",
        extra_args=("--render", "--render-size", str(SIDE), "--render-fps", "10"),
    )
    server.start(timeout=90.0)
    yield server
    server.stop()


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float32)


def test_img_shows_the_face_talking(chromium: Any, render_bridge: Bridge) -> None:
    """The stream decodes in an <img> at the configured size, shows a face (not the
    background), and the picture changes while a RAVDESS clip plays (a first clip makes the
    agent known, the second plays while the page watches)."""
    agent = f"img{time.monotonic_ns() % 10**9}"
    clip = load_clips()[0]
    render_bridge.publish_wav(agent, "u1", clip.wav)
    deadline = time.monotonic() + 60
    while agent not in [a["agent"] for a in render_bridge.agents()]:
        assert time.monotonic() < deadline, "the bridge never animated the agent"
        time.sleep(0.1)
    page = chromium.new_page(viewport={"width": 400, "height": 320})
    failed: list[str] = []  # responses >= 400, but the favicon the page never had
    page.on(
        "response",
        lambda r: failed.append(r.url) if r.status >= 400 and "favicon" not in r.url else None,
    )
    try:
        page.goto(f"{render_bridge.url}/healthz")
        page.evaluate(
            "(src) => { document.body.innerHTML = `<img id=face src=${src}>`; }",
            f"/render/{agent}.mjpeg",
        )
        page.wait_for_function(
            "() => document.getElementById('face').naturalWidth > 0", timeout=30000
        )
        size = page.evaluate(
            "() => [document.getElementById('face').naturalWidth,"
            " document.getElementById('face').naturalHeight]"
        )
        assert size == [SIDE, SIDE]
        face = page.locator("#face")
        render_bridge.publish_wav(agent, "u2", clip.wav)  # speech while the page watches
        shots = []
        for _ in range(24):
            shots.append(face.screenshot())
            time.sleep(0.2)
        images = [_pixels(s) for s in shots]
        assert images[0].shape == (SIDE, SIDE, 3)
        background = images[0][2, 2]
        centre = images[0][SIDE // 4 : 3 * SIDE // 4, SIDE // 4 : 3 * SIDE // 4]
        assert np.abs(centre - background).mean() > 30  # a face in the middle, not background
        lower = slice(int(SIDE * 0.55), int(SIDE * 0.85))
        changes = [np.abs(a[lower] - b[lower]).mean() for a in images for b in images]
        assert max(changes) > 2.0, changes  # the mouth region moved between screenshots
        assert failed == []
        if SHOTS_DIR:
            strip = np.concatenate(images[::3], axis=1).astype(np.uint8)
            Image.fromarray(strip).save(Path(SHOTS_DIR) / "chromium_img_strip.png")
    finally:
        page.close()
