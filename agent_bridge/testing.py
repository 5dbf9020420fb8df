"""Real components for tests: a Mosquitto broker on a free loopback port, a bridge process.

Used by emomorph's own tests and offered to users through the pytest plugin
(:mod:`agent_bridge.pytest_plugin`). No mocks: the broker is the real ``mosquitto`` binary.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import tempfile
import time
import weakref
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from agent_bridge.shell.mosquitto import ComponentMissingError, Mosquitto, spare_port

if TYPE_CHECKING:
    from agent_bridge.config import BridgeConfig
    from agent_bridge.outputs import OutputBuilder
    from agent_bridge.shell.service import Bridge

__all__ = [
    "BridgeProcess",
    "ComponentMissingError",
    "Mosquitto",
    "bridge_in_process",
    "in_ci",
    "spare_port",
]


def in_ci() -> bool:
    """True under CI, where a missing component must fail a test rather than skip it."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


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
        import http.client
        import json
        import sys
        import urllib.request

        for _ in range(10):
            port = spare_port()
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
            try:
                while time.monotonic() < deadline and proc.poll() is None:
                    try:
                        with urllib.request.urlopen(
                            f"http://127.0.0.1:{port}/healthz", timeout=1
                        ) as resp:
                            if json.loads(resp.read()).get("broker_connected"):
                                self.port, self.process = port, proc
                                return self
                    except (OSError, ValueError, http.client.HTTPException):
                        pass  # not up yet, or an answer cut short: ask again
                    time.sleep(0.1)
            except BaseException:
                # Interrupted (a timeout, Ctrl-C): leave no bridge running behind the caller.
                proc.kill()
                proc.wait()
                raise
            if proc.poll() is None:
                proc.kill()
                proc.wait()
                break
            if "address already in use" not in self.log_text().lower():
                break
        raise RuntimeError(f"bridge did not start:\n{self.log_text()[-4000:]}")

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, then wait; returns the exit status (SIGKILL after ``timeout``, once the
        bridge has written its threads' stacks to its log with SIGUSR1)."""
        if self.process is None:
            return 0
        proc, self.process = self.process, None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                return proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGUSR1)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(1.0)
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
