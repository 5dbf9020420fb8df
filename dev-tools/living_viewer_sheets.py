"""Writes the browser viewer's living-face contact sheets into docs/images/.

Real pieces: a Mosquitto broker, ``emomorph serve``, Debian's Chromium on SwiftShader, the Ready
Player Me-style test avatar of tests/browser/avatars/ (ARKit blendshapes, Mixamo-named bones) and
the default face, and a real RAVDESS clip (happy, strong, actor 1; needs ../shared/data or
EMOMORPH_DATA). Both models are driven through the ``arkit`` profile (for the default face that
adds the ARKit lip shapes; its own ``emotion`` profile shapes the mouth with mouthOpen alone).

For each model one sheet of 16 frames of agent ``demo`` as the page shows it, each labelled
with its time since the first frame, the eyeBlinkLeft influence and the head's yaw and pitch
(degrees: the head bone's from ``window.emomorph.bone``, or for a model without one, which turns
whole, its root's from ``window.emomorph.model``):

* the first row at rest: frames at least 0.9 s apart (more where SwiftShader draws slowly), the
  last one caught mid-blink (the page paused while eyeBlinkLeft is above 0.6);
* the second row while talking, frames at least 0.35 s apart: the clip, sent again whenever it
  is nearly over.

The page is paused for each screenshot, so each label is what its picture shows.

    .venv/bin/python dev-tools/living_viewer_sheets.py [--out docs/images]

Writes ``living-viewer-{rpm,default}.png``.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent_bridge.testing import Mosquitto  # noqa: E402
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge, ravdess_wav  # noqa: E402

RAVDESS = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"
AVATARS = ROOT / "tests" / "browser" / "avatars"
VIEWPORT = {"width": 256, "height": 256}
#: About how long the clip lasts, seconds.
CLIP_S = 3.5
MODELS = (
    ("rpm", "&model=/test-models/rpm_meshopt.glb"),
    ("default", "&profile=arkit"),
)
#: Pauses the page while a blink has the lids more than half closed; true once paused.
PAUSE_IN_A_BLINK = """() => {
    const lid = window.emomorph.influences()["eyeBlinkLeft"] ?? 0;
    if (lid > 0.6) window.emomorph.pause();
    return lid > 0.6;
}"""
#: What the page shows now: the left lid and the head bone's rotation.
STATE = """() => {
    const e = window.emomorph;
    const head = e.bone("head");
    const model = e.model();
    // A model without a head bone turns whole: its root's rotation is the head's.
    const turn = head ? head.quaternion : (model.turnsWhole ? model.rootQuaternion : null);
    return {lid: e.influences()["eyeBlinkLeft"] ?? 0, head: turn};
}"""


def _angles(q: list[float] | None) -> str:
    """Yaw (to the face's left) and pitch (down) of a world rotation, degrees."""
    if q is None:
        return "head -"
    x, y, z, w = q
    # The rotated forward axis (0, 0, 1).
    fx = 2 * (x * z + w * y)
    fy = 2 * (y * z - w * x)
    fz = 1 - 2 * (x * x + y * y)
    yaw = math.degrees(math.atan2(fx, fz))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -fy))))
    return f"head {yaw:+.1f} {pitch:+.1f}"


def _page(browser: object) -> object:
    page = browser.new_page(viewport=VIEWPORT)  # type: ignore[attr-defined]

    def serve(route: object) -> None:
        name = urlsplit(route.request.url).path.rsplit("/", 1)[-1]  # type: ignore[attr-defined]
        route.fulfill(body=(AVATARS / name).read_bytes(), content_type="model/gltf-binary")  # type: ignore[attr-defined]

    page.route(lambda url: urlsplit(url).path.startswith("/test-models/"), serve)  # type: ignore[attr-defined]
    return page


def _shot(
    page: object, began: float, *, paused: bool = False, gap_ms: int = 0
) -> tuple[str, bytes]:
    """The face held as it is now (the page paused while the screenshot is taken, so the label
    is what the picture shows), labelled."""
    if not paused:
        page.evaluate("() => window.emomorph.pause()")  # type: ignore[attr-defined]
    at = time.monotonic() - began
    page.wait_for_function("() => window.emomorph.drawn", timeout=60000)  # type: ignore[attr-defined]
    state = page.evaluate(STATE)  # type: ignore[attr-defined]
    png = page.locator("#stage canvas").screenshot()  # type: ignore[attr-defined]
    page.evaluate("() => window.emomorph.pause(false)")  # type: ignore[attr-defined]
    page.wait_for_timeout(gap_ms)  # type: ignore[attr-defined]  # the face moves on meanwhile
    return f"t {at:4.1f} lid {state['lid']:.2f}\n{_angles(state['head'])}", png


def _sheet(title: str, tiles: list[tuple[str, bytes]], path: Path) -> None:
    images = [(label, Image.open(io.BytesIO(png)).convert("RGB")) for label, png in tiles]
    w, h = images[0][1].size
    label_h, title_h, columns = 32, 24, 8
    rows = (len(images) + columns - 1) // columns
    background = images[0][1].getpixel((0, 0))
    sheet = Image.new("RGB", (w * columns, title_h + (h + label_h) * rows), background)
    draw = ImageDraw.Draw(sheet)
    draw.text((6, 4), title, fill=(232, 235, 240), font=ImageFont.load_default(size=15))
    font = ImageFont.load_default(size=12)
    for i, (label, image) in enumerate(images):
        x, y = (i % columns) * w, title_h + (i // columns) * (h + label_h)
        sheet.paste(image, (x, y))
        draw.text((x + 4, y + h + 2), label, fill=(200, 205, 215), font=font)
    sheet.quantize(colors=160, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    wav = ravdess_wav(RAVDESS, "happy")
    from playwright.sync_api import sync_playwright

    with Mosquitto() as broker, sync_playwright() as playwright:
        bridge = Bridge(broker, log=Path(tempfile.mkdtemp(prefix="emomorph-living-")) / "b.log")
        bridge.start()
        bridge.warm_face()
        try:
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            for n, (name, query) in enumerate(MODELS):
                page = _page(browser)
                page.goto(f"{bridge.url}/?hud=0&agent=demo{query}")  # type: ignore[attr-defined]
                page.wait_for_function(  # type: ignore[attr-defined]
                    "() => window.emomorph.ready && window.emomorph.state === 'live'",
                    timeout=180000,
                )
                page.wait_for_timeout(1500)  # type: ignore[attr-defined]
                began = time.monotonic()
                tiles = [_shot(page, began, gap_ms=900) for _ in range(7)]
                page.wait_for_function(PAUSE_IN_A_BLINK, timeout=60000, polling="raf")  # type: ignore[attr-defined]
                tiles.append(_shot(page, began, paused=True))
                # Talking: the clip again whenever the last one is nearly over, so every frame
                # of the row falls in speech however slowly the screenshots come.
                said = 0
                bridge.publish_wav("demo", f"living-{n}-{said}", wav)
                last = time.monotonic()
                page.wait_for_function(  # type: ignore[attr-defined]
                    "() => (window.emomorph.influences()['jawOpen'] ?? 0) > 0.05",
                    timeout=90000,
                    polling="raf",
                )
                for _ in range(8):
                    tiles.append(_shot(page, began, gap_ms=350))
                    if time.monotonic() - last > CLIP_S - 0.8:
                        said += 1
                        bridge.publish_wav("demo", f"living-{n}-{said}", wav)
                        last = time.monotonic()
                title = (
                    f"viewer (Chromium), {name} model, profile arkit: row 1 at rest (last: "
                    "caught in a blink); row 2 talking (RAVDESS happy, actor 1)"
                )
                path = args.out / f"living-viewer-{name}.png"
                _sheet(title, tiles, path)
                sys.stdout.write(f"wrote {path} ({path.stat().st_size // 1024} kB)\n")
                page.close()  # type: ignore[attr-defined]
            browser.close()
        finally:
            bridge.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
