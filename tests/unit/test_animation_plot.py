"""The utterance plot: one PNG with magnitudes, channels, mouth and rig weights."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent_bridge.animation import EngineConfig
from agent_bridge.animation.plot import plot_utterance
from schemas import Analysis, Magnitudes, SentenceAnalysis

pytest.importorskip("matplotlib")


def test_plot_utterance_writes_a_png(tmp_path: Path) -> None:
    """plot_utterance writes a PNG of a sensible size for each built-in profile."""
    envelope = tuple(-30.0 if 50 <= k < 250 and k % 25 < 15 else -90.0 for k in range(300))
    analysis = Analysis(
        "agent",
        "u1",
        3.0,
        (
            SentenceAnalysis(0, 0.5, 1.4, Magnitudes(happy=0.9)),
            SentenceAnalysis(1, 1.6, 2.5, Magnitudes(sad=0.5, afraid=0.4)),
        ),
        100.0,
        envelope,
        "test",
    )
    for profile, mouth in (("arkit", "envelope"), ("vrm", "oscillator"), ("emotion", "envelope")):
        out = plot_utterance(
            analysis, tmp_path / f"{profile}.png", profile, EngineConfig(mouth=mouth)
        )  # type: ignore[arg-type]
        data = out.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 20_000


def test_plot_without_sentences(tmp_path: Path) -> None:
    """An analysis with no speech still plots (the magnitude panel says so)."""
    analysis = Analysis("agent", "quiet", 1.0, (), 100.0, (-95.0,) * 100, "test", no_speech=True)
    assert plot_utterance(analysis, tmp_path / "quiet.png").stat().st_size > 10_000
