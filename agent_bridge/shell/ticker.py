"""The frame clock: frame ``seq`` is due at ``seq / fps`` seconds since the epoch, and its packets
leave then.

Each tick is built ahead of its due time: the ticker starts frame ``seq`` :attr:`Ticker.lead_s`
before it is due, builds it :data:`SLICE_AGENTS` agents at a time (letting the event loop run
other tasks between slices), has the outputs that can stage encode it
(:meth:`agent_bridge.core.frames.FrameFanout.begin`), sleeps until the due time and only then
hands the packets to the network. The lead follows the work: the slowest build of the last
:data:`LEAD_WINDOW` ticks, times :data:`LEAD_MARGIN`, plus :data:`LEAD_SLACK_S`, between
:data:`MIN_LEAD_S` and one frame period (frame ``seq + 1`` starts only after frame ``seq`` went).

Rules this file keeps:
- frames are the same whatever the lead or the slices: their content depends on ``seq`` and its
  time only (the fan-out is pure); what the lead changes is when news is seen: an utterance fed
  after frame ``seq`` began is first shown in frame ``seq + 1``, so new input waits at most the
  lead longer;
- frames leave in order and never before they are due;
- a tick that is late (built after its due time, or the process stalled) is sent at once, up to
  :data:`CATCH_UP_FRAMES` behind; further behind, the ticker skips to now rather than burst.
  Both are counted (:attr:`Ticker.frames_late`, :attr:`Ticker.skipped`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from agent_bridge.core.frames import FrameFanout

log = logging.getLogger("emomorph.ticker")

#: A ticker less than this many frames late sends the missed frames (each carries its own
#: time, so a viewer's playout buffer can still use them); further behind, it skips to now.
CATCH_UP_FRAMES = 5
#: Agents whose frames are built between two yields to the event loop (about 1 ms of work).
SLICE_AGENTS = 25
#: Ticks whose build times set the lead.
LEAD_WINDOW = 60
#: The lead is the slowest recent build times this, plus LEAD_SLACK_S ...
LEAD_MARGIN = 1.5
LEAD_SLACK_S = 0.002
#: ... and at least this (the event loop's wake-up is about a millisecond late at times).
MIN_LEAD_S = 0.003


@dataclass(frozen=True, slots=True)
class TickTimes:
    """When one tick happened, on the ticker's clock (seconds since the epoch).

    Attributes:
        seq: frame number.
        due: ``seq / fps``.
        began: when its build began.
        built: when its build (and staging) ended.
        sent: when its last packet was handed to the network (and every other output had it).
        longest: the longest the tick held the event loop at once (a slice of its build, its
            staging, or its sending), seconds.
    """

    seq: int
    due: float
    began: float
    built: float
    sent: float
    longest: float


class Ticker:
    """Runs the frame clock over a :class:`FrameFanout` (see the module docstring).

    Args:
        frames: the fan-out to tick.
        fps: frames per second.
        slice_agents: agents built between two yields.
        clock: seconds since the epoch (``time.time``).
        on_tick: called after each tick with its :class:`TickTimes` (must be quick).
    """

    def __init__(
        self,
        frames: FrameFanout,
        fps: float,
        *,
        slice_agents: int = SLICE_AGENTS,
        clock: Callable[[], float] = time.time,
        on_tick: Callable[[TickTimes], None] | None = None,
    ) -> None:
        self.frames = frames
        self.fps = fps
        self.slice_agents = slice_agents
        self._clock = clock
        self._on_tick = on_tick
        self._builds: deque[float] = deque(maxlen=LEAD_WINDOW)
        #: Ticks sent more than a frame late, or skipped over (the process was starved).
        self.frames_late = 0
        #: Frames never sent because the ticker was more than CATCH_UP_FRAMES behind.
        self.skipped = 0
        #: Ticks sent.
        self.ticks = 0

    @property
    def lead_s(self) -> float:
        """How long before its due time the next tick's build starts, seconds."""
        slowest = max(self._builds, default=0.0)
        lead = LEAD_MARGIN * slowest + LEAD_SLACK_S
        return min(max(lead, MIN_LEAD_S), 1.0 / self.fps)

    async def run(self, stop: asyncio.Event) -> None:
        """Tick until ``stop`` is set. A tick that raises is logged and the clock goes on."""
        fps, clock = self.fps, self._clock
        seq = math.floor(clock() * fps)
        while not stop.is_set():
            seq += 1
            due = seq / fps
            now = clock()
            if now - due > CATCH_UP_FRAMES / fps:
                # Far behind (the process was starved): skip to now rather than burst.
                behind = math.floor(now * fps) - seq + 1
                self.skipped += behind
                self.frames_late += 1
                seq = math.floor(now * fps)
                continue
            start = due - self.lead_s
            if start > now:
                await asyncio.sleep(start - now)
            try:
                began = clock()
                builder = self.frames.begin(seq, due)
                longest, mark = 0.0, began
                while not builder.step(self.slice_agents):
                    now = clock()
                    longest = max(longest, now - mark)
                    await asyncio.sleep(0)
                    mark = clock()
                prepared = builder.finish()
                built = clock()
                longest = max(longest, built - mark)
                self._builds.append(built - began)
                await _sleep_until(clock, due)
                mark = clock()
                prepared.send()
            except Exception:
                log.exception("frame %d failed", seq)
                continue
            sent = clock()
            longest = max(longest, sent - mark)
            self.ticks += 1
            if sent - due > 1.0 / fps:
                self.frames_late += 1  # a short stall: the missed frames go at once
            if self._on_tick is not None:
                self._on_tick(TickTimes(seq, due, began, built, sent, longest))
            if due <= built:
                await asyncio.sleep(0)  # let sockets and MQTT run between catch-up frames


async def _sleep_until(clock: Callable[[], float], when: float) -> None:
    """Return once ``clock() >= when`` (asyncio may run a timer a clock tick early, and its
    clock is not the epoch's)."""
    for _ in range(8):
        left = when - clock()
        if left <= 0.0:
            return
        await asyncio.sleep(left)
