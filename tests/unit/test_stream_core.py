"""The pure stream core: what a streamed utterance sends when, without an event loop; real router
and assembler, fake looks; and, under hypothesis, one outcome per stream whatever happens."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.core.stream import (
    AbandonFace,
    Announce,
    BeginFace,
    CancelLook,
    Closed,
    ExtendFace,
    Finish,
    KeepAudio,
    Reject,
    RunEnvelope,
    RunLook,
    RunVisemes,
    StreamAction,
    StreamCore,
    envelope_levels,
    viseme_frames,
)
from agent_bridge.errors import InputRejected
from agent_bridge.inputs.incremental import MIN_LOOK_S
from agent_bridge.inputs.mqtt import AnalyzeSamples, InputRouter, StreamGrew
from agent_bridge.inputs.streams import StreamAssembler
from predictor.api import quantised_viseme_bytes
from predictor.envelope import voice_envelope_db
from predictor.visemes import VisemeStream, load_default_viseme_model, viseme_track
from schemas import Magnitudes, SentenceAnalysis, Topics

RATE = 16_000
CHUNK = int(0.1 * RATE)  # frames per chunk


@dataclass
class FakeExtraction:
    """The fields of ``predictor.Extraction`` the core reads at the end."""

    duration: float
    envelope_db: tuple[float, ...] = ()
    visemes: None = None


@dataclass
class FakeScan:
    """The fields of ``predictor.StreamScan`` the core reads."""

    resume_s: float
    peak_db: float = 70.0
    peak_amplitude: float = 0.5
    ahead: object = None
    extraction: FakeExtraction = field(default_factory=lambda: FakeExtraction(1.0))


class Places:
    """Places in the analysis queue, as the executor counts them."""

    def __init__(self, limit: int = 4) -> None:
        self.limit = limit
        self.taken = 0

    def try_admit(self, agent: str) -> bool:
        del agent
        if self.taken >= self.limit:
            return False
        self.taken += 1
        return True

    def admit(self, job: AnalyzeSamples) -> None:
        if not self.try_admit(job.agent):
            raise InputRejected("overloaded", job.agent, job.utterance, "queue full")

    def release(self) -> None:
        assert self.taken > 0
        self.taken -= 1


class Harness:
    """A router, an assembler and a core, driven by topics as the shell drives them."""

    def __init__(
        self, places: Places | None = None, *, animates: bool = True, visemes: bool = False
    ) -> None:
        self.topics = Topics()
        self.assembler = StreamAssembler(max_bytes=1 << 22, max_per_agent=4, max_total=8)
        self.router = InputRouter(self.topics, self.assembler, max_wav_bytes=1 << 22)
        self.places = places or Places()
        model = load_default_viseme_model() if visemes else None
        self.core = StreamCore(
            self.assembler,
            self.places,
            animates=animates,
            start_delay_s=0.5,
            visemes=None if model is None else (lambda rate: VisemeStream(model, rate)),
        )
        self.seq: dict[str, int] = {}
        self.rng = np.random.default_rng(0)

    def start(self, utt: str) -> list[StreamAction]:
        self.seq[utt] = 0
        payload = json.dumps({"sample_rate": RATE, "channels": 1}).encode()
        return self.route(self.topics.start("a", utt), payload)

    def chunk(self, utt: str, frames: int = CHUNK, seq: int | None = None) -> list[StreamAction]:
        n = self.seq.get(utt, 0) if seq is None else seq
        self.seq[utt] = n + 1
        pcm = self.rng.normal(0, 3000, frames).astype("<i2").tobytes()
        return self.route(self.topics.pcm("a", utt, n), pcm)

    def end(self, utt: str, chunks: int | None = None) -> list[StreamAction]:
        count = self.seq.get(utt, 0) if chunks is None else chunks
        return self.route(self.topics.end("a", utt), json.dumps({"chunks": count}).encode())

    def route(self, topic: str, payload: bytes) -> list[StreamAction]:
        """What the shell's ``_on_message`` does with a stream input."""
        try:
            action = self.router.route(topic, payload, 0.0)
        except InputRejected as exc:
            if exc.agent is None or exc.utterance is None:
                return []
            return self.core.rejected(exc.agent, exc.utterance)
        if isinstance(action, StreamGrew):
            return self.core.grew(action.agent, action.utterance, 1000.0)
        if isinstance(action, AnalyzeSamples):
            return self.core.ended(action)
        return []


def of(kind: type, actions: list[StreamAction]) -> list:
    return [a for a in actions if isinstance(a, kind)]


def sentence(index: int, start: float, end: float) -> SentenceAnalysis:
    return SentenceAnalysis(index, start, end, Magnitudes(0.5, 0.0, 0.0, 0.0, 0.0))


def test_the_first_chunk_begins_the_face_and_looks_wait_for_enough_audio() -> None:
    """A stream's first chunk begins its face start_delay_s after arrival and asks for an
    envelope step; no look before MIN_LOOK_S; one then, holding a queue place."""
    h = Harness()
    h.start("u")
    first = h.chunk("u")
    assert [type(a) for a in first] == [BeginFace, RunEnvelope]
    assert first[0].start == 1000.5
    looks: list[RunLook] = []
    for _ in range(int(MIN_LOOK_S / 0.1) + 1):
        looks += of(RunLook, h.chunk("u"))
    assert len(looks) == 1
    assert not looks[0].look.final
    assert h.places.taken == 1


def test_a_look_announces_its_sentences_and_the_next_waits_for_new_audio() -> None:
    """A look's closed sentences are announced and given to the face; the next look needs new
    audio; nothing looks twice at once."""
    h = Harness()
    h.start("u")
    actions: list[StreamAction] = []
    for _ in range(5):
        actions += h.chunk("u")
    (look,) = of(RunLook, actions)
    assert of(RunLook, h.chunk("u")) == []  # one in flight
    h.places.release()
    done = h.core.looked(look.look_id, FakeScan(0.2), [sentence(0, 0.05, 0.2)], "m")
    (announce,) = of(Announce, done)
    assert [s.index for s in announce.sentences] == [0]
    assert of(ExtendFace, done)[0].sentences == announce.sentences
    assert len(of(RunLook, done)) == 1  # the chunk during the look was enough new audio


def test_the_end_cancels_a_look_in_flight_and_the_final_look_finishes() -> None:
    """At the end a look in flight is cancelled, the audio kept and the final look started at
    once; its result is the Finish, with the sentences announced before, and the one Closed."""
    h = Harness()
    h.start("u")
    for _ in range(5):
        h.chunk("u")
    h.places.release()  # (the look in flight gives its place back when cancelled)
    ending = h.end("u")
    assert [type(a) for a in ending if not isinstance(a, RunEnvelope)] == [
        KeepAudio,
        CancelLook,
        RunLook,
    ]
    final = of(RunLook, ending)[0]
    assert final.look.final
    assert len(final.look.samples) == 5 * CHUNK
    stale = h.core.looked(of(CancelLook, ending)[0].look_id, FakeScan(0.4), [], "m")
    assert stale == []
    done = h.core.looked(final.look_id, FakeScan(0.5), [sentence(0, 0.1, 0.45)], "m")
    assert [type(a) for a in done] == [Finish, Closed]
    assert done[0].announced == 0
    assert done[0].begun == 1000.5
    assert [s.index for s in done[0].analysis.sentences] == [0]
    assert done[1].outcome == "finished"
    assert ("a", "u") not in h.core
    assert len(h.core) == 0


def test_a_gap_fails_the_stream_quietly_and_later_results_are_ignored() -> None:
    """A gap (its error sent by the router) cancels the look and relaxes the face, with no
    second error; the look's late result does nothing."""
    h = Harness()
    h.start("u")
    actions: list[StreamAction] = []
    for _ in range(5):
        actions += h.chunk("u")
    (look,) = of(RunLook, actions)
    failed = h.chunk("u", seq=9)
    assert [type(a) for a in failed] == [CancelLook, AbandonFace, Closed]
    assert failed[-1].outcome == "failed"
    assert h.core.looked(look.look_id, FakeScan(0.4), [], "m") == []
    assert h.chunk("u", seq=10) == []  # the rest is dropped quietly


def test_a_failed_look_sends_one_error_and_drops_the_rest() -> None:
    """A look that rejects the audio fails the stream with its error; later chunks and the end
    are dropped quietly."""
    h = Harness()
    h.start("u")
    actions: list[StreamAction] = []
    for _ in range(5):
        actions += h.chunk("u")
    (look,) = of(RunLook, actions)
    error = InputRejected("bad_audio", "a", "u", "no voicing")
    failed = h.core.look_failed(look.look_id, error)
    assert [type(a) for a in failed] == [Reject, AbandonFace, Closed]
    assert failed[0].error is error
    assert h.chunk("u") == []
    assert h.end("u") == []
    crashed = Harness()
    crashed.start("v")
    (look,) = of(RunLook, [a for _ in range(5) for a in crashed.chunk("v")])
    (reject,) = of(Reject, crashed.core.look_crashed(look.look_id, "ZeroDivisionError"))
    assert reject.error.code == "internal"
    assert "ZeroDivisionError" in reject.error.reason


def test_a_look_that_waited_too_long_is_skipped_and_the_stream_goes_on() -> None:
    """A look at a growing stream refused as overloaded (no worker free within the wait bound)
    sends no error: a later chunk looks again, and the end is analysed; the final look refused
    the same way fails the stream."""
    h = Harness()
    h.start("u")
    (look,) = of(RunLook, [a for _ in range(5) for a in h.chunk("u")])
    busy = InputRejected("overloaded", "a", "u", "no analysis worker was free within 30 s")
    h.places.release()
    assert of(Reject, h.core.look_failed(look.look_id, busy)) == []
    again = [a for _ in range(10) for a in h.chunk("u")]
    assert of(Reject, again) == []
    (retry,) = of(RunLook, again)
    h.places.release()
    h.core.looked(retry.look_id, FakeScan(0.4), [], "m")
    (final,) = of(RunLook, h.end("u"))
    h.places.release()
    (reject,) = of(Reject, h.core.look_failed(final.look_id, busy))
    assert reject.error is busy


def test_an_end_refused_by_a_full_queue_fails_the_stream() -> None:
    """With the queue full at the end, the stream gets one overloaded error, no audio kept,
    and its face relaxes."""
    h = Harness(Places(limit=0))
    h.start("u")
    for _ in range(5):
        assert of(RunLook, h.chunk("u")) == []  # no room for looks either
    refused = h.end("u")
    assert [type(a) for a in refused] == [Reject, AbandonFace, Closed]
    assert refused[0].error.code == "overloaded"


def test_shutdown_abandons_open_streams_and_reports_ended_ones() -> None:
    """At shutdown an open stream closes quietly (the assembler reports it), an ended one gets
    a shutdown error; each closes once."""
    h = Harness()
    h.start("open")
    h.chunk("open")
    h.start("ended")
    h.chunk("ended")
    h.end("ended")
    actions = h.core.shutdown()
    closed = {a.utterance: a.outcome for a in of(Closed, actions)}
    assert closed == {"open": "abandoned", "ended": "failed"}
    assert [(r.error.code, r.error.utterance) for r in of(Reject, actions)] == [
        ("shutdown", "ended")
    ]
    assert len(of(AbandonFace, actions)) == 2
    assert h.core.shutdown() == []


def test_envelope_steps_run_one_at_a_time_and_match_the_whole_audio() -> None:
    """Envelope steps cover the settled audio in order, one in flight, growing while one runs;
    the end's step comes from the whole samples; together they are the whole envelope."""
    h = Harness()
    h.start("u")
    pending = of(RunEnvelope, h.chunk("u"))
    for _ in range(3):  # three chunks arrive while the first step runs
        assert of(RunEnvelope, h.chunk("u")) == []
    h.places.release()
    ending = h.end("u")
    assert of(RunEnvelope, ending) == []  # still one in flight
    track: list[float] = []
    while pending:
        (step,) = pending
        pending = []
        for action in h.core.enveloped(step.stream, step.job, envelope_levels(step.job)):
            if isinstance(action, ExtendFace):
                track += action.envelope_db
            elif isinstance(action, RunEnvelope):
                pending.append(action)
    samples = of(RunLook, ending)[0].look.samples
    whole = [round(float(v), 2) for v in voice_envelope_db(samples, RATE)]
    assert len(track) >= len(whole) - 2  # all but the unsettled last window
    assert track == pytest.approx(whole[: len(track)], abs=0.011)


def test_without_animation_no_face_and_no_envelope() -> None:
    """A bridge that analyses but does not animate begins no face and computes no envelope
    and no visemes, even with a viseme factory."""
    h = Harness(animates=False, visemes=True)
    h.start("u")
    actions = [a for _ in range(5) for a in h.chunk("u")]
    assert of(BeginFace, actions) == of(RunEnvelope, actions) == of(RunVisemes, actions) == []
    assert len(of(RunLook, actions)) == 1


def test_viseme_steps_run_one_at_a_time_in_audio_order_and_give_the_whole_track() -> None:
    """With a viseme factory, the first chunk asks for a viseme step; chunks during it wait and
    the next step takes all of them; the end's step finishes the stream's state; the frames
    extend the face in audio order and are the whole audio's quantised track."""
    h = Harness(visemes=True)
    h.start("u")
    first = h.chunk("u")
    assert [type(a) for a in first] == [BeginFace, RunEnvelope, RunVisemes]
    pending = of(RunVisemes, first)
    for _ in range(3):  # three chunks arrive while the first step runs
        assert of(RunVisemes, h.chunk("u")) == []
    streamed = b""
    steps: list[RunVisemes] = []
    ending: list[StreamAction] = []
    while pending:
        (step,) = pending
        steps.append(step)
        assert step.job.first_frame * 15 == len(streamed)
        if len(steps) == 2:  # the end arrives during the second step
            h.places.release()
            ending = h.end("u")
            assert of(RunVisemes, ending) == []
        pending = []
        for action in h.core.visemed(step.stream, step.job, viseme_frames(step.job)):
            if isinstance(action, ExtendFace):
                assert action.sentences == () and action.envelope_db == ()
                streamed += action.visemes
            elif isinstance(action, RunVisemes):
                pending.append(action)
    assert [s.job.final for s in steps] == [False, False, True]
    assert len(steps[0].job.audio) == CHUNK * 2  # s16le bytes of the first chunk
    assert len(steps[1].job.audio) == 3 * CHUNK * 2  # the three that waited
    assert len(steps[2].job.audio) == 0  # nothing new: the end only finishes the state
    samples = of(RunLook, ending)[0].look.samples
    whole = np.frombuffer(quantised_viseme_bytes(viseme_track(samples)), np.uint8).astype(int)
    mine = np.frombuffer(streamed, np.uint8).astype(int)
    assert len(mine) == len(whole) == 4 * CHUNK // 160 * 15
    assert np.max(np.abs(mine - whole)) <= 1  # a rounding tie at most
    assert h.core.visemed(steps[-1].stream, steps[-1].job, b"") == []  # nothing more


def test_a_failed_viseme_step_ends_the_streamed_lips_only() -> None:
    """A viseme step that raised (reported as None) ends that stream's viseme steps; its
    envelope and looks go on and it still finishes."""
    h = Harness(visemes=True)
    h.start("u")
    (step,) = of(RunVisemes, h.chunk("u"))
    assert h.core.visemed(step.stream, step.job, None) == []
    later = [a for _ in range(4) for a in h.chunk("u")]
    assert of(RunVisemes, later) == []
    assert of(RunLook, later)
    h.places.release()
    ending = h.end("u")
    assert of(RunVisemes, ending) == []
    final = of(RunLook, ending)[0]
    h.places.release()
    done = h.core.looked(final.look_id, FakeScan(1.0), [], "m")
    assert [type(a) for a in done] == [Finish, Closed]


# any interleaving ------------------------------------------------------------------------------
STREAMS = ("u0", "u1", "u2")
Op = tuple[str, int, int]
#: Events and how often each comes (chunks and look results most, expiry, crashes rarely).
WEIGHTS = {
    "start": 2,
    "chunk": 8,
    "gap": 1,
    "end": 3,
    "short_end": 1,
    "expire": 1,
    "look_ok": 5,
    "look_bad": 1,
    "look_crash": 1,
    "env_ok": 3,
    "env_fail": 1,
    "vis_ok": 3,
    "vis_fail": 1,
    "full": 1,
}
ops = st.lists(
    st.tuples(
        st.sampled_from([op for op, n in WEIGHTS.items() for _ in range(n)]),
        st.integers(0, len(STREAMS) - 1),
        st.integers(0, 7),
    ),
    min_size=30,
    max_size=80,
)


class Model:
    """The shell around the core in the property test: runs nothing, remembers what runs, and
    checks every batch of actions against the rules of the core."""

    def __init__(self) -> None:
        self.h = Harness(Places(limit=3), visemes=True)
        self.looks: dict[int, tuple[int, RunLook]] = {}  # look id -> stream id, action
        self.envelopes: dict[int, RunEnvelope] = {}  # stream id -> step in flight
        self.viseme_steps: dict[int, RunVisemes] = {}  # stream id -> viseme step in flight
        self.viseme_frames: dict[int, int] = {}  # stream id -> frames given to its face
        self.live: dict[str, int] = {}  # utterance -> its growing stream id
        self.ending: set[int] = set()
        self.closed: dict[int, str] = {}
        self.history: dict[int, list[StreamAction]] = {}
        self.envelope_at: dict[int, int] = {}
        self.cancelled: list[int] = []

    def attribute(self, stream: int | None, batch: list[StreamAction]) -> None:
        """File each action of ``batch`` under its stream and check the per-batch rules."""
        for action in batch:
            if isinstance(action, BeginFace):
                stream = action.stream
                self.live[action.utterance] = stream
            assert stream is not None, batch
            assert stream not in self.closed, (stream, action)
            self.history.setdefault(stream, []).append(action)
            if isinstance(action, RunLook):
                assert all(s != stream for s, _ in self.looks.values()), "two looks at once"
                self.looks[action.look_id] = (stream, action)
            elif isinstance(action, CancelLook):
                self.looks.pop(action.look_id)
                self.cancelled.append(action.look_id)
                self.h.places.release()  # the executor gives the place back on cancel
            elif isinstance(action, RunEnvelope):
                assert action.stream not in self.envelopes, "two envelope steps at once"
                assert action.job.first == self.envelope_at.get(action.stream, 0), "a hole"
                self.envelopes[action.stream] = action
            elif isinstance(action, RunVisemes):
                assert action.stream not in self.viseme_steps, "two viseme steps at once"
                assert action.job.first_frame == self.viseme_frames.get(action.stream, 0)
                self.viseme_steps[action.stream] = action
            elif isinstance(action, ExtendFace) and action.visemes:
                assert len(action.visemes) % 15 == 0
                self.viseme_frames[stream] = (
                    self.viseme_frames.get(stream, 0) + len(action.visemes) // 15
                )
            elif isinstance(action, KeepAudio):
                self.ending.add(stream)
            elif isinstance(action, Closed):
                assert action.stream == stream
                self.closed[stream] = action.outcome
                self.ending.discard(stream)
                if self.live.get(action.utterance) == stream:
                    del self.live[action.utterance]
                stream = None  # nothing may follow in this batch, except another stream's

    def step(self, op: str, which: int, arg: int) -> None:
        h, utt = self.h, STREAMS[which]
        growing = self.live.get(utt)
        if op == "start":
            self.attribute(growing, h.start(utt))
        elif op in ("chunk", "gap"):
            seq = h.seq.get(utt, 0) + (arg + 1 if op == "gap" else 0)
            batch = h.chunk(utt, frames=CHUNK * (1 + arg % 3), seq=seq)
            self.attribute(self.live.get(utt, growing), batch)
        elif op in ("end", "short_end"):
            chunks = h.seq.get(utt, 0) - (1 if op == "short_end" else 0)
            if growing is not None:
                self.live.pop(utt)
            self.attribute(growing, h.end(utt, chunks=chunks))
        elif op == "expire":
            for exc in h.assembler.expire(10.0, 1.0):
                assert exc.utterance is not None
                stream = self.live.get(exc.utterance)
                self.attribute(stream, h.core.rejected("a", exc.utterance))
        elif op.startswith("look") and self.looks:
            look_id, (stream, _) = sorted(self.looks.items())[arg % len(self.looks)]
            del self.looks[look_id]
            h.places.release()  # the executor gives the place back when a look is done
            if op == "look_ok":
                found = [sentence(0, 0.05 * arg, 0.05 * arg + 0.1)] if arg % 2 else []
                batch = h.core.looked(look_id, FakeScan(0.1 * arg), found, "m")
            elif op == "look_bad":
                error = InputRejected("bad_audio", "a", utt, "no")
                batch = h.core.look_failed(look_id, error)
            else:
                batch = h.core.look_crashed(look_id, "RuntimeError")
            self.attribute(stream, batch)
        elif op.startswith("env") and self.envelopes:
            stream = sorted(self.envelopes)[arg % len(self.envelopes)]
            step = self.envelopes.pop(stream)
            levels = envelope_levels(step.job) if op == "env_ok" else None
            if levels is not None:
                self.envelope_at[stream] = step.job.stop
            self.attribute(stream, h.core.enveloped(stream, step.job, levels))
        elif op.startswith("vis") and self.viseme_steps:
            stream = sorted(self.viseme_steps)[arg % len(self.viseme_steps)]
            vstep = self.viseme_steps.pop(stream)
            frames = viseme_frames(vstep.job) if op == "vis_ok" else None
            self.attribute(stream, h.core.visemed(stream, vstep.job, frames))
        elif op == "full":
            h.places.limit = arg % 4

    def finish(self) -> None:
        """Shut down, then let every look and step still running report in: nothing happens."""
        group: list[StreamAction] = []
        for action in self.h.core.shutdown():
            group.append(action)
            if isinstance(action, Closed):  # each stream's actions end with its Closed
                self.attribute(action.stream, group)
                group = []
        assert group == []
        assert self.looks == {}  # closing cancels a stream's look
        for look_id in self.cancelled:
            assert self.h.core.looked(look_id, FakeScan(1.0), [], "m") == []
        for stream, step in self.envelopes.items():
            assert self.h.core.enveloped(stream, step.job, envelope_levels(step.job)) == []
        for stream, vstep in self.viseme_steps.items():
            assert self.h.core.visemed(stream, vstep.job, b"") == []


@settings(max_examples=300, deadline=None)
@given(ops)
def test_any_interleaving_gives_each_stream_exactly_one_outcome(steps: list[Op]) -> None:
    """Whatever order chunks, ends, gaps, expiries, look results, crashes and a full queue come
    in: every stream closes exactly once, nothing is done for it after, a finished stream is
    never abandoned, a stream sends at most one error, and every queue place comes back."""
    model = Model()
    for utt in STREAMS:
        model.step("start", STREAMS.index(utt), 0)
    for step in steps:
        model.step(*step)
    model.finish()
    assert len(model.h.core) == 0
    assert set(model.history) == set(model.closed)  # every stream closed (once: checked above)
    for stream, actions in model.history.items():
        outcome = model.closed[stream]
        assert isinstance(actions[-1], Closed)
        finished = of(Finish, actions)
        assert len(finished) == (1 if outcome == "finished" else 0), actions
        assert len(of(Reject, actions)) <= (0 if outcome != "failed" else 1), actions
        abandoned = of(AbandonFace, actions)
        begun = bool(of(BeginFace, actions))
        assert len(abandoned) == (1 if begun and outcome != "finished" else 0), actions
    assert model.h.places.taken == 0
