"""The viseme model on real human speech: RAVDESS actors saying known sentences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictor.audio import read_audio
from predictor.envelope import voice_envelope_db
from predictor.visemes import FRAME_RATE_HZ, viseme_track
from predictor.visemes_metrics import closures

pytestmark = pytest.mark.data


@pytest.mark.parametrize(
    "name",
    [
        "Actor_01/03-01-01-01-01-01-01.flac",  # male, neutral, "Kids are talking by the door"
        "Actor_02/03-01-01-01-02-01-02.flac",  # female, neutral, "Dogs are sitting by the door"
    ],
)
def test_by_closes_the_lips(ravdess: Path, name: str) -> None:
    """The b of "by" (the sentence's only bilabial) closes the lips once, in the sentence's
    second half (between 40 % and 90 % of its sounding span)."""
    x = read_audio(ravdess / name).samples
    w = viseme_track(x)
    env = voice_envelope_db(x, 16_000)
    sounding = np.flatnonzero(env > env.max() - 35.0)
    start, end = sounding[0] / FRAME_RATE_HZ, sounding[-1] / FRAME_RATE_HZ
    shut = closures(w)
    assert shut, "no lip closure at all"
    mid = [(a + b) / 2 for a, b in shut]
    inside = [m for m in mid if start + 0.4 * (end - start) <= m <= start + 0.9 * (end - start)]
    assert len(inside) == 1, (shut, start, end)
