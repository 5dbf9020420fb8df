"""The pure state of a stream's sentence-by-sentence analysis, and the assembler's views of an
open stream."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from agent_bridge.inputs.incremental import LOOK_EVERY_S, MIN_LOOK_S, SPAN_MARGIN_S, StreamProgress
from agent_bridge.inputs.streams import StreamAssembler
from schemas import Magnitudes, SentenceAnalysis, UtteranceStart


@dataclass
class FakeScan:
    """The fields of ``predictor.StreamScan`` the progress reads."""

    resume_s: float
    peak_db: float = 70.0
    peak_amplitude: float = 0.5
    ahead: object = None


def sentence(index: int, start: float, end: float, happy: float = 0.5) -> SentenceAnalysis:
    return SentenceAnalysis(index, start, end, Magnitudes(happy, 0.0, 0.0, 0.0, 0.0))


def samples(n: int = 10) -> np.ndarray:
    return np.zeros(n, np.float32)


def test_looks_end_every_tenth_of_a_second_of_audio_one_at_a_time() -> None:
    """No look before MIN_LOOK_S of open audio, none while one is in flight, then one per
    LOOK_EVERY_S of audio; a look that did not run is due again at the same point."""
    p = StreamProgress("a", "u", 16000)
    assert not p.wants_look(MIN_LOOK_S - 0.01)
    assert p.wants_look(MIN_LOOK_S)
    look = p.next_look(samples(16000), 0.0)
    assert (look.offset_s, look.after_s, look.final) == (0.0, 0.0, False)
    assert not p.wants_look(5.0)  # one in flight
    p.took(FakeScan(0.0), ())
    assert not p.wants_look(MIN_LOOK_S + LOOK_EVERY_S / 2)
    assert p.wants_look(MIN_LOOK_S + LOOK_EVERY_S)
    assert p.look_at_s() == pytest.approx(MIN_LOOK_S + LOOK_EVERY_S)
    p.next_look(samples(16000), 0.0)
    p.look_failed()  # the queue was full: the next chunk tries the same look
    assert p.look_at_s() == pytest.approx(MIN_LOOK_S + LOOK_EVERY_S)


def test_a_look_sees_the_audio_up_to_its_point_however_much_has_arrived() -> None:
    """Looks end at points of the audio, not at what has arrived, so a stream whose chunks come
    in a burst (or whose looks wait for a busy worker) is looked at exactly as a steady one."""
    rate = 16000
    steady, burst = StreamProgress("a", "u", rate), StreamProgress("a", "u", rate)
    audio = np.arange(3 * rate, dtype=np.float32)
    ends_steady, ends_burst = [], []
    for heard in np.arange(0.02, 3.01, 0.02):  # a chunk every 20 ms, each looked at at once
        if steady.wants_look(heard):
            look = steady.next_look(audio[: round(heard * rate)], 0.0)
            ends_steady.append(len(look.samples))
            steady.took(FakeScan(0.0), ())
    while burst.wants_look(3.0):  # all of it at once
        look = burst.next_look(audio, 0.0)
        ends_burst.append(len(look.samples))
        burst.took(FakeScan(0.0), ())
    assert ends_steady == ends_burst
    assert ends_burst[0] == round(MIN_LOOK_S * rate)
    assert np.diff(ends_burst).tolist() == [round(LOOK_EVERY_S * rate)] * (len(ends_burst) - 1)


def test_closed_sentences_are_renumbered_in_order_and_the_state_carries_over() -> None:
    """Each look's sentences (numbered from 0) follow the ones before; resume, peaks and the
    sentence analysed ahead go into the next look."""
    p = StreamProgress("a", "u", 16000)
    p.next_look(samples(), 0.0)
    new = p.took(FakeScan(1.5, 72.0, 0.4, "ahead-1"), (sentence(0, 0.2, 1.5),))
    assert [s.index for s in new] == [0]
    p.next_look(samples(), 1.5)
    new = p.took(FakeScan(3.1, 75.0, 0.6), (sentence(0, 2.0, 2.6, 0.1), sentence(1, 2.7, 3.1, 0.9)))
    assert [(s.index, s.start) for s in new] == [(1, 2.0), (2, 2.7)]
    assert p.look_from_s() == 3.1
    look = p.next_look(samples(), 3.1)
    assert (look.after_s, look.peak_db, look.peak_amplitude) == (3.1, 75.0, 0.6)
    final = p.final_look(samples(100))
    assert final.final
    assert final.after_s == 3.1


def test_given_spans_look_a_margin_before_the_resume_point() -> None:
    """With spans from start, a look's samples begin the analysis margin before the next span."""
    p = StreamProgress("a", "u", 16000, spans=((0.0, 1.0), (1.0, 2.0)))
    assert p.look_from_s() == 0.0
    p.next_look(samples(), 0.0)
    p.took(FakeScan(1.0), (sentence(0, 0.0, 1.0),))
    assert p.look_from_s() == pytest.approx(1.0 - SPAN_MARGIN_S)


def test_analysis_joins_the_sentences_with_the_final_envelope() -> None:
    """The utterance's analysis has every sentence, the whole duration and envelope."""

    @dataclass
    class FinalExtraction:
        duration: float
        envelope_db: np.ndarray
        visemes: np.ndarray | None = None

    p = StreamProgress("a", "u", 16000)
    p.next_look(samples(), 0.0)
    p.took(FakeScan(1.5), (sentence(0, 0.2, 1.5),))
    p.final_look(samples())
    p.took(FakeScan(3.0), (sentence(0, 2.0, 3.0, 0.8),))
    analysis = p.analysis(FinalExtraction(3.2, np.full(320, -30.0)), "model-x")
    assert [(s.index, s.start, s.magnitudes.happy) for s in analysis.sentences] == [
        (0, 0.2, 0.5),
        (1, 2.0, 0.8),
    ]
    assert (analysis.duration, len(analysis.envelope_db), analysis.model) == (3.2, 320, "model-x")
    assert not analysis.no_speech
    empty = StreamProgress("a", "v", 16000).analysis(FinalExtraction(1.0, np.zeros(100)), "m")
    assert empty.no_speech
    assert empty.sentences == ()


def test_assembler_gives_the_open_part_of_a_stream() -> None:
    """heard_s counts whole frames; samples_from starts at a frame at or before the time asked."""
    asm = StreamAssembler(max_bytes=1 << 20, max_per_agent=4, max_total=8)
    asm.start("a", "u", UtteranceStart(16000, 2), 0.0)
    pcm = (np.arange(32000, dtype="<i2") % 1000).tobytes()  # 16000 stereo frames = 1 s
    asm.chunk("a", "u", 0, pcm[:30001], 0.1)  # a partial frame at the end is not counted
    assert asm.heard_s("a", "u") == pytest.approx(7500 / 16000)
    x, offset = asm.samples_from("a", "u", 0.25)
    assert offset == 0.25
    assert len(x) == 7500 - 4000
    assert asm.heard_s("a", "nope") == 0.0
    assert asm.start_of("a", "u") == UtteranceStart(16000, 2)
    with pytest.raises(KeyError):
        asm.samples_from("a", "nope", 0.0)
