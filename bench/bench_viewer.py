"""Viewer: time to the first drawn frame of a ~10 MB avatar, and frame cost with a VRM.

Real parts only: a Mosquitto broker, an ``emomorph serve`` process, Debian's Chromium headless
on SwiftShader (``--enable-unsafe-swiftshader``), real RAVDESS speech (strong anger, actor 1).

- **First frame**: a fresh page per run, navigation start to the first drawn frame of the model
  (``window.emomorph.drawn``; the page has parsed the file, compiled its shaders and drawn).
  Avatars: ``tests/browser/avatars.py`` full bodies with a dense head, about 10 MB each: a
  Ready Player Me-style GLB, the same meshopt-compressed, and a VRoid-style VRM 1.0. Served by
  playwright's request routing (no network time). Target (issue "The viewer for the avatars
  people actually have"): within 20 s.
- **Frame cost**: while the clip plays through the bridge, the page's own counters
  (``stats()``: animation callbacks, frames drawn, milliseconds spent in the callback, which
  holds the VRM update (expressions, look-at, spring bones) and the draw call submission) over
  the clip's first 3 s, for the small test VRM (``vroid_v1_meshopt.vrm``) beside the
  Ready Player Me-style GLB of the same size (morph targets, no VRM runtime).
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from agent_bridge.testing import Mosquitto
from bench.common import RAVDESS
from tests.browser import avatars
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge, ravdess_wav

TITLE = "Viewer: first frame and frame cost in headless Chromium"
ROOT = Path(__file__).resolve().parents[1]
AVATARS = ROOT / "tests" / "browser" / "avatars"
VIEWPORT = {"width": 960, "height": 640}


def _build(tmp: Path) -> dict[str, Path]:
    """~10 MB avatars (a dense head: every morph target stores a delta per vertex)."""
    rpm = tmp / "rpm_10mb.glb"
    rpm.write_bytes(avatars.humanoid("rpm", textured=True, grid=(130, 175)))
    vrm = tmp / "vroid_10mb.vrm"
    vrm.write_bytes(avatars.humanoid("vroid", "1", textured=True, grid=(155, 210)))
    meshopt = tmp / "rpm_10mb_meshopt.glb"
    subprocess.run(
        [
            shutil.which("node") or "node",
            str(ROOT / "viewer" / "tools" / "compress.mjs"),
            str(rpm),
            str(meshopt),
            "meshopt",
        ],
        check=True,
        capture_output=True,
    )
    return {"Ready Player Me-style GLB": rpm, "same, meshopt": meshopt, "VRoid-style VRM 1.0": vrm}


def _page(browser: Any, files: dict[str, Path]) -> Any:
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))

    def serve(route: Any) -> None:
        name = urlsplit(route.request.url).path.rsplit("/", 1)[-1]
        route.fulfill(body=files[name].read_bytes(), content_type="model/gltf-binary")

    page.route(lambda url: urlsplit(url).path.startswith("/bench-models/"), serve)
    page.errors = errors
    return page


#: The page's performance marks, milliseconds since navigation start.
MARKS = """() => {
    const at = (name) => performance.getEntriesByName(`emomorph:${name}`)[0]?.startTime ?? NaN;
    return {fetched: at("model-fetched"), shown: at("model-shown"), first: at("first-frame")};
}"""


def _first_frame(browser: Any, bridge: Bridge, path: Path, rounds: int) -> list[dict[str, float]]:
    times = []
    for _ in range(rounds):
        page = _page(browser, {path.name: path})
        start = time.monotonic()
        page.goto(f"{bridge.url}/?model=/bench-models/{path.name}&pose=happy:0.5&hud=0")
        page.wait_for_function(
            "() => window.emomorph && window.emomorph.ready && window.emomorph.drawn",
            timeout=180000,
            polling=50,
        )
        marks = page.evaluate(MARKS)
        times.append({"total": time.monotonic() - start, **{k: v / 1000 for k, v in marks.items()}})
        if page.errors:
            raise RuntimeError(f"{path.name}: console errors {page.errors}")
        page.close()
    return times


def _frame_cost(browser: Any, bridge: Bridge, path: Path, agent: str) -> dict[str, float]:
    page = _page(browser, {path.name: path})
    page.goto(f"{bridge.url}/?agent={agent}&model=/bench-models/{path.name}&hud=0")
    page.wait_for_function(
        "() => window.emomorph.ready && window.emomorph.state === 'live'", timeout=180000
    )
    bridge.publish_wav(agent, f"{agent}-angry", ravdess_wav(RAVDESS, "angry"))
    page.wait_for_function(
        "() => Object.values(window.emomorph.influences()).some((v) => v > 0.05)",
        timeout=60000,
    )
    before = page.evaluate("window.emomorph.stats()")
    t0 = time.monotonic()
    page.wait_for_timeout(3000)
    after = page.evaluate("window.emomorph.stats()")
    wall = time.monotonic() - t0
    page.close()
    frames = after["animationFrames"] - before["animationFrames"]
    drawn = after["drawnFrames"] - before["drawnFrames"]
    ms = after["animationMs"] - before["animationMs"]
    return {"fps": frames / wall, "drawn": drawn / wall, "ms": ms / max(frames, 1)}


def run(quick: bool) -> str:
    """Measure and return the Markdown section."""
    from playwright.sync_api import sync_playwright

    rounds = 2 if quick else 3
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp, Mosquitto() as broker:
        big = _build(Path(tmp))
        small = {
            "VRoid-style VRM 1.0 (69 kB, meshopt)": AVATARS / "vroid_v1_meshopt.vrm",
            "Ready Player Me-style GLB (73 kB, meshopt)": AVATARS / "rpm_meshopt.glb",
        }
        bridge = Bridge(broker, log=Path(tmp) / "bridge.log")
        bridge.start()
        try:
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(
                    executable_path=str(CHROMIUM), args=CHROMIUM_ARGS
                )
                first = {name: _first_frame(browser, bridge, p, rounds) for name, p in big.items()}
                cost = {
                    name: _frame_cost(browser, bridge, p, f"bench{i}")
                    for i, (name, p) in enumerate(small.items())
                }
                browser.close()
        finally:
            bridge.stop()
        sizes = {name: p.stat().st_size for name, p in big.items()}
    end_load = os.getloadavg()[0]
    lines = [
        f"Headless Chromium ({CHROMIUM}) on SwiftShader, {VIEWPORT['width']}x{VIEWPORT['height']}; "
        f"one-minute load average {load:.1f} at the start, {end_load:.1f} at the end "
        "(the machine is shared). `python -m bench viewer`.",
        "",
        "### First drawn frame of a ~10 MB avatar (target: within 20 s)",
        "",
        "Median of the runs, seconds from navigation: the file downloaded (routed, so this is the "
        "page's own start-up), parsed and set up (decoders, VRM, pose), the first frame drawn "
        "(shader compilation for the model's materials), and the slowest run's total.",
        "",
        "| avatar | file size | downloaded | parsed and set up | first frame | slowest | runs |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, times in first.items():

        def median(key: str, runs: list[dict[str, float]] = times) -> float:
            return statistics.median(r[key] for r in runs)

        lines.append(
            f"| {name} | {sizes[name] / 1e6:.1f} MB | {median('fetched'):.1f} | "
            f"{median('shown'):.1f} | {median('first'):.1f} | "
            f"{max(r['total'] for r in times):.1f} | {len(times)} |"
        )
    lines += [
        "",
        "### Frame cost while a clip plays (3 s window)",
        "",
        "| avatar | animation callbacks / s | frames drawn / s | ms per callback (page CPU) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, c in cost.items():
        lines.append(f"| {name} | {c['fps']:.1f} | {c['drawn']:.1f} | {c['ms']:.2f} |")
    lines += [
        "",
        "ms per callback is the time the page spends in its animation callback: sampling the "
        "playout buffer, writing weights, the VRM update (expressions with their override "
        "rules, look-at, spring bones) and submitting the draw; SwiftShader rasterises in the "
        "GPU process, so its time shows as a lower callback rate, not in this column.",
        "",
    ]
    return "\n".join(lines)
