"""Writes the avatar-source images of docs/VIEWER.md into docs/images/.

Real pieces: a Mosquitto broker, ``emomorph serve``, Debian's Chromium on SwiftShader, and the
test avatars of tests/browser/avatars/ (served by playwright's request routing). Writes

* ``avatar-{name}.png``: each avatar framed on its face with an expression held (``?pose=``);
* ``avatar-{name}-body.png``: the full bodies (``?frame=body``), arms lowered from the T-pose;
* ``avatar-sources.png``: the face images side by side, labelled;
* ``avatar-vrm-live.png``: the VRM 1.0 avatar with the overlay while a real RAVDESS clip (strong
  anger, actor 1) plays through the bridge (needs ../shared/data or EMOMORPH_DATA).

    .venv/bin/python dev-tools/avatar_screenshots.py [--out docs/images]
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent_bridge.testing import Mosquitto  # noqa: E402
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge, ravdess_wav  # noqa: E402

RAVDESS = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"
AVATARS = ROOT / "tests" / "browser" / "avatars"
#: (image name, file, label, pose) per avatar kind.
SHOTS = (
    ("vroid-v0", "vroid_v0.vrm", "VRM 0.x (VRoid style): joy", "happy:1"),
    ("vroid-v1", "vroid_v1_meshopt.vrm", "VRM 1.0 + meshopt: surprised", "surprised:1"),
    (
        "rpm-meshopt",
        "rpm_meshopt.glb",
        "RPM style, meshopt: ARKit smile",
        "mouthSmileLeft:1,mouthSmileRight:1,cheekSquintLeft:1,cheekSquintRight:1",
    ),
    ("rpm-draco", "rpm_draco.glb", "RPM style, Draco: viseme_aa", "viseme_aa:1"),
    (
        "rpm-ktx2",
        "rpm_ktx2.glb",
        "KTX2 texture: brows down",
        "browDownLeft:1,browDownRight:1,mouthFrownLeft:1,mouthFrownRight:1",
    ),
    ("rpm-webp", "rpm_webp.glb", "WebP texture: blink", "eyeBlinkLeft:1,eyeBlinkRight:1"),
)
FACE_VIEWPORT = {"width": 480, "height": 480}
BODY_VIEWPORT = {"width": 480, "height": 640}
UI_VIEWPORT = {"width": 1280, "height": 720}
#: Pauses the face once an emotion expression passes 0.3; true once paused.
FREEZE_WHEN_EXPRESSIVE = """() => {
    const moved = ["happy", "sad", "angry", "surprised"]
        .some((name) => (window.emomorph.influences()[name] ?? 0) > 0.3);
    if (moved) window.emomorph.pause();
    return moved;
}"""


def _page(browser: object, viewport: dict[str, int]) -> object:
    page = browser.new_page(viewport=viewport)  # type: ignore[attr-defined]

    def serve(route: object) -> None:
        name = urlsplit(route.request.url).path.rsplit("/", 1)[-1]  # type: ignore[attr-defined]
        route.fulfill(body=(AVATARS / name).read_bytes(), content_type="model/gltf-binary")  # type: ignore[attr-defined]

    page.route(lambda url: urlsplit(url).path.startswith("/test-models/"), serve)  # type: ignore[attr-defined]
    return page


def _wait_drawn(page: object) -> None:
    page.wait_for_function(  # type: ignore[attr-defined]
        "() => window.emomorph && window.emomorph.ready && window.emomorph.drawn", timeout=180000
    )
    page.wait_for_timeout(1800)  # type: ignore[attr-defined]  # spring bones settle


def _montage(tiles: list[tuple[str, bytes]], path: Path, columns: int = 3) -> None:
    images = [(label, Image.open(io.BytesIO(png)).convert("RGB")) for label, png in tiles]
    w, h = images[0][1].size
    label_h = 28
    rows = (len(images) + columns - 1) // columns
    sheet = Image.new("RGB", (w * columns, (h + label_h) * rows), images[0][1].getpixel((0, 0)))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=17)
    for i, (label, image) in enumerate(images):
        x, y = (i % columns) * w, (i // columns) * (h + label_h)
        sheet.paste(image, (x, y))
        draw.text((x + w / 2, y + h + 4), label, fill=(232, 235, 240), font=font, anchor="ma")
    sheet.save(path, optimize=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    parser.add_argument("--only", default="", help="comma-separated image names to redo")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    only = {name for name in args.only.split(",") if name}
    from playwright.sync_api import sync_playwright

    with Mosquitto() as broker, sync_playwright() as playwright:
        bridge = Bridge(broker, log=Path(tempfile.mkdtemp(prefix="emomorph-avatars-")) / "b.log")
        bridge.start()
        try:
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            faces: list[tuple[str, bytes]] = []
            for name, file, label, pose in SHOTS:
                target = args.out / f"avatar-{name}.png"
                if only and name not in only and target.exists():
                    faces.append((label, target.read_bytes()))
                    continue
                page = _page(browser, FACE_VIEWPORT)
                page.goto(f"{bridge.url}/?hud=0&model=/test-models/{file}&pose={pose}")  # type: ignore[attr-defined]
                _wait_drawn(page)
                png = page.screenshot()  # type: ignore[attr-defined]
                target.write_bytes(png)
                faces.append((label, png))
                page.close()  # type: ignore[attr-defined]
            _montage(faces, args.out / "avatar-sources.png")
            for name, file in (
                ("vroid-v1", "vroid_v1_meshopt.vrm"),
                ("rpm-meshopt", "rpm_meshopt.glb"),
            ):
                if only and f"{name}-body" not in only:
                    continue
                page = _page(browser, BODY_VIEWPORT)
                page.goto(f"{bridge.url}/?hud=0&frame=body&model=/test-models/{file}&pose=happy:1")  # type: ignore[attr-defined]
                _wait_drawn(page)
                (args.out / f"avatar-{name}-body.png").write_bytes(page.screenshot())  # type: ignore[attr-defined]
                page.close()  # type: ignore[attr-defined]
            if (not only or "vrm-live" in only) and (RAVDESS / "labels.csv").exists():
                page = _page(browser, UI_VIEWPORT)
                page.goto(f"{bridge.url}/?agent=demo&model=/test-models/vroid_v1_meshopt.vrm")  # type: ignore[attr-defined]
                page.wait_for_function("() => window.emomorph.state === 'live'", timeout=180000)  # type: ignore[attr-defined]
                _wait_drawn(page)
                bridge.publish_wav("demo", "angry-01", ravdess_wav(RAVDESS, "angry"))
                page.wait_for_function(FREEZE_WHEN_EXPRESSIVE, timeout=90000, polling="raf")  # type: ignore[attr-defined]
                _wait_drawn(page)
                (args.out / "avatar-vrm-live.png").write_bytes(page.screenshot())  # type: ignore[attr-defined]
            browser.close()
        finally:
            bridge.stop()
    for path in sorted(args.out.glob("avatar-*.png")):
        print(path)  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
