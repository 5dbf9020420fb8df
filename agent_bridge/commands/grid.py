"""``emomorph grid --out GRID.png``: the paper's Figure 2, a grid of faces across emotions."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "grid"
HELP = "render a labelled grid of faces: neutral centre, happy/sad/angry/mouth-open corners"
ORDER = 62


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("--out", type=Path, required=True, help="output PNG path")
    parser.add_argument("--cells", type=int, default=5, help="cells per side, odd (default 5)")
    parser.add_argument("--cell-size", type=int, default=224, help="pixels per cell")
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help="a .glb/.gltf face with happy, sad, angry, mouthOpen targets",
    )


def run(args: argparse.Namespace) -> int:
    """Render and save the grid; 1 with a message when GL or the model is unusable."""
    from morph_gpu import default_face, load
    from morph_gpu.errors import MorphError
    from morph_gpu.grid import render_grid

    if args.cells < 1 or args.cells % 2 == 0 or not 32 <= args.cell_size <= 1024:
        return 2
    try:
        model = load(args.model) if args.model else default_face()
        image = render_grid(model, cells=args.cells, cell_size=args.cell_size)
    except MorphError:
        return 1
    image.save(args.out, optimize=True)
    return 0
