"""Input routing and stream assembly: every bad input is one rejection, good input an action."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from agent_bridge.errors import InputRejected
from agent_bridge.inputs.mqtt import (
    AnalysisArrived,
    AnalyzeSamples,
    AnalyzeWav,
    Duplicate,
    InputRouter,
    PlaybackAt,
    RecentUtterances,
)
from agent_bridge.inputs.streams import StreamAssembler, pcm_to_wav, s16le_to_mono
from schemas import Analysis, Magnitudes, SentenceAnalysis, Topics, parse_wav_header


def _router(max_bytes: int = 1 << 20) -> InputRouter:
    assembler = StreamAssembler(max_bytes=max_bytes, max_per_agent=2, max_total=3)
    return InputRouter(Topics("eca"), assembler, max_wav_bytes=max_bytes)


def _wav(seconds: float = 0.5, rate: int = 16000) -> bytes:
    t = np.arange(int(seconds * rate)) / rate
    pcm = (np.sin(2 * np.pi * 220 * t) * 8000).astype("<i2").tobytes()
    return pcm_to_wav(pcm, rate, 1)


def _rejected(router: InputRouter, topic: str, payload: bytes) -> InputRejected:
    with pytest.raises(InputRejected) as info:
        router.route(topic, payload, 0.0)
    return info.value


def test_whole_wav_becomes_an_analysis_job() -> None:
    """A valid WAV on .../wav is an AnalyzeWav with its duration."""
    action = _router().route("eca/robot/utterance/u1/wav", _wav(0.5), 0.0)
    assert isinstance(action, AnalyzeWav)
    assert (action.agent, action.utterance) == ("robot", "u1")
    assert action.duration == pytest.approx(0.5)


def test_hermes_play_bytes_is_a_wav() -> None:
    """Hermes playBytes maps siteId to agent and requestId to utterance."""
    action = _router().route("hermes/audioServer/kitchen/playBytes/r7", _wav(), 0.0)
    assert isinstance(action, AnalyzeWav)
    assert (action.agent, action.utterance, action.hermes) == ("kitchen", "r7", True)


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (b"\x00\x01garbage" * 10, "bad_audio"),
        (_wav()[:30], "bad_audio"),
        (_wav()[:44], "bad_audio"),
        (b"RIFF" + b"\x00" * (2 << 20), "too_large"),
    ],
)
def test_bad_wavs_are_rejected(payload: bytes, code: str) -> None:
    """Random bytes, truncated headers, an empty data chunk and oversize WAVs are rejected."""
    exc = _rejected(_router(), "eca/robot/utterance/u1/wav", payload)
    assert (exc.code, exc.agent, exc.utterance) == (code, "robot", "u1")
    assert exc.event().utterance == "u1"


def test_bad_ids_in_topics() -> None:
    """An utterance id over 128 bytes or a bad sequence number is a bad_topic rejection."""
    router = _router()
    exc = _rejected(router, "eca/robot/utterance/" + "x" * 200 + "/wav", _wav())
    assert exc.code == "bad_topic"
    assert exc.agent == "robot"
    exc = _rejected(router, "eca/robot/utterance/u1/pcm/abc", b"\x00\x00")
    assert exc.code == "bad_topic"


def test_error_topic_falls_back_for_an_invalid_agent() -> None:
    """Errors about an agent id that cannot be a topic level go to the bridge's own topic."""
    router = _router()
    assert router.topics.error_for("robot", "b1") == "eca/robot/error"
    assert router.topics.error_for("x" * 300, "b1") == "eca/_bridge/b1/error"


def test_unknown_topics_are_ignored() -> None:
    """Topics that are not emomorph inputs give no action and no error."""
    router = _router()
    assert router.route("eca/robot/utterance/u1/other", b"x", 0.0) is None
    assert router.route("elsewhere/robot/utterance/u1/wav", b"x", 0.0) is None


def test_playback_event() -> None:
    """A playback message becomes a PlaybackAt; wrong JSON is bad_payload."""
    router = _router()
    action = router.route("eca/r/utterance/u/playback", b'{"started_at": 1700000000.5}', 0.0)
    assert action == PlaybackAt("r", "u", 1700000000.5)
    assert _rejected(router, "eca/r/utterance/u/playback", b'{"started_at": "now"}').code == (
        "bad_payload"
    )
    assert _rejected(router, "eca/r/utterance/u/playback", b"\xff\xfe").code == "bad_payload"


def _start(rate: int = 16000, channels: int = 1) -> bytes:
    return json.dumps({"sample_rate": rate, "channels": channels, "format": "s16le"}).encode()


def test_stream_assembles_in_order() -> None:
    """start, pcm/0..n-1, end yields the samples; a QoS 1 duplicate chunk is ignored."""
    router = _router()
    base = "eca/r/utterance/s1"
    pcm = (np.arange(3200, dtype="<i2") - 1600).tobytes()
    assert router.route(f"{base}/start", _start(), 0.0) is None
    router.route(f"{base}/pcm/0", pcm[:3200], 0.1)
    router.route(f"{base}/pcm/0", pcm[:3200], 0.1)
    router.route(f"{base}/pcm/1", pcm[3200:], 0.2)
    action = router.route(f"{base}/end", b'{"chunks": 2}', 0.3)
    assert isinstance(action, AnalyzeSamples)
    assert action.sample_rate == 16000
    assert len(action.samples) == 3200
    assert action.duration == pytest.approx(0.2)
    assert parse_wav_header(action.wav).data_bytes == len(pcm)


def test_stream_gap_is_one_rejection() -> None:
    """A missing chunk is a stream_gap; the rest of that stream is dropped quietly."""
    router = _router()
    base = "eca/r/utterance/s2"
    router.route(f"{base}/start", _start(), 0.0)
    router.route(f"{base}/pcm/0", b"\x00\x00" * 10, 0.0)
    assert _rejected(router, f"{base}/pcm/2", b"\x00\x00").code == "stream_gap"
    assert router.route(f"{base}/pcm/3", b"\x00\x00", 0.0) is None
    assert router.route(f"{base}/end", b'{"chunks": 4}', 0.0) is None


def test_end_count_mismatch_is_a_gap() -> None:
    """end announcing more chunks than arrived is a stream_gap."""
    router = _router()
    base = "eca/r/utterance/s3"
    router.route(f"{base}/start", _start(), 0.0)
    router.route(f"{base}/pcm/0", b"\x00\x00" * 10, 0.0)
    assert _rejected(router, f"{base}/end", b'{"chunks": 3}').code == "stream_gap"


def test_stream_protocol_errors() -> None:
    """end or pcm without start, and a second, different start, are stream_protocol errors."""
    router = _router()
    assert _rejected(router, "eca/r/utterance/a/end", b'{"chunks": 1}').code == "stream_protocol"
    assert _rejected(router, "eca/r/utterance/b/pcm/0", b"\x00\x00").code == "stream_protocol"
    router.route("eca/r/utterance/c/start", _start(), 0.0)
    other = json.dumps({"sample_rate": 8000, "channels": 1, "format": "s16le"}).encode()
    assert _rejected(router, "eca/r/utterance/c/start", other).code == "stream_protocol"


def test_bad_start_json_and_limits() -> None:
    """Wrong start JSON is bad_payload; too many open streams is overloaded; bytes are bounded."""
    router = _router(max_bytes=100)
    exc = _rejected(router, "eca/r/utterance/x/start", b'{"sample_rate": 3}')
    assert exc.code == "bad_payload"
    assert router.route("eca/r/utterance/x/pcm/0", b"\x00\x00", 0.0) is None  # already reported
    router.route("eca/r/utterance/y1/start", _start(), 0.0)
    router.route("eca/r/utterance/y2/start", _start(), 0.0)
    assert _rejected(router, "eca/r/utterance/y3/start", _start()).code == "overloaded"
    assert _rejected(router, "eca/r/utterance/y1/pcm/0", b"\x00" * 200).code == "too_large"


def test_idle_streams_expire() -> None:
    """A stream with no chunk for longer than the idle limit times out once."""
    assembler = StreamAssembler(max_bytes=1000, max_per_agent=4, max_total=4)
    router = InputRouter(Topics("eca"), assembler, max_wav_bytes=1000)
    router.route("eca/r/utterance/z/start", _start(), 0.0)
    assert assembler.expire(5.0, 10.0) == []
    (exc,) = assembler.expire(20.0, 10.0)
    assert (exc.code, exc.utterance) == ("timeout", "z")
    assert len(assembler) == 0


def test_stereo_is_averaged_and_partial_frames_dropped() -> None:
    """s16le stereo becomes mono float in -1..1; a trailing odd byte is dropped."""
    pcm = struct.pack("<4h", 16384, 0, -32768, -32768) + b"\x01"
    mono = s16le_to_mono(pcm, 2)
    assert mono.tolist() == pytest.approx([0.25, -1.0])


def test_analysis_topic_is_decoded() -> None:
    """An analysis on eca/{agent}/analysis is decoded; garbage there is bad_payload."""
    router = _router()
    analysis = Analysis(
        "r",
        "u",
        1.0,
        (SentenceAnalysis(0, 0.0, 1.0, Magnitudes(happy=0.5)),),
        100.0,
        (-40.0,) * 100,
        "m",
        started_at=1700000000.123456,
    )
    action = router.route("eca/r/analysis", analysis.encode(), 0.0)
    assert isinstance(action, AnalysisArrived)
    assert action.analysis.started_at == 1700000000.123456
    assert _rejected(router, "eca/r/analysis", b"{}").code == "bad_payload"


def test_pcm_to_wav_round_trip() -> None:
    """The WAV the audio cache serves for a stream holds exactly the streamed samples."""
    pcm = np.arange(-100, 100, dtype="<i2").tobytes()
    wav = pcm_to_wav(pcm, 16000, 1)
    assert wav[44:] == pcm
    assert parse_wav_header(wav).sample_rate == 16000


# --- duplicates (QoS 1 redelivery) ----------------------------------------------------------------
def test_wav_arriving_twice_is_one_job() -> None:
    """The same utterance's WAV again, in flight or after its analysis, is a Duplicate until the
    window has passed; then it is a job again."""
    router = InputRouter(
        Topics("eca"),
        StreamAssembler(max_bytes=1 << 20, max_per_agent=2, max_total=3),
        max_wav_bytes=1 << 20,
        recent=RecentUtterances(window_s=60.0, limit=100),
    )
    topic, wav = "eca/r/utterance/u1/wav", _wav(0.2)
    assert isinstance(router.route(topic, wav, 0.0), AnalyzeWav)
    assert router.route(topic, wav, 1.0) == Duplicate("r", "u1")  # still in analysis
    router.recent.done(("r", "u1"), 2.0)
    assert router.route(topic, wav, 61.9) == Duplicate("r", "u1")
    assert isinstance(router.route(topic, wav, 62.1), AnalyzeWav)
    assert isinstance(router.route("eca/r/utterance/u2/wav", wav, 62.2), AnalyzeWav)


def test_rejected_utterance_may_be_sent_again() -> None:
    """A rejection forgets the id, so the sender's retry is analysed, not taken for a repeat."""
    router = _router()
    router.route("eca/r/utterance/s/start", _start(), 0.0)
    assert _rejected(router, "eca/r/utterance/s/pcm/1", b"\x00\x00").code == "stream_gap"
    assert router.route("eca/r/utterance/s/start", _start(), 1.0) is None  # a fresh stream
    router.route("eca/r/utterance/w/wav", _wav(0.2), 0.0)
    router.recent.release(("r", "w"))  # the shell does this when analysis fails
    assert isinstance(router.route("eca/r/utterance/w/wav", _wav(0.2), 0.0), AnalyzeWav)


def test_stream_redelivered_after_its_end_is_dropped_quietly() -> None:
    """A whole stream (start, chunks, end) delivered again after it was taken yields no job and
    no error; a repeated start while it is open is ignored too."""
    router = _router()
    base = "eca/r/utterance/st"
    pcm = b"\x01\x00" * 1600
    messages = [
        (f"{base}/start", _start()),
        (f"{base}/pcm/0", pcm),
        (f"{base}/end", b'{"chunks": 1}'),
    ]
    assert router.route(*messages[0], 0.0) is None
    assert router.route(f"{base}/start", _start(), 0.0) == Duplicate("r", "st")
    router.route(*messages[1], 0.0)
    assert isinstance(router.route(*messages[2], 0.0), AnalyzeSamples)
    again = [router.route(topic, payload, 1.0) for topic, payload in messages]
    assert again == [Duplicate("r", "st")] * 3


def test_recent_utterances_are_bounded() -> None:
    """Past the limit the oldest id is forgotten (and counted); expired ids go first."""
    recent = RecentUtterances(window_s=10.0, limit=3)
    for i in range(3):
        recent.claim(("a", f"u{i}"), 0.0)
        recent.done(("a", f"u{i}"), float(i))
    recent.claim(("a", "u3"), 3.0)
    assert len(recent) == 3
    assert recent.forgotten_early == 1
    assert not recent.seen(("a", "u0"), 3.0)
    assert recent.seen(("a", "u1"), 3.0)
    assert recent.in_flight(("a", "u3"))
    recent.claim(("a", "u4"), 11.5)  # u1 (until 11.0) expires first: nothing forgotten early
    assert recent.forgotten_early == 1
    assert not recent.seen(("a", "u1"), 11.5)
