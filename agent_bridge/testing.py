"""Real components for tests: a Mosquitto broker on a free loopback port.

Used by emomorph's own tests and offered to users through the pytest plugin
(:mod:`agent_bridge.pytest_plugin`). No mocks: the broker is the real ``mosquitto`` binary.
"""

from __future__ import annotations

import asyncio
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
import weakref
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from agent_bridge.config import BridgeConfig
    from agent_bridge.outputs import OutputBuilder
    from agent_bridge.shell.service import Bridge


class ComponentMissingError(RuntimeError):
    """A real component a test needs (mosquitto, chromium, EGL) is not installed."""


def in_ci() -> bool:
    """True under CI, where a missing component must fail a test rather than skip it."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


class Mosquitto:
    """A ``mosquitto`` process with its own config, on a free port of 127.0.0.1.

    The port is chosen at random and the broker itself binds it; when it is taken, the broker
    exits and another port is tried (never bind-close-reuse, which races with other processes).

    Example:
        >>> with Mosquitto() as broker:   # doctest: +SKIP
        ...     print(broker.url)         # mqtt://127.0.0.1:49152
    """

    def __init__(self, *, persistence: bool = False, extra_config: str = "") -> None:
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        if not Path(exe).exists():
            raise ComponentMissingError("mosquitto is not installed (apt-get install mosquitto)")
        self._exe = exe
        self._dir = tempfile.TemporaryDirectory(prefix="emomorph-mosquitto-")
        self.persistence = persistence
        self.extra_config = extra_config
        self.port = 0
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return Path(self._dir.name) / "mosquitto.log"

    def _config(self, port: int) -> str:
        lines = [
            f"listener {port} 127.0.0.1",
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

    def start(self, port: int | None = None) -> Mosquitto:
        """Start the broker (on ``port``, or the previous port on a restart, or a random one).

        Raises:
            RuntimeError: no broker came up after several tries.
        """
        wanted = port or self.port
        for _ in range(20):
            candidate = wanted or random.randint(20000, 60000)  # noqa: S311 - not crypto
            conf = Path(self._dir.name) / "mosquitto.conf"
            conf.write_text(self._config(candidate))
            proc = subprocess.Popen(  # noqa: S603 - fixed binary, our own config
                [self._exe, "-c", str(conf)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            if self._wait_listening(candidate, proc):
                self.port, self.process = candidate, proc
                return self
            proc.kill()
            proc.wait()
            if wanted:  # a restart on a fixed port: the old socket may linger briefly
                time.sleep(0.2)
        raise RuntimeError(f"mosquitto did not start; log: {self.log_path}")

    @staticmethod
    def _wait_listening(port: int, proc: subprocess.Popen[bytes], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return False
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    return True
            except OSError:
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


class BridgeProcess:
    """An ``emomorph serve`` subprocess on a random free HTTP port, for integration tests.

    Example:
        >>> with BridgeProcess(broker.url, client_id="b1") as bridge:   # doctest: +SKIP
        ...     print(bridge.http_url)                                    # http://127.0.0.1:PORT
    """

    def __init__(
        self,
        broker_url: str,
        *,
        client_id: str,
        extra_args: tuple[str, ...] = (),
        env: dict[str, str] | None = None,
    ) -> None:
        self.broker_url = broker_url
        self.client_id = client_id
        self.extra_args = extra_args
        self.env = env
        self.port = 0
        self.process: subprocess.Popen[bytes] | None = None
        self._log = tempfile.NamedTemporaryFile(prefix="emomorph-bridge-", suffix=".log")  # noqa: SIM115
        # Tests often start and stop a bridge by hand (restarts) without the context manager:
        # the log still gets closed when the object goes, not left to a ResourceWarning.
        self._close_log = weakref.finalize(self, self._log.close)

    @property
    def http_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def log_text(self) -> str:
        """Everything the process wrote to stdout and stderr so far."""
        return Path(self._log.name).read_text(errors="replace")

    def start(self, timeout: float = 60.0) -> BridgeProcess:
        """Start and wait until ``/healthz`` says the broker is connected.

        Raises:
            RuntimeError: it exited or did not become healthy in time (the log is attached).
        """
        import json
        import sys
        import urllib.request

        for _ in range(10):
            port = random.randint(20000, 60000)  # noqa: S311 - not crypto
            cmd = [
                sys.executable,
                "-m",
                "agent_bridge",
                "serve",
                "--broker",
                self.broker_url,
                "--http",
                f"127.0.0.1:{port}",
                "--client-id",
                self.client_id,
                *self.extra_args,
            ]
            env = {**os.environ, **(self.env or {})}
            proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env)  # noqa: S603
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and proc.poll() is None:
                try:
                    with urllib.request.urlopen(
                        f"http://127.0.0.1:{port}/healthz", timeout=1
                    ) as resp:
                        if json.loads(resp.read()).get("broker_connected"):
                            self.port, self.process = port, proc
                            return self
                except OSError:
                    pass
                time.sleep(0.1)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
                break
            if "address already in use" not in self.log_text().lower():
                break
        raise RuntimeError(f"bridge did not start:\n{self.log_text()[-4000:]}")

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, then wait; returns the exit status (SIGKILL after ``timeout``)."""
        if self.process is None:
            return 0
        proc, self.process = self.process, None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                return proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                return -9
        return int(proc.returncode)

    def __enter__(self) -> BridgeProcess:
        return self.start()

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
        self.close()

    def close(self) -> None:
        """Close and delete the log file (after :meth:`stop`)."""
        self._close_log()


@contextlib.asynccontextmanager
async def bridge_in_process(
    config: BridgeConfig,
    *,
    ready_within: float = 60.0,
    stop_within: float = 20.0,
    outputs: Sequence[OutputBuilder] | None = None,
) -> AsyncIterator[Bridge]:
    """Run a :class:`~agent_bridge.shell.service.Bridge` on the running loop until the block ends.

    Yields once the bridge is ready (HTTP port bound, broker connected). A bridge that fails to
    start raises its own exception here, not a timeout. ``outputs`` replaces the registered
    output builders (a test adds its own output this way).
    """
    from agent_bridge.outputs import OUTPUTS
    from agent_bridge.shell.service import Bridge

    service = Bridge(config, outputs=OUTPUTS if outputs is None else outputs)
    task = asyncio.create_task(service.run(), name="bridge-in-process")
    ready = asyncio.create_task(service.ready.wait())
    try:
        await asyncio.wait({task, ready}, timeout=ready_within, return_when="FIRST_COMPLETED")
    finally:
        ready.cancel()
    if task.done():
        task.result()  # raises why it stopped
        raise RuntimeError("the bridge stopped before it was ready")
    if not service.ready.is_set():
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        raise TimeoutError(f"the bridge was not ready within {ready_within:g} s")
    try:
        yield service
    finally:
        service.stop()
        async with asyncio.timeout(stop_within):
            await task
