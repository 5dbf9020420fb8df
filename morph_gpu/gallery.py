"""``python -m morph_gpu.gallery DIR``: the documentation's renders of the default face.

Writes ``grid.png`` (the paper's Figure 2), ``emotions.png`` and ``emotion_<name>.png`` (each
emotion target at weight 1), ``arkit.png`` and ``vrm.png`` (every ARKit target and VRM preset
at weight 1), ``mouth.png`` (the mouth shapes visemes drive and the Oculus viseme targets),
``eyes.png`` (lids and gaze), ``pose.png`` (head and eye turns through the renderer's pose), as
palette PNGs so each stays small. ``--compare OLD.glb`` also writes ``compare.png``: that face
above the default one at the same weights and views.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from morph_gpu.face import ARKIT_TARGETS, EMOTION_TARGETS, VRM_TARGETS, default_face
from morph_gpu.grid import render_grid
from morph_gpu.model import MorphModel
from morph_gpu.pose import quat_about
from morph_gpu.render import Camera, Renderer, create_context
from schemas.channels import Pose

#: A labelled frame: weights by target name and a pose (None: rest).
Shot = tuple[str, dict[str, float], Pose | None]

#: ARKit's mouth shapes one at a time (mouthClose with the jaw it closes against), then the
#: Oculus viseme targets (whole mouth poses, labelled with an example word), and a smile while
#: talking.
MOUTH_SHOTS: list[Shot] = [
    ("rest", {}, None),
    *[
        (name, {name: 1.0}, None)
        for name in (
            "jawOpen", "mouthFunnel", "mouthPucker", "mouthStretchLeft", "mouthStretchRight",
            "mouthPressLeft", "mouthPressRight", "mouthRollLower", "mouthRollUpper",
            "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight",
            "mouthSmileLeft", "mouthSmileRight",
        )
    ],
    ("jawOpen .5 + mouthClose .5", {"jawOpen": 0.5, "mouthClose": 0.5}, None),
    *[
        (f"{name[7:]}: {word}", {name: 1.0}, None)
        for name, word in (
            ("viseme_PP", "'by'"), ("viseme_FF", "'for'"), ("viseme_TH", "'the'"),
            ("viseme_DD", "'door'"), ("viseme_kk", "'kids'"), ("viseme_CH", "'chair'"),
            ("viseme_SS", "'sitting'"), ("viseme_nn", "'no'"), ("viseme_RR", "'red'"),
            ("viseme_aa", "'talking'"), ("viseme_E", "'bed'"), ("viseme_I", "'kids'"),
            ("viseme_O", "'door'"), ("viseme_U", "'you'"),
        )
    ],
    (
        "smile while talking",
        {"viseme_E": 0.6, "mouthSmileLeft": 0.7, "mouthSmileRight": 0.7},
        None,
    ),
]  # fmt: skip

EYE_SHOTS: list[Shot] = [
    ("rest", {}, None),
    ("eyeBlinkLeft .5", {"eyeBlinkLeft": 0.5}, None),
    ("blink", {"blink": 1.0}, None),
    ("eyeWide", {"eyeWideLeft": 1.0, "eyeWideRight": 1.0}, None),
    ("eyeSquint", {"eyeSquintLeft": 1.0, "eyeSquintRight": 1.0}, None),
    ("lookUp", {"lookUp": 1.0}, None),
    ("lookDown", {"lookDown": 1.0}, None),
    ("lookLeft (its left)", {"lookLeft": 1.0}, None),
    ("lookRight", {"lookRight": 1.0}, None),
    ("pose.eyes 15 deg left", {}, Pose(eyes=quat_about((0, 1, 0), 15.0))),
]

POSE_SHOTS: list[Shot] = [
    ("rest", {}, None),
    ("head 15 deg to its left", {}, Pose(head=quat_about((0, 1, 0), 15.0))),
    ("head 15 deg to its right", {}, Pose(head=quat_about((0, 1, 0), -15.0))),
    ("head down 12 deg", {}, Pose(head=quat_about((1, 0, 0), 12.0))),
    ("head up 12 deg", {}, Pose(head=quat_about((1, 0, 0), -12.0))),
    ("head tilt 10 deg", {}, Pose(head=quat_about((0, 0, 1), 10.0))),
    (
        "sad: head down, eyes down",
        {"sad": 1.0},
        Pose(head=quat_about((1, 0, 0), 10.0), eyes=quat_about((1, 0, 0), 12.0)),
    ),
    (
        "happy: tilt, glance",
        {"happy": 1.0},
        Pose(head=quat_about((0.3, 0.4, 1.0), 9.0), eyes=quat_about((0, 1, 0), -14.0)),
    ),
]


def _small_png(image: Any, path: Path) -> None:
    image.convert("RGB").quantize(colors=256, dither=0).save(path, optimize=True)


def _sheet(renderer: Renderer, names: list[str], columns: int) -> Any:
    shots: list[Shot] = [(n, {} if n == "neutral" else {n: 1.0}, None) for n in names]
    return _shot_sheet(renderer, shots, columns)


def _shot_sheet(renderer: Renderer, shots: list[Shot], columns: int, label_px: int = 0) -> Any:
    """Frames in a grid, each labelled under it."""
    from PIL import Image, ImageDraw, ImageFont

    size, height = renderer.width, renderer.height
    label = label_px or max(14, size // 9)
    rows = -(-len(shots) // columns)
    sheet = Image.new("RGB", (columns * size, rows * (height + label)), (34, 36, 42))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=label - 4)
    for i, (name, weights, pose) in enumerate(shots):
        frame = renderer.render(renderer.weights_by_name(weights), pose)
        img = Image.fromarray(frame[..., :3], "RGB")
        x, y = (i % columns) * size, (i // columns) * (height + label)
        sheet.paste(img, (x, y))
        width = draw.textlength(name, font=font)
        draw.text((x + (size - width) / 2, y + height + 1), name, fill=(220, 220, 220), font=font)
    return sheet


def _close_up(model: MorphModel, centre: tuple[float, float, float], share: float) -> Camera:
    """The default framing moved to `centre` and `share` as far away (a close-up)."""
    base = Camera.framing(model)
    return Camera(centre, base.distance * share, yaw=12.0, pitch=2.0)


def _eye_level(model: MorphModel, centre: tuple[float, float, float], share: float) -> Camera:
    """A close-up from straight ahead (both eyes alike)."""
    base = Camera.framing(model)
    return Camera(centre, base.distance * share, yaw=0.0, pitch=0.0)


def compare_sheet(old: MorphModel, new: MorphModel, context: Any, size: int = 200) -> Any:
    """Two rows, `old` above `new`: neutral, the five emotions at weight 1, a 3/4 view talking
    (mouthOpen) and the profile, each face framed by its own Camera.framing."""
    from PIL import Image

    shots: list[tuple[str, dict[str, float], float]] = [
        ("neutral", {}, 0.0),
        *[(e, {e: 1.0}, 0.0) for e in ("happy", "sad", "angry", "afraid", "surprised")],
        ("mouthOpen, 3/4", {"mouthOpen": 1.0}, 35.0),
        ("profile", {}, 90.0),
    ]
    rows = []
    for model in (old, new):
        base = Camera.framing(model)
        tiles = []
        for name, weights, yaw in shots:
            cam = Camera(base.target, base.distance, yaw=yaw, pitch=base.pitch)
            with Renderer(model, size, size, antialias="msaa", camera=cam, context=context) as r:
                shot: Shot = (name, weights, None)
                tiles.append(_shot_sheet(r, [shot], 1, label_px=20))
        row = Image.new("RGB", (size * len(tiles), tiles[0].height))
        for i, tile in enumerate(tiles):
            row.paste(tile, (i * size, 0))
        rows.append(row)
    sheet = Image.new("RGB", (rows[0].width, rows[0].height * 2))
    sheet.paste(rows[0], (0, 0))
    sheet.paste(rows[1], (0, rows[0].height))
    return sheet


def write_gallery(folder: Path, compare_with: Path | None = None) -> list[Path]:
    """Render every documentation image into `folder` (and ``compare.png`` against the face in
    `compare_with`); returns the written paths."""
    from PIL import Image

    from morph_gpu.gltf import load

    folder.mkdir(parents=True, exist_ok=True)
    model = default_face()
    ctx = create_context()
    written = []
    try:
        path = folder / "grid.png"
        _small_png(render_grid(model, cells=5, cell_size=160, context=ctx), path)
        written.append(path)
        # Stills for the docs: MSAA whatever the rasteriser.
        with Renderer(model, 224, 224, antialias="msaa", context=ctx) as renderer:
            path = folder / "emotions.png"
            _small_png(_sheet(renderer, ["neutral", *EMOTION_TARGETS, "eyeBlinkLeft"], 4), path)
            written.append(path)
            for name in EMOTION_TARGETS:
                img = renderer.render(renderer.weights_by_name({name: 1.0}))
                path = folder / f"emotion_{name}.png"
                _small_png(Image.fromarray(img[..., :3], "RGB"), path)
                written.append(path)
        with Renderer(model, 144, 144, antialias="msaa", context=ctx) as renderer:
            path = folder / "arkit.png"
            _small_png(_sheet(renderer, list(ARKIT_TARGETS), 7), path)
            written.append(path)
            path = folder / "vrm.png"
            _small_png(_sheet(renderer, list(VRM_TARGETS), 6), path)
            written.append(path)
        mouth = _close_up(model, (0.0, -0.052, 0.08), 0.42)
        with Renderer(model, 176, 176, antialias="msaa", camera=mouth, context=ctx) as renderer:
            path = folder / "mouth.png"
            _small_png(_shot_sheet(renderer, MOUTH_SHOTS, 6, label_px=18), path)
            written.append(path)
        eyes = _eye_level(model, (0.0, 0.016, 0.07), 0.26)
        with Renderer(model, 240, 120, antialias="msaa", camera=eyes, context=ctx) as renderer:
            path = folder / "eyes.png"
            _small_png(_shot_sheet(renderer, EYE_SHOTS, 5, label_px=18), path)
            written.append(path)
        with Renderer(model, 200, 200, antialias="msaa", context=ctx) as renderer:
            path = folder / "pose.png"
            _small_png(_shot_sheet(renderer, POSE_SHOTS, 4, label_px=18), path)
            written.append(path)
        if compare_with is not None:
            path = folder / "compare.png"
            _small_png(compare_sheet(load(compare_with), model, ctx), path)
            written.append(path)
    finally:
        ctx.release()
    return written


if __name__ == "__main__":
    args = sys.argv[1:]
    old = Path(args[args.index("--compare") + 1]) if "--compare" in args else None
    out = next((a for a in args if a != "--compare" and Path(a) != old), "docs/images")
    for p in write_gallery(Path(out), old):
        print(f"{p} {p.stat().st_size // 1024} KiB")  # noqa: T201 - script output
