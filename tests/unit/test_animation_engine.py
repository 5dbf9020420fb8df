"""Properties of the animation engine: ranges, smoothness, frame-rate independence, rest, order."""

from __future__ import annotations

import math
import random
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.animation import (
    CHANNELS,
    NEUTRAL_CHANNELS,
    Channels,
    ConfigError,
    Engine,
    EngineConfig,
    load_profile,
)
from schemas import Analysis, Magnitudes, SentenceAnalysis

RIGS = {name: load_profile(name).rig() for name in ("emotion", "arkit", "vrm")}
EMOTION_NAMES = CHANNELS[:5]


def make_analysis(
    utterance: str,
    duration: float,
    sentences: list[tuple[float, float, tuple[float, ...]]],
    seed: int = 0,
    rate: float = 100.0,
) -> Analysis:
    """An analysis with the given spans and a random syllable-like envelope (dB)."""
    rng = np.random.default_rng(seed)
    n = math.ceil(duration * rate)
    t = np.arange(n) / rate
    syllables = 0.5 + 0.5 * np.sin(2 * np.pi * 4.0 * t + rng.uniform(0, 6))
    voiced = np.zeros(n, dtype=bool)
    for s0, e0, _ in sentences:
        voiced |= (t >= s0) & (t < e0)
    env = np.where(voiced, -55 + 30 * syllables + rng.normal(0, 2, n), -90 + rng.normal(0, 3, n))
    return Analysis(
        agent="agent",
        utterance=utterance,
        duration=duration,
        sentences=tuple(
            SentenceAnalysis(i, s0, e0, Magnitudes(*m)) for i, (s0, e0, m) in enumerate(sentences)
        ),
        envelope_rate=rate,
        envelope_db=tuple(float(v) for v in np.clip(env, -100, 0)),
        model="test",
    )


@st.composite
def analyses(draw: st.DrawFn, utterance: str = "u1") -> Analysis:
    """Random utterances: 0-4 sentences with random spans and magnitudes."""
    duration = draw(st.floats(0.3, 5.0))
    n = draw(st.integers(0, 4))
    cuts = sorted(draw(st.lists(st.floats(0.0, duration), min_size=2 * n, max_size=2 * n)))
    unit = st.floats(0.0, 1.0)
    sentences = [
        (cuts[2 * i], cuts[2 * i + 1], tuple(draw(unit) for _ in range(5))) for i in range(n)
    ]
    return make_analysis(utterance, duration, sentences, seed=draw(st.integers(0, 2**16)))


configs = st.builds(
    EngineConfig,
    attack_s=st.floats(0.05, 1.0),
    release_s=st.floats(0.05, 1.0),
    relax_s=st.floats(0.1, 2.0),
    blend_s=st.floats(0.05, 0.5),
    mouth=st.sampled_from(["envelope", "oscillator"]),
    mouth_region_limit=st.floats(0.0, 1.0),
    on_new_utterance=st.sampled_from(["interrupt", "queue"]),
)


def trajectory(
    engine: Engine, t0: float, t1: float, fps: float
) -> tuple[np.ndarray, list[Channels]]:
    times = t0 + np.arange(int((t1 - t0) * fps) + 1) / fps
    return times, [engine.channels_at(t) for t in times]


def emotion_values(ch: Channels) -> tuple[float, ...]:
    return (*ch.as_tuple()[:5], ch.mouth_limit)


@settings(max_examples=60, deadline=None)
@given(
    config=configs,
    first=analyses("u1"),
    second=analyses("u2"),
    gap=st.floats(-1.0, 6.0),
    probes=st.lists(st.floats(-2.0, 20.0), max_size=30),
)
def test_channels_and_weights_are_finite_and_in_unit_range(
    config: EngineConfig, first: Analysis, second: Analysis, gap: float, probes: list[float]
) -> None:
    """Every channel and every rig weight is finite and within [0, 1] at any time."""
    engine = Engine.speech_only(config)
    engine.feed(first, 1.0)
    engine.feed(second, 1.0 + first.duration + gap)
    for t in [*probes, *np.linspace(0.0, 15.0, 120)]:
        ch = engine.channels_at(t)
        values = np.array([*ch.as_tuple(), ch.mouth_limit])
        assert np.all(np.isfinite(values))
        assert np.all((values >= 0.0) & (values <= 1.0))
        for rig in RIGS.values():
            w = engine.frame_at(t, rig)
            assert w.dtype == np.float64
            assert w.shape == (len(rig.targets),)
            assert np.all(np.isfinite(w))
            assert np.all((w >= 0.0) & (w <= 1.0))


@settings(max_examples=40, deadline=None)
@given(config=configs, first=analyses("u1"), second=analyses("u2"), gap=st.floats(-1.0, 3.0))
def test_per_frame_change_is_bounded(
    config: EngineConfig, first: Analysis, second: Analysis, gap: float
) -> None:
    """Emotion channels move at most 1.5/T per second and the mouth at its documented rate."""
    engine = Engine.speech_only(config)
    engine.feed(first, 0.0)
    engine.feed(second, first.duration + gap)
    rest = engine.rest_time()
    assert rest is not None
    dt = 1.0 / 240.0
    _, frames = trajectory(engine, -0.1, rest + 0.2, 240.0)
    emotions = np.array([emotion_values(c) for c in frames])
    mouth = np.array([c.mouthOpen for c in frames])
    step = np.abs(np.diff(emotions, axis=0)).max()
    assert step <= config.max_emotion_rate * dt + 1e-9
    if config.mouth == "envelope":
        rise = (1.0 - math.exp(-1.0 / (100.0 * config.mouth_attack_s))) * 100.0
        fall = (1.0 - math.exp(-1.0 / (100.0 * config.mouth_release_s))) * 100.0
        mouth_rate = max(rise, fall, 1.5 / config.mouth_release_s)
    else:
        mouth_rate = config.oscillator_rate
    assert np.abs(np.diff(mouth)).max() <= (mouth_rate + 1.5 / config.mouth_release_s) * dt + 1e-9


@settings(max_examples=40, deadline=None)
@given(
    config=configs,
    first=analyses("u1"),
    second=analyses("u2"),
    gap=st.floats(-1.0, 3.0),
    t0=st.floats(-0.5, 0.5),
)
def test_30_and_60_fps_sample_the_same_trajectory(
    config: EngineConfig, first: Analysis, second: Analysis, gap: float, t0: float
) -> None:
    """30 fps frames equal every other 60 fps frame; in between, 60 fps stays on the same curve."""
    engine = Engine.speech_only(config)
    engine.feed(first, 0.0)
    engine.feed(second, first.duration + gap)
    end = (engine.rest_time() or 0.0) + 0.5
    _, at30 = trajectory(engine, t0, end, 30.0)
    _, at60 = trajectory(engine, t0, end, 60.0)
    a30 = np.array([emotion_values(c) for c in at30])
    a60 = np.array([emotion_values(c) for c in at60])
    n = min(len(a30), (len(a60) + 1) // 2)
    np.testing.assert_allclose(a60[: 2 * n : 2], a30[:n], atol=1e-12)
    # A 60 fps midpoint lies within max_rate * (1/60) of both 30 fps neighbours.
    mid = a60[1 : 2 * n - 1 : 2]
    tolerance = config.max_emotion_rate / 60.0 + 1e-9
    assert np.abs(mid - a30[: n - 1]).max(initial=0.0) <= tolerance
    assert np.abs(mid - a30[1:n]).max(initial=0.0) <= tolerance


@settings(max_examples=40, deadline=None)
@given(
    analysis=analyses(),
    start=st.floats(-100.0, 100.0),
    relax=st.floats(0.3, 3.0),
    mouth=st.sampled_from(["envelope", "oscillator"]),
)
def test_face_returns_to_neutral_after_the_relax_time(
    analysis: Analysis, start: float, relax: float, mouth: str
) -> None:
    """From the end of the audio plus relax_s on, every channel and weight is exactly 0."""
    config = EngineConfig(relax_s=relax, mouth=mouth)  # type: ignore[arg-type]
    engine = Engine.speech_only(config)
    engine.feed(analysis, start)
    end = max([analysis.duration] + [s.end for s in analysis.sentences])
    rest = engine.rest_time()
    assert rest is not None
    settle = start + end + relax
    if mouth == "envelope":
        assert rest <= settle + 1e-9
    for t in (settle, settle + 0.01, settle + 1.0, settle + 1e6):
        if mouth == "envelope" or t >= rest:
            assert engine.channels_at(t) == NEUTRAL_CHANNELS
            assert not engine.frame_at(t, RIGS["arkit"]).any()


@settings(max_examples=30, deadline=None)
@given(
    config=configs,
    first=analyses("u1"),
    second=analyses("u2"),
    gap=st.floats(-1.0, 3.0),
    seed=st.integers(0, 1000),
)
def test_query_order_does_not_matter(
    config: EngineConfig, first: Analysis, second: Analysis, gap: float, seed: int
) -> None:
    """channels_at is a pure function of t: shuffled queries give identical answers."""
    engine = Engine.speech_only(config)
    engine.feed(first, 0.0)
    engine.feed(second, first.duration + gap)
    times = list(np.linspace(-1.0, 12.0, 200))
    ordered = [engine.channels_at(t) for t in times]
    shuffled = times[:]
    random.Random(seed).shuffle(shuffled)
    answers = {t: engine.channels_at(t) for t in shuffled}
    assert [answers[t] for t in times] == ordered
    other = Engine.speech_only(config)  # fed in the other order
    other.feed(second, first.duration + gap)
    other.feed(first, 0.0)
    assert [other.channels_at(t) for t in times] == ordered


def test_identical_frames_in_another_process() -> None:
    """Another interpreter with another hash seed computes bit-identical frames."""
    script = textwrap.dedent(
        """
        import sys
        sys.path.insert(0, sys.argv[1])
        from test_animation_engine import RIGS, make_analysis
        from agent_bridge.animation import Engine
        e = Engine.speech_only()
        e.feed(make_analysis("u1", 3.0, [(0.4, 1.5, (0.9, 0, 0, 0, 0.2)),
                                         (1.7, 2.8, (0, 0.7, 0.1, 0, 0))], seed=7), 5.0)
        e.feed(make_analysis("u2", 2.0, [(0.1, 1.8, (0, 0, 0.8, 0.3, 0))], seed=8), 7.2)
        for k in range(400):
            print(repr(e.frame_at(4.9 + k / 60, RIGS["arkit"]).tolist()))
        """
    )
    here = str(__import__("pathlib").Path(__file__).parent)
    runs = [
        subprocess.run(
            [sys.executable, "-c", script, here],
            capture_output=True,
            text=True,
            check=True,
            env={**__import__("os").environ, "PYTHONHASHSEED": seed},
        ).stdout
        for seed in ("1", "2")
    ]
    assert runs[0] == runs[1]
    engine = Engine.speech_only()
    engine.feed(make_analysis("u2", 2.0, [(0.1, 1.8, (0, 0, 0.8, 0.3, 0))], seed=8), 7.2)
    engine.feed(
        make_analysis(
            "u1", 3.0, [(0.4, 1.5, (0.9, 0, 0, 0, 0.2)), (1.7, 2.8, (0, 0.7, 0.1, 0, 0))], seed=7
        ),
        5.0,
    )
    here_frames = "".join(
        repr(engine.frame_at(4.9 + k / 60, RIGS["arkit"]).tolist()) + "\n" for k in range(400)
    )
    assert runs[0] == here_frames


def test_channels_follow_sentences_hold_between_and_relax() -> None:
    """During a sentence the channels reach its magnitudes; between sentences they hold."""
    config = EngineConfig(attack_s=0.2, release_s=0.3, relax_s=1.0)
    engine = Engine.speech_only(config)
    analysis = make_analysis(
        "u1", 4.0, [(0.5, 1.5, (0.8, 0, 0, 0, 0.4)), (2.5, 3.5, (0.2, 0.6, 0, 0, 0))]
    )
    engine.feed(analysis, 10.0)
    assert engine.channels_at(10.4).happy == 0.0
    assert engine.channels_at(10.6).happy == pytest.approx(0.4)  # smoothstep(0.5) = 0.5
    at = engine.channels_at(10.7)
    assert (at.happy, at.surprised) == (0.8, 0.4)
    assert at.talking
    assert engine.channels_at(12.0).happy == 0.8  # held in the pause
    assert engine.channels_at(12.0).talking  # between first start and last end
    later = engine.channels_at(12.85)
    assert (later.happy, later.sad, later.surprised) == (0.2, 0.6, 0.0)
    assert engine.channels_at(14.5).sad == pytest.approx(0.3)  # halfway through relax
    assert engine.channels_at(15.0) == NEUTRAL_CHANNELS
    assert engine.channels_at(9.0) == NEUTRAL_CHANNELS


def test_mouth_region_limit_eases_in_while_talking() -> None:
    """mouth_limit goes to mouth_region_limit while talking and back to 1 afterwards."""
    engine = Engine.speech_only(EngineConfig(mouth_region_limit=0.25, blend_s=0.2))
    engine.feed(make_analysis("u1", 3.0, [(0.5, 2.0, (1, 0, 0, 0, 0))]), 0.0)
    assert engine.channels_at(0.4).mouth_limit == 1.0
    assert engine.channels_at(0.6).mouth_limit == pytest.approx(0.625)
    assert engine.channels_at(1.0).mouth_limit == pytest.approx(0.25)
    assert engine.channels_at(2.3).mouth_limit == 1.0
    rig = RIGS["arkit"]
    w = dict(zip(rig.targets, engine.frame_at(1.0, rig), strict=True))
    assert w["mouthSmileLeft"] == pytest.approx(0.25)  # limited from 1.0
    assert w["cheekSquintLeft"] == pytest.approx(0.7)  # not a mouth-region target


def test_interrupt_blends_into_the_new_utterance() -> None:
    """A new utterance cuts the current one at its start; the expression blends, never jumps."""
    engine = Engine.speech_only(EngineConfig(blend_s=0.2, attack_s=0.3, release_s=0.3))
    engine.feed(make_analysis("a", 5.0, [(0.0, 5.0, (1, 0, 0, 0, 0))]), 0.0)
    engine.feed(make_analysis("b", 3.0, [(0.1, 3.0, (0, 1, 0, 0, 0))]), 2.0)
    assert engine.channels_at(1.99).utterance == "a"
    assert engine.channels_at(2.0).utterance == "b"
    before, after = engine.channels_at(2.0 - 1e-6), engine.channels_at(2.0)
    assert abs(before.happy - after.happy) < 1e-4
    assert abs(before.mouthOpen - after.mouthOpen) < 1e-3
    settled = engine.channels_at(2.5)
    assert (settled.happy, settled.sad) == (0.0, 1.0)
    assert engine.start_of("b") == 2.0
    assert engine.rest_time() == pytest.approx(5.0 + EngineConfig().relax_s)


def test_queue_waits_for_the_current_utterance() -> None:
    """In queue mode a new utterance starts when the current one's audio ends."""
    engine = Engine.speech_only(EngineConfig(on_new_utterance="queue"))
    engine.feed(make_analysis("a", 5.0, [(0.0, 5.0, (1, 0, 0, 0, 0))]), 0.0)
    engine.feed(make_analysis("b", 3.0, [(0.1, 3.0, (0, 1, 0, 0, 0))]), 2.0)
    engine.feed(make_analysis("c", 1.0, [(0.0, 1.0, (0, 0, 1, 0, 0))]), 2.5)
    assert engine.utterances == ("a", "b", "c")
    assert engine.start_of("b") == 5.0
    assert engine.start_of("c") == 8.0
    assert engine.channels_at(4.0).utterance == "a"
    assert engine.channels_at(4.0).happy == 1.0
    assert engine.channels_at(6.0).utterance == "b"
    assert engine.channels_at(6.0).sad == 1.0
    assert engine.channels_at(8.5).utterance == "c"


def test_set_start_retimes_an_utterance() -> None:
    """After set_start the same trajectory plays shifted to the new start."""
    analysis = make_analysis("u1", 2.0, [(0.2, 1.8, (0.5, 0, 0.7, 0, 0))], seed=3)
    engine = Engine.speech_only()
    engine.feed(analysis, 100.0)
    before = [engine.channels_at(100.0 + k / 30) for k in range(120)]
    assert engine.set_start("u1", 250.0)
    after = [engine.channels_at(250.0 + k / 30) for k in range(120)]
    for x, y in zip(before, after, strict=True):
        np.testing.assert_allclose(x.as_tuple(), y.as_tuple(), atol=1e-9)
    assert not engine.set_start("never-fed", 1.0)
    assert "never-fed" not in engine


@pytest.mark.parametrize("living", [False, True], ids=["speech-layers", "every-layer"])
@settings(max_examples=30, deadline=None)
@given(
    config=configs,
    items=st.lists(analyses(), min_size=1, max_size=5),
    gaps=st.lists(st.floats(-1.0, 4.0), min_size=5, max_size=5),
    cut=st.floats(0.0, 20.0),
)
def test_prune_keeps_answers_from_its_time_on(
    living: bool, config: EngineConfig, items: list[Analysis], gaps: list[float], cut: float
) -> None:
    """Pruning at t changes nothing for times >= t and frees what is finished. With the living
    layers too: a glance, a sentence-end blink or a nod that outlasts its utterance's handover
    survives the prune of that utterance (two bridges prune at different moments and must show
    the same face)."""
    make = (lambda: Engine(config, seed=7)) if living else (lambda: Engine.speech_only(config))
    full, pruned = make(), make()
    start = 0.0
    for k, analysis in enumerate(items):
        renamed = make_analysis(
            f"u{k}",
            analysis.duration,
            [(s.start, s.end, s.magnitudes.as_tuple()) for s in analysis.sentences],
            seed=k,
        )
        for engine in (full, pruned):
            engine.feed(renamed, start)
        start += renamed.duration + gaps[k]
    pruned.prune(cut)
    assert len(pruned) <= len(full)
    for t in np.linspace(cut, cut + 25.0, 300):
        assert pruned.channels_at(t) == full.channels_at(t)
    settled = full.forget_time()
    assert settled is not None
    if not living:
        assert settled == full.rest_time()
    settled = max(settled, cut)
    pruned.prune(settled)
    assert len(pruned) == 0
    for t in np.linspace(settled, settled + 5.0, 60):
        assert pruned.channels_at(t) == full.channels_at(t)
    if not living:
        assert pruned.channels_at(settled + 1.0) == NEUTRAL_CHANNELS


def test_utterance_bound_drops_the_earliest() -> None:
    """At most max_utterances are kept; the earliest go first and the newest is never lost."""
    engine = Engine.speech_only(EngineConfig(max_utterances=4, on_new_utterance="queue"))
    for k in range(20):
        engine.feed(make_analysis(f"u{k}", 1.0, [(0.0, 1.0, (0.5, 0, 0, 0, 0))]), float(k) / 10)
    assert len(engine) == 4
    assert engine.utterances == ("u16", "u17", "u18", "u19")
    # Queued starts survive the drop: u16 was to start after the 16 before it.
    assert engine.start_of("u16") == pytest.approx(16.0)


def test_refeeding_an_utterance_replaces_it() -> None:
    """Feeding the same utterance id again replaces the earlier analysis."""
    engine = Engine.speech_only()
    engine.feed(make_analysis("u1", 2.0, [(0.0, 2.0, (1, 0, 0, 0, 0))]), 0.0)
    engine.feed(make_analysis("u1", 2.0, [(0.0, 2.0, (0, 0, 1, 0, 0))]), 0.0)
    assert len(engine) == 1
    assert engine.channels_at(1.0).angry == 1.0
    assert engine.channels_at(1.0).happy == 0.0


def test_empty_engine_is_neutral() -> None:
    """With nothing fed the face is at rest at every time."""
    engine = Engine.speech_only()
    assert engine.channels_at(0.0) == NEUTRAL_CHANNELS
    assert engine.rest_time() is None
    assert not engine.frame_at(5.0, RIGS["vrm"]).any()
    assert NEUTRAL_CHANNELS.as_array().tolist() == [0.0] * len(CHANNELS)


@pytest.mark.parametrize(
    "bad",
    [
        {"attack_s": 0.0},
        {"relax_s": -1.0},
        {"blend_s": math.nan},
        {"fps": math.inf},
        {"mouth_region_limit": 1.5},
        {"mouth": "puppet"},
        {"on_new_utterance": "mix"},
        {"max_utterances": 0},
        {"oscillator_step": 2.0},
    ],
)
def test_bad_config_is_rejected(bad: dict[str, object]) -> None:
    """Out-of-range configuration raises ConfigError naming the field."""
    with pytest.raises(ConfigError, match=next(iter(bad))):
        EngineConfig(**bad)  # type: ignore[arg-type]


def test_feed_rejects_what_is_not_an_analysis() -> None:
    """feed() takes only schemas.Analysis and a finite start time."""
    engine = Engine.speech_only()
    with pytest.raises(TypeError):
        engine.feed({"utterance": "x"}, 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="start"):
        engine.feed(make_analysis("u", 1.0, []), math.nan)
    engine.feed(make_analysis("u", 1.0, []), 0.0)
    with pytest.raises(ValueError, match="finite"):
        engine.channels_at(math.nan)


@settings(max_examples=40, deadline=None)
@given(
    items=st.lists(analyses(), min_size=1, max_size=5),
    starts=st.lists(st.floats(0.0, 10.0), min_size=5, max_size=5),
    probes=st.lists(st.floats(-1.0, 30.0), min_size=1, max_size=20),
)
def test_interrupt_shows_the_latest_started_utterance(
    items: list[Analysis], starts: list[float], probes: list[float]
) -> None:
    """Interrupt mode: at any t the shown utterance is the one that started last (ties by id)."""
    engine = Engine.speech_only()
    fed = {}
    for k, analysis in enumerate(items):
        renamed = make_analysis(
            f"u{k}",
            analysis.duration,
            [(s.start, s.end, s.magnitudes.as_tuple()) for s in analysis.sentences],
            seed=k,
        )
        engine.feed(renamed, starts[k])
        fed[f"u{k}"] = starts[k]
    rest = engine.rest_time()
    assert rest is not None
    for t in probes:
        started = [(s, u) for u, s in fed.items() if s <= t]
        expected = max(started)[1] if started and t < rest else None
        assert engine.channels_at(t).utterance == expected


@settings(max_examples=40, deadline=None)
@given(
    items=st.lists(analyses(), min_size=1, max_size=5),
    starts=st.lists(st.floats(0.0, 10.0), min_size=5, max_size=5),
)
def test_queue_plays_utterances_back_to_back_in_start_order(
    items: list[Analysis], starts: list[float]
) -> None:
    """Queue mode: each starts at its own start or when the previous one ends, if that is later."""
    engine = Engine.speech_only(EngineConfig(on_new_utterance="queue"))
    ends = {}
    for k, analysis in enumerate(items):
        engine.feed(analysis_named(analysis, f"u{k}"), starts[k])
        ends[f"u{k}"] = max([analysis.duration] + [s.end for s in analysis.sentences])
    order = sorted(ends, key=lambda u: (starts[int(u[1:])], u))
    assert engine.utterances == tuple(order)
    previous_end = -math.inf
    for u in order:
        begin = engine.start_of(u)
        assert begin == max(starts[int(u[1:])], previous_end)
        if ends[u] > 1e-6:
            assert engine.channels_at(begin + 1e-6).utterance == u
        previous_end = begin + ends[u]


def analysis_named(analysis: Analysis, utterance: str) -> Analysis:
    """The same analysis under another utterance id."""
    return Analysis(
        analysis.agent,
        utterance,
        analysis.duration,
        analysis.sentences,
        analysis.envelope_rate,
        analysis.envelope_db,
        analysis.model,
    )
