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

import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from agent_bridge.pytest_plugin import require
from agent_bridge.testing import Mosquitto
from tests.browser import models
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge, Viewer

VIEWPORT = {"width": 800, "height": 560}
AVATARS = Path(__file__).with_name("avatars")
#: The test avatars, by the file name the page asks for.
TEST_MODELS: dict[str, Callable[[], bytes]] = {
    "emotion_head.glb": models.emotion_head,
    "arkit_head.glb": models.arkit_head,
    "unmatched_model.glb": models.unmatched_model,
    # The avatar files of tests/browser/avatars/ (README.md there says how each was made).
    **{path.name: path.read_bytes for path in sorted(AVATARS.glob("*.*")) if path.suffix != ".md"},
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
def module_broker(module_mosquitto: Mosquitto) -> Mosquitto:
    """A real Mosquitto shared by a module's tests (each test uses its own agent id)."""
    return module_mosquitto


@pytest.fixture(scope="module")
def bridge(module_broker: Mosquitto, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bridge]:
    """A real bridge for the module's tests."""
    exe = shutil.which("emomorph", path=str(Path(sys.executable).parent))
    if exe is None:
        require("the emomorph console script is not installed (make setup)")
    probe = subprocess.run(  # the serve subcommand arrives with the bridge package
        [str(exe), "serve", "--help"], capture_output=True, timeout=60, check=False
    )
    if probe.returncode != 0:
        require("`emomorph serve` is not available in this checkout")
    server = Bridge(module_broker, log=tmp_path_factory.mktemp("bridge") / "bridge.log")
    server.start()
    try:
        # The bridge builds the default face on first request (seconds of numpy); pay it here so
        # the first page's timeouts measure the page.
        server.warm_face()
        yield server
    finally:
        server.stop()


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
