"""Animation engine: the cost of one frame (channels, then rig weights) on one core.

Target: one frame of a 52-target ARKit rig with every layer on (emotion, mouth, eyes, head) in at
most 20 us on one core, so one process can animate thousands of agents at 30 fps. Rows for the
speech layers alone (the paper's face) stand beside it; so does the first layout of a fed 6 s
utterance (it runs inside the next frame tick). Run: ``python -m bench animation``.
"""

from __future__ import annotations

import math
import os
import statistics
import time
import timeit
from collections.abc import Callable

import numpy as np

from agent_bridge.animation import Engine, EngineConfig, load_profile
from schemas import VISEMES, Analysis, Magnitudes, SentenceAnalysis, VisemeTrack

TITLE = "Animation engine: one frame"
TARGET_US = 20.0


def _utterance(utterance: str, duration: float, seed: int, visemes: bool = False) -> Analysis:
    """A speech-like utterance: three sentences and a 4 Hz syllable envelope at 100 Hz (and,
    with ``visemes``, a 100 Hz viseme track of a few active visemes per frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(math.ceil(duration * 100)) / 100
    env = -50 + 25 * np.sin(2 * np.pi * 4 * t) + rng.normal(0, 2, len(t))
    third = duration / 3
    sentences = tuple(
        SentenceAnalysis(
            i, i * third + 0.1, (i + 1) * third - 0.1, Magnitudes(*rng.uniform(0, 1, 5))
        )
        for i in range(3)
    )
    track = None
    if visemes:
        frames = rng.uniform(0, 1, (len(t), len(VISEMES))) * (rng.uniform(0, 1, (len(t), 15)) < 0.2)
        track = VisemeTrack.from_weights(frames.tolist(), 100.0)
    return Analysis(
        "bench",
        utterance,
        duration,
        sentences,
        100.0,
        tuple(float(v) for v in np.clip(env, -100, 0)),
        "bench",
        visemes=track,
    )


def _first_layout_us(analysis: Analysis, runs: int) -> tuple[float, float]:
    """(best, median) microseconds of the first ``channels_at`` after ``feed`` on a fresh engine
    with every layer: the layout of the fed utterance (each layer derives its data once)."""
    took = []
    for _ in range(runs):
        engine = Engine(seed=1)
        engine.feed(analysis, 0.0)
        start = time.perf_counter()
        engine.channels_at(0.5)
        took.append(time.perf_counter() - start)
    return min(took) * 1e6, statistics.median(took) * 1e6


def _per_call_us(fn: Callable[[], object], number: int, repeat: int) -> tuple[float, float]:
    """(best, median) microseconds per call over ``repeat`` runs of ``number`` calls.

    The best run is the figure least disturbed by other processes on a shared machine (timeit's
    own advice); the median shows how much the load moved it.
    """
    runs = timeit.repeat(fn, number=number, repeat=repeat)
    return min(runs) / number * 1e6, statistics.median(runs) / number * 1e6


def _load() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return "load unknown"
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) on {os.cpu_count()} CPUs"


def _pin_one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError):
        return "not pinned (no sched_setaffinity)"
    return f"pinned to CPU {cpu}"


def _row(label: str, targets: str, timing: tuple[float, float], bold: bool = False) -> str:
    best, median = timing
    cell = f"**{best:.2f}**" if bold else f"{best:.2f}"
    return f"| {label} | {targets} | {cell} | {median:.2f} |"


def run(quick: bool) -> str:
    pinned = _pin_one_core()
    number, repeat = (2_000, 3) if quick else (50_000, 7)
    lines = [
        f"One process, {pinned}; {repeat} runs of {number:,} calls, microseconds per call "
        f"(best run, and median run); {_load()} when it started. The engine holds two fed 6 s "
        "utterances (interrupt mode); frames are taken while talking, so every ramp, the "
        "envelope mouth and the mouth-region limit are live.",
        "",
        "| measurement | rig targets | us per call (best) | us per call (median) |",
        "| --- | ---: | ---: | ---: |",
    ]
    times = [5.5 + k / 30 for k in range(90)]  # spread over the timeline's events
    for mouth in ("envelope", "oscillator"):
        engine = Engine.speech_only(EngineConfig(mouth=mouth))  # type: ignore[arg-type]
        engine.feed(_utterance("u1", 6.0, 1), 0.0)
        engine.feed(_utterance("u2", 6.0, 2), 5.0)
        cycle = iter(times * (number * repeat // len(times) + 2))
        timing = _per_call_us(lambda e=engine, c=cycle: e.channels_at(next(c)), number, repeat)
        lines.append(_row(f"`engine.channels_at(t)`, speech layers, {mouth} mouth", "-", timing))
    engine = Engine(seed=1)
    engine.feed(_utterance("u1", 6.0, 1), 0.0)
    engine.feed(_utterance("u2", 6.0, 2), 5.0)
    channels = engine.channels_at(6.0)
    if not (channels.talking and channels.mouth_limit < 1.0):
        raise RuntimeError("the weights benchmark must run on a talking frame")
    for name in ("arkit", "vrm", "emotion"):
        rig = load_profile(name).rig()
        sparse = _per_call_us(lambda r=rig: r.weights(channels), number, repeat)
        dense = _per_call_us(lambda r=rig: r.weights_numpy(channels), number, repeat)
        lines.append(
            _row(f"`rig.weights(ch)`, floats over sparse columns, {name}", str(len(rig)), sparse)
        )
        lines.append(
            _row(f"`rig.weights_numpy(ch)`, numpy matrix product, {name}", str(len(rig)), dense)
        )
    cycle = iter(times * (number * repeat // len(times) + 2))
    living = _per_call_us(lambda: engine.channels_at(next(cycle)), number, repeat)
    lines.append(_row("`engine.channels_at(t)`, every layer (eyes, head)", "-", living))
    arkit = load_profile("arkit").rig()
    speech = Engine.speech_only()
    speech.feed(_utterance("u1", 6.0, 1), 0.0)
    speech.feed(_utterance("u2", 6.0, 2), 5.0)
    cycle = iter(times * (number * repeat // len(times) + 2))
    paper = _per_call_us(lambda: speech.frame_at(next(cycle), arkit), number, repeat)
    lines.append(_row("`engine.frame_at(t, rig)`, ARKit, speech layers", str(len(arkit)), paper))
    cycle = iter(times * (number * repeat // len(times) + 2))
    frame = _per_call_us(lambda: engine.frame_at(next(cycle), arkit), number, repeat)
    lines.append(
        _row("**`engine.frame_at(t, rig)`**, ARKit, every layer", str(len(arkit)), frame, True)
    )
    feed_engine = Engine()
    long_utterance = _utterance("long", 60.0, 3)
    feed = _per_call_us(lambda: feed_engine.feed(long_utterance, 0.0), 5 if quick else 20, 3)
    lines.append(
        f"| `engine.feed(analysis, start)`, 60 s utterance (6,000 envelope points) | - | "
        f"{feed[0]:,.0f} | {feed[1]:,.0f} |"
    )
    for label, spoken in (("with visemes", True), ("no viseme track", False)):
        layout = _first_layout_us(_utterance("six", 6.0, 4, visemes=spoken), 5 if quick else 30)
        lines.append(
            f"| first layout after `feed`, 6 s utterance {label}, every layer | - | "
            f"{layout[0]:,.0f} | {layout[1]:,.0f} |"
        )
    best = frame[0]
    lines += [
        "",
        f"One ARKit frame with every layer (channels + 52 weights): **{best:.1f} us** best, "
        f"{frame[1]:.1f} us median (target <= {TARGET_US:.0f} us: "
        f"{'met' if best <= TARGET_US else 'NOT met'}; speech layers alone {paper[0]:.1f} us); "
        f"about {1e6 / best / 30:,.0f} agents at 30 fps per core. `Rig.weights` uses the float "
        "loop; the numpy path is the reference it is tested against. `feed` runs once per "
        "utterance (envelope smoothing and the timeline), not per frame; the first layout after "
        "it runs in the next frame tick (visemes coarticulated, syllables found: once per "
        "utterance).",
    ]
    return "\n".join(lines)
