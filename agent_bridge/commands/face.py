"""``emomorph face --out FACE.glb``: write the default face with its morph targets."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "face"
HELP = "write the default face (glTF binary with ARKit and emotion morph targets)"
ORDER = 60


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("--out", type=Path, required=True, help="output .glb path")


def run(args: argparse.Namespace) -> int:
    """Write the face; print what was written."""
    from morph_gpu import default_face, default_face_glb

    data = default_face_glb()
    args.out.write_bytes(data)
    default_face()
    return 0
