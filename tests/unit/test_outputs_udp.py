"""The UDP target: failed sends are counted, never raised, and logged once a minute at most."""

from __future__ import annotations

import logging
import socket

import pytest

from agent_bridge.outputs.udp import LOG_EVERY_S, UdpTarget


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


async def test_refused_sends_are_counted_and_logged_once_a_minute(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A closed loopback port refuses (ICMP, reported on the connected socket): 200 sends over
    two simulated minutes give failures counted and two log lines, and no exception."""
    now = [0.0]
    target = UdpTarget("127.0.0.1", _closed_port(), label="test", clock=lambda: now[0])
    await target.open()
    caplog.set_level(logging.WARNING, logger="emomorph.outputs.udp")
    for i in range(200):
        now[0] = i * (2 * LOG_EVERY_S / 200)
        target.send(b"x" * 100)
    target.close()
    assert target.failed > 50  # every other send, at least: the error is reported on the next
    assert target.sent + target.failed == 200
    lines = [r for r in caplog.records if r.name == "emomorph.outputs.udp"]
    assert len(lines) == 2
    assert "ConnectionRefusedError" in lines[0].getMessage()


async def test_send_reaches_a_listener() -> None:
    """A listening socket gets the datagram; nothing is counted as failed."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(5)
        target = UdpTarget("127.0.0.1", listener.getsockname()[1], label="test")
        await target.open()
        assert target.send(b"hello")
        assert listener.recv(100) == b"hello"
        target.close()
    assert (target.sent, target.failed, target.bytes_sent) == (1, 0, 5)
