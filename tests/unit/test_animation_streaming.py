"""The engine fed a streamed utterance piece by piece: begin, extend, finish, abandon."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.animation import Engine, EngineConfig
from schemas import Analysis
from tests.unit.test_animation_engine import make_analysis

START = 1000.0
SENTENCES = [
    (0.2, 1.1, (0.8, 0.0, 0.1, 0.0, 0.2)),
    (1.5, 2.4, (0.0, 0.7, 0.0, 0.3, 0.0)),
    (2.8, 3.5, (0.1, 0.0, 0.9, 0.0, 0.0)),
]
CHUNK = 10  # envelope samples per piece (0.1 s at 100 Hz)


def analysis(peak_first: bool = False) -> Analysis:
    a = make_analysis("u", 3.8, SENTENCES, seed=3)
    if peak_first:
        env = list(a.envelope_db)
        env[0] = max(env) + 1.0
        a = dataclasses.replace(a, envelope_db=tuple(env))
    return a


def pieces(a: Analysis, sentence_lag: float, envelope_lag: float) -> list[tuple[float, str, int]]:
    """(time known, "sentence" | "envelope", index) in the order a stream would deliver them."""
    out = [(START + s.end + sentence_lag, "sentence", s.index) for s in a.sentences]
    out += [
        (START + i / a.envelope_rate + envelope_lag, "envelope", i)
        for i in range(0, len(a.envelope_db), CHUNK)
    ]
    return sorted(out)


def deliver(engine: Engine, a: Analysis, piece: tuple[float, str, int]) -> bool:
    at, kind, i = piece
    if kind == "sentence":
        return engine.extend("u", at, sentences=[a.sentences[i]])
    return engine.extend("u", at, envelope_db=a.envelope_db[i : i + CHUNK])


def channels(engine: Engine, t: float) -> tuple[float, ...]:
    c = engine.channels_at(t)
    return (*c.as_tuple(), c.mouth_limit)


def everything(engine: Engine, t: float) -> tuple[object, ...]:
    c = engine.channels_at(t)
    return (*c.as_tuple(), c.mouth_limit, c.talking, c.utterance)


def stream_live(engine: Engine, a: Analysis, plan: list[tuple[float, str, int]], finish_at: float):
    """Query at 60 fps while feeding each piece when its time comes; returns the frames seen."""
    engine.begin("u", START)
    todo = list(plan)
    seen = []
    finished = False
    for t in START - 0.5 + np.arange(int(7.0 * 60)) / 60.0:
        while todo and todo[0][0] <= t:
            assert deliver(engine, a, todo.pop(0))
        if not finished and finish_at <= t:
            assert engine.finish(a, finish_at)
            finished = True
        seen.append((float(t), everything(engine, float(t))))
    return seen


def test_in_time_stream_equals_feeding_the_final_analysis() -> None:
    """Sentences known before their start, samples before their time and the finish before the
    last sentence's end: the same face as feed() (the loudest sample first, so the peak so far
    is the utterance's peak)."""
    a = analysis(peak_first=True)
    plan = [(START - 0.05, "sentence", s.index) for s in a.sentences]
    plan += [(START + i / 100.0 - 0.05, "envelope", i) for i in range(0, len(a.envelope_db), CHUNK)]
    streamed = Engine.speech_only()
    streamed.begin("u", START)
    for piece in sorted(plan):
        assert deliver(streamed, a, piece)
    assert streamed.finish(a, START + 3.4)
    fed = Engine.speech_only()
    fed.feed(a, START)
    for t in START - 0.2 + np.arange(400) / 73.0:
        assert channels(streamed, t) == pytest.approx(channels(fed, t), abs=1e-12)
    assert streamed.rest_time() == pytest.approx(fed.rest_time())


def test_late_stream_never_changes_what_was_shown_and_stays_in_range() -> None:
    """Pieces known late (sentences 0.3 s after their end, envelope 30 ms late): every frame
    shown live equals the answer after everything was fed, each value is in [0, 1], and the
    emotions move no faster than the ramp bound."""
    a = analysis()
    engine = Engine.speech_only()
    seen = stream_live(engine, a, pieces(a, 0.3, 0.03), START + 3.85)
    bound = engine.config.max_emotion_rate / 60.0 + 1e-9
    fed = Engine.speech_only()
    fed.feed(a, START)
    fed_mouth = [fed.channels_at(t).mouthOpen for t, _ in seen]
    mouth_step = max(abs(x - y) for x, y in itertools.pairwise(fed_mouth))
    previous = None
    for t, live in seen:
        assert everything(engine, t) == live
        assert all(0.0 <= float(v) <= 1.0 for v in live[:7])
        if previous is not None:
            assert max(abs(x - y) for x, y in zip(live[:5], previous[:5], strict=True)) <= bound
            # The mouth moves about as fast as for the whole analysis fed at once (its peak so
            # far maps a little differently), never in a catch-up step.
            assert abs(live[5] - previous[5]) <= 1.25 * mouth_step
        previous = live


def test_emotion_rises_while_the_stream_is_open_and_the_mouth_talks() -> None:
    """The first sentence's emotion rises once it is known, before the finish; the mouth moves
    during the stream; at the end the streamed face rests like the fed one."""
    a = analysis()
    engine = Engine.speech_only()
    seen = dict(stream_live(engine, a, pieces(a, 0.3, 0.03), START + 3.85))
    known = START + 1.1 + 0.3
    during = [c for t, c in seen.items() if known + 0.35 <= t < START + 3.85]
    assert during and max(c[0] for c in during) > 0.6  # happy: sentence 0's 0.8
    assert max(c[0] for t, c in seen.items() if t < known) == 0.0
    mouth = [c[5] for t, c in seen.items() if START <= t < START + 3.85]
    assert np.std(mouth) > 0.1
    rest = engine.rest_time()
    assert rest is not None and rest < START + 3.85 + 2.0
    assert engine.channels_at(rest).utterance is None


def test_mouth_closes_after_the_newest_sample_and_catches_up_smoothly() -> None:
    """With no envelope after 1.0 s the mouth closes over mouth_release_s and stays closed; the
    late samples then bring it back without a jump."""
    a = analysis()
    engine = Engine.speech_only()
    engine.begin("u", START)
    assert engine.extend("u", START, envelope_db=a.envelope_db[:100])
    release = engine.config.mouth_release_s
    last = engine.channels_at(START + 0.99).mouthOpen
    for t in START + 0.99 + np.linspace(0.0, 1.0, 50):
        assert engine.channels_at(t).mouthOpen <= last + 1e-12
    assert engine.channels_at(START + 0.99 + release + 1e-6).mouthOpen == 0.0
    before = engine.channels_at(START + 1.5).mouthOpen
    assert engine.extend("u", START + 1.5, envelope_db=a.envelope_db[100:200])
    assert engine.channels_at(START + 1.5).mouthOpen == pytest.approx(before, abs=1e-12)
    values = [engine.channels_at(START + 1.5 + k / 600).mouthOpen for k in range(60)]
    assert max(abs(x - y) for x, y in itertools.pairwise(values)) < 0.1


def test_news_before_playback_start_and_queries_before_it() -> None:
    """Pieces known before the start, and times before it, are fine: neutral before the start."""
    a = analysis()
    engine = Engine.speech_only()
    engine.begin("u", START)
    assert engine.extend("u", START - 5.0, sentences=a.sentences[:1], envelope_db=a.envelope_db)
    assert engine.channels_at(START - 1.0).happy == 0.0
    assert engine.channels_at(START - 1.0).utterance is None
    assert engine.channels_at(START + 0.6).happy > 0.5
    assert engine.rest_time() == float("inf")


def test_interrupt_and_queue_with_an_open_stream() -> None:
    """interrupt: a fed utterance cuts the open stream; queue: it waits until the stream's
    finish and starts no earlier than it."""
    a = analysis()
    other = make_analysis("v", 1.0, [(0.1, 0.8, (0.0, 0.0, 0.0, 0.0, 0.9))], seed=5)
    engine = Engine.speech_only()
    engine.begin("u", START)
    engine.extend("u", START + 0.1, envelope_db=a.envelope_db[:50])
    engine.feed(other, START + 1.0)
    assert engine.channels_at(START + 1.5).utterance == "v"
    assert not engine.extend("w", START, envelope_db=[-20.0])

    queued = Engine.speech_only(EngineConfig(on_new_utterance="queue"))
    queued.begin("u", START)
    queued.extend("u", START + 0.1, sentences=a.sentences[:1], envelope_db=a.envelope_db[:50])
    queued.feed(other, START + 1.0)
    assert queued.channels_at(START + 2.0).utterance == "u"
    assert queued.finish(a, START + 6.0)
    assert queued.start_of("v") == pytest.approx(START + 6.0)
    assert queued.channels_at(START + 6.5).utterance == "v"


def test_abandon_relaxes_to_rest() -> None:
    """A failed stream ends with what is known and the face comes to rest."""
    a = analysis()
    engine = Engine.speech_only()
    engine.begin("u", START)
    engine.extend("u", START + 1.4, sentences=a.sentences[:1], envelope_db=a.envelope_db[:150])
    assert engine.abandon("u", START + 2.0)
    assert not engine.finish(a, START + 2.5)
    rest = engine.rest_time()
    assert rest is not None and START + 2.0 < rest <= START + 2.0 + 1.3
    assert engine.channels_at(rest).happy == 0.0
    engine.prune(rest)
    assert len(engine) == 0


@settings(max_examples=25, deadline=None)
@given(
    sentence_lag=st.floats(-1.0, 1.0),
    envelope_lag=st.floats(-0.2, 0.5),
    finish_after=st.floats(-0.5, 1.0),
    other_at=st.one_of(st.none(), st.floats(0.0, 5.0)),
    mode=st.sampled_from(["interrupt", "queue"]),
)
def test_any_timing_keeps_what_was_shown(
    sentence_lag: float,
    envelope_lag: float,
    finish_after: float,
    other_at: float | None,
    mode: str,
) -> None:
    """Whatever the lags, the finish time and another utterance fed meanwhile (interrupt or
    queue): every frame shown live is the answer after everything was fed, and in [0, 1]."""
    a = analysis()
    other = make_analysis("v", 1.0, [(0.1, 0.8, (0.0, 0.0, 0.0, 0.0, 0.9))], seed=5)
    engine = Engine.speech_only(EngineConfig(on_new_utterance=mode))
    plan = pieces(a, sentence_lag, envelope_lag)
    engine.begin("u", START)
    finish_at = START + a.duration + finish_after
    seen = []
    fed_other = other_at is None
    for t in START - 0.2 + np.arange(int(7.0 * 30)) / 30.0:
        while plan and plan[0][0] <= t:
            deliver(engine, a, plan.pop(0))  # False after the finish: that piece came too late
        if not fed_other and other_at is not None and START + other_at <= t:
            engine.feed(other, float(t))
            fed_other = True
        if finish_at <= t and "u" in engine and engine.finish(a, finish_at):
            finish_at = float("inf")
        seen.append((float(t), everything(engine, float(t))))
    for t, live in seen:
        assert everything(engine, t) == live
        assert all(0.0 <= float(v) <= 1.0 for v in live[:7])
