"""A private Mosquitto broker: a ``mosquitto`` process with its own config on 127.0.0.1.

The demo's broker (``emomorph demo``) and the tests' (re-exported by :mod:`agent_bridge.testing`).
The broker binds its port itself; when the port is taken it exits and another port is tried
(never bind-close-reuse, which races with other processes). A port where something already
answers is skipped before starting, so another broker there is never mistaken for ours.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import random
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

#: What to install when ``mosquitto`` is missing, for the message that says so.
INSTALL_HINT = (
    "apt-get install mosquitto (Debian, Ubuntu), dnf install mosquitto (Fedora), "
    "brew install mosquitto (macOS); see https://mosquitto.org/download/"
)


class ComponentMissingError(RuntimeError):
    """A real component (mosquitto, chromium, EGL) is not installed."""


def find_mosquitto() -> Path:
    """The ``mosquitto`` binary (on ``PATH`` or Debian's ``/usr/sbin``).

    Raises:
        ComponentMissingError: not installed; the message says how to install it.
    """
    exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if not Path(exe).exists():
        raise ComponentMissingError(f"mosquitto is not installed ({INSTALL_HINT})")
    return Path(exe)


#: Where Linux keeps its ephemeral (automatic source) port range.
EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def spare_port() -> int:
    """A random port of 127.0.0.1 to start a server on, below the kernel's ephemeral range.

    A connection to a port nobody listens on yet (a test polling for its server) can be given
    that very port as its own source and connect to itself: it then reads back its own request
    (seen as ``BadStatusLine: GET /healthz``) and holds the port, so the server cannot bind it.
    Ports outside the ephemeral range are never given as a source.
    """
    low = 32768  # Linux's default start of the range
    with contextlib.suppress(OSError, ValueError, IndexError):
        low = int(EPHEMERAL_RANGE.read_text().split()[0])
    top = low - 1 if low > 15000 else 60000  # a range starting that low leaves no room below
    return random.randint(10000, top)  # noqa: S311 - not crypto


def _accepting(port: int) -> bool:
    with (
        contextlib.suppress(OSError),
        socket.create_connection(("127.0.0.1", port), timeout=0.2) as conn,
    ):
        # A socket connected to itself is not a listener (see spare_port).
        return bool(conn.getsockname() != conn.getpeername())
    return False


class Mosquitto:
    """A ``mosquitto`` process with its own config, on a free port of 127.0.0.1.

    Example:
        >>> with Mosquitto() as broker:   # doctest: +SKIP
        ...     print(broker.url)         # mqtt://127.0.0.1:49152

    Raises:
        ComponentMissingError: ``mosquitto`` is not installed (from the constructor).
    """

    def __init__(
        self, *, persistence: bool = False, extra_config: str = "", websockets: bool = False
    ) -> None:
        self._exe = str(find_mosquitto())
        self._dir = tempfile.TemporaryDirectory(prefix="emomorph-mosquitto-")
        self.persistence = persistence
        self.extra_config = extra_config
        #: Also listen for MQTT over WebSocket (what browsers speak) on :attr:`ws_port`.
        self.websockets = websockets
        self.port = 0
        self.ws_port = 0
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        """``ws://127.0.0.1:PORT`` of the websockets listener (``websockets=True``)."""
        return f"ws://127.0.0.1:{self.ws_port}"

    @property
    def log_path(self) -> Path:
        return Path(self._dir.name) / "mosquitto.log"

    def _config(self, port: int, ws_port: int = 0) -> str:
        lines = [f"listener {port} 127.0.0.1"]
        if ws_port:
            lines += [f"listener {ws_port} 127.0.0.1", "protocol websockets"]
        lines += [
            "allow_anonymous true",
            f"log_dest file {self.log_path}",
            "log_type error",
            "log_type warning",
            "max_queued_messages 10000",
            "max_inflight_messages 100",
            # Run as root, Mosquitto drops to user "mosquitto", which cannot write this private
            # directory: persistence and the log would silently not happen. Stay who we are.
            f"user {pwd.getpwuid(os.geteuid()).pw_name}",
        ]
        if self.persistence:
            lines += ["persistence true", f"persistence_location {self._dir.name}/"]
        return "\n".join(lines) + "\n" + self.extra_config

    def _try(self, port: int) -> bool:
        """Start on ``port``; False (and nothing left running) when it does not come up."""
        if _accepting(port):
            return False
        ws_port = 0
        if self.websockets:
            ws_port = self.ws_port or spare_port()
            if _accepting(ws_port):
                return False
        conf = Path(self._dir.name) / "mosquitto.conf"
        conf.write_text(self._config(port, ws_port))
        proc = subprocess.Popen(  # noqa: S603 - fixed binary, our own config
            [self._exe, "-c", str(conf)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        if self._wait_listening(port, proc) and (
            not ws_port or self._wait_listening(ws_port, proc)
        ):
            self.port, self.ws_port, self.process = port, ws_port, proc
            return True
        proc.kill()
        proc.wait()
        return False

    def start(self, port: int | None = None) -> Mosquitto:
        """Start the broker (on ``port``, or the previous port on a restart, or a random one).

        Raises:
            RuntimeError: no broker came up after several tries.
        """
        wanted = port or self.port
        for _ in range(20):
            if self._try(wanted or spare_port()):
                return self
            if wanted:  # a restart on a fixed port: the old socket may linger briefly
                time.sleep(0.2)
        raise RuntimeError(f"mosquitto did not start; log: {self.log_path}")

    def start_first_free(self, ports: Iterable[int]) -> Mosquitto:
        """Start on the first of ``ports`` where it comes up (each tried once).

        Raises:
            OSError: none of them (the message names the range).
        """
        tried = list(ports)
        for port in tried:
            if self._try(port):
                return self
        raise OSError(
            f"no free port for the broker among {tried[0]}..{tried[-1]} on 127.0.0.1"
            if tried
            else "no port to start the broker on"
        )

    @staticmethod
    def _wait_listening(port: int, proc: subprocess.Popen[bytes], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return False
            if _accepting(port):
                return proc.poll() is None
            time.sleep(0.02)
        return False

    def stop(self) -> None:
        """Stop the broker by its pid (SIGTERM, then SIGKILL after 5 s)."""
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process = None

    def restart(self) -> None:
        """Stop and start again on the same port (persistent sessions survive with persistence)."""
        self.stop()
        self.start(self.port)

    def close(self) -> None:
        self.stop()
        self._dir.cleanup()

    def __enter__(self) -> Mosquitto:
        return self.start()

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
