"""Writes the viewer's documentation images into docs/images/.

Runs the real pieces: a Mosquitto broker, ``emomorph serve``, Debian's Chromium. Writes

* ``viewer-neutral.png`` and ``viewer-{emotion}.png``: the default face at full strength of each
  emotion (``?pose=EMOTION:1``, no overlay);
* ``viewer-emotions.png``: those six side by side, labelled;
* ``viewer-ui.png``: the live page with its overlay while a real RAVDESS clip (strong anger,
  actor 1) plays through the bridge.

    .venv/bin/python dev-tools/viewer_screenshots.py [--out docs/images]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent_bridge.testing import Mosquitto  # noqa: E402
from tests.browser.conftest import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from tests.browser.harness import Bridge, ravdess_wav  # noqa: E402
from tests.conftest import RAVDESS  # noqa: E402

EMOTIONS = ("happy", "sad", "angry", "afraid", "surprised")
FACE_VIEWPORT = {"width": 640, "height": 640}
UI_VIEWPORT = {"width": 1280, "height": 720}


def _wait_drawn(page: object) -> None:
    page.wait_for_function(  # type: ignore[attr-defined]
        "() => window.emomorph && window.emomorph.ready && window.emomorph.drawn", timeout=90000
    )
    page.wait_for_timeout(300)  # type: ignore[attr-defined]


def _montage(images: list[tuple[str, bytes]], path: Path) -> None:
    tiles = [(label, Image.open(io.BytesIO(png)).convert("RGB")) for label, png in images]
    width, height = tiles[0][1].size
    scale = 0.5
    tw, th = int(width * scale), int(height * scale)
    sheet = Image.new("RGB", (tw * 3, (th + 28) * 2), (29, 33, 39))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=18)
    for i, (label, image) in enumerate(tiles):
        x, y = (i % 3) * tw, (i // 3) * (th + 28)
        sheet.paste(image.resize((tw, th), Image.Resampling.LANCZOS), (x, y))
        draw.text((x + tw / 2, y + th + 4), label, fill=(232, 235, 240), font=font, anchor="ma")
    sheet.save(path, optimize=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    with Mosquitto() as broker, sync_playwright() as playwright:
        log = Path(tempfile.mkdtemp(prefix="emomorph-screenshots-")) / "bridge.log"
        bridge = Bridge(broker, log=log)
        bridge.start()
        try:
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            shots: list[tuple[str, bytes]] = []
            for name in ("neutral", *EMOTIONS):
                page = browser.new_page(viewport=FACE_VIEWPORT)
                pose = "" if name == "neutral" else f"{name}:1"
                page.goto(f"{bridge.url}/?hud=0&pose={pose}")
                _wait_drawn(page)
                png = page.screenshot()
                (args.out / f"viewer-{name}.png").write_bytes(png)
                shots.append((name if name == "neutral" else f"{name} 1.0", png))
                page.close()
            _montage(shots, args.out / "viewer-emotions.png")

            page = browser.new_page(viewport=UI_VIEWPORT)
            page.goto(f"{bridge.url}/?agent=demo")
            page.wait_for_function("() => window.emomorph.state === 'live'", timeout=90000)
            _wait_drawn(page)
            bridge.publish_wav("demo", "angry-01", ravdess_wav(RAVDESS, "angry"))
            page.wait_for_function("() => window.emomorph.lastSentence !== null", timeout=60000)
            # Take the frame where the expression is strongest (sampled every 100 ms).
            best, best_score = b"", -1.0
            deadline = time.monotonic() + 6
            while time.monotonic() < deadline:
                score = page.evaluate(
                    "() => Object.values(window.emomorph.influences()).reduce((a, b) => a + b, 0)"
                )
                if score > best_score:
                    best, best_score = page.screenshot(), score
                page.wait_for_timeout(100)
            (args.out / "viewer-ui.png").write_bytes(best)
            browser.close()
        finally:
            bridge.stop()
    for path in sorted(args.out.glob("viewer-*.png")):
        print(path.relative_to(ROOT))  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
