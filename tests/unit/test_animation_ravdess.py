"""The engine on real speech: RAVDESS recordings, their voice envelope and labelled emotion.

The analyses are built here from the audio (soundfile + ``voice_envelope_db``), one sentence
spanning the voiced part, with the corpus's label mapped to magnitudes as its README says
(0.5 normal, 1.0 strong intensity; neutral and calm 0). Disgust is left out: not one of the five.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from agent_bridge.animation import Engine, load_profile
from predictor.envelope import voice_envelope_db
from schemas import EMOTIONS, Analysis, Magnitudes, SentenceAnalysis

pytestmark = pytest.mark.data

LABEL_TO_EMOTION = {
    "happy": "happy",
    "sad": "sad",
    "angry": "angry",
    "fearful": "afraid",
    "surprised": "surprised",
}


def load_analysis(root: Path, row: dict[str, str]) -> Analysis:
    """Audio -> envelope; the voiced span (within 30 dB of the peak) as the one sentence."""
    samples, rate = sf.read(root / row["path"], dtype="float64", always_2d=True)
    mono = samples.mean(axis=1)
    env = voice_envelope_db(mono, rate)
    voiced = np.flatnonzero(env > env.max() - 30.0)
    level = 1.0 if row["intensity"] == "strong" else 0.5
    emotion = LABEL_TO_EMOTION.get(row["emotion"])
    mags = Magnitudes(**{e: (level if e == emotion else 0.0) for e in EMOTIONS})
    sentence = SentenceAnalysis(0, voiced[0] / 100.0, (voiced[-1] + 1) / 100.0, mags)
    return Analysis(
        "ravdess",
        Path(row["path"]).stem,
        len(mono) / rate,
        (sentence,),
        100.0,
        tuple(float(v) for v in env),
        "labels",
    )


def pick_rows(ravdess: Path, per_actor: int = 1) -> list[dict[str, str]]:
    """Files spread over all 20 actors and all labels, deterministically."""
    with (ravdess / "labels.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["emotion"] != "disgust"]
    by_actor: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_actor.setdefault(r["actor"], []).append(r)
    chosen = []
    for k, actor in enumerate(sorted(by_actor, key=int)):
        files = by_actor[actor]
        chosen += [files[(k * 7 + j * 13) % len(files)] for j in range(per_actor)]
    return chosen


def test_envelope_mouth_correlates_with_the_voice_envelope(ravdess: Path) -> None:
    """mouthOpen tracks the RMS level of real speech: Pearson r >= 0.8 on each of 40 files."""
    correlations = []
    for row in pick_rows(ravdess, per_actor=2):
        analysis = load_analysis(ravdess, row)
        engine = Engine.speech_only()
        engine.feed(analysis, 0.0)
        times = np.arange(len(analysis.envelope_db)) / analysis.envelope_rate
        mouth = np.array([engine.channels_at(t).mouthOpen for t in times])
        correlations.append(np.corrcoef(mouth, analysis.envelope_db)[0, 1])
    assert len(correlations) == 40
    assert min(correlations) >= 0.8, f"lowest r = {min(correlations):.3f}"


@pytest.mark.slow
def test_envelope_mouth_correlation_over_the_whole_corpus(ravdess: Path) -> None:
    """Over all 1,200 files: median r >= 0.9 and 95% of files at r >= 0.85."""
    with (ravdess / "labels.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    correlations = []
    for row in rows:
        analysis = load_analysis(ravdess, row)
        engine = Engine.speech_only()
        engine.feed(analysis, 0.0)
        times = np.arange(len(analysis.envelope_db)) / analysis.envelope_rate
        mouth = np.array([engine.channels_at(t).mouthOpen for t in times])
        correlations.append(np.corrcoef(mouth, analysis.envelope_db)[0, 1])
    assert len(correlations) == 1200
    assert np.median(correlations) >= 0.9
    assert np.percentile(correlations, 5) >= 0.85


def test_rigs_are_driven_by_real_analyses(ravdess: Path) -> None:
    """Emotion, ARKit and VRM rigs show the labelled emotion, talk, and come back to rest."""
    rigs = {name: load_profile(name).rig() for name in ("emotion", "arkit", "vrm")}
    # A target per rig and emotion that is outside the mouth region, with its gain.
    markers = {
        "emotion": {e: (e, 1.0) for e in EMOTIONS},
        "arkit": {
            "happy": ("cheekSquintLeft", 0.7),
            "sad": ("browInnerUp", 0.8),
            "angry": ("browDownLeft", 1.0),
            "afraid": ("eyeWideLeft", 0.9),
            "surprised": ("browOuterUpLeft", 0.9),
        },
        "vrm": {
            "happy": ("happy", 1.0),
            "sad": ("sad", 1.0),
            "angry": ("angry", 1.0),
            "afraid": ("surprised", 0.55),
            "surprised": ("surprised", 1.0),
        },
    }
    mouths = {"emotion": "mouthOpen", "arkit": "jawOpen", "vrm": "aa"}
    seen = set()
    for row in pick_rows(ravdess):
        analysis = load_analysis(ravdess, row)
        sentence = analysis.sentences[0]
        engine = Engine.speech_only()
        engine.feed(analysis, 50.0)
        rest = engine.rest_time()
        assert rest is not None
        times = 50.0 + np.arange(0.0, rest - 50.0 + 0.5, 1 / 30)
        settled = 50.0 + sentence.start + engine.config.attack_s + 0.05
        for name, rig in rigs.items():
            frames = np.array([engine.frame_at(t, rig) for t in times])
            assert np.all((frames >= 0.0) & (frames <= 1.0))
            weights = dict(zip(rig.targets, frames.T, strict=True))
            talking = (times > settled) & (times < 50.0 + sentence.end)
            mouth = weights[mouths[name]][talking]
            assert mouth.max() > 0.4, f"{name} mouth stays shut on {row['path']}"
            assert mouth.std() > 0.05, f"{name} mouth does not move on {row['path']}"
            assert not frames[times >= rest].any()
            emotion = LABEL_TO_EMOTION.get(row["emotion"])
            if emotion is None:
                continue
            seen.add(emotion)
            target, gain = markers[name][emotion]
            magnitude = getattr(sentence.magnitudes, emotion)
            np.testing.assert_allclose(weights[target][talking], gain * magnitude, atol=1e-9)
    assert seen == set(EMOTIONS)
