"""Browser-test fixtures: Debian's Chromium driven by playwright, a real bridge, a real broker.

* ``chromium``: one headless Chromium for the module (``/usr/bin/chromium``; playwright never
  downloads a browser here). Missing: skip on a developer machine, fail under CI.
* ``bridge``: a real ``emomorph serve`` process on a random loopback port, talking to a real
  Mosquitto; ``restart()`` stops it and starts a new one on the same port.
* ``open_viewer``: opens the viewer in a fresh page, records console errors, and serves the test
  avatars of :mod:`models` under ``/test-models/`` through playwright's request routing (the
  bridge serves only its own files).
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest
import soundfile

from agent_bridge.pytest_plugin import require
from agent_bridge.testing import ComponentMissingError, Mosquitto

sys.path.insert(0, str(Path(__file__).parent))
import models

CHROMIUM = Path(os.environ.get("EMOMORPH_CHROMIUM", "/usr/bin/chromium"))
#: Flags that let headless Chromium run WebGL 2 on SwiftShader in a container.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--autoplay-policy=no-user-gesture-required",
]
VIEWPORT = {"width": 960, "height": 640}
#: The test avatars, by the file name the page asks for.
TEST_MODELS: dict[str, Callable[[], bytes]] = {
    "emotion_head.glb": models.emotion_head,
    "arkit_head.glb": models.arkit_head,
    "unmatched_model.glb": models.unmatched_model,
}


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    """A headless Debian Chromium for the module's tests."""
    if not CHROMIUM.exists():
        require(f"chromium not found at {CHROMIUM} (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def module_broker() -> Iterator[Mosquitto]:
    """A real Mosquitto shared by a module's tests (each test uses its own agent id)."""
    try:
        broker = Mosquitto()
    except ComponentMissingError as exc:
        require(str(exc))
    with broker:
        yield broker


@dataclass
class Bridge:
    """An ``emomorph serve`` process on a port of 127.0.0.1."""

    broker: Mosquitto
    port: int = 0
    process: subprocess.Popen[bytes] | None = None
    log: Path = field(default_factory=lambda: Path(os.devnull))

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, port: int | None = None, timeout: float = 30.0) -> None:
        """Starts the bridge on ``port`` (or a random free one); waits for ``/healthz``."""
        exe = shutil.which("emomorph", path=str(Path(sys.executable).parent)) or "emomorph"
        for _ in range(10):
            candidate = port or random.randint(20000, 60000)
            with self.log.open("ab") as log:
                proc = subprocess.Popen(
                    [exe, "serve", "--broker", self.broker.url, "--http", f"127.0.0.1:{candidate}"],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            if self._wait_healthy(candidate, proc, timeout):
                self.port, self.process = candidate, proc
                return
            self._terminate(proc)
            if port:  # a restart on a fixed port: the old socket may linger briefly
                time.sleep(0.3)
        raise RuntimeError(f"emomorph serve did not start; log: {self.log.read_text()[-2000:]}")

    @staticmethod
    def _wait_healthy(port: int, proc: subprocess.Popen[bytes], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return False
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1) as reply:
                    if reply.status == 200:
                        return True
            except (OSError, urllib.error.URLError):
                time.sleep(0.1)
        return False

    @staticmethod
    def _terminate(proc: subprocess.Popen[bytes]) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def stop(self) -> None:
        """Stops the bridge by its pid (SIGTERM, then SIGKILL)."""
        if self.process is not None:
            self._terminate(self.process)
            self.process = None

    def restart(self) -> None:
        """Stops the bridge and starts a new process on the same port."""
        port = self.port
        self.stop()
        self.start(port)

    def agents(self) -> Any:
        with urllib.request.urlopen(f"{self.url}/agents", timeout=5) as reply:
            return json.load(reply)

    def publish_wav(self, agent: str, utterance: str, wav: bytes) -> None:
        """Publishes one whole utterance on ``eca/{agent}/utterance/{utterance}/wav`` (QoS 1)."""
        exe = shutil.which("mosquitto_pub")
        if exe is None:
            require("mosquitto_pub not found (apt-get install mosquitto-clients)")
        subprocess.run(
            [
                str(exe),
                "-h",
                "127.0.0.1",
                "-p",
                str(self.broker.port),
                "-q",
                "1",
                "-t",
                f"eca/{agent}/utterance/{utterance}/wav",
                "-s",
            ],
            input=wav,
            check=True,
            timeout=10,
        )


@pytest.fixture(scope="module")
def bridge(module_broker: Mosquitto, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bridge]:
    """A real bridge for the module's tests."""
    if shutil.which("emomorph", path=str(Path(sys.executable).parent)) is None:
        require("the emomorph console script is not installed (make setup)")
    server = Bridge(module_broker, log=tmp_path_factory.mktemp("bridge") / "bridge.log")
    server.start()
    try:
        yield server
    finally:
        server.stop()


def ravdess_wav(ravdess: Path, emotion: str, intensity: str = "strong", actor: int = 1) -> bytes:
    """One RAVDESS clip as 16-bit PCM WAV bytes (what an agent's TTS would publish)."""
    with (ravdess / "labels.csv").open() as labels:
        header = labels.readline().strip().split(",")
        for line in labels:
            row = dict(zip(header, line.strip().split(","), strict=False))
            if (
                row["emotion"] == emotion
                and row["intensity"] == intensity
                and int(row["actor"]) == actor
            ):
                samples, rate = soundfile.read(ravdess / row["path"], dtype="int16")
                out = io.BytesIO()
                soundfile.write(out, np.asarray(samples), rate, format="WAV", subtype="PCM_16")
                return out.getvalue()
    raise LookupError(f"no {intensity} {emotion} clip of actor {actor} in {ravdess}")


@dataclass
class Viewer:
    """A page showing the viewer, with what it logged."""

    page: Any
    errors: list[str]

    def wait_live(self, timeout_ms: float = 30000) -> None:
        """Waits until the model is loaded and a rig has arrived."""
        self.page.wait_for_function(
            "() => window.emomorph && window.emomorph.ready && window.emomorph.state === 'live'",
            timeout=timeout_ms,
        )

    def hook(self, expression: str) -> Any:
        """Evaluates ``expression`` with ``window.emomorph`` as ``e``."""
        return self.page.evaluate(
            f"(() => {{ const e = window.emomorph; return {expression}; }})()"
        )

    def canvas_png(self) -> bytes:
        return bytes(self.page.locator("#stage canvas").screenshot())


@pytest.fixture
def open_viewer(chromium: Any, bridge: Bridge) -> Iterator[Callable[..., Viewer]]:
    """Opens the viewer with the given query string; pages are closed after the test."""
    pages: list[Any] = []

    def serve_test_model(route: Any) -> None:
        name = urlsplit(route.request.url).path.rsplit("/", 1)[-1]
        if name not in TEST_MODELS:
            route.fulfill(status=404, body="no such test model")
            return
        route.fulfill(body=TEST_MODELS[name](), content_type="model/gltf-binary")

    def open_page(query: str = "") -> Viewer:
        page = chromium.new_page(viewport=VIEWPORT)
        pages.append(page)
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
        page.route(lambda url: urlsplit(url).path.startswith("/test-models/"), serve_test_model)
        page.goto(f"{bridge.url}/{query}")
        return Viewer(page, errors)

    yield open_page
    for page in pages:
        page.close()
