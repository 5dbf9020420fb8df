"""Hostile input to every schemas decoder: only SchemaError may come out, naming the field."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import (
    EmotionMLDocument,
    PcmChunk,
    SchemaError,
    Status,
    Topics,
    WavUtterance,
    decode_client_message,
    parse_wav_header,
)
from schemas.export import MESSAGES

numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 1e308, -1e308, 2**63, 0.5]),
)
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=300), st.just("x" * 5000))
json_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=12), children, max_size=6)
    ),
    max_leaves=40,
)


def field_names(cls: type[Any]) -> list[str]:
    return [f.name for f in cls.all_fields()]


@st.composite
def near_valid_objects(draw: st.DrawFn, cls: type[Any]) -> dict[str, Any]:
    """An object with the message's own keys holding random values: reaches deep validation."""
    obj: dict[str, Any] = {"type": cls.TYPE, "version": 1}
    for name in field_names(cls)[2:]:
        if draw(st.booleans()):
            obj[name] = draw(json_values)
    return obj


def assert_schema_error_only(decode: Any, payload: Any) -> None:
    try:
        decode(payload)
    except SchemaError as exc:
        assert str(exc), "a SchemaError must say why"
        if exc.field is not None:
            root = exc.field.split(".")[0].split("[")[0]
            assert root in str(exc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=2000))
def test_random_bytes_to_every_json_decoder(data: bytes) -> None:
    """Random bytes never raise anything but SchemaError."""
    for cls in MESSAGES:
        assert_schema_error_only(cls.decode, data)
    assert_schema_error_only(decode_client_message, data)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=json_values)
def test_random_json_to_every_decoder(value: Any) -> None:
    """Random JSON of any shape never raises anything but SchemaError."""
    text = json.dumps(value)
    for cls in MESSAGES:
        assert_schema_error_only(cls.decode, text)
    assert_schema_error_only(decode_client_message, text)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_near_valid_objects(data: st.DataObject) -> None:
    """Objects with the right keys and wrong values fail with the field named."""
    for cls in MESSAGES:
        obj = data.draw(near_valid_objects(cls))
        assert_schema_error_only(cls.from_json, obj)


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300))
def test_wav_pcm_status_emotionml_bytes(data: bytes) -> None:
    """Binary decoders fail only with SchemaError on random bytes."""
    assert_schema_error_only(parse_wav_header, data)
    assert_schema_error_only(lambda d: WavUtterance.decode("a", "u", d), data)
    assert_schema_error_only(lambda d: PcmChunk.decode("a", "u", 0, d, limit=100), data)
    assert_schema_error_only(Status.decode, data)
    assert_schema_error_only(EmotionMLDocument.decode, data)


@settings(max_examples=150, deadline=None)
@given(header=st.binary(min_size=44, max_size=44), body=st.binary(max_size=64))
def test_riff_shaped_garbage(header: bytes, body: bytes) -> None:
    """Garbage behind a real RIFF/WAVE magic still only raises SchemaError."""
    data = b"RIFF" + header[4:8] + b"WAVE" + header[12:] + body
    assert_schema_error_only(parse_wav_header, data)


@settings(max_examples=300, deadline=None)
@given(levels=st.lists(st.text(max_size=140), min_size=1, max_size=8))
def test_topic_parser(levels: list[str]) -> None:
    """Any topic either parses, is ignored (None) or raises SchemaError."""
    t = Topics()
    for topic in (
        "/".join(levels),
        "eca/" + "/".join(levels),
        "eca/" + "/utterance/".join(levels[:2]) + "/wav",
    ):
        assert_schema_error_only(t.parse, topic)
