"""The predictor on nEMO (Polish) beside RAVDESS: the manifests, the label mapping, the subset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agent_bridge.pytest_plugin import require
from predictor import extract_audio, load_default_model, new_adapter, predict
from predictor.corpus import read_manifests
from schemas import EMOTIONS, Analysis

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def nemo(ravdess: Path) -> Path:
    """The nEMO folder beside RAVDESS; skips outside CI when absent, fails under CI."""
    folder = ravdess.parent / "nemo"
    if not (folder / "labels.csv").exists():
        require(f"nEMO corpus not found at {folder}")
    return folder


def test_both_manifests_read_with_corpora_and_labels(ravdess: Path, nemo: Path) -> None:
    """RAVDESS and nEMO read as one manifest: 1,039 + 2,953 files, 26 corpus-qualified
    speakers, nEMO's labelled emotion at 1.0 and neutral at 0."""
    m = read_manifests([ravdess / "labels.csv", nemo / "labels.csv"])
    corp = np.asarray(m.corpora)
    assert (corp == "ravdess").sum() == 1039
    assert (corp == "nemo").sum() == 2953
    assert len(set(m.speakers)) == 26
    nemo_y = m.targets[corp == "nemo"]
    assert set(np.unique(nemo_y)) == {0.0, 1.0}
    assert (nemo_y.sum(axis=1) <= 1.0).all()
    assert all(p.exists() for p in m.paths[::500])


def test_shipped_model_on_polish_speech_carries_confidence(nemo: Path) -> None:
    """The shipped model on a strongly acted Polish file: magnitudes in 0..1 and a confidence in
    0..1 on every sentence, carried into the analysis message and its emotion events."""
    model = load_default_model()
    adapter = new_adapter(model)
    path = nemo / "EB0" / "EB0_anger_1.flac"
    ex = extract_audio(path.read_bytes(), name=str(path))
    analysis = predict(ex, agent="pl", utterance="u", model=model, adapter=adapter)
    assert analysis.sentences
    for s in analysis.sentences:
        assert s.confidence is not None
        assert 0.0 <= s.confidence <= 1.0
        assert all(0.0 <= v <= 1.0 for v in s.magnitudes.as_tuple())
    decoded = Analysis.decode(analysis.encode())
    assert decoded.sentences[0].confidence == round(analysis.sentences[0].confidence or 0, 4)
    event = json.loads(analysis.sentence_events()[0].encode())
    assert set(event["magnitudes"]) == set(EMOTIONS)
    assert 0.0 <= event["confidence"] <= 1.0
