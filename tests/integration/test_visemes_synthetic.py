"""The shipped viseme model on synthetic speech it was not trained on: known phone timing from
espeak-ng's phoneme events, held-out voices and held-out words (accuracy floors)."""

from __future__ import annotations

import ctypes.util

import numpy as np
import pytest

from agent_bridge.pytest_plugin import require
from predictor.visemes import HOP, viseme_track
from predictor.visemes_corpus import (
    ESPEAK_TEST,
    WORDS,
    frame_labels,
    make_texts,
    synthesize,
    to_visemes,
)
from predictor.visemes_metrics import Score, score_track
from predictor.visemes_train import SEED_SYNTH_TEST, SEED_TEXTS_TEST


@pytest.fixture(scope="module")
def held_out_score() -> Score:
    """Scores of 12 held-out texts spoken by the held-out espeak-ng voices."""
    if ctypes.util.find_library("espeak-ng") is None:
        require("libespeak-ng is not installed (Debian package espeak-ng)")
    if not WORDS.exists():
        require(f"{WORDS} is missing (Debian package wamerican)")
    total = Score.empty()
    texts = make_texts(12, SEED_TEXTS_TEST + 100, True)
    for utt in synthesize(ESPEAK_TEST, texts, SEED_SYNTH_TEST + 100):
        labels, dist = frame_labels(to_visemes(utt.phones), -(-len(utt.samples) // HOP))
        total.add(score_track(viseme_track(utt.samples), labels, dist))
    return total


def test_seven_class_accuracy_floor(held_out_score: Score) -> None:
    """7-class frame accuracy >= 0.60 and balanced accuracy >= 0.45 on held-out voices/words."""
    assert held_out_score.accuracy >= 0.60
    assert held_out_score.balanced_accuracy >= 0.45


def test_bilabial_closures_floor(held_out_score: Score) -> None:
    """At least 70 % of /p b m/ stretches close the lips (benchmark target 0.80 on more data)."""
    assert held_out_score.closures >= 10
    assert held_out_score.closure_rate >= 0.70


def test_every_mouth_class_is_recalled(held_out_score: Score) -> None:
    """No mouth class present in the speech is never shown (recall > 0.1 each)."""
    recalls = held_out_score.recalls()
    assert all(np.isnan(r) or r > 0.1 for r in recalls.values()), recalls
