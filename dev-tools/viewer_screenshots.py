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
import os
import sys
import tempfile
from pathlib import Path

from PIL import Image, ImageChops, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent_bridge.testing import Mosquitto  # noqa: E402
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge, ravdess_wav  # noqa: E402

RAVDESS = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"
#: Pauses the face once an emotion target passes 0.3; true once paused.
FREEZE_WHEN_EXPRESSIVE = """() => {
    const moved = ["happy", "sad", "angry", "afraid", "surprised"]
        .some((name) => (window.emomorph.influences()[name] ?? 0) > 0.3);
    if (moved) window.emomorph.pause();
    return moved;
}"""
EMOTIONS = ("happy", "sad", "angry", "afraid", "surprised")
FACE_VIEWPORT = {"width": 640, "height": 640}
UI_VIEWPORT = {"width": 1280, "height": 720}


def _wait_drawn(page: object) -> None:
    page.wait_for_function(  # type: ignore[attr-defined]
        "() => window.emomorph && window.emomorph.ready && window.emomorph.drawn", timeout=90000
    )
    page.wait_for_timeout(300)  # type: ignore[attr-defined]


def _montage(images: list[tuple[str, bytes]], path: Path) -> None:
    """The faces side by side, three to a row, cropped to where any of them differs from the
    background, with a label under each."""
    tiles = [(label, Image.open(io.BytesIO(png)).convert("RGB")) for label, png in images]
    background = tiles[0][1].getpixel((0, 0))
    box = None
    for _, image in tiles:
        diff = ImageChops.difference(image, Image.new("RGB", image.size, background))
        found = diff.convert("L").point(lambda v: 255 if v > 8 else 0).getbbox()
        if found is not None:
            box = (
                found
                if box is None
                else (
                    min(box[0], found[0]),
                    min(box[1], found[1]),
                    max(box[2], found[2]),
                    max(box[3], found[3]),
                )
            )
    width, height = tiles[0][1].size
    left, top, right, bottom = box or (0, 0, width, height)
    margin = 16
    box = (
        max(left - margin, 0),
        max(top - margin, 0),
        min(right + margin, width),
        min(bottom + margin, height),
    )
    tw, th = box[2] - box[0], box[3] - box[1]
    label_h = 30
    sheet = Image.new("RGB", (tw * 3, (th + label_h) * 2), background)
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=20)
    for i, (label, image) in enumerate(tiles):
        x, y = (i % 3) * tw, (i // 3) * (th + label_h)
        sheet.paste(image.crop(box), (x, y))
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
        bridge.warm_face()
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
            # Hold the face at the first frame where an expression shows, then take the picture
            # (a screenshot takes longer on SwiftShader than the expression lasts).
            page.wait_for_function(FREEZE_WHEN_EXPRESSIVE, timeout=60000, polling="raf")
            _wait_drawn(page)
            best = page.screenshot()
            (args.out / "viewer-ui.png").write_bytes(best)
            browser.close()
        finally:
            bridge.stop()
    for path in sorted(args.out.glob("viewer-*.png")):
        print(path)  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
