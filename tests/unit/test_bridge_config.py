"""Bridge settings in sections: defaults, TOML, environment and flags, in that order of precedence;
old flat names with a deprecation warning; output sections registered from outside config.py."""

from __future__ import annotations

import argparse
import dataclasses
import re
import warnings
from pathlib import Path

import pytest

from agent_bridge import config as config_module
from agent_bridge.commands import serve
from agent_bridge.config import (
    LEGACY_KEYS,
    SECTIONS,
    BridgeConfig,
    ConfigDeprecationWarning,
    HttpSettings,
    RenderSettings,
    WebSocketSettings,
    load_config,
    parse_broker_url,
    parse_host_port,
    register_output_settings,
    registered_outputs,
    setting_keys,
)
from agent_bridge.errors import ConfigError
from tests.conftest import ROOT


@dataclasses.dataclass(frozen=True)
class ToySettings:
    """A toy output's section, as an output module would declare it."""

    host: str = "127.0.0.1"
    port: int = 39539
    every_agent: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536:
            raise ConfigError(f"outputs.toy.port must be in 1..65535, got {self.port}")


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bridge.toml"
    path.write_text(text)
    return path


def test_defaults_are_valid() -> None:
    """The built-in defaults make a valid config: MQTT 5, 30 fps, loopback HTTP, no render."""
    cfg = load_config(environ={})
    assert cfg.mqtt.protocol == "5"
    assert cfg.animation.fps == 30.0
    assert (cfg.http.host, cfg.http.port) == ("127.0.0.1", 8765)
    assert cfg.analysis.worker_count >= 1
    assert cfg.outputs.render.enabled is False
    assert cfg.outputs.websocket == WebSocketSettings()
    fields = {f.name for f in dataclasses.fields(BridgeConfig)}
    assert set(SECTIONS) == fields - {"outputs", "layers"}


def test_flags_win_over_env_over_file(tmp_path: Path) -> None:
    """A flag beats the environment, which beats the TOML file; sections are TOML tables."""
    toml = _toml(
        tmp_path,
        '[animation]\nfps = 24\nprofile = "vrm"\n'
        '[http]\nhost = "0.0.0.0"\nport = 9000\norigins = ["http://a"]\n',
    )
    env = {"EMOMORPH_ANIMATION_FPS": "50", "EMOMORPH_MQTT_BROKER_URL": "mqtt://broker:1999"}
    cfg = load_config(
        {"animation.fps": 60.0, "animation.profile": None}, config_file=toml, environ=env
    )
    assert cfg.animation.fps == 60.0
    assert cfg.animation.profile == "vrm"
    assert cfg.mqtt.broker_url == "mqtt://broker:1999"
    assert (cfg.http.host, cfg.http.port) == ("0.0.0.0", 9000)
    assert cfg.http.origins == ("http://a",)
    assert load_config(config_file=toml, environ=env).animation.fps == 50.0


def test_output_sections_from_each_source(tmp_path: Path) -> None:
    """[outputs.render] in TOML, EMOMORPH_OUTPUTS_RENDER_* and flags set the render output."""
    toml = _toml(tmp_path, '[outputs.render]\nenabled = true\nsize = "320x240"\nfps = 12\n')
    cfg = load_config(config_file=toml, environ={"EMOMORPH_OUTPUTS_RENDER_QUALITY": "70"})
    render = cfg.outputs.render
    assert (render.enabled, render.dimensions, render.fps, render.quality) == (
        True,
        (320, 240),
        12.0,
        70,
    )
    env = {"EMOMORPH_OUTPUTS_RENDER_ENABLED": "1", "EMOMORPH_OUTPUTS_RENDER_SIZE": "200"}
    cfg = load_config({"outputs.render.fps": 20.0}, environ=env)
    assert (cfg.outputs.render.dimensions, cfg.outputs.render.fps) == ((200, 200), 20.0)
    assert cfg.outputs.get(RenderSettings) is cfg.outputs.render


def test_config_file_from_the_environment(tmp_path: Path) -> None:
    """``EMOMORPH_CONFIG`` names the file; a ``[bridge]`` table holds the role."""
    toml = _toml(tmp_path, '[bridge]\nrole = "animate"\n[mqtt]\nprotocol = "3.1.1"\n')
    cfg = load_config(environ={"EMOMORPH_CONFIG": str(toml)})
    assert (cfg.mqtt.protocol, cfg.bridge.role) == ("3.1.1", "animate")
    assert not cfg.use_shared_subscription


def test_old_flat_toml_keys_load_with_a_warning_naming_the_new_key(tmp_path: Path) -> None:
    """Flat keys, a [bridge] table of them and ``http = "HOST:PORT"`` still load, each with a
    deprecation warning that names its section and key."""
    toml = _toml(
        tmp_path,
        'fps = 24\nhttp = "0.0.0.0:9000"\nviewer_buffer_bytes = 4096\n'
        '[bridge]\nrole = "analyze"\nrender_size = "64"\n',
    )
    with pytest.warns(ConfigDeprecationWarning) as record:
        cfg = load_config(config_file=toml, environ={})
    messages = [str(w.message) for w in record]
    assert any("'fps' is deprecated; use [animation] fps" in m for m in messages), messages
    assert any("use [http] host and [http] port" in m for m in messages), messages
    assert any(
        "[bridge] render_size is deprecated; use [outputs.render] size" in m for m in messages
    )
    assert len(messages) == 4  # role in [bridge] is its new place, not deprecated
    assert cfg.animation.fps == 24.0
    assert (cfg.http.host, cfg.http.port) == ("0.0.0.0", 9000)
    assert cfg.bridge.role == "analyze"
    assert cfg.outputs.render.dimensions == (64, 64)
    # One buffer bound served viewers and MJPEG clients: both outputs get it.
    assert cfg.outputs.websocket.buffer_bytes == cfg.outputs.render.buffer_bytes == 4096


def test_old_environment_names_load_with_a_warning() -> None:
    """EMOMORPH_FPS, EMOMORPH_BROKER and friends still work; the warning names the new one."""
    env = {"EMOMORPH_FPS": "50", "EMOMORPH_BROKER": "mqtt://b:1", "EMOMORPH_RENDER_FPS": "5"}
    with pytest.warns(ConfigDeprecationWarning) as record:
        cfg = load_config(environ=env)
    messages = sorted(str(w.message) for w in record)
    assert "environment: EMOMORPH_FPS is deprecated; use EMOMORPH_ANIMATION_FPS" in messages
    assert any("use EMOMORPH_OUTPUTS_RENDER_FPS" in m for m in messages)
    assert (cfg.animation.fps, cfg.mqtt.broker_url, cfg.outputs.render.fps) == (
        50.0,
        "mqtt://b:1",
        5.0,
    )


def test_a_new_name_wins_over_its_old_name_in_one_source() -> None:
    """Given both, the new variable wins (the old one still warns)."""
    env = {"EMOMORPH_FPS": "50", "EMOMORPH_ANIMATION_FPS": "25"}
    with pytest.warns(ConfigDeprecationWarning):
        assert load_config(environ=env).animation.fps == 25.0


def test_names_shared_by_old_and_new_spellings_do_not_warn() -> None:
    """EMOMORPH_HTTP_PORT, EMOMORPH_LOG_LEVEL … meant the same before; they load silently."""
    env = {"EMOMORPH_HTTP_PORT": "9001", "EMOMORPH_LOG_LEVEL": "DEBUG", "EMOMORPH_MQTT_QUEUE": "9"}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = load_config(environ=env)
    assert (cfg.http.port, cfg.log.level, cfg.mqtt.queue) == (9001, "DEBUG", 9)


def test_every_old_name_leads_to_existing_keys_and_no_variable_is_ambiguous() -> None:
    """Each old name maps to real keys, and an old variable that equals a new one means it."""
    keys = {k.dotted: k for k in setting_keys()}
    for old, targets in LEGACY_KEYS.items():
        assert targets, old
        assert all(t in keys for t in targets), (old, targets)
        same = [k for k in keys.values() if k.env == f"EMOMORPH_{old.upper()}"]
        assert not same or same[0].dotted in targets, (old, same)


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        ({"animation.fps": 0.5}, "animation.fps"),
        ({"animation.fps": 121.0}, "animation.fps"),
        ({"animation.fps": "nan"}, "animation.fps"),
        ({"mqtt.protocol": "4.0"}, "mqtt.protocol"),
        ({"bridge.role": "both"}, "bridge.role"),
        ({"mqtt.broker_url": "http://x"}, "mqtt://"),
        ({"animation.profile": "cartoon"}, "animation.profile"),
        ({"mqtt.client_id": "a/b"}, "mqtt.client_id"),
        ({"mqtt.reconnect_min_s": "inf"}, "mqtt.reconnect_min_s"),
        ({"analysis.max_queue_total": 0}, "analysis.max_queue_total"),
        ({"outputs.render.size": "big"}, "outputs.render.size"),
        ({"outputs.render.size": "8x8"}, "outputs.render.size"),
        ({"outputs.render.size": "2000"}, "outputs.render.size"),
        ({"outputs.render.fps": 0.0}, "outputs.render.fps"),
        ({"outputs.render.fps": 61.0}, "outputs.render.fps"),
        ({"outputs.render.quality": 100}, "outputs.render.quality"),
        ({"outputs.render.max_clients": 0}, "outputs.render.max_clients"),
        ({"outputs.render.samples": 3}, "outputs.render.samples"),
        ({"outputs.render.antialias": "smaa"}, "outputs.render.antialias"),
        ({"outputs.websocket.buffer_bytes": 0}, "outputs.websocket.buffer_bytes"),
        ({"http.port": 70000}, "http.port"),
        ({"mqtt.reconnect_min_s": 5, "mqtt.reconnect_max_s": 1}, "reconnect_max_s"),
        ({"nosuch.key": 1}, "nosuch.key"),
    ],
)
def test_invalid_settings_name_the_setting(flags: dict[str, object], fragment: str) -> None:
    """An invalid setting raises ConfigError naming it by section and key."""
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_config(flags, environ={})


def test_bad_env_value_names_the_variable() -> None:
    """A non-numeric EMOMORPH_ANIMATION_FPS names the key and the environment."""
    with pytest.raises(ConfigError, match=r"animation\.fps \(environment\)"):
        load_config(environ={"EMOMORPH_ANIMATION_FPS": "fast"})


def test_typos_are_errors(tmp_path: Path) -> None:
    """An unknown key, section, output or section variable is reported, not ignored; other
    EMOMORPH_ variables (EMOMORPH_DATA) are left alone."""
    for text, fragment in [
        ("fsp = 30\n", "'fsp'"),
        ("[animation]\nfsp = 30\n", "[animation] fsp"),
        ("[animaton]\nfps = 30\n", "'animaton'"),
        ("[outputs.holo]\nport = 1\n", "[outputs.holo] is not an output"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(fragment)):
            load_config(config_file=_toml(tmp_path, text), environ={})
    with pytest.raises(ConfigError, match="EMOMORPH_MQTT_BROKR_URL"):
        load_config(environ={"EMOMORPH_MQTT_BROKR_URL": "mqtt://x"})
    assert load_config(environ={"EMOMORPH_DATA": "/x", "EMOMORPH_RENDER_FRAMES": "/y"})


def test_broker_urls() -> None:
    """mqtt:// and mqtts:// with default ports and credentials in the URL."""
    plain = parse_broker_url("mqtt://example.org")
    assert (plain.host, plain.port, plain.tls) == ("example.org", 1883, False)
    tls = parse_broker_url("mqtts://u%40x:p%3Aw@example.org")
    assert (tls.port, tls.tls, tls.username, tls.password) == (8883, True, "u@x", "p:w")
    with pytest.raises(ConfigError):
        parse_broker_url("mqtt://:1883")


def test_host_port_and_origins() -> None:
    """HOST:PORT parsing and the default Origin allowlist (own origins and none)."""
    assert parse_host_port("[::1]:8765") == ("::1", 8765)
    with pytest.raises(ConfigError):
        parse_host_port("localhost")
    allowed = HttpSettings(port=9999).allowed_origins()
    assert allowed is not None
    assert "http://localhost:9999" in allowed
    assert None in allowed
    assert HttpSettings(origins=("*",)).allowed_origins() is None


def test_an_output_section_comes_from_its_settings_type(tmp_path: Path) -> None:
    """A new output's settings dataclass gives it [outputs.NAME], EMOMORPH_OUTPUTS_NAME_* and
    --set keys, validated like the rest, without touching config.py."""
    outputs = {**registered_outputs(), "toy": ToySettings}
    toml = _toml(tmp_path, '[outputs.toy]\nhost = "10.0.0.2"\n')
    cfg = load_config(
        {"outputs.toy.every_agent": "no"},
        config_file=toml,
        environ={"EMOMORPH_OUTPUTS_TOY_PORT": "40000"},
        outputs=outputs,
    )
    assert cfg.outputs.get(ToySettings) == ToySettings("10.0.0.2", 40000, every_agent=False)
    assert cfg.outputs.websocket == WebSocketSettings()
    with pytest.raises(ConfigError, match=r"outputs\.toy\.port"):
        load_config({"outputs.toy.port": 0}, environ={}, outputs=outputs)
    assert "EMOMORPH_OUTPUTS_TOY_PORT" in {k.env for k in setting_keys(outputs)}


def test_registering_an_output(monkeypatch: pytest.MonkeyPatch) -> None:
    """register_output_settings adds the section to every later load; misuse is refused."""
    monkeypatch.setattr(config_module, "_OUTPUT_SETTINGS", dict(config_module._OUTPUT_SETTINGS))
    assert register_output_settings("toy", ToySettings) is ToySettings
    assert load_config({"outputs.toy.port": 1}, environ={}).outputs.get(ToySettings).port == 1
    with pytest.raises(ValueError, match="already has settings"):
        register_output_settings("toy", WebSocketSettings)
    with pytest.raises(ValueError, match="frozen dataclass"):
        register_output_settings("plain", dict)
    with pytest.raises(ValueError, match="lower-case"):
        register_output_settings("Bad-Name", ToySettings)


def test_updated_changes_keys_and_validates() -> None:
    """updated() replaces the named keys, keeps the rest and validates like a load."""
    base = load_config({"animation.fps": 25.0}, environ={})
    new = base.updated({"mqtt.broker_url": "mqtt://h:2", "outputs.render.enabled": "yes"})
    assert (new.mqtt.broker_url, new.outputs.render.enabled) == ("mqtt://h:2", True)
    assert new.animation.fps == 25.0
    assert base.outputs.render.enabled is False
    with pytest.raises(ConfigError, match=r"animation\.fps"):
        base.updated({"animation.fps": 500})
    with pytest.raises(ConfigError, match="unknown setting"):
        base.updated({"fps": 30})


def test_command_line_flags_and_set(tmp_path: Path) -> None:
    """serve's flags and repeatable --set SECTION.KEY=VALUE reach every key; a flag of its
    own wins over --set of the same key."""
    parser = argparse.ArgumentParser()
    serve.register(parser)
    args = parser.parse_args(
        [
            "--broker",
            "mqtt://b:1884",
            "--http",
            "0.0.0.0:9100",
            "--render",
            "--set",
            "outputs.render.quality=55",
            "--set",
            "animation.fps=12",
            "--fps",
            "20",
            "--origin",
            "http://a",
        ]
    )
    cfg = load_config(serve.flags_from(args), environ={})
    assert cfg.mqtt.broker_url == "mqtt://b:1884"
    assert (cfg.http.host, cfg.http.port, cfg.http.origins) == ("0.0.0.0", 9100, ("http://a",))
    assert (cfg.outputs.render.enabled, cfg.outputs.render.quality) == (True, 55)
    assert cfg.animation.fps == 20.0
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        serve.flags_from(parser.parse_args(["--set", "animation.fps"]))


def test_every_setting_is_documented() -> None:
    """docs/BRIDGE.md lists every key with its variable (built-in outputs included)."""
    text = (ROOT / "docs" / "BRIDGE.md").read_text()
    missing = [
        k.dotted
        for k in setting_keys()
        if f"`{k.section}` | `{k.name}`" not in text or f"`{k.env}`" not in text
    ]
    assert not missing, missing
    for old in LEGACY_KEYS:
        assert f"`{old}`" in text, old
