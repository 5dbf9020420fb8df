"""mqtts://: the bridge connects to Mosquitto over TLS with a CA file, and refuses a server
whose certificate it cannot verify."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent_bridge.pytest_plugin import require
from agent_bridge.testing import BridgeProcess, ComponentMissingError, Mosquitto, spare_port

pytestmark = [pytest.mark.broker]


def _certificates(folder: Path) -> None:
    """A throwaway CA and a server certificate for 127.0.0.1 (openssl)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        require("openssl not found")

    def run(*args: str) -> None:
        subprocess.run([str(openssl), *args], cwd=folder, check=True, capture_output=True)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=emomorph-test-ca",
    )
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=127.0.0.1",
    )
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    run(
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    )


@pytest.fixture
def tls_broker(tmp_path: Path) -> Iterator[tuple[Mosquitto, int, Path]]:
    """Mosquitto with a plain listener and a TLS listener on a random port."""
    _certificates(tmp_path)
    for _ in range(5):
        tls_port = spare_port()
        extra = (
            f"listener {tls_port} 127.0.0.1\ncafile {tmp_path / 'ca.pem'}\n"
            f"certfile {tmp_path / 'server.pem'}\nkeyfile {tmp_path / 'server.key'}\n"
        )
        # (The broker's own config keeps the current user, so it can read the key in pytest's
        # private temporary folder; a second "user" line would be a configuration error.)
        try:
            broker = Mosquitto(extra_config=extra)
        except ComponentMissingError as exc:
            require(str(exc))
        try:
            broker.start()
        except RuntimeError:
            broker.close()
            continue
        try:
            yield broker, tls_port, tmp_path
        finally:
            broker.close()
        return
    pytest.fail("no TLS broker came up")


def test_bridge_over_tls(tls_broker: tuple[Mosquitto, int, Path], unique_id: str) -> None:
    """With the CA file the bridge connects over mqtts:// and reports the broker connected."""
    _broker, tls_port, certs = tls_broker
    url = f"mqtts://127.0.0.1:{tls_port}"
    with BridgeProcess(
        url, client_id=unique_id, extra_args=("--workers", "1", "--ca-file", str(certs / "ca.pem"))
    ) as b:
        assert "connected to mqtts://" in b.log_text()


def test_bridge_refuses_an_unverified_server(
    tls_broker: tuple[Mosquitto, int, Path], unique_id: str
) -> None:
    """Without the CA (system CAs only) the handshake fails and the bridge keeps retrying
    rather than connecting."""
    _broker, tls_port, _certs = tls_broker
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agent_bridge",
            "serve",
            "--broker",
            f"mqtts://127.0.0.1:{tls_port}",
            "--http",
            f"127.0.0.1:{spare_port()}",
            "--client-id",
            unique_id,
            "--workers",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        out = b""
        with pytest.raises(subprocess.TimeoutExpired) as info:
            proc.communicate(timeout=12)
        out = info.value.output or b""
    finally:
        proc.terminate()
        rest, _ = proc.communicate(timeout=15)
        out += rest or b""
    text = out.decode(errors="replace")
    assert "cannot reach broker" in text
    assert "CERTIFICATE_VERIFY_FAILED" in text or "certificate verify failed" in text
    assert "connected to mqtts://" not in text
    assert proc.returncode == 0
