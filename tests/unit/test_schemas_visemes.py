"""Analysis.visemes: the compact viseme track on the wire, its limits and its errors."""

from __future__ import annotations

import base64
import json

import pytest

from schemas import MAX_VISEME_FRAMES, VISEMES, Analysis, SchemaError, VisemeTrack
from schemas.channels import channels_in


def message(**visemes: object) -> dict[str, object]:
    """A valid analysis as JSON, with ``visemes`` as given (absent when empty)."""
    body: dict[str, object] = {
        "type": "analysis",
        "agent": "a",
        "utterance": "u",
        "duration": 0.03,
        "sentences": [],
        "envelope_rate": 100,
        "envelope_db": [-30, -20, -30],
        "model": "m",
    }
    if visemes:
        body["visemes"] = visemes
    return body


def test_round_trip_keeps_every_byte() -> None:
    """Weights quantised to bytes come back as the same bytes, and as weights within 1/510."""
    frames = [[(i * 15 + j) % 16 / 15 for j in range(15)] for i in range(40)]
    track = VisemeTrack.from_weights(frames, 100.0)
    a = Analysis("a", "u", 0.4, (), 100.0, (-30.0,), "m", visemes=track)
    back = Analysis.decode(a.encode())
    assert back == a
    assert back.visemes is not None and back.visemes.frames == 40
    for got, want in zip(back.visemes.weights(), frames, strict=True):
        assert got == pytest.approx(want, abs=1 / 510 + 1e-12)


def test_old_messages_without_visemes_still_decode() -> None:
    """An analysis from a bridge that sends no track decodes with ``visemes`` None."""
    a = Analysis.decode(json.dumps(message()))
    assert a.visemes is None
    assert "visemes" not in a.to_json()


@pytest.mark.parametrize(
    ("visemes", "field"),
    [
        ({"rate": 100, "data": "not base64!"}, "visemes.data"),
        ({"rate": 100, "data": base64.b64encode(b"\x00" * 14).decode()}, "visemes.data"),
        ({"rate": 0, "data": ""}, "visemes.rate"),
        ({"rate": 100}, "visemes.data"),
        ({"rate": 100, "data": 5}, "visemes.data"),
    ],
)
def test_bad_tracks_name_the_field(visemes: dict[str, object], field: str) -> None:
    """Bad base64, a partial frame, a rate out of range or a missing or mistyped member is one
    SchemaError naming the member."""
    with pytest.raises(SchemaError) as caught:
        Analysis.decode(json.dumps(message(**visemes)))
    assert caught.value.field == field


def test_track_size_is_bounded() -> None:
    """A track over MAX_VISEME_FRAMES is refused (a security limit), one frame under is not."""
    fits = VisemeTrack(100.0, b"\x00" * (15 * MAX_VISEME_FRAMES))
    assert fits.frames == MAX_VISEME_FRAMES
    with pytest.raises(SchemaError) as caught:
        VisemeTrack(100.0, b"\x00" * (15 * (MAX_VISEME_FRAMES + 1)))
    assert caught.value.field == "visemes.data"
    too_long = base64.b64encode(b"\x00" * (15 * (MAX_VISEME_FRAMES + 2))).decode()
    with pytest.raises(SchemaError):
        Analysis.from_json(message(rate=100, data=too_long))


def test_viseme_channels_are_declared_in_the_mouth_group() -> None:
    """The 15 viseme_* channels are declared, in the track's order, in the mouth group."""
    assert channels_in("mouth") == ("mouthOpen", *(f"viseme_{v}" for v in VISEMES))
