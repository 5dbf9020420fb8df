"""Rig profiles, the weight rule and retargeting onto real meshes' target names."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.animation import (
    CHANNELS,
    Channels,
    ProfileError,
    Rig,
    load_profile,
    name_key,
    retarget,
)
from agent_bridge.animation.channels import MOUTH_LIMITED

#: Apple's ARFaceAnchor.BlendShapeLocation names, written out independently of the profile.
ARKIT_52 = [
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "eyeBlinkLeft",
    "eyeBlinkRight",
    "eyeLookDownLeft",
    "eyeLookDownRight",
    "eyeLookInLeft",
    "eyeLookInRight",
    "eyeLookOutLeft",
    "eyeLookOutRight",
    "eyeLookUpLeft",
    "eyeLookUpRight",
    "eyeSquintLeft",
    "eyeSquintRight",
    "eyeWideLeft",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawOpen",
    "jawRight",
    "mouthClose",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthFunnel",
    "mouthLeft",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthPucker",
    "mouthRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
]

unit = st.floats(0.0, 1.0)
channels = st.builds(
    Channels,
    st.lists(unit, min_size=len(CHANNELS), max_size=len(CHANNELS)),
    talking=st.booleans(),
    mouth_limit=unit,
)


def test_builtin_profiles_load_with_their_targets() -> None:
    """emotion, arkit and vrm load from package data with the documented targets."""
    emotion = load_profile("emotion")
    # The paper's meshes (five emotions, mouthOpen) one to one, then the ARKit lids and looks.
    assert emotion.targets[:6] == CHANNELS[:6]
    np.testing.assert_array_equal(emotion.gains[:6], np.eye(6, len(CHANNELS)))
    lids_and_looks = {n for n in ARKIT_52 if n.startswith(("eyeBlink", "eyeLook"))}
    assert set(emotion.targets[6:]) == lids_and_looks
    eyes = [CHANNELS.index(c) for c in CHANNELS if c.startswith(("eyeBlink", "eyeLook"))]
    assert not emotion.gains[6:, : min(eyes)].any()  # no emotion or mouth channel moves an eye
    arkit = load_profile("arkit")
    assert sorted(arkit.targets) == sorted(ARKIT_52)
    assert len(arkit.targets) == 52
    assert any("EMFACS" in s for s in arkit.sources)
    vrm = load_profile("vrm")
    assert {"happy", "angry", "sad", "relaxed", "surprised", "aa", "ih", "ou", "ee", "oh"} <= set(
        vrm.targets
    )
    assert "afraid" in vrm.notes


def test_arkit_prototypes_drive_the_action_units_shapes() -> None:
    """Each emotion drives the ARKit shapes of its EMFACS prototype and only those."""
    arkit = load_profile("arkit")
    driven = {
        channel: {t for t, g in zip(arkit.targets, arkit.gains[:, c], strict=True) if g > 0}
        for c, channel in enumerate(CHANNELS)
    }
    assert driven["happy"] == {
        "cheekSquintLeft",
        "cheekSquintRight",
        "eyeSquintLeft",
        "eyeSquintRight",
        "mouthSmileLeft",
        "mouthSmileRight",
    }
    assert driven["sad"] == {
        "browInnerUp",
        "browDownLeft",
        "browDownRight",
        "mouthFrownLeft",
        "mouthFrownRight",
    }
    assert {"browDownLeft", "eyeWideLeft", "eyeSquintLeft", "mouthPressLeft"} <= driven["angry"]
    assert {
        "browInnerUp",
        "browOuterUpLeft",
        "browDownLeft",
        "eyeWideLeft",
        "eyeSquintLeft",
        "mouthStretchLeft",
        "jawOpen",
    } <= driven["afraid"]
    assert driven["surprised"] == {
        "browInnerUp",
        "browOuterUpLeft",
        "browOuterUpRight",
        "eyeWideLeft",
        "eyeWideRight",
        "jawOpen",
    }
    assert driven["mouthOpen"] == {"jawOpen"}


def test_vrm_afraid_is_the_documented_blend() -> None:
    """VRM has no fear preset: afraid blends surprised, sad and the ee viseme."""
    vrm = load_profile("vrm").rig()
    w = dict(zip(vrm.targets, vrm.weights(Channels(afraid=1.0)), strict=True))
    assert {k for k, v in w.items() if v} == {"surprised", "sad", "ee"}


@settings(max_examples=200, deadline=None)
@given(ch=channels, name=st.sampled_from(["emotion", "arkit", "vrm"]))
def test_sparse_and_numpy_weights_agree(ch: Channels, name: str) -> None:
    """The float path and the numpy matrix path give the same weights, all in [0, 1]."""
    rig = load_profile(name).rig()
    fast, reference = rig.weights(ch), rig.weights_numpy(ch)
    np.testing.assert_allclose(fast, reference, atol=1e-12)
    assert np.all((fast >= 0) & (fast <= 1))


def row_by_row_weights(rig: Rig, ch: Channels) -> list[float]:
    """The weight rule target by target, every nonzero gain in channel order, nothing skipped."""
    out = []
    for row, in_mouth in zip(rig.gains.tolist(), rig.mouth_region, strict=True):
        value = 0.0
        for c, g in enumerate(row):
            if g != 0.0 and MOUTH_LIMITED[c]:
                value += g * ch.values[c]
        if in_mouth and value > ch.mouth_limit:
            value = ch.mouth_limit
        for c, g in enumerate(row):
            if g != 0.0 and not MOUTH_LIMITED[c]:
                value += g * ch.values[c]
        out.append(1.0 if value > 1.0 else (value if value > 0.0 else 0.0))
    return out


#: Channel values as the engine gives them: most of them exactly 0 at any instant.
mostly_zero = st.lists(
    st.one_of(st.just(0.0), st.just(0.0), unit), min_size=len(CHANNELS), max_size=len(CHANNELS)
)


@settings(max_examples=200, deadline=None)
@given(
    values=mostly_zero,
    limit=unit,
    name=st.sampled_from(["emotion", "arkit", "vrm", "oculus"]),
)
def test_skipping_zero_channels_gives_the_row_by_row_weights_exactly(
    values: list[float], limit: float, name: str
) -> None:
    """Weights skip channels at 0 and share Left/Right sums, bit for bit the plain rule."""
    rig = load_profile(name).rig()
    ch = Channels(values, talking=True, mouth_limit=limit)
    assert rig.weights(ch).tolist() == row_by_row_weights(rig, ch)


@settings(max_examples=100, deadline=None)
@given(ch=channels)
def test_mouth_region_limit_caps_emotion_not_speech(ch: Channels) -> None:
    """On mouth-region targets emotion adds at most mouth_limit; the talking mouth adds on top."""
    rig = load_profile("arkit").rig()
    w = dict(zip(rig.targets, rig.weights(ch), strict=True))
    assert w["mouthSmileLeft"] <= ch.mouth_limit + 1e-12
    surprise_jaw = 0.45 * ch.surprised + 0.25 * ch.afraid
    # The lips' visemes move the jaw a little too (PP closes it, O opens it), unlimited.
    jaw_gains = rig.gains[rig.targets.index("jawOpen")]
    visemes = sum(g * ch[c] for c, g in zip(CHANNELS, jaw_gains, strict=True) if "viseme" in c)
    assert w["jawOpen"] == pytest.approx(
        max(0.0, min(1.0, min(surprise_jaw, ch.mouth_limit) + 0.7 * ch.mouthOpen + visemes))
    )
    assert w["browInnerUp"] == pytest.approx(
        min(1.0, 0.8 * ch.sad + 0.8 * ch.afraid + 0.9 * ch.surprised)
    )


def test_rig_rejects_bad_shapes() -> None:
    """A gain matrix that does not fit the targets, or holds NaN, is refused."""
    n = len(CHANNELS)
    with pytest.raises(ValueError, match=f"2 x {n}"):
        Rig(["a", "b"], np.zeros((3, n)))
    with pytest.raises(ValueError, match="finite"):
        Rig(["a"], [[np.nan] + [0.0] * (n - 1)])
    with pytest.raises(ValueError, match="one flag per target"):
        Rig(["a"], np.zeros((1, n)), [True, False])


# --------------------------------------------------------------------------------------------
# Retargeting


def snake(name: str) -> str:
    return re.sub(r"(?<!^)([A-Z])", r"_\1", name).lower()


def variant(target: str, side: str, case: str, prefix: str) -> str:
    """How an exporter might spell an ARKit name: prefix + re-cased base + side suffix."""
    base, word = target, ""
    for w in ("Left", "Right"):
        if target.endswith(w):
            base, word = target[: -len(w)], w
    base = {
        "keep": base,
        "upper-first": base[0].upper() + base[1:],
        "snake": snake(base),
        "lower": base.lower(),
    }[case]
    if word:
        letter = word[0]
        base += {
            "word": word,
            "_L": f"_{letter}",
            ".L": f".{letter}",
            "_left": f"_{word.lower()}",
            "-l": f"-{letter.lower()}",
        }[side]
    return prefix + base


@settings(max_examples=300, deadline=None)
@given(
    target=st.sampled_from(ARKIT_52),
    side=st.sampled_from(["word", "_L", ".L", "_left", "-l"]),
    case=st.sampled_from(["keep", "upper-first", "snake", "lower"]),
    prefix=st.sampled_from(
        ["", "blendShape1.", "Face.", "BS_", "bs_", "Body|Face:", "blendShape_"]
    ),
)
def test_retarget_matches_name_variants(target: str, side: str, case: str, prefix: str) -> None:
    """Case, side suffixes, snake_case and exporter prefixes still find the ARKit target."""
    name = variant(target, side, case, prefix)
    fit = retarget("arkit", [name, "hairSwing"])
    assert fit.rig.targets == (name,)
    assert fit.matches == {name: target}
    assert fit.unmatched == ("hairSwing",)
    arkit = load_profile("arkit")
    np.testing.assert_array_equal(fit.rig.gains[0], arkit.gains[arkit.targets.index(target)])


def test_retarget_keeps_mesh_order_and_reports_both_sides() -> None:
    """The rig has the mesh's drivable names in mesh order; misses are reported both ways."""
    mesh = ["Face.JawOpen", "tail", "mouthSmile_R", "mouthSmile_L", "browInnerUp", "ears"]
    fit = retarget(load_profile("arkit"), mesh)
    assert fit.rig.targets == ("Face.JawOpen", "mouthSmile_R", "mouthSmile_L", "browInnerUp")
    assert fit.unmatched == ("tail", "ears")
    assert "cheekSquintLeft" in fit.missing
    assert "jawOpen" not in fit.missing
    assert "cheekPuff" not in fit.missing  # not driven by any channel, so not missed
    assert fit.rig.mouth_region == (True, True, True, False)
    w = fit.rig.weights(Channels(happy=1.0, mouthOpen=0.5))
    assert w.tolist() == pytest.approx([0.35, 1.0, 1.0, 0.0])


def test_retarget_bridges_one_sided_and_two_sided_shapes() -> None:
    """A side-less mesh shape takes the mean of a Left/Right pair, and a sided one the side-less."""
    fit = retarget("arkit", ["mouthSmile", "browInnerUp_L", "browInnerUp_R"])
    assert fit.matches["mouthSmile"] == "mouthSmileLeft+mouthSmileRight"
    assert fit.matches["browInnerUp_L"] == "browInnerUp"
    w = fit.rig.weights(Channels(happy=0.5, sad=0.5))
    assert w.tolist() == pytest.approx([0.5, 0.4, 0.4])


def test_retarget_vrm0_names_through_aliases() -> None:
    """VRM 0.x preset names (Joy, Sorrow, A, Blink_L) retarget onto the VRM 1.0 profile."""
    fit = retarget("vrm", ["Joy", "Sorrow", "Angry", "A", "Blink_L", "Fun", "Surprised"])
    assert fit.matches == {
        "Joy": "happy",
        "Sorrow": "sad",
        "Angry": "angry",
        "A": "aa",
        "Blink_L": "blinkLeft",
        "Fun": "relaxed",
        "Surprised": "surprised",
    }
    assert fit.unmatched == ()
    # ee drives afraid; ih ou ee oh are the visemes'; the right lid and the lookAt shapes
    # are the eye layer's.
    assert fit.missing == (
        "ih", "ou", "ee", "oh", "blinkRight", "lookUp", "lookDown", "lookLeft", "lookRight"
    )  # fmt: skip


def test_name_key_examples() -> None:
    """The folding rule on a few real exporter names."""
    assert name_key("blendShape1.jawOpen") == ("jawopen", "")
    assert name_key("Face.eyeBlink.L") == ("eyeblink", "L")
    assert name_key("BS_mouth_smile_right") == ("mouthsmile", "R")
    assert name_key("eyeBlinkLeft") == name_key("eye_blink_L")
    assert name_key("mouthLeft") == ("mouth", "L")


# --------------------------------------------------------------------------------------------
# Profile files


def write(tmp_path: Path, obj: object) -> Path:
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(obj))
    return path


def minimal() -> dict[str, object]:
    return {
        "format": "emomorph.rig-profile",
        "version": 1,
        "name": "mine",
        "targets": ["smile", "open"],
        "mouth_region": ["open"],
        "gains": {"happy": {"smile": 1.0}, "mouthOpen": {"open": 1.0}},
    }


def test_profile_from_a_file(tmp_path: Path) -> None:
    """A profile file loads by path and drives its own targets."""
    rig = load_profile(write(tmp_path, minimal())).rig()
    assert rig.targets == ("smile", "open")
    assert rig.weights(Channels(happy=0.3, mouthOpen=0.6)).tolist() == [0.3, 0.6]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"format": "other"}, "format"),
        ({"version": 2}, "version"),
        ({"targets": []}, "targets"),
        ({"targets": ["a", "a"]}, "duplicate"),
        ({"gains": {"joy": {"smile": 1}}}, "gains.joy"),
        ({"gains": {"happy": {"frown": 1}}}, "no such target"),
        ({"gains": {"happy": {"smile": "1"}}}, "gain"),
        ({"gains": {"happy": {"smile": float("nan")}}}, "gain"),
        ({"mouth_region": ["jaw"]}, "mouth_region"),
        ({"units": {"smile": {"open": 1}}}, "unit"),
        ({"aliases": {"jaw": ["x"]}}, "aliases"),
    ],
)
def test_malformed_profiles_are_refused(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    """Each malformed key raises ProfileError naming it."""
    with pytest.raises(ProfileError, match=message):
        load_profile(write(tmp_path, {**minimal(), **change}))


def test_unreadable_or_non_json_profiles(tmp_path: Path) -> None:
    """A missing file or a non-JSON file raises ProfileError, not OSError."""
    with pytest.raises(ProfileError, match="built-in profiles"):
        load_profile(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProfileError, match="not JSON"):
        load_profile(bad)


def test_alias_is_not_used_beside_the_target_itself() -> None:
    """A mesh with both mouthOpen and its alias aa drives the jaw once, through mouthOpen."""
    names = ["happy", "sad", "angry", "afraid", "surprised", "mouthOpen", "aa"]
    result = retarget("emotion", names)
    assert "aa" not in result.rig.targets
    assert "aa" in result.unmatched
    assert result.rig.targets == tuple(names[:6])
    only_alias = retarget("emotion", ["aa"])
    assert only_alias.rig.targets == ("aa",)


def test_side_fallback_is_not_used_beside_the_sided_targets() -> None:
    """A side-less mouthSmile beside mouthSmileLeft/Right is not driven a second time."""
    result = retarget("arkit", ["mouthSmile", "mouthSmileLeft", "mouthSmileRight"])
    assert result.rig.targets == ("mouthSmileLeft", "mouthSmileRight")
    assert result.unmatched == ("mouthSmile",)
    alone = retarget("arkit", ["mouthSmile"])
    assert alone.rig.targets == ("mouthSmile",)


@settings(max_examples=100, deadline=None)
@given(
    frames=st.lists(st.tuples(mostly_zero, st.floats(-0.5, 1.0)), min_size=1, max_size=12),
    name=st.sampled_from(["emotion", "arkit", "vrm", "oculus"]),
)
def test_batch_weights_are_the_frame_weights_bit_for_bit(
    frames: list[tuple[list[float], float]], name: str
) -> None:
    """weights_batch over many frames gives each frame's weights() exactly (limits below 0 too)."""
    rig = load_profile(name).rig()
    values = np.array([v for v, _ in frames], dtype=np.float64)
    limits = np.array([limit for _, limit in frames], dtype=np.float64)
    batch = rig.weights_batch(values, limits)
    assert batch.shape == (len(frames), len(rig.targets))
    for row, (v, limit) in zip(batch.tolist(), frames, strict=True):
        assert row == rig.weights(Channels(v, mouth_limit=limit)).tolist()
