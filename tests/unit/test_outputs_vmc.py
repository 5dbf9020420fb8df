"""The VMC bundle encoder: python-osc's own bytes, values clipped, bones in Unity's frame."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pythonosc import osc_bundle_builder
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from agent_bridge.animation import load_profile
from agent_bridge.config import load_config
from agent_bridge.errors import ConfigError
from agent_bridge.outputs.livelink import LiveLinkSettings
from agent_bridge.outputs.mqtt_frames import MqttFramesSettings
from agent_bridge.outputs.pose import from_axis_angle, gltf_to_unity, power, rotate
from agent_bridge.outputs.vmc import (
    BONE_OFFSETS,
    BONES,
    NECK_SHARE,
    VmcEncoder,
    VmcSettings,
    bone_rotations,
    driven_indices,
)
from schemas.channels import Pose


def _messages(packet: bytes) -> list[OscMessage]:
    bundle = OscBundle(packet)
    return [bundle.content(i) for i in range(bundle.num_contents)]


def _python_osc_bundle(
    names: list[str], values: list[float], t: float, pose: Pose | None = None
) -> bytes:
    builder = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)

    def add(address: str, *args: tuple[object, str]) -> None:
        m = OscMessageBuilder(address)
        for value, kind in args:
            m.add_arg(value, kind)
        builder.add_content(m.build())

    add("/VMC/Ext/OK", (1, "i"))
    add("/VMC/Ext/T", (t, "f"))
    for name, value in zip(names, values, strict=True):
        add("/VMC/Ext/Blend/Val", (name, "s"), (value, "f"))
    add("/VMC/Ext/Blend/Apply")
    if pose is not None:
        for bone, q in zip(BONES, bone_rotations(pose), strict=True):
            add("/VMC/Ext/Bone/Pos", (bone, "s"), *((v, "f") for v in (*BONE_OFFSETS[bone], *q)))
    return bytes(builder.build().dgram)


def test_bundle_bytes_equal_python_osc_builder() -> None:
    """The template encoder writes exactly the bundle python-osc builds for the same content."""
    names = ["happy", "aa", "surprised"]
    values = [0.25, 0.5, 1.0]
    ours = VmcEncoder(names).encode(values, 1234.5)
    assert ours == _python_osc_bundle(names, values, 1234.5)


def test_posed_bundle_bytes_equal_python_osc_builder() -> None:
    """With a pose, the four bone messages too are python-osc's own bytes."""
    names = ["happy", "aa"]
    pose = Pose(from_axis_angle((0.2, 1.0, 0.1), 25.0), from_axis_angle((1.0, 0.0, 0.0), -8.0))
    ours = VmcEncoder(names).encode([0.125, 0.75], 86400.0 + 12.5, pose)
    assert ours == _python_osc_bundle(names, [0.125, 0.75], 12.5, pose)


def test_blend_values_then_apply_in_order_and_clipped() -> None:
    """Each shape once with its value in 0..1, Apply after the last value."""
    enc = VmcEncoder(["happy", "sad", "aa"])
    msgs = _messages(enc.encode([1.7, -0.3, 0.42], 10.0))
    addresses = [m.address for m in msgs]
    assert addresses == [
        "/VMC/Ext/OK",
        "/VMC/Ext/T",
        "/VMC/Ext/Blend/Val",
        "/VMC/Ext/Blend/Val",
        "/VMC/Ext/Blend/Val",
        "/VMC/Ext/Blend/Apply",
    ]
    vals = {m.params[0]: m.params[1] for m in msgs if m.address == "/VMC/Ext/Blend/Val"}
    assert vals == {"happy": 1.0, "sad": 0.0, "aa": pytest.approx(0.42, abs=1e-6)}


def test_no_bones_without_pose_and_four_with_it() -> None:
    """Bone messages only with a pose: Neck, Head, LeftEye, RightEye after Apply."""
    enc = VmcEncoder(["aa"])
    assert not [m for m in _messages(enc.encode([0.1], 0.0)) if m.address == "/VMC/Ext/Bone/Pos"]
    posed = _messages(enc.encode([0.1], 0.0, Pose(from_axis_angle((0, 1, 0), 20), None)))
    bones = [m for m in posed if m.address == "/VMC/Ext/Bone/Pos"]
    assert [m.params[0] for m in bones] == list(BONES)
    assert posed.index(bones[0]) > [m.address for m in posed].index("/VMC/Ext/Blend/Apply")
    for m in bones:
        assert tuple(m.params[1:4]) == pytest.approx(BONE_OFFSETS[m.params[0]], abs=1e-6)
        assert math.fsum(v * v for v in m.params[4:8]) == pytest.approx(1.0, abs=1e-5)


def test_neck_and_head_compose_to_the_pose_in_unity_frame() -> None:
    """Neck * Head (local rotations) rotate the face as the glTF pose does, mirrored."""
    head = from_axis_angle((0.3, 1.0, 0.1), 35.0)
    eyes = from_axis_angle((1.0, 0.0, 0.0), -10.0)
    bones = {
        m.params[0]: tuple(m.params[4:8])
        for m in _messages(VmcEncoder([]).encode([], 0.0, Pose(head, eyes)))
        if m.address == "/VMC/Ext/Bone/Pos"
    }
    forward = (0.0, 0.0, 1.0)
    composed = rotate(bones["Neck"], rotate(bones["Head"], forward))
    expected = rotate(gltf_to_unity(head), forward)
    assert composed == pytest.approx(expected, abs=1e-5)
    assert bones["Neck"] == pytest.approx(gltf_to_unity(power(head, NECK_SHARE)), abs=1e-6)
    assert bones["LeftEye"] == pytest.approx(gltf_to_unity(eyes), abs=1e-6)
    assert bones["RightEye"] == bones["LeftEye"]


def test_vrm_profile_sends_only_driven_shapes() -> None:
    """With the vrm profile, presets no channel drives (relaxed, neutral...) are left out."""
    rig = load_profile("vrm").rig()
    names = [rig.targets[j] for j in driven_indices(rig.gains.tolist())]
    assert {"happy", "sad", "angry", "surprised", "aa", "ee"} <= set(names)
    assert "relaxed" not in names
    assert "neutral" not in names


def test_settings_default_port() -> None:
    """Targets without a port use VMC's 39539."""
    s = VmcSettings(targets=("127.0.0.1", "example.org:40000", "[::1]:39540"))
    assert s.addresses() == [("127.0.0.1", 39539), ("example.org", 40000), ("::1", 39540)]
    with pytest.raises(ConfigError, match="port"):
        VmcSettings(targets=("host:0",)).addresses()


def test_output_sections_in_toml_env_and_flags(tmp_path: Path) -> None:
    """[outputs.vmc] / [outputs.livelink] / [outputs.mqtt] tables, EMOMORPH_OUTPUTS_* and flags
    all reach the same settings; an unknown key in a section is refused."""
    conf = tmp_path / "bridge.toml"
    conf.write_text(
        '[outputs.vmc]\ntargets = ["vsee-host", "unity-host:39540"]\nagents = ["robot"]\n'
        'pose = false\n[outputs.livelink]\ntargets = ["ue:11112"]\n[outputs.mqtt]\nenabled = true\n'
    )
    cfg = load_config({}, config_file=conf, environ={})
    vmc = cfg.outputs.get(VmcSettings)
    assert vmc.targets == ("vsee-host", "unity-host:39540")
    assert vmc.agents == ("robot",)
    assert vmc.pose is False
    assert cfg.outputs.get(LiveLinkSettings).targets == ("ue:11112",)
    assert cfg.outputs.get(MqttFramesSettings).enabled is True
    env = load_config({}, environ={"EMOMORPH_OUTPUTS_VMC_TARGETS": "a:1,b"})
    assert env.outputs.get(VmcSettings).targets == ("a:1", "b")
    flags = load_config({"outputs.vmc.targets": ("c",)}, config_file=conf, environ={})
    assert flags.outputs.get(VmcSettings).targets == ("c",)
    conf.write_text("[outputs.vmc]\nport = 1\n")
    with pytest.raises(ConfigError, match="port"):
        load_config({}, config_file=conf, environ={})
    with pytest.raises(ConfigError, match=r"outputs\.vmc\.agents"):
        load_config({"outputs.vmc.agents": ("a/b",)}, environ={})
