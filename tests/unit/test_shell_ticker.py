"""The ticker: each tick built ahead of its due time in slices, sent at it, in order; the event
loop runs between slices; far behind, it skips."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence

from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import Hub
from agent_bridge.outputs.base import Frame
from agent_bridge.shell.service import default_engine
from agent_bridge.shell.ticker import CATCH_UP_FRAMES, MIN_LEAD_S, Ticker, TickTimes

FPS = 50.0


class Staged:
    """Records when each tick was staged and sent, by the real clock."""

    name = "staged"

    def __init__(self) -> None:
        self.staged: list[tuple[int, float]] = []
        self.sent: list[tuple[int, float, int]] = []

    def wants(self, agent: str) -> bool:
        return True

    def watchers(self, agent: str) -> int:
        return 0

    def stage(self, frames: Sequence[Frame]) -> Callable[[], None]:
        seq = frames[0].seq
        self.staged.append((seq, time.time()))
        return lambda: self.sent.append((seq, time.time(), len(frames)))

    def consume(self, frames: Sequence[Frame]) -> None:
        self.stage(frames)()

    def sentences(self, *_: object) -> None:
        return None

    def counters(self) -> dict[str, int]:
        return {}

    async def start(self) -> None:
        return None

    async def close(self) -> None:
        return None


def _hub(agents: int) -> Hub:
    hub = Hub(default_engine, max_agents=agents + 1)
    for i in range(agents):
        hub.agent(f"a{i}", time.time())
    return hub


async def _run(ticker: Ticker, seconds: float) -> None:
    stop = asyncio.Event()
    task = asyncio.create_task(ticker.run(stop))
    await asyncio.sleep(seconds)
    stop.set()
    await task


async def test_ticks_are_built_ahead_and_sent_at_their_due_time_in_order() -> None:
    """Every tick is staged before it is due and sent no earlier than due, seq after seq."""
    out = Staged()
    times: list[TickTimes] = []
    ticker = Ticker(FrameFanout(_hub(10), [out]), FPS, on_tick=times.append)
    await _run(ticker, 0.5)
    assert len(out.sent) >= 10
    seqs = [seq for seq, _, _ in out.sent]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for (seq, at, count), (staged_seq, staged_at) in zip(out.sent, out.staged, strict=True):
        assert staged_seq == seq and count == 10
        assert at >= seq / FPS  # never early
        assert staged_at <= at
    # Ahead of time: most ticks were staged before they were due (a loaded machine may delay
    # a few), and the lead stayed within its bounds.
    ahead = sum(staged_at < seq / FPS for seq, staged_at in out.staged)
    assert ahead >= len(out.staged) // 2
    assert MIN_LEAD_S <= ticker.lead_s <= 1.0 / FPS
    assert [t.seq for t in times] == seqs


async def test_other_tasks_run_between_slices() -> None:
    """With 3 agents a slice, a tick of 12 agents yields to the loop between its slices."""
    out = Staged()
    marks: list[tuple[str, int]] = []

    class Watch(Staged):
        def stage(self, frames: Sequence[Frame]) -> Callable[[], None]:
            marks.append(("staged", frames[0].seq))
            return super().stage(frames)

    hub = _hub(12)
    for state in hub.agents.values():
        engine = state.engine
        original = engine.channels_at

        def channels_at(t: float, f: Callable[[float], object] = original) -> object:
            marks.append(("agent", 0))
            return f(t)

        engine.channels_at = channels_at  # type: ignore[method-assign]
    ticker = Ticker(FrameFanout(hub, [out, Watch()]), FPS, slice_agents=3)

    async def other() -> None:
        while True:
            marks.append(("other", 0))
            await asyncio.sleep(0)

    task = asyncio.create_task(other())
    await _run(ticker, 0.2)
    task.cancel()
    # Within one tick's build, other work came between the slices of three agents.
    first = marks.index(("agent", 0))
    build = marks[first : marks.index(("staged", out.sent[0][0]), first)]
    runs = "".join("a" if kind == "agent" else "o" for kind, _ in build).split("o")
    assert max(len(r) for r in runs) <= 3
    assert sum(1 for r in runs if r) == 4


async def test_far_behind_it_skips_to_now() -> None:
    """A ticker whose clock jumps ahead by more than CATCH_UP_FRAMES frames skips, and counts."""
    out = Staged()
    offset = [0.0]
    ticker = Ticker(FrameFanout(_hub(2), [out]), FPS, clock=lambda: time.time() + offset[0])

    async def jump() -> None:
        await asyncio.sleep(0.1)
        offset[0] = (CATCH_UP_FRAMES + 10) / FPS

    await asyncio.gather(_run(ticker, 0.3), jump())
    assert ticker.skipped >= CATCH_UP_FRAMES + 9
    assert ticker.frames_late >= 1
    seqs = [seq for seq, _, _ in out.sent]
    assert seqs == sorted(set(seqs))  # still in order, never twice
