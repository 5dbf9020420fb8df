"""The paper's Figure 2: a grid of faces across emotion axes, neutral in the centre.

Each cell sits at (x, y) in [-1, 1]^2; the four corners carry one emotion each. A corner's weight
is ``max(0, (x * cx + y * cy) / 2)`` for corner (cx, cy): 1 at its own corner, 0 at the centre
and at the two neighbouring corners, and half-and-half mixes halfway along the edges, so the
cells between show combinations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from morph_gpu.model import MorphModel

#: Corner emotions as (name, cx, cy); y = +1 is the top row.
CORNERS: tuple[tuple[str, int, int], ...] = (
    ("happy", -1, 1),
    ("sad", 1, 1),
    ("angry", -1, -1),
    ("mouthOpen", 1, -1),
)


def grid_weights(cells: int) -> list[list[dict[str, float]]]:
    """Name -> weight for each cell, rows top to bottom (``cells`` odd, so one is the centre)."""
    axis = np.linspace(-1.0, 1.0, cells)
    rows = []
    for y in axis[::-1]:
        row = []
        for x in axis:
            weights = {}
            for name, cx, cy in CORNERS:
                w = max(0.0, (x * cx + y * cy) / 2.0)
                if w > 1e-9:
                    weights[name] = round(float(w), 3)
            row.append(weights)
        rows.append(row)
    return rows


def _label(weights: dict[str, float]) -> str:
    if not weights:
        return "neutral"
    return " + ".join(
        name if w >= 0.999 else f"{w:.2g} {name}" for name, w in sorted(weights.items())
    )


def render_grid(
    model: MorphModel, *, cells: int = 5, cell_size: int = 224, context: Any | None = None
) -> Any:
    """Render the grid as a labelled Pillow image.

    Args:
        model: a face with targets named happy, sad, angry and mouthOpen.
        cells: cells per side (odd).
        cell_size: pixels per cell.
        context: a moderngl context to share, or None to create one.

    Returns:
        A ``PIL.Image.Image`` (RGB).
    """
    from PIL import Image, ImageDraw, ImageFont

    from morph_gpu.render import Renderer

    label_h = max(16, cell_size // 10)
    title_h = label_h * 2
    sheet = Image.new(
        "RGB", (cells * cell_size, cells * (cell_size + label_h) + title_h), (34, 36, 42)
    )
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=max(10, label_h - 5))
    title = ImageFont.load_default(size=max(12, label_h))
    draw.text(
        (8, 4),
        "emomorph: emotion morph targets, neutral in the centre",
        fill=(230, 230, 230),
        font=title,
    )
    # A still for print: MSAA whatever the rasteriser (a few cells; cost does not matter here).
    with Renderer(
        model, cell_size, cell_size, antialias="msaa", samples=4, context=context
    ) as renderer:
        for r, row in enumerate(grid_weights(cells)):
            for c, weights in enumerate(row):
                img: npt.NDArray[np.uint8] = renderer.render(renderer.weights_by_name(weights))
                x0, y0 = c * cell_size, title_h + r * (cell_size + label_h)
                sheet.paste(Image.fromarray(img[..., :3], "RGB"), (x0, y0))
                text = _label(weights)
                width = draw.textlength(text, font=font)
                draw.text(
                    (x0 + (cell_size - width) / 2, y0 + cell_size + 1),
                    text,
                    fill=(220, 220, 220),
                    font=font,
                )
    return sheet
