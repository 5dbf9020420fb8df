"""Running a bridge as a process: logging, signals, exit status."""

from __future__ import annotations

import asyncio
import faulthandler
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any

from agent_bridge.config import BridgeConfig
from agent_bridge.logs import setup_logging
from agent_bridge.shell.service import Bridge

log = logging.getLogger("emomorph")

#: Longest wait, once the bridge has stopped, for the threads it started (a worker pool's
#: manager, a queue's feeder) before the process leaves without them: shutdown stays bounded
#: even when one is stuck on a killed worker's pipe.
EXIT_WAIT_S = 2.0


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
    status = run_reporting_os_errors(serve_until_signal(bridge), "emomorph serve")
    leave_when_threads_end(status)
    return status


def leave_when_threads_end(status: int, wait_s: float = EXIT_WAIT_S) -> None:
    """Wait up to ``wait_s`` for this process's other non-daemon threads; if some are still
    running then, log which (and every thread's stack) and exit with ``status`` at once, rather
    than let the interpreter wait on them for ever. Call it from a process's entry point only."""
    deadline = time.monotonic() + wait_s
    for thread in threading.enumerate():
        if thread is not threading.current_thread() and not thread.daemon:
            thread.join(max(0.0, deadline - time.monotonic()))
    stuck = [
        t.name
        for t in threading.enumerate()
        if t is not threading.current_thread() and not t.daemon and t.is_alive()
    ]
    if not stuck:
        return
    log.warning(
        "leaving with %d thread(s) still running after %.1f s: %s; their stacks follow",
        len(stuck),
        wait_s,
        ", ".join(stuck),
    )
    faulthandler.dump_traceback(all_threads=True)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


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
