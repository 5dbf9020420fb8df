"""The Live Link Face packet encoder, read back by a decoder written from the published layout."""

from __future__ import annotations

import struct
from typing import Any

import pytest

from agent_bridge.animation import load_profile
from agent_bridge.outputs.livelink import (
    ARKIT_CURVES,
    LiveLinkEncoder,
    device_id,
    frame_rate,
)
from agent_bridge.outputs.pose import from_axis_angle
from schemas.channels import Pose


def decode_packet(data: bytes) -> dict[str, Any]:
    """Unreal's FAppleARKitLiveLinkRemoteListener layout: uint8 version, FString device id,
    FString subject (int32 BE length + UTF-8), FQualifiedFrameTime (int32 frame, float sub-frame,
    int32 numerator, int32 denominator), uint8 count, count BE floats."""
    pos = 0
    (version,) = struct.unpack_from(">B", data, pos)
    pos += 1
    strings = []
    for _ in range(2):
        (n,) = struct.unpack_from(">i", data, pos)
        pos += 4
        strings.append(data[pos : pos + n].decode("utf-8"))
        pos += n
    frame, sub, num, den = struct.unpack_from(">ifii", data, pos)
    pos += 16
    (count,) = struct.unpack_from(">B", data, pos)
    pos += 1
    values = struct.unpack_from(f">{count}f", data, pos)
    pos += 4 * count
    assert pos == len(data), "trailing bytes"
    return {
        "version": version,
        "device": strings[0],
        "subject": strings[1],
        "frame": frame,
        "subframe": sub,
        "rate": (num, den),
        "values": values,
    }


def test_layout_header_and_61_curves() -> None:
    """Version 6, device id, subject = agent, frame time at the rate, 61 floats in order."""
    rig = load_profile("arkit").rig()
    enc = LiveLinkEncoder("robot", 30.0, rig.targets)
    weights = [0.0] * len(rig.targets)
    weights[rig.targets.index("jawOpen")] = 0.6
    weights[rig.targets.index("mouthSmileLeft")] = 0.25
    t = 1_765_000_000.0 + 3723.5  # some day, 01:02:03.5 past its midnight + the day's offset
    packet = decode_packet(enc.encode(round(t * 30), t, weights, None))
    assert packet["version"] == 6
    assert packet["subject"] == "robot"
    assert packet["device"] == device_id("robot")
    assert packet["rate"] == (30, 1)
    assert packet["frame"] == round(t * 30) % (86400 * 30)
    values = packet["values"]
    assert len(values) == 61
    assert values[ARKIT_CURVES.index("JawOpen")] == pytest.approx(0.6, abs=1e-6)
    assert values[ARKIT_CURVES.index("MouthSmileLeft")] == pytest.approx(0.25, abs=1e-6)
    assert ARKIT_CURVES.index("JawOpen") == 17
    assert sum(values) == pytest.approx(0.85, abs=1e-5)


def test_arkit_profile_order_is_live_link_order() -> None:
    """The arkit profile lists the 52 shapes in Live Link's order (names differ in case only)."""
    targets = load_profile("arkit").rig().targets
    assert [t.lower() for t in targets] == [c.lower() for c in ARKIT_CURVES]


def test_head_and_eye_angles_are_degrees_over_180() -> None:
    """A head turned 18 degrees to its own right sends HeadYaw 0.1; eyes fill both eyes."""
    enc = LiveLinkEncoder("a", 30.0, [])
    pose = Pose(from_axis_angle((0, 1, 0), -18.0), from_axis_angle((1, 0, 0), -9.0))
    values = decode_packet(enc.encode(0, 0.0, [], pose))["values"]
    head_yaw, head_pitch, head_roll = values[52:55]
    assert head_yaw == pytest.approx(0.1, abs=1e-6)
    assert head_pitch == pytest.approx(0.0, abs=1e-6)
    assert head_roll == pytest.approx(0.0, abs=1e-6)
    assert values[56] == pytest.approx(0.05, abs=1e-6)  # LeftEyePitch: looking up 9 degrees
    assert values[59] == pytest.approx(0.05, abs=1e-6)  # RightEyePitch


def test_frame_rates_as_fractions() -> None:
    """Integer and NTSC rates become Unreal FFrameRate fractions."""
    assert frame_rate(30.0) == (30, 1)
    assert frame_rate(30000 / 1001) == (30000, 1001)


def test_values_clipped_and_long_subject_bounded() -> None:
    """Weights outside 0..1 are clipped; a subject longer than 256 bytes is cut, not refused."""
    enc = LiveLinkEncoder("x" * 300, 60.0, ["jawOpen"])
    packet = decode_packet(enc.encode(5, 0.1, [1.5], None))
    assert packet["values"][17] == 1.0
    assert len(packet["subject"]) == 256


def test_output_keeps_a_bounded_number_of_agent_headers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Past MAX_SUBJECTS agents the oldest header is dropped; a returning agent's packet is the
    same bytes as before."""
    from agent_bridge.animation import Engine
    from agent_bridge.outputs import livelink
    from agent_bridge.outputs.base import Frame

    monkeypatch.setattr(livelink, "MAX_SUBJECTS", 3)
    out = livelink.LiveLinkOutput(livelink.LiveLinkSettings(), load_profile("arkit").rig(), 30.0)
    channels = Engine().channels_at(0.0)
    first = out.encode(Frame("a0", 30, 1.0, channels))
    for i in range(1, 6):
        out.encode(Frame(f"a{i}", 30, 1.0, channels))
    assert len(out._encoders) == 3
    assert "a0" not in out._encoders
    assert out.encode(Frame("a0", 30, 1.0, channels)) == first
    assert decode_packet(first)["subject"] == "a0"
