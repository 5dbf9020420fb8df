"""The engine on the predictor's own analyses of real speech, and ``emomorph predict --plot``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent_bridge.animation import NEUTRAL_CHANNELS, Engine, EngineConfig, load_profile
from agent_bridge.cli import main
from predictor import extract_audio, predict

pytestmark = pytest.mark.data

FILES = (
    "Actor_01/03-01-03-02-01-01-01.flac",  # happy, strong
    "Actor_04/03-01-04-02-02-01-04.flac",  # sad, strong
    "Actor_07/03-01-05-02-01-01-07.flac",  # angry, strong
    "Actor_10/03-01-06-02-02-01-10.flac",  # fearful, strong
    "Actor_13/03-01-08-02-01-01-13.flac",  # surprised, strong
)


def test_rigs_animate_the_predictors_analyses(ravdess: Path) -> None:
    """Predicted analyses drive all three rigs: in range, talking mouth, expression, then rest."""
    rigs = {name: load_profile(name).rig() for name in ("emotion", "arkit", "vrm")}
    for k, name in enumerate(FILES):
        analysis = predict(
            extract_audio((ravdess / name).read_bytes(), name=name),
            agent="ravdess",
            utterance=f"file-{k}",
        )
        assert analysis.sentences, name
        engine = Engine.speech_only(EngineConfig(confidence_full=0.0))  # magnitudes as given
        engine.feed(analysis, 100.0)
        rest = engine.rest_time()
        assert rest is not None
        times = 100.0 + np.arange(0.0, rest - 100.0 + 0.5, 1 / 30)
        env_t = np.arange(len(analysis.envelope_db)) / analysis.envelope_rate
        mouth = np.array([engine.channels_at(100.0 + t).mouthOpen for t in env_t])
        assert np.corrcoef(mouth, analysis.envelope_db)[0, 1] >= 0.8, name
        # No overshoot: no channel exceeds the largest magnitude any sentence gave it; and by
        # the end of a sentence longer than the ramps the channels hold its magnitudes exactly.
        highest = np.max([s.magnitudes.as_tuple() for s in analysis.sentences], axis=0)
        emotion = np.array([engine.channels_at(t).as_tuple()[:5] for t in times])
        assert np.all(emotion.max(axis=0) <= highest + 1e-12)
        longest = max(analysis.sentences, key=lambda s: s.end - s.start)
        assert longest.end - longest.start > 0.5
        held = engine.channels_at(100.0 + longest.end - 1e-3).as_tuple()[:5]
        np.testing.assert_allclose(held, longest.magnitudes.as_tuple(), atol=1e-12)
        for rig_name, rig in rigs.items():
            frames = np.array([engine.frame_at(t, rig) for t in times])
            assert np.all((frames >= 0.0) & (frames <= 1.0)), (name, rig_name)
            assert frames.max() > 0.3, (name, rig_name)
            assert not frames[times >= rest].any()
        assert engine.channels_at(rest) == NEUTRAL_CHANNELS


def test_predict_plot_writes_one_png_per_file(
    ravdess: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``emomorph predict A B --plot OUT.png --profile vrm`` writes OUT-1.png and OUT-2.png."""
    out = tmp_path / "curves.png"
    files = [str(ravdess / f) for f in FILES[:2]]
    assert main(["predict", *files, "--plot", str(out), "--profile", "vrm"]) == 0
    for n in (1, 2):
        data = (tmp_path / f"curves-{n}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 20_000
    assert "plot written" in capsys.readouterr().err
    single = tmp_path / "one.png"
    assert main(["predict", files[0], "--plot", str(single)]) == 0
    assert single.stat().st_size > 20_000


def test_predict_plot_with_an_unknown_profile_fails_cleanly(
    ravdess: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A --profile that does not load is a usage error (status 2) with the reason."""
    file = str(ravdess / FILES[0])
    code = main(["predict", file, "--plot", str(tmp_path / "x.png"), "--profile", "nope"])
    assert code == 2
    assert "--profile" in capsys.readouterr().err
