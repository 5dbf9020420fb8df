"""Bridge settings: defaults, TOML, environment and flags, in that order of precedence."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent_bridge.config import BridgeConfig, load_config, parse_broker_url, parse_host_port
from agent_bridge.errors import ConfigError


def test_defaults_are_valid() -> None:
    """The built-in defaults make a valid config: MQTT 5, 30 fps, loopback HTTP."""
    cfg = load_config(environ={})
    assert cfg.protocol == "5"
    assert cfg.fps == 30.0
    assert (cfg.http_host, cfg.http_port) == ("127.0.0.1", 8765)
    assert cfg.worker_count >= 1


def test_flags_win_over_env_over_file(tmp_path: Path) -> None:
    """A flag beats the environment, which beats the TOML file."""
    toml = tmp_path / "bridge.toml"
    toml.write_text('fps = 24\nprofile = "vrm"\nhttp = "0.0.0.0:9000"\norigins = ["http://a"]\n')
    env = {"EMOMORPH_FPS": "50", "EMOMORPH_BROKER": "mqtt://broker:1999"}
    cfg = load_config({"fps": 60.0, "profile": None}, config_file=toml, environ=env)
    assert cfg.fps == 60.0
    assert cfg.profile == "vrm"
    assert cfg.broker_url == "mqtt://broker:1999"
    assert (cfg.http_host, cfg.http_port) == ("0.0.0.0", 9000)
    assert cfg.origins == ("http://a",)
    assert load_config(config_file=toml, environ=env).fps == 50.0


def test_bridge_table_and_env_config_file(tmp_path: Path) -> None:
    """A ``[bridge]`` table is read, and ``EMOMORPH_CONFIG`` names the file."""
    toml = tmp_path / "b.toml"
    toml.write_text('[bridge]\nprotocol = "3.1.1"\nrole = "animate"\n')
    cfg = load_config(environ={"EMOMORPH_CONFIG": str(toml)})
    assert (cfg.protocol, cfg.role) == ("3.1.1", "animate")
    assert not cfg.use_shared_subscription


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        ({"fps": 0.5}, "fps"),
        ({"fps": 121.0}, "fps"),
        ({"protocol": "4.0"}, "protocol"),
        ({"role": "both"}, "role"),
        ({"broker_url": "http://x"}, "mqtt://"),
        ({"profile": "cartoon"}, "profile"),
        ({"client_id": "a/b"}, "client_id"),
        ({"max_queue_total": 0}, "max_queue_total"),
        ({"render_size": "big"}, "render_size"),
        ({"render_size": "8x8"}, "render_size"),
        ({"render_size": "2000"}, "render_size"),
        ({"render_fps": 0.0}, "render_fps"),
        ({"render_fps": 61.0}, "render_fps"),
        ({"render_quality": 100}, "render_quality"),
        ({"render_max_clients": 0}, "render_max_clients"),
        ({"render_samples": 3}, "render_samples"),
        ({"render_antialias": "smaa"}, "render_antialias"),
    ],
)
def test_invalid_settings_name_the_setting(flags: dict[str, object], fragment: str) -> None:
    """An invalid setting raises ConfigError naming it."""
    with pytest.raises(ConfigError, match=fragment):
        load_config(flags, environ={})


def test_bad_env_value_names_the_variable() -> None:
    """A non-numeric EMOMORPH_FPS names the variable."""
    with pytest.raises(ConfigError, match="EMOMORPH_FPS"):
        load_config(environ={"EMOMORPH_FPS": "fast"})


def test_unknown_toml_key_is_an_error(tmp_path: Path) -> None:
    """A typo in the file is reported rather than ignored."""
    toml = tmp_path / "b.toml"
    toml.write_text("fsp = 30\n")
    with pytest.raises(ConfigError, match="fsp"):
        load_config(config_file=toml, environ={})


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
    cfg = BridgeConfig(http_port=9999)
    allowed = cfg.allowed_origins()
    assert allowed is not None
    assert "http://localhost:9999" in allowed
    assert None in allowed
    assert BridgeConfig(origins=("*",)).allowed_origins() is None


def test_render_settings_from_each_source(tmp_path: Path) -> None:
    """The MJPEG settings come from TOML, the environment and flags like the others; the size
    is N or WxH."""
    toml = tmp_path / "r.toml"
    toml.write_text('render = true\nrender_size = "320x240"\nrender_fps = 12\n')
    cfg = load_config(config_file=toml, environ={"EMOMORPH_RENDER_QUALITY": "70"})
    assert (cfg.render, cfg.render_dimensions, cfg.render_fps) == (True, (320, 240), 12.0)
    assert cfg.render_quality == 70
    env = {"EMOMORPH_RENDER": "1", "EMOMORPH_RENDER_SIZE": "200", "EMOMORPH_RENDER_FPS": "5"}
    cfg = load_config({"render_fps": 20.0}, environ=env)
    assert (cfg.render, cfg.render_dimensions, cfg.render_fps) == (True, (200, 200), 20.0)
    assert load_config(environ={}).render is False


def test_shared_subscription_follows_the_role_unless_asked() -> None:
    """Role all subscribes without $share and keeps a long session; role analyze shares with a
    short one; asking explicitly wins; MQTT 3.1.1 never shares."""
    single = BridgeConfig()
    assert not single.use_shared_subscription
    assert single.effective_session_expiry_s == single.session_expiry_s == 3600
    member = BridgeConfig(role="analyze")
    assert member.use_shared_subscription
    assert member.effective_session_expiry_s == 0
    assert BridgeConfig(shared_subscription=True).use_shared_subscription
    assert not BridgeConfig(role="analyze", shared_subscription=False).use_shared_subscription
    assert not BridgeConfig(role="analyze", protocol="3.1.1").use_shared_subscription
    cfg = load_config(
        environ={"EMOMORPH_SHARED_SUBSCRIPTION": "true", "EMOMORPH_DUPLICATE_IDS": "5"}
    )
    assert cfg.use_shared_subscription
    assert cfg.duplicate_ids == 5
    with pytest.raises(ConfigError, match="shared_session_expiry_s"):
        BridgeConfig(shared_session_expiry_s=-1)
