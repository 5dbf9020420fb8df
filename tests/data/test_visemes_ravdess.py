"""The viseme model on real human speech: RAVDESS actors saying known sentences."""

from __future__ import annotations

from pathlib import Path

import pytest

from predictor.audio import read_audio
from predictor.envelope import voice_envelope_db
from predictor.visemes import viseme_track
from predictor.visemes_metrics import closes_in_by, closures

pytestmark = pytest.mark.data


@pytest.mark.parametrize(
    "name",
    [
        "Actor_01/03-01-01-01-01-01-01.flac",  # male, neutral, "Kids are talking by the door"
        "Actor_02/03-01-01-01-02-01-02.flac",  # female, neutral, "Dogs are sitting by the door"
    ],
)
def test_by_closes_the_lips(ravdess: Path, name: str) -> None:
    """The b of "by" (the sentence's only bilabial) closes the lips where "by" is: a closure
    between 45 % and 80 % of the sounding span (the words before it take about half of it)."""
    x = read_audio(ravdess / name).samples
    w = viseme_track(x)
    assert closes_in_by(w, voice_envelope_db(x, 16_000)), closures(w)
