"""The Mosquitto test fixture gives a real broker that survives a restart on the same port."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from agent_bridge.pytest_plugin import require
from agent_bridge.testing import Mosquitto

pytestmark = pytest.mark.broker


def round_trip(broker: Mosquitto, topic: str, payload: str) -> str:
    """Publish one retained message with mosquitto_pub and read it back with mosquitto_sub."""
    if shutil.which("mosquitto_pub") is None:
        require("mosquitto-clients is not installed")
    port = str(broker.port)
    subprocess.run(
        [
            "mosquitto_pub",
            "-h",
            "127.0.0.1",
            "-p",
            port,
            "-q",
            "1",
            "-r",
            "-t",
            topic,
            "-m",
            payload,
        ],
        check=True,
        timeout=10,
    )
    out = subprocess.run(
        ["mosquitto_sub", "-h", "127.0.0.1", "-p", port, "-t", topic, "-C", "1", "-W", "5"],
        capture_output=True,
        text=True,
        check=True,
        timeout=10,
    )
    return out.stdout.strip()


def test_broker_round_trip(mosquitto_broker: Mosquitto, unique_id: str) -> None:
    """Real clients exchange a message through the fixture's broker."""
    assert mosquitto_broker.url == f"mqtt://127.0.0.1:{mosquitto_broker.port}"
    assert round_trip(mosquitto_broker, f"test/{unique_id}", "hello") == "hello"


def test_restart_keeps_port_and_persisted_retained() -> None:
    """With persistence on, a restart keeps the port and retained messages."""
    with Mosquitto(persistence=True) as broker:
        port = broker.port
        round_trip(broker, "test/persist", "kept")
        broker.restart()
        assert broker.port == port
        assert round_trip(broker, "test/persist", "kept") == "kept"


def test_two_brokers_get_different_ports() -> None:
    """Two fixtures side by side never share a port."""
    with Mosquitto() as a, Mosquitto() as b:
        assert a.port != b.port
