"""Ports for the servers tests start: outside the kernel's ephemeral range, because a client
polling a port nobody listens on yet can connect to itself there."""

from __future__ import annotations

import socket

import pytest

from agent_bridge.shell.mosquitto import EPHEMERAL_RANGE, spare_port


def test_a_socket_can_connect_to_itself_and_read_its_own_request() -> None:
    """The failure spare_port avoids: a TCP socket whose source port is the port it connects to
    (what the kernel may pick for a poll inside the ephemeral range) connects without any
    listener and reads back what it sent, which an HTTP client reports as a bad status line."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.settimeout(2.0)
        probe.connect(("127.0.0.1", port))
        probe.sendall(b"GET /healthz HTTP/1.1\r\n\r\n")
        assert probe.recv(64).startswith(b"GET /healthz")
        assert probe.getsockname() == probe.getpeername()


def test_spare_ports_lie_below_the_ephemeral_range() -> None:
    """Every port drawn lies below the start of the range the kernel draws source ports from."""
    low = int(EPHEMERAL_RANGE.read_text().split()[0])
    if low <= 15000:
        pytest.skip(f"this kernel's ephemeral range starts at {low}: no room below it")
    ports = {spare_port() for _ in range(2000)}
    assert max(ports) < low
    assert min(ports) >= 10000
    assert len(ports) > 1000  # random, not one port for every test
