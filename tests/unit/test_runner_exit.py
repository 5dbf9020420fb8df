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
