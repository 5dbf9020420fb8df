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
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from agent_bridge.config import BridgeConfig
from agent_bridge.logs import setup_logging
from agent_bridge.shell.service import Bridge

log = logging.getLogger("emomorph")

#: Longest wait, once the bridge has stopped, for the threads it started (a worker pool's
#: manager, a queue's feeder) before the process leaves without them: shutdown stays bounded
#: even when one is stuck on a killed worker's pipe.
EXIT_WAIT_S = 2.0

#: A bridge still running this long after its stop signal logs where each of its tasks waits
#: (a hang on the event loop leaves no trace in the threads' stacks).
STOP_REPORT_S = 5.0


async def serve_until_signal(
    bridge: Bridge, on_ready: Callable[[Bridge], Awaitable[None]] | None = None
) -> None:
    """Run ``bridge``; SIGTERM and SIGINT start its graceful shutdown."""
    loop = asyncio.get_running_loop()
    # asyncio.run ends by joining every thread of the loop's default executor, with no time
    # limit (Python 3.11), so one stuck call there (a connect that hangs) would hold the exit
    # for ever. The bridge gets a pool of its own, given up without waiting once it has
    # stopped; leave_when_threads_end then bounds the wait and names the stuck thread.
    pool = ThreadPoolExecutor(thread_name_prefix="emomorph-io")
    loop.set_default_executor(pool)
    report: list[asyncio.TimerHandle] = []

    def stop() -> None:
        bridge.stop()
        if not report:
            report.append(loop.call_later(STOP_REPORT_S, _log_task_stacks, STOP_REPORT_S))

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop)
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
        for handle in report:
            handle.cancel()
        pool.shutdown(wait=False, cancel_futures=True)
        loop.set_default_executor(ThreadPoolExecutor(1, thread_name_prefix="emomorph-exit"))


def _log_task_stacks(after_s: float) -> None:
    """Log every asyncio task of this loop with the chain of awaits it is suspended in."""
    lines = [
        f"{task.get_name()}: {' > '.join(_awaits(task.get_coro()))}" for task in asyncio.all_tasks()
    ]
    log.warning(
        "still stopping %.0f s after the stop signal; tasks: %s", after_s, "; ".join(sorted(lines))
    )


def _awaits(coro: Any, depth: int = 12) -> list[str]:
    where: list[str] = []
    while coro is not None and len(where) < depth:
        frame = getattr(coro, "cr_frame", None) or getattr(coro, "gi_frame", None)
        if frame is None:
            break
        where.append(f"{frame.f_code.co_name}:{frame.f_lineno}")
        coro = getattr(coro, "cr_await", None) or getattr(coro, "gi_yieldfrom", None)
    return where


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
