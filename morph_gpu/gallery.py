"""``python -m morph_gpu.gallery DIR``: the documentation's renders of the default face.

Writes ``grid.png`` (the paper's Figure 2), ``emotions.png`` and ``emotion_<name>.png`` (each
emotion target at weight 1), ``arkit.png`` and ``vrm.png`` (every ARKit target and VRM preset
at weight 1), as palette PNGs so each stays small.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from morph_gpu.face import ARKIT_TARGETS, EMOTION_TARGETS, VRM_TARGETS, default_face
from morph_gpu.grid import render_grid
from morph_gpu.render import Renderer, create_context


def _small_png(image: Any, path: Path) -> None:
    image.convert("RGB").quantize(colors=256, dither=0).save(path, optimize=True)


def _sheet(renderer: Renderer, names: list[str], columns: int) -> Any:
    from PIL import Image, ImageDraw, ImageFont

    size = renderer.width
    label = max(14, size // 9)
    rows = -(-len(names) // columns)
    sheet = Image.new("RGB", (columns * size, rows * (size + label)), (34, 36, 42))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=label - 4)
    for i, name in enumerate(names):
        weights = {} if name == "neutral" else {name: 1.0}
        img = Image.fromarray(renderer.render(renderer.weights_by_name(weights))[..., :3], "RGB")
        x, y = (i % columns) * size, (i // columns) * (size + label)
        sheet.paste(img, (x, y))
        width = draw.textlength(name, font=font)
        draw.text((x + (size - width) / 2, y + size + 1), name, fill=(220, 220, 220), font=font)
    return sheet


def write_gallery(folder: Path) -> list[Path]:
    """Render every documentation image into `folder`; returns the written paths."""
    from PIL import Image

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
    finally:
        ctx.release()
    return written


if __name__ == "__main__":
    for p in write_gallery(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/images")):
        print(f"{p} {p.stat().st_size // 1024} KiB")  # noqa: T201 - script output
