"""Running a bridge as a process: logging, signals, exit status."""

from __future__ import annotations

import asyncio
import faulthandler
import logging
import signal
import sys
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any

from agent_bridge.config import BridgeConfig
from agent_bridge.logs import setup_logging
from agent_bridge.shell.service import Bridge

log = logging.getLogger("emomorph")


async def serve_until_signal(
    bridge: Bridge, on_ready: Callable[[Bridge], Awaitable[None]] | None = None
) -> None:
    """Run ``bridge``; SIGTERM and SIGINT start its graceful shutdown."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, bridge.stop)
    try:
        if on_ready is None:
            await bridge.run()
            return
        async with asyncio.TaskGroup() as tg:
            tg.create_task(bridge.run(), name="bridge")
            await on_ready(bridge)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)


def run_bridge(config: BridgeConfig) -> int:
    """Run the bridge in this process until SIGTERM/SIGINT; returns the exit status.

    SIGUSR1 writes every thread's stack to stderr and goes on: how to see where a bridge that
    does not stop (or does not answer) is waiting.
    """
    setup_logging(json_lines=config.log.json, level=config.log.level)
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    bridge = Bridge(config)
    return run_reporting_os_errors(serve_until_signal(bridge), "emomorph serve")


def run_reporting_os_errors(main: Coroutine[Any, Any, None], prog: str) -> int:
    """``asyncio.run(main)``; an OSError (a port taken, say) anywhere in its task groups is
    one line on stderr and exit status 1, not a traceback."""
    failures: list[str] = []
    try:
        asyncio.run(main)
    except* OSError as group:
        failures = [str(e) for e in group.exceptions]
    for failure in failures:
        sys.stderr.write(f"{prog}: {failure}\n")
    return 1 if failures else 0
