"""Message codecs, topics and EmotionML of the schemas package."""

from __future__ import annotations

import io
import json
import math
import struct
import wave

import pytest

from schemas import (
    EMOTIONS,
    Analysis,
    EmotionMLDocument,
    ErrorEvent,
    FrameMessage,
    HelloMessage,
    Magnitudes,
    PcmChunk,
    Playback,
    RigMessage,
    SchemaError,
    SentenceAnalysis,
    SentenceEmotion,
    SentenceMessage,
    Status,
    Topics,
    UtteranceEnd,
    UtteranceStart,
    WavUtterance,
    decode_client_message,
    paper_tags,
    parse_json,
    parse_wav_header,
    validate_id,
)
from schemas.channels import (
    CHANNEL_NAMES,
    CHANNELS,
    GROUPS,
    Pose,
    channel,
    channels_in,
)


def sample_analysis() -> Analysis:
    return Analysis(
        agent="robot",
        utterance="u-1",
        duration=3.25,
        sentences=(
            SentenceAnalysis(0, 0.4, 1.6, Magnitudes(0.1, 0.0, 0.8, 0.05, 0.0)),
            SentenceAnalysis(1, 1.9, 3.0, Magnitudes(0.6, 0.0, 0.0, 0.0, 0.3)),
        ),
        envelope_rate=100.0,
        envelope_db=(-100.0, -42.5, -20.25),
        model="m-1",
    )


def make_wav(rate: int = 16000, channels: int = 1, seconds: float = 0.1) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(b"\x00\x01" * int(rate * seconds) * channels)
    return buf.getvalue()


def test_analysis_round_trip() -> None:
    """An analysis survives encode/decode unchanged."""
    a = sample_analysis()
    assert Analysis.decode(a.encode()) == a


def test_encoded_message_starts_with_type_and_version() -> None:
    """Every encoded message carries its type tag and version first."""
    obj = json.loads(sample_analysis().encode())
    assert list(obj)[:2] == ["type", "version"]
    assert obj["type"] == "analysis" and obj["version"] == Analysis.VERSION == 2


def test_sentence_events_from_analysis() -> None:
    """An analysis yields one emotion event per sentence, each round-tripping."""
    events = sample_analysis().sentence_events()
    assert [e.sentence for e in events] == [0, 1]
    for e in events:
        assert SentenceEmotion.decode(e.encode()) == e


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        ({"utterance": "u"}, "agent"),
        ({"agent": "a/b"}, "agent"),
        ({"agent": "a", "utterance": "u", "duration": -1}, "duration"),
        (
            {"agent": "a", "utterance": "u", "duration": 1, "sentences": [{"index": 0}]},
            "sentences[0].start",
        ),
    ],
)
def test_decode_names_the_field(payload: dict[str, object], field: str) -> None:
    """A SchemaError names the first invalid field by its JSON path."""
    body = {"type": "analysis", "version": 1, **payload}
    with pytest.raises(SchemaError) as info:
        Analysis.decode(json.dumps(body))
    assert info.value.field == field
    assert field in str(info.value)


def test_magnitudes_out_of_range_rejected() -> None:
    """Magnitudes outside 0..1 are invalid in messages."""
    a = json.loads(sample_analysis().encode())
    a["sentences"][0]["magnitudes"]["angry"] = 1.5
    with pytest.raises(SchemaError, match=r"sentences\[0\]\.magnitudes\.angry"):
        Analysis.decode(json.dumps(a))


def test_magnitudes_from_sequence_clips_and_rejects_nan() -> None:
    """Model outputs are clipped to 0..1; NaN is refused."""
    m = Magnitudes.from_sequence([1.2, -0.1, 0.5, 0.0, 1.0])
    assert m.as_tuple() == (1.0, 0.0, 0.5, 0.0, 1.0)
    with pytest.raises(SchemaError):
        Magnitudes.from_sequence([math.nan, 0, 0, 0, 0])
    with pytest.raises(SchemaError):
        Magnitudes.from_sequence([0, 0])


def test_nan_and_infinity_refused_in_json() -> None:
    """JSON constants NaN/Infinity are not accepted anywhere."""
    with pytest.raises(SchemaError, match="NaN"):
        Playback.decode(b'{"started_at": NaN}')
    with pytest.raises(SchemaError):
        parse_json(b'{"x": Infinity}')


def test_depth_and_size_limits() -> None:
    """Deep nesting and oversize payloads are rejected before parsing."""
    with pytest.raises(SchemaError, match="nested"):
        parse_json(b"[" * 100 + b"]" * 100)
    with pytest.raises(SchemaError, match="limit"):
        parse_json(b" " * 100, limit=10)
    # brackets inside strings do not count as nesting
    assert parse_json(json.dumps({"s": "[" * 100})) == {"s": "[" * 100}


def test_streaming_messages_accept_bare_objects() -> None:
    """Producers may send start/end/playback without type and version."""
    s = UtteranceStart.decode(
        b'{"sample_rate": 16000, "channels": 1, "format": "s16le",'
        b' "sentences": [[0.0, 1.5], [1.7, 2.0]]}'
    )
    assert s.sample_rate == 16000 and s.sentences == ((0.0, 1.5), (1.7, 2.0))
    assert UtteranceEnd.decode(b'{"chunks": 7}').chunks == 7
    assert Playback.decode(b'{"started_at": 1765000000.5}').started_at == 1765000000.5
    assert UtteranceStart.decode(s.encode()) == s


@pytest.mark.parametrize(
    "payload",
    [
        b'{"sample_rate": 4000, "channels": 1}',
        b'{"sample_rate": 16000, "channels": 3}',
        b'{"sample_rate": 16000, "channels": 1, "format": "f32le"}',
        b'{"sample_rate": 16000, "channels": 1, "sentences": [[2.0, 1.0]]}',
        b'{"sample_rate": true, "channels": 1}',
        b'{"sample_rate": 16000.5, "channels": 1}',
    ],
)
def test_bad_stream_start(payload: bytes) -> None:
    """Out-of-range rates, channels, formats and reversed spans are rejected."""
    with pytest.raises(SchemaError):
        UtteranceStart.decode(payload)


def test_ws_messages_round_trip() -> None:
    """Rig, frame, sentence and hello messages round-trip."""
    rig = RigMessage("robot", "arkit", 30.0, ("jawOpen", "mouthSmileLeft"), ("hat",), ())
    assert RigMessage.decode(rig.encode()) == rig
    frame = FrameMessage(12, 4.5, "u1", (0.0, 0.25))
    assert FrameMessage.decode(frame.encode()) == frame
    idle = FrameMessage(13, 4.6, None, (0.0, 0.0))
    assert json.loads(idle.encode())["utterance"] is None
    assert FrameMessage.decode(idle.encode()) == idle
    sent = SentenceMessage("robot", "u1", 0, 0.1, 1.2, Magnitudes(angry=0.9))
    assert SentenceMessage.decode(sent.encode()) == sent
    hello = decode_client_message(b'{"type": "hello", "targets": ["a", "b"]}')
    assert hello == HelloMessage(("a", "b"))


def test_client_message_unknown_type() -> None:
    """An unknown client message type is a SchemaError naming the type field."""
    with pytest.raises(SchemaError) as info:
        decode_client_message(b'{"type": "shell"}')
    assert info.value.field == "type"


def test_error_event_codes() -> None:
    """Error events only carry known codes and keep a null utterance."""
    e = ErrorEvent("bad_audio", "robot", None, "not a RIFF/WAVE file")
    assert json.loads(e.encode())["utterance"] is None
    assert ErrorEvent.decode(e.encode()) == e
    with pytest.raises(SchemaError):
        ErrorEvent.decode(
            b'{"type":"error","version":1,"code":"nope","agent":null,'
            b'"utterance":null,"message":"x"}'
        )


def test_version_newer_than_known_rejected() -> None:
    """A message from a newer schema version is rejected, not misread."""
    obj = json.loads(sample_analysis().encode())
    obj["version"] = Analysis.VERSION + 1
    with pytest.raises(SchemaError, match="version"):
        Analysis.decode(json.dumps(obj))


def test_confidence_is_optional_and_round_trips() -> None:
    """Version 2 sentences carry an optional confidence; version 1 messages still decode."""
    a = sample_analysis()
    sentences = (
        SentenceAnalysis(0, 0.4, 1.6, Magnitudes(0.1, 0.0, 0.8, 0.05, 0.0), confidence=0.62),
        a.sentences[1],
    )
    b = Analysis(
        a.agent, a.utterance, a.duration, sentences, a.envelope_rate, a.envelope_db, a.model
    )
    obj = json.loads(b.encode())
    assert obj["sentences"][0]["confidence"] == 0.62 and "confidence" not in obj["sentences"][1]
    assert Analysis.decode(b.encode()) == b
    events = b.sentence_events()
    assert [e.confidence for e in events] == [0.62, None]
    assert json.loads(events[0].encode())["confidence"] == 0.62
    assert "confidence" not in json.loads(events[1].encode())
    assert SentenceEmotion.decode(events[0].encode()) == events[0]
    old = json.loads(a.encode())
    old["version"] = 1
    assert Analysis.decode(json.dumps(old)) == a


def test_confidence_out_of_range_is_one_error() -> None:
    """A confidence outside 0..1 (or not a number) is a SchemaError naming the field."""
    obj = json.loads(sample_analysis().sentence_events()[0].encode())
    for bad in (1.5, -0.1, "high", True):
        obj["confidence"] = bad
        with pytest.raises(SchemaError, match="confidence"):
            SentenceEmotion.decode(json.dumps(obj))
    with pytest.raises(SchemaError, match="confidence"):
        SentenceAnalysis(0, 0.0, 1.0, Magnitudes(), confidence=float("nan"))


def test_status_plain_text() -> None:
    """Status is the plain text 'online' or 'offline'."""
    assert Status("online").encode() == b"online"
    assert Status.decode(b"offline").state == "offline"
    with pytest.raises(SchemaError):
        Status.decode(b"maybe")


# topics -------------------------------------------------------------------------------------


def test_topic_builder_and_parser_agree() -> None:
    """Every input topic the builder makes parses back to its parts."""
    t = Topics("eca")
    assert t.parse(t.wav("a", "u")).kind == "wav"  # type: ignore[union-attr]
    m = t.parse(t.pcm("a", "u", 42))
    assert m is not None and (m.kind, m.agent, m.utterance, m.seq) == ("pcm", "a", "u", 42)
    for kind in ("start", "end", "playback"):
        m = t.parse(getattr(t, kind)("a", "u"))
        assert m is not None and m.kind == kind
    h = t.parse(Topics.hermes_play_bytes("kitchen", "req-9"))
    assert h is not None and (h.agent, h.utterance, h.hermes) == ("kitchen", "req-9", True)


def test_topic_prefix_with_levels() -> None:
    """A multi-level prefix is honoured and foreign prefixes are ignored."""
    t = Topics("site/eca")
    assert t.parse("site/eca/a/utterance/u/wav") is not None
    assert t.parse("eca/a/utterance/u/wav") is None
    assert t.emotion("a") == "site/eca/a/emotion"


@pytest.mark.parametrize(
    "topic",
    [
        "eca/a/emotion",
        "eca/a/utterance/u/mp3",
        "other/a/utterance/u/wav",
        "eca/a/utterance/u/pcm/1/2",
        "eca/_bridge/x/status",
    ],
)
def test_not_our_topics_are_ignored(topic: str) -> None:
    """Topics that are not emomorph inputs parse to None."""
    assert Topics().parse(topic) is None


@pytest.mark.parametrize(
    "topic",
    [
        "eca/a/utterance/u/pcm/x",
        "eca/a/utterance/u/pcm/-1",
        "eca/a/utterance/u/pcm/99999999",
        f"eca/{'a' * 129}/utterance/u/wav",
        "eca/a/utterance/\x01/wav",
        "eca//utterance/u/wav",
    ],
)
def test_bad_ids_in_our_topics_raise(topic: str) -> None:
    """Our topics with an invalid id or seq raise SchemaError."""
    with pytest.raises(SchemaError):
        Topics().parse(topic)


@pytest.mark.parametrize("bad", ["", "a/b", "a+b", "a#", "nul\x00", "x" * 129, "é" * 65])
def test_validate_id_rejects(bad: str) -> None:
    """Ids with separators, wildcards, NUL or over 128 bytes are rejected."""
    with pytest.raises(SchemaError):
        validate_id(bad)


def test_validate_id_accepts_unicode_within_limit() -> None:
    """Non-ASCII ids are fine within 128 bytes."""
    assert validate_id("é" * 64) == "é" * 64


def test_shared_subscription_filters() -> None:
    """Shared filters wrap every audio filter in the emomorph share group."""
    filters = Topics().audio_filters(shared=True)
    assert all(f.startswith("$share/emomorph/") for f in filters)
    assert "$share/emomorph/hermes/audioServer/+/playBytes/+" in filters


# WAV and PCM --------------------------------------------------------------------------------


def test_wav_header_facts() -> None:
    """A 16-bit stereo WAV header is read correctly."""
    h = parse_wav_header(make_wav(22050, 2, 0.5))
    assert (h.sample_rate, h.channels, h.bits, h.float_samples) == (22050, 2, 16, False)
    assert h.duration == pytest.approx(0.5, abs=1e-3)


def test_float_wav_header() -> None:
    """A 32-bit IEEE float WAV (format 3) is accepted."""
    data = struct.pack(
        "<4sI4s4sIHHIIHH4sI",
        b"RIFF",
        36 + 8,
        b"WAVE",
        b"fmt ",
        16,
        3,
        1,
        16000,
        64000,
        4,
        32,
        b"data",
        8,
    ) + struct.pack("<2f", 0.1, -0.1)
    h = parse_wav_header(data)
    assert h.float_samples and h.bits == 32 and h.data_bytes == 8


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "RIFF"),
        (b"RIFF\x00\x00\x00\x00WAVE", "no data chunk"),
        (make_wav()[:30], "truncated"),
        (make_wav(96000), "sample rate"),
        (make_wav(4000), "sample rate"),
    ],
)
def test_bad_wav_headers(data: bytes, match: str) -> None:
    """Non-WAV, truncated and out-of-range WAVs are rejected with a reason."""
    with pytest.raises(SchemaError, match=match):
        parse_wav_header(data)


def test_wav_and_pcm_size_limits() -> None:
    """WAV and PCM payloads over their limits are rejected."""
    with pytest.raises(SchemaError, match="limit"):
        WavUtterance.decode("a", "u", make_wav(), limit=100)
    with pytest.raises(SchemaError, match="limit"):
        PcmChunk.decode("a", "u", 0, b"\x00" * 11, limit=10)
    assert WavUtterance.decode("a", "u", make_wav()).header.sample_rate == 16000


# EmotionML and the paper's tag ----------------------------------------------------------------


def test_emotionml_round_trip() -> None:
    """EmotionML carries one emotion per sentence with big6 categories and ms spans."""
    a = sample_analysis()
    doc = EmotionMLDocument(a.agent, a.utterance, a.sentences)
    xml = doc.encode()
    assert b'category-set="http://www.w3.org/TR/emotion-voc/xml#big6"' in xml
    assert b'name="anger" value="0.8000"' in xml
    assert b'start="400" end="1600"' in xml
    back = EmotionMLDocument.decode(xml)
    assert back.agent == "robot"
    assert [s.magnitudes for s in back.sentences] == [s.magnitudes for s in a.sentences]


def test_emotionml_rejects_entities() -> None:
    """Documents with DOCTYPE/ENTITY declarations are refused (entity expansion)."""
    with pytest.raises(SchemaError):
        EmotionMLDocument.decode(b'<!DOCTYPE x [<!ENTITY a "b">]><x/>')
    with pytest.raises(SchemaError):
        EmotionMLDocument.decode(b"<not-xml")


def test_paper_tags() -> None:
    """The paper's flat tag lists every emotion, sentences numbered from 1."""
    tags = paper_tags(sample_analysis().sentences).splitlines()
    assert tags[0] == (
        '<emotion sent="1" happy="0.100" sad="0.000" angry="0.800" '
        'afraid="0.050" surprised="0.000"/>'
    )
    assert len(tags) == 2
    assert all(e in tags[1] for e in EMOTIONS)


def test_a_frame_without_pose_is_a_version_1_frame() -> None:
    """Frames nothing poses are byte for byte what version-1 clients always got."""
    frame = FrameMessage(12, 4.5, "u1", (0.0, 0.25))
    assert frame.encode() == (
        b'{"type":"frame","version":1,"seq":12,"t":4.5,"utterance":"u1","weights":[0.0,0.25]}'
    )


def test_a_posed_frame_is_version_2_and_round_trips() -> None:
    """A pose makes the frame version 2; head and eyes are rounded unit quaternions."""
    half = math.radians(10.0) / 2
    pose = Pose(head=(math.sin(half), 0.0, 0.0, math.cos(half)))
    frame = FrameMessage(3, 1.0, None, (0.5,), pose)
    obj = json.loads(frame.encode())
    assert obj["version"] == 2
    assert obj["pose"] == {"head": [round(math.sin(half), 4), 0.0, 0.0, round(math.cos(half), 4)]}
    back = FrameMessage.decode(frame.encode())
    assert back.pose is not None and back.pose.eyes is None
    assert back.pose.head == pytest.approx(pose.head, abs=1e-4)


@pytest.mark.parametrize(
    ("pose", "why"),
    [
        ({"head": [0, 0, 0.5, 0.5]}, "not a unit quaternion"),
        ({"head": [0, 0, 0, 2]}, "must be <= 1.0"),
        ({"head": [0, 0, 1]}, "fewer than 4 items"),
        ({"eyes": [0, 0, "x", 1]}, "must be a number"),
        ([0, 0, 0, 1], "must be an object"),
    ],
)
def test_a_bad_pose_is_refused_by_name(pose: object, why: str) -> None:
    """A frame's pose from the network is checked: shape, parts, unit length."""
    obj = {"type": "frame", "version": 2, "seq": 1, "t": 0.0, "utterance": None, "weights": []}
    with pytest.raises(SchemaError, match=why):
        FrameMessage.from_json({**obj, "pose": pose})


def test_a_newer_frame_version_than_known_is_refused() -> None:
    """Version 3 is refused rather than misread."""
    obj = {"type": "frame", "version": 3, "seq": 1, "t": 0.0, "utterance": None, "weights": []}
    with pytest.raises(SchemaError, match="version"):
        FrameMessage.from_json(obj)


def test_channels_are_declared_once_with_groups() -> None:
    """schemas.channels names every channel once, in groups, emotions first."""
    assert CHANNEL_NAMES[:5] == EMOTIONS
    assert channels_in("mouth")[0] == "mouthOpen"
    assert len(set(CHANNEL_NAMES)) == len(CHANNEL_NAMES)
    assert all(c.group in GROUPS and c.low < c.high and c.doc for c in CHANNELS)
    with pytest.raises(KeyError, match="unknown channel 'nose'"):
        channel("nose")
