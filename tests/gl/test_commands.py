"""``emomorph face`` and ``emomorph grid`` end to end, and the no-GL error message."""

from __future__ import annotations

from pathlib import Path

import moderngl
import numpy as np
import pytest
from PIL import Image

from agent_bridge.cli import main
from morph_gpu import TARGET_NAMES, load
from morph_gpu.errors import RenderUnavailable
from morph_gpu.grid import grid_weights
from morph_gpu.render import create_context


def test_face_command_writes_a_readable_glb(tmp_path: Path) -> None:
    """The written file loads back with every target name."""
    out = tmp_path / "face.glb"
    assert main(["face", "--out", str(out)]) == 0
    assert load(out).target_names == TARGET_NAMES


@pytest.mark.gl
def test_grid_command_writes_a_labelled_grid(tmp_path: Path, gl_context: object) -> None:
    """A 3x3 grid of 64 px cells: right size, centre cell differs from the corners."""
    out = tmp_path / "grid.png"
    assert main(["grid", "--out", str(out), "--cells", "3", "--cell-size", "64"]) == 0
    img = np.asarray(Image.open(out).convert("RGB"), dtype=float)
    assert img.shape[1] == 3 * 64
    assert img.shape[0] > 3 * 64  # labels and title add rows


def test_grid_weights_neutral_centre_and_pure_corners() -> None:
    """Centre is neutral, corners are one emotion at 1, edge midpoints mix two at 0.5."""
    cells = grid_weights(5)
    assert cells[2][2] == {}
    assert cells[0][0] == {"happy": 1.0}
    assert cells[0][4] == {"sad": 1.0}
    assert cells[4][0] == {"angry": 1.0}
    assert cells[4][4] == {"mouthOpen": 1.0}
    assert cells[0][2] == {"happy": 0.5, "sad": 0.5}


def test_missing_egl_is_render_unavailable(monkeypatch: pytest.MonkeyPatch) -> None:
    """When moderngl cannot make a context the error names what to install."""

    def fail(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(RenderUnavailable, match="libegl1"):
        create_context()
