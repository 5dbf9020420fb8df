"""``[animation.eyes]`` and ``[animation.head]``: sections derived from the layers' own settings
types, from every source, per-agent overrides, and the engines the bridge makes with them."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from agent_bridge.animation.layers import LAYER_SETTINGS, EyesSettings, HeadSettings
from agent_bridge.commands import render, serve
from agent_bridge.config import load_config, setting_keys
from agent_bridge.errors import ConfigError
from agent_bridge.shell.service import Bridge


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bridge.toml"
    path.write_text(text)
    return path


def test_every_layer_field_is_a_key() -> None:
    """Each registered layer's settings fields are keys of ``animation.NAME``, with variables."""
    keys = {k.dotted: k for k in setting_keys()}
    assert set(LAYER_SETTINGS) == {"eyes", "head"}
    for name, kind in LAYER_SETTINGS.items():
        for f in dataclasses.fields(kind):  # type: ignore[arg-type]
            key = keys[f"animation.{name}.{f.name}"]
            assert key.env == f"EMOMORPH_ANIMATION_{name.upper()}_{f.name.upper()}"
            assert key.toml == f"[animation.{name}] {f.name}"


def test_defaults_are_the_layers_defaults() -> None:
    cfg = load_config(environ={})
    assert cfg.layers.get(EyesSettings) == EyesSettings()
    assert cfg.layers.get(HeadSettings) == HeadSettings()
    assert cfg.layers.for_agent("anyone") == cfg.layers.defaults
    assert dict(cfg.layers.defaults) == {"eyes": EyesSettings(), "head": HeadSettings()}


def test_each_source_reaches_the_layers(tmp_path: Path) -> None:
    """TOML, environment and flags set the layer keys, in the usual precedence; ``[animation]``
    keeps its own keys beside the layer tables."""
    path = _toml(
        tmp_path,
        "[animation]\nfps = 25\n[animation.eyes]\nrest_rate = 12\ngaze_scale = 0.5\n"
        "[animation.head]\nenabled = false\nnod_deg = 2.5\n",
    )
    cfg = load_config(
        {"animation.eyes.gaze_scale": "0.75"},
        config_file=path,
        environ={
            "EMOMORPH_ANIMATION_EYES_REST_RATE": "14",
            "EMOMORPH_ANIMATION_HEAD_TURN_DEG": "1",
        },
    )
    assert cfg.animation.fps == 25.0
    eyes, head = cfg.layers.get(EyesSettings), cfg.layers.get(HeadSettings)
    assert (eyes.rest_rate, eyes.gaze_scale) == (14.0, 0.75)  # env over file, flag over env
    assert (head.enabled, head.nod_deg, head.turn_deg) == (False, 2.5, 1.0)


def test_set_on_the_command_line() -> None:
    parser = argparse.ArgumentParser()
    serve.register(parser)
    args = parser.parse_args(
        [
            "--set",
            "animation.eyes.rest_rate=12",
            "--set",
            "animation.head.enabled=off",
            "--set",
            "animation.agents.bot.7.eyes.speaking_rate=3",
        ]
    )
    cfg = load_config(serve.flags_from(args), environ={})
    assert cfg.layers.get(EyesSettings).rest_rate == 12.0
    assert cfg.layers.get(HeadSettings).enabled is False
    bot = cfg.layers.get(EyesSettings, "bot.7")  # an agent id may hold dots
    assert (bot.rest_rate, bot.speaking_rate) == (12.0, 3.0)


def test_per_agent_overrides(tmp_path: Path) -> None:
    """``[animation.agents.AGENT.LAYER]`` changes that layer's named keys for that agent only; the
    rest of its settings, and other agents', are the section's (from any source)."""
    path = _toml(
        tmp_path,
        "[animation.head]\nnod_deg = 3\n"
        "[animation.agents.narrator.head]\nenabled = false\n"
        '[animation.agents."bot.1".eyes]\nrest_rate = 20\n',
    )
    cfg = load_config({"animation.head.turn_deg": 1.5}, config_file=path, environ={})
    narrator = cfg.layers.for_agent("narrator")
    assert narrator["head"] == HeadSettings(enabled=False, nod_deg=3.0, turn_deg=1.5)
    assert narrator["eyes"] == EyesSettings()
    assert cfg.layers.for_agent("bot.1")["eyes"] == EyesSettings(rest_rate=20.0)
    assert cfg.layers.for_agent("other")["head"] == HeadSettings(nod_deg=3.0, turn_deg=1.5)
    # An agent's key wins over the section's, whichever source gave which.
    cfg = load_config(
        {"animation.head.enabled": True, "animation.agents.narrator.head.nod_deg": 5},
        config_file=path,
        environ={},
    )
    assert cfg.layers.get(HeadSettings, "narrator") == HeadSettings(
        enabled=False, nod_deg=5.0, turn_deg=2.0
    )


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        ({"animation.eyes.rest_rate": 30}, "animation.eyes.rest_rate must be in 0..24"),
        ({"animation.eyes.gaze_scale": -1}, "animation.eyes.gaze_scale must be in 0..3"),
        ({"animation.head.limit_deg": 20}, r"animation.head.limit_deg must be in \(0, 15\]"),
        ({"animation.head.nod_deg": "lots"}, r"animation.head.nod_deg \(flags\): could not"),
        ({"animation.eyes.enabled": "maybe"}, "animation.eyes.enabled .*not a boolean"),
        (
            {"animation.agents.ann.head.nod_deg": 40},
            "animation.agents.ann.head.nod_deg must be in 0..15",
        ),
        ({"animation.agents.ann.eyes.blink": 1}, "unknown setting 'animation.agents.ann.eyes"),
        ({"animation.agents.ann.mouth.x": 1}, "unknown setting"),
        ({"animation.agents.a/b.eyes.rest_rate": 1}, r"animation.agents.a/b: not an agent id"),
        ({"animation.eyes.rest-rate": 1}, "unknown setting"),
    ],
)
def test_invalid_layer_settings_name_the_key(flags: dict[str, object], fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        load_config(flags, environ={})


def test_file_errors_name_the_table(tmp_path: Path) -> None:
    cases = {
        "[animation.eyes]\nblinks = 3\n": r"unknown setting \[animation.eyes\] blinks",
        "[animation.agents.ann.eyes]\nblinks = 3\n": r"\[animation.agents.ann.eyes\] blinks",
        "[animation.agents.ann.mouth]\nx = 1\n": r"\[animation.agents.ann.mouth\] is not a layer",
        "[animation.agents]\nann = 3\n": r"\[animation.agents.ann\] must hold tables",
        "[animation.agents.ann.head]\nlimit_deg = 0\n": "animation.agents.ann.head.limit_deg",
        "[animation.eyes]\nrest_rate = 99\n": "animation.eyes.rest_rate must be",
    }
    for text, fragment in cases.items():
        with pytest.raises(ConfigError, match=fragment):
            load_config(config_file=_toml(tmp_path, text), environ={})
    with pytest.raises(ConfigError, match="EMOMORPH_ANIMATION_EYES_BLINKS: unknown"):
        load_config(environ={"EMOMORPH_ANIMATION_EYES_BLINKS": "1"})


def test_updated_changes_layer_keys_and_validates() -> None:
    cfg = load_config(environ={})
    changed = cfg.updated(
        {"animation.head.drift_scale": 0, "animation.agents.ann.eyes.gaze_scale": 2}
    )
    assert changed.layers.get(HeadSettings).drift_scale == 0.0
    assert changed.layers.get(EyesSettings, "ann").gaze_scale == 2.0
    assert changed.layers.get(HeadSettings, "ann").drift_scale == 0.0
    assert cfg.layers.get(HeadSettings).drift_scale == 1.0  # the original is unchanged
    with pytest.raises(ConfigError, match=r"animation\.eyes\.sentence_end_p"):
        cfg.updated({"animation.eyes.sentence_end_p": 2})
    with pytest.raises(ConfigError, match=r"animation\.agents\.ann\.eyes\.rest_rate"):
        changed.updated({"animation.agents.ann.eyes.rest_rate": -1})


def test_the_bridge_gives_each_agent_its_settings() -> None:
    """Every engine the bridge's hub makes holds its agent's layer settings."""
    cfg = load_config(
        {
            "animation.eyes.rest_rate": 10,
            "animation.agents.still.head.enabled": False,
            "analysis.workers": 1,
        },
        environ={},
    )
    bridge = Bridge(cfg)
    engines = {name: bridge.hub.engine_factory(name) for name in ("still", "other")}
    for name, engine in engines.items():
        by_layer = {layer.name: layer for layer in engine.layers}  # type: ignore[attr-defined]
        assert by_layer["eyes"].settings == EyesSettings(rest_rate=10.0)
        assert by_layer["head"].settings == HeadSettings(enabled=name != "still")


def test_render_reads_the_same_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``emomorph render --config`` refuses a bad layer setting before any work (status 2)."""
    parser = argparse.ArgumentParser()
    render.register(parser)
    path = _toml(tmp_path, "[animation.head]\nnod_deg = 99\n")
    args = parser.parse_args(["speech.wav", "--out", str(tmp_path / "out"), "--config", str(path)])
    assert render.run(args) == 2
    assert "animation.head.nod_deg must be in 0..15" in capsys.readouterr().err
    args = parser.parse_args(["speech.wav", "--out", str(tmp_path / "out"), "--agent", "a/b"])
    assert render.run(args) == 2
    assert "forbidden character" in capsys.readouterr().err
