"""Writes the viewer's lip-sync screenshots of docs/LIPSYNC.md and docs/VIEWER.md into docs/images/.

Real pieces: a Mosquitto broker, ``emomorph serve``, Debian's Chromium on SwiftShader, the
Ready Player Me-style test avatar of tests/browser/avatars/ (viseme_* targets) and the default
face, both under the ``oculus`` profile, and the demo clip of actor 1 ("Kids are talking by the
door"). For each moment the clip is published (again, until a drawn frame meets it); the page is
paused (``emomorph.pause()``) when the lips shut for "by", open on "talking" (the test head) or
round for "door" (the default face), and screenshotted.
Writes ``lipsync-viewer.png`` (the four frames, labelled with the influences read from the
mesh when it was paused).

    .venv/bin/python dev-tools/lipsync_screenshots.py [--out docs/images]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

import soundfile
from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent_bridge.testing import Mosquitto  # noqa: E402
from tests.browser.harness import CHROMIUM, CHROMIUM_ARGS, Bridge  # noqa: E402

AVATARS = ROOT / "tests" / "browser" / "avatars"
CLIP = ROOT / "agent_bridge" / "demo_clips" / "03-01-03-02-01-01-01.flac"
VIEWPORT = {"width": 420, "height": 420}
#: Pauses the face at the first drawn frame that meets a condition on (face time, influences).
FREEZE = """([utterance, lo, hi, names, above]) => {
    const e = window.emomorph;
    const sync = e.sync();
    if (sync.utterance !== utterance || sync.face === null) return false;
    if (sync.face < lo || sync.face > hi) return false;
    const w = e.influences();
    const value = names.reduce((sum, name) => sum + (w[name] ?? 0), 0);
    (window.__trace = window.__trace ?? []).push([sync.face, value]);
    if (value <= above) return false;
    e.pause();
    return {face: sync.face, w};
}"""
#: (label, names whose influences sum past a threshold, face-time window in seconds).
BY = ("'by': lips shut", ["viseme_PP"], 0.5, (1.8, 2.1))
TALKING = ("'talking': open", ["viseme_aa"], 0.5, (1.5, 1.8))
DOOR = ("'door': rounded", ["viseme_RR", "viseme_O", "viseme_U"], 0.6, (2.3, 2.8))
#: The test head has no viseme_RR (its nine visemes are jaw drops and corner moves), and "door"
#: is mostly RR here, so it is shown open on "talking" instead.
FACES = (("RPM-style test head", "/test-models/rpm_meshopt.glb", (TALKING, BY)),)
#: The default face draws one or two frames a second on SwiftShader (34,000 vertices, 74
#: targets), too few to land on a 50 ms closure live: it is shown posed (``?pose=``) with the
#: oculus rig's weights at the engine's "by" closure and "door" rounding instead.
POSED = (
    ("'by': lips shut", ("viseme_PP",)),
    ("'door': rounded", ("viseme_RR", "viseme_O", "viseme_U")),
)


def _posed_weights() -> list[tuple[str, float, dict[str, float]]]:
    """(label, time, oculus weights on the default face) at the closure of "by" (the strongest
    viseme_PP in the sentence's second half) and the rounding of "door" (RR + O + U in its
    last 30 %), as the bridge's engine animates the demo clip."""
    import predictor
    from agent_bridge.analysis.backend import ShippedPredictor
    from agent_bridge.animation import Engine, retarget
    from morph_gpu import default_face

    analysis = predictor.predict(
        ShippedPredictor().extract_audio(CLIP.read_bytes(), name=CLIP.name),
        agent="a",
        utterance="u",
    )
    engine = Engine()
    engine.feed(analysis, 0.0)
    rig = retarget("oculus", default_face().target_names).rig
    s = analysis.sentences[-1]
    out = []
    for (label, names), lo in zip(POSED, (0.5, 0.7), strict=True):
        start = s.start + lo * (s.end - s.start)
        times = [start + i / 100 for i in range(round((s.end - start) * 100))]
        t = max(times, key=lambda t: sum(engine.channels_at(t)[n] for n in names))
        weights = dict(zip(rig.targets, rig.weights(engine.channels_at(t)).tolist(), strict=True))
        out.append((label, t, weights))
    return out


def _wav() -> bytes:
    samples, rate = soundfile.read(CLIP, dtype="int16")
    out = io.BytesIO()
    soundfile.write(out, samples, rate, format="WAV", subtype="PCM_16")
    return out.getvalue()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    wav = _wav()
    tiles: list[tuple[str, bytes]] = []
    with Mosquitto() as broker, sync_playwright() as playwright:
        bridge = Bridge(broker, log=Path(tempfile.mkdtemp(prefix="emomorph-lips-")) / "b.log")
        bridge.start()
        try:
            bridge.warm_face()
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            for f, (face_label, model, moments) in enumerate(FACES):
                page = browser.new_page(viewport=VIEWPORT)

                def serve(route: object) -> None:
                    name = urlsplit(route.request.url).path.rsplit("/", 1)[-1]  # type: ignore[attr-defined]
                    route.fulfill(
                        body=(AVATARS / name).read_bytes(), content_type="model/gltf-binary"
                    )  # type: ignore[attr-defined]

                page.route(lambda url: urlsplit(url).path.startswith("/test-models/"), serve)
                agent = f"lips{f}"
                page.goto(f"{bridge.url}/?hud=0&agent={agent}&model={model}&profile=oculus")
                page.wait_for_function("() => window.emomorph.state === 'live'", timeout=180000)
                for m, (label, names, above, (lo, hi)) in enumerate(moments):
                    page.evaluate("window.emomorph.pause(false)")
                    utterance = f"{agent}-{m}"
                    for attempt in range(4):
                        bridge.publish_wav(agent, f"{utterance}-{attempt}", wav)
                        try:
                            handle = page.wait_for_function(
                                FREEZE,
                                arg=[f"{utterance}-{attempt}", lo, hi, names, above],
                                timeout=15000,
                                polling="raf",
                            )
                        except Exception:
                            trace = page.evaluate("window.__trace ?? []")
                            page.evaluate("window.__trace = []")
                            drawn = " ".join(f"{t:.2f}:{v:.2f}" for t, v in trace)
                            print(f"{face_label}, {label}: missed; drawn {drawn}", file=sys.stderr)  # noqa: T201
                            continue
                        found = handle.json_value()
                        break
                    else:
                        raise RuntimeError(f"{face_label}: never drew {label}")
                    page.wait_for_function("() => window.emomorph.drawn", timeout=30000)
                    w = found["w"]
                    values = ", ".join(f"{n[7:]} {w.get(n, 0):.2f}" for n in names)
                    text = f"{face_label}, {label} ({found['face']:.2f} s: {values})"
                    tiles.append((text, page.screenshot()))
                page.close()
            for label, t, weights in _posed_weights():
                page = browser.new_page(viewport=VIEWPORT)
                pose = ",".join(f"{n}:{w:.3f}" for n, w in weights.items() if w > 0.005)
                page.goto(f"{bridge.url}/?hud=0&pose={pose}")
                page.wait_for_function(
                    "() => window.emomorph.ready && window.emomorph.drawn", timeout=180000
                )
                page.wait_for_timeout(1500)
                w = page.evaluate("window.emomorph.influences()")
                names = [
                    n
                    for n in ("viseme_PP", "viseme_RR", "viseme_O", "viseme_U")
                    if w.get(n, 0) > 0.05
                ]
                values = ", ".join(f"{n[7:]} {w[n]:.2f}" for n in names)
                text = f"default face (posed), {label} ({t:.2f} s: {values})"
                tiles.append((text, page.screenshot()))
                page.close()
            browser.close()
        finally:
            bridge.stop()
    images = [(label, Image.open(io.BytesIO(png)).convert("RGB")) for label, png in tiles]
    w, h = images[0][1].size
    label_h = 24
    sheet = Image.new("RGB", (w * 2, (h + label_h) * 2), (34, 36, 42))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=13)
    for i, (label, image) in enumerate(images):
        x, y = (i % 2) * w, (i // 2) * (h + label_h)
        sheet.paste(image, (x, y))
        draw.text((x + w / 2, y + h + 5), label, fill=(232, 235, 240), font=font, anchor="ma")
    path = args.out / "lipsync-viewer.png"
    sheet.save(path, optimize=True)
    print(path)  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
