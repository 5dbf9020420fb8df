"""Writes the living-face contact sheets of docs/images/: blinks, gaze and head turns, rendered.

Real pieces: the animation engine with every layer (seeded as the bridge seeds agent ``demo``),
the predictor on a RAVDESS clip shipped with the demo (``agent_bridge/demo_clips``), and
morph_gpu's renderer on EGL, turning the head and eyes by each frame's pose as ``emomorph
render`` and the MJPEG stream do. The default face, driven through the ``arkit`` profile (its
lids by eyeBlink*, its eyeballs turned by ``pose.eyes``; the ``emotion`` profile has no lid
shapes). The ARKit test avatar's features are painted in its texture, which morph_gpu does not
draw; dev-tools/living_viewer_sheets.py shows it in the browser viewer.

For each of "rest" (nothing said, 20 s) and "talking" (the clip, from t = 1 s),
one sheet of 16 frames, each labelled with its time, the lid value (0 open, 1 closed) and the
head's and eyes' yaw and pitch (degrees; yaw to the face's left, head pitch down, eye pitch up):

* the first row: eight consecutive 30 fps frames through the window's first blink;
* the second row: the eight frames of the window (on a 30 fps grid) farthest apart in head and
  eye angles, in time order: where the turns are easiest to see.

    .venv/bin/python dev-tools/living_sheets.py [--out docs/images] [--size 176]

Writes ``living-default-{rest,talking}.png``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import predictor  # noqa: E402
from agent_bridge.animation import Engine, agent_seed, load_profile, retarget  # noqa: E402
from agent_bridge.animation.layers import EyesLayer  # noqa: E402
from agent_bridge.outputs.pose import rotate  # noqa: E402
from morph_gpu import default_face  # noqa: E402
from morph_gpu.pose import gaze_once  # noqa: E402
from morph_gpu.render import Renderer  # noqa: E402

CLIP = ROOT / "agent_bridge" / "demo_clips" / "03-01-03-02-01-01-01.flac"  # happy, strong
FPS = 30.0
SPEECH_AT = 1.0
REST_WINDOW = (0.0, 20.0)


def _angles(pose: object) -> tuple[float, float]:
    """Head yaw (to the face's left) and pitch (down), degrees, from ``pose.head``."""
    head = getattr(pose, "head", None)
    if head is None:
        return 0.0, 0.0
    fx, fy, fz = rotate(head, (0.0, 0.0, 1.0))
    return math.degrees(math.atan2(fx, fz)), math.degrees(math.asin(max(-1.0, min(1.0, -fy))))


def _gaze(pose: object) -> tuple[float, float]:
    eyes = getattr(pose, "eyes", None)
    if eyes is None:
        return 0.0, 0.0
    fx, fy, fz = rotate(eyes, (0.0, 0.0, 1.0))
    return math.degrees(math.atan2(fx, fz)), math.degrees(math.asin(max(-1.0, min(1.0, fy))))


def _times(engine: Engine, window: tuple[float, float]) -> list[float]:
    eyes = next(layer for layer in engine.layers if isinstance(layer, EyesLayer))
    lo, hi = window
    engine.channels_at(lo)  # lays the timeline out (the blinks are the agent's from then on)
    grid = np.arange(lo, hi, 1.0 / FPS)
    lids = np.array([eyes.blink_at(float(t)) for t in grid])
    closed = np.flatnonzero(lids > 0.9)
    peak = int(closed[0]) if closed.size else int(np.argmax(lids))
    first = min(max(0, peak - 3), len(grid) - 8)
    blink = [float(grid[first + i]) for i in range(8)]
    # The largest head turns and gaze shifts: frames far from each other in pose.
    poses = [engine.channels_at(float(t)).pose for t in grid]
    motion = np.array([[*_angles(p), *_gaze(p)] for p in poses])
    picked: list[int] = []
    for _ in range(8):
        if not picked:
            i = int(np.argmax(np.abs(motion[:, :2]).sum(axis=1)))
        else:
            dist = np.min(
                np.linalg.norm(motion[:, None, :] - motion[picked][None, :, :], axis=2), axis=1
            )
            i = int(np.argmax(dist))
        picked.append(i)
    extremes = [float(grid[i]) for i in sorted(picked)]
    return blink + extremes


def _sheet(
    *,
    renderer: Renderer,
    engine: Engine,
    slots: np.ndarray,
    rig: object,
    count: int,
    times: list[float],
    title: str,
    path: Path,
) -> None:
    eyes = next(layer for layer in engine.layers if isinstance(layer, EyesLayer))
    size = renderer.width
    label_h, title_h = 30, 26
    rows = [times[:8], times[8:16]]
    sheet = Image.new("RGB", (8 * size, title_h + len(rows) * (size + label_h)), (24, 26, 32))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=12)
    draw.text((6, 6), title, fill=(232, 235, 240), font=ImageFont.load_default(size=15))
    weights = np.zeros(count, np.float32)
    for r, row in enumerate(rows):
        for c, t in enumerate(row):
            channels = engine.channels_at(t)
            weights[:] = 0.0
            weights[slots] = rig.weights(channels)  # type: ignore[attr-defined]
            pose = channels.pose
            image = renderer.render(gaze_once(renderer.pose_rig, weights, pose), pose)
            x, y = c * size, title_h + r * (size + label_h)
            sheet.paste(Image.fromarray(image[..., :3]), (x, y))
            yaw, pitch = _angles(pose)
            gyaw, gpitch = _gaze(pose)
            lid = eyes.blink_at(t)
            text = f"t {t:5.2f}  lid {lid:.2f}\nhead {yaw:+.1f} {pitch:+.1f}"
            text += f"  eyes {gyaw:+.0f} {gpitch:+.0f}"
            draw.text((x + 4, y + size + 2), text, fill=(200, 205, 215), font=font)
    sheet.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    parser.add_argument("--size", type=int, default=176, help="side of one frame, pixels")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    extraction = predictor.extract_audio(CLIP.read_bytes(), name=CLIP.name)
    analysis = predictor.predict(extraction, agent="demo", utterance="living")
    face = default_face()
    fitted = retarget(load_profile("arkit"), face.target_names)
    index = {n: i for i, n in enumerate(face.target_names)}
    slots = np.array([index[n] for n in fitted.rig.targets], np.int64)
    speech = f"{SPEECH_AT:g}-{SPEECH_AT + float(analysis.duration):.1f} s"
    with Renderer(face, args.size, args.size, antialias="fxaa") as renderer:
        for scene in ("rest", "talking"):
            engine = Engine(seed=agent_seed("demo"))
            if scene == "talking":
                engine.feed(analysis, SPEECH_AT)
                window = (SPEECH_AT, SPEECH_AT + float(analysis.duration) + 1.0)
                what = f"talking (RAVDESS {CLIP.stem}, happy, speech {speech})"
            else:
                window, what = REST_WINDOW, "at rest (20 s)"
            path = args.out / f"living-default-{scene}.png"
            _sheet(
                renderer=renderer,
                engine=engine,
                slots=slots,
                rig=fitted.rig,
                count=len(face.target_names),
                times=_times(engine, window),
                title=f"default face (morph_gpu), {what}: row 1 a blink at 30 fps; "
                "row 2 the widest head and eye turns",
                path=path,
            )
            sys.stdout.write(f"wrote {path} ({path.stat().st_size // 1024} kB)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
