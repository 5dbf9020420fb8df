"""docker-compose.yml and the broker config it mounts are valid."""

from __future__ import annotations

import shutil
import subprocess

import yaml

from agent_bridge.pytest_plugin import require
from tests.conftest import ROOT


def test_compose_file_validates() -> None:
    """`docker-compose config` (no engine needed) accepts the file and sees both services."""
    exe = shutil.which("docker-compose")
    if exe is None:
        require("docker-compose is not installed (apt-get install docker-compose)")
        return
    out = subprocess.run(
        [exe, "-f", str(ROOT / "docker-compose.yml"), "config"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    config = yaml.safe_load(out.stdout)
    assert set(config["services"]) == {"mosquitto", "emomorph"}
    assert "healthcheck" in config["services"]["emomorph"]


def test_compose_mounts_the_broker_config_with_both_listeners() -> None:
    """The mounted Mosquitto config listens on 1883 (MQTT) and 9001 (WebSockets), persisting."""
    conf = (ROOT / "deploy" / "mosquitto.conf").read_text().split("\n")
    assert "listener 1883" in conf and "listener 9001" in conf
    assert "protocol websockets" in conf and "persistence true" in conf
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    mounts = compose["services"]["mosquitto"]["volumes"]
    assert any(m.startswith("./deploy/mosquitto.conf:") for m in mounts)
