"""The bridge process leaves within a bound even when a thread it started is stuck."""

from __future__ import annotations

import subprocess
import sys

STUCK = """
import threading
from agent_bridge.shell.runner import leave_when_threads_end
threading.Thread(target=threading.Event().wait, name="stuck-feeder").start()
leave_when_threads_end(3, wait_s=0.2)
print("returned")
"""

DONE = """
import threading, time
from agent_bridge.shell.runner import leave_when_threads_end
threading.Thread(target=time.sleep, args=(0.1,), name="short").start()
leave_when_threads_end(0, wait_s=5.0)
print("returned")
"""

# A bridge whose default-executor call never returns, then stops at once (SIGTERM).
STUCK_EXECUTOR = """
import asyncio, logging, os, signal, sys, threading
from agent_bridge.shell.runner import leave_when_threads_end, serve_until_signal
logging.basicConfig(level=logging.INFO, stream=sys.stderr)

class Bridge:
    def __init__(self):
        self.stopped = asyncio.Event()
    def stop(self):
        self.stopped.set()
    async def run(self):
        loop = asyncio.get_running_loop()
        self.call = loop.run_in_executor(None, threading.Event().wait)
        os.kill(os.getpid(), signal.SIGTERM)
        await self.stopped.wait()

asyncio.run(serve_until_signal(Bridge()))
print("returned")
leave_when_threads_end(0, wait_s=0.2)
"""

# A bridge that does not stop: its tasks' awaits are logged after STOP_REPORT_S.
SLOW_STOP = """
import asyncio, logging, os, signal, sys
from agent_bridge.shell import runner
logging.basicConfig(level=logging.INFO, stream=sys.stderr)
runner.STOP_REPORT_S = 0.2

async def hold_the_broker(seconds):
    await asyncio.sleep(seconds)

class Bridge:
    def stop(self):
        pass
    async def run(self):
        os.kill(os.getpid(), signal.SIGTERM)
        await hold_the_broker(0.6)

asyncio.run(runner.serve_until_signal(Bridge()))
"""


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )


def test_a_stuck_thread_is_named_and_left_behind() -> None:
    """A thread that never ends: the process exits with the given status after the wait,
    naming the thread and writing the stacks, instead of hanging at interpreter exit."""
    done = _run(STUCK)
    assert done.returncode == 3, done.stderr
    assert "returned" not in done.stdout
    assert "stuck-feeder" in done.stderr
    assert "most recent call first" in done.stderr  # the stacks


def test_threads_that_end_are_waited_for() -> None:
    """Threads that end within the wait are joined and the caller goes on normally."""
    done = _run(DONE)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "returned"
    assert "leaving with" not in done.stderr


def test_a_stuck_default_executor_call_does_not_hold_the_exit() -> None:
    """asyncio.run joins its default executor's threads without a limit; the bridge's own
    pool is given up once it has stopped, so the process leaves, naming the stuck thread."""
    done = _run(STUCK_EXECUTOR)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "returned"
    assert "emomorph-io" in done.stderr


def test_a_bridge_slow_to_stop_logs_where_its_tasks_wait() -> None:
    done = _run(SLOW_STOP)
    assert done.returncode == 0, done.stderr
    assert "still stopping 0 s after the stop signal" in done.stderr
    assert "hold_the_broker" in done.stderr and "sleep" in done.stderr
