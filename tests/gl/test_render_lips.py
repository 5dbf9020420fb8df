"""``emomorph render`` moves the default face's lips with the viseme track: the closure of "by"
shuts them, the vowel after it opens them, the rounding of "door" narrows them (real speech, a
real EGL render)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from PIL import Image

from agent_bridge.cli import main

pytestmark = [pytest.mark.gl]

#: RAVDESS actor 1, happy, strong, "Kids are talking by the door" (shipped as a demo clip).
CLIP = Path(__file__).parents[2] / "agent_bridge/demo_clips/03-01-03-02-01-01-01.flac"
SIZE = 128
#: The mouth in the default framing, as fractions of the frame (x0, y0, x1, y1): found by
#: looking at the frames; the lips stay inside it whatever the jaw does.
MOUTH = (0.36, 0.60, 0.64, 0.80)


def _frame_weights() -> tuple[list[dict[str, float]], float, float]:
    """The oculus rig's weights on the default face per 30 fps frame, as ``emomorph render``
    computes them (same engine, seed and settings), and the sentence's start and end."""
    import predictor
    from agent_bridge.analysis.backend import ShippedPredictor
    from agent_bridge.animation import Engine, EngineConfig, retarget
    from morph_gpu import default_face

    extraction = ShippedPredictor().extract_audio(CLIP.read_bytes(), name=CLIP.name)
    analysis = predictor.predict(extraction, agent="render", utterance=CLIP.stem)
    engine = Engine(EngineConfig(), seed=0)
    engine.feed(analysis, 0.0)
    rig = retarget("oculus", default_face().target_names).rig
    frames = [
        dict(zip(rig.targets, rig.weights(engine.channels_at(i / 30)).tolist(), strict=True))
        for i in range(round(analysis.duration * 30))
    ]
    sentence = analysis.sentences[-1]
    return frames, float(sentence.start), float(sentence.end)


def _mouth(folder: Path, i: int) -> npt.NDArray[np.int64]:
    image = np.asarray(Image.open(folder / f"frame_{i:05d}.png").convert("RGB"), dtype=np.int64)
    x0, y0, x1, y1 = (round(f * SIZE) for f in MOUTH)
    return image[y0:y1, x0:x1]


def _dark(mouth: npt.NDArray[np.int64]) -> int:
    """Pixels of the open mouth's inside (dark): none while the lips are shut."""
    return int((mouth.mean(axis=2) < 60).sum())


def _lip_width(mouth: npt.NDArray[np.int64]) -> int:
    """Columns that show lip colour (red well above green, not dark)."""
    lip = (mouth[..., 0] - mouth[..., 1] > 45) & (mouth.mean(axis=2) > 60)
    cols = np.flatnonzero(lip.any(axis=0))
    return int(cols.max() - cols.min() + 1) if cols.size else 0


def test_render_closes_the_lips_on_by_and_rounds_them_on_door(tmp_path: Path) -> None:
    """With the oculus profile the rendered lips are shut where "by" closes (viseme_PP over 0.6,
    under a tenth of the dark mouth pixels of the vowel that follows and a mean difference of
    over 10 levels in the mouth between the two frames) and narrower on "door" (rounded:
    viseme_RR, O and U) than on that spread vowel."""
    out = tmp_path / "frames"
    args = ["render", str(CLIP), "--out", str(out), "--profile", "oculus"]
    assert main([*args, "--size", str(SIZE), "--quiet"]) == 0
    frames, start, end = _frame_weights()
    assert len(sorted(out.glob("frame_*.png"))) >= len(frames)

    def best(key: str | tuple[str, ...], lo: float, hi: float) -> int:
        keys = (key,) if isinstance(key, str) else key
        span = range(max(0, int(lo * 30)), min(len(frames), int(hi * 30) + 1))
        return max(span, key=lambda i: sum(frames[i][k] for k in keys))

    # "by" is in the sentence's second half; the vowel after it within 0.2 s; "door" at its end.
    closed = best("viseme_PP", start + 0.5 * (end - start), end)
    opened = best("jawOpen", closed / 30, closed / 30 + 0.2)
    rounded = best(("viseme_RR", "viseme_O", "viseme_U"), end - 0.3 * (end - start), end)
    assert frames[closed]["viseme_PP"] > 0.6
    assert frames[opened]["jawOpen"] > 0.15
    shut, open_, round_ = (_mouth(out, i) for i in (closed, opened, rounded))
    assert _dark(open_) > 50, _dark(open_)
    assert _dark(shut) < 0.1 * _dark(open_), (_dark(shut), _dark(open_))
    assert np.abs(shut - open_).mean() > 10.0
    assert _lip_width(round_) < 0.85 * _lip_width(open_), (_lip_width(round_), _lip_width(open_))
