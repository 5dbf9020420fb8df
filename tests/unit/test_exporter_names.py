"""Morph-target names from the exporters people use reach the right profile targets."""

from __future__ import annotations

import pytest

from agent_bridge.animation.profiles import retarget

#: VRoid Studio's raw shape keys (a VRoid GLB without its VRM extension) -> VRM presets.
VROID = {
    "Fcl_ALL_Joy": "happy",
    "Fcl_ALL_Angry": "angry",
    "Fcl_ALL_Sorrow": "sad",
    "Fcl_ALL_Fun": "relaxed",
    "Fcl_ALL_Surprised": "surprised",
    "Fcl_MTH_A": "aa",
    "Fcl_MTH_I": "ih",
    "Fcl_MTH_U": "ou",
    "Fcl_MTH_E": "ee",
    "Fcl_MTH_O": "oh",
    "Fcl_EYE_Close": "blink",
    "Fcl_EYE_Close_L": "blinkLeft",
    "Fcl_EYE_Close_R": "blinkRight",
}
#: Character Creator / iClone (CC3+ and CC4 ExPlus) names -> ARKit.
CHARACTER_CREATOR = {
    "Mouth_Smile_L": "mouthSmileLeft",
    "Mouth_Frown_R": "mouthFrownRight",
    "Brow_Raise_Inner_L": "browInnerUp",
    "Brow_Raise_Outer_R": "browOuterUpRight",
    "Brow_Drop_L": "browDownLeft",
    "Cheek_Raise_R": "cheekSquintRight",
    "Eye_Blink_L": "eyeBlinkLeft",
    "Eye_Wide_R": "eyeWideRight",
    "Jaw_Open": "jawOpen",
    "Nose_Sneer_L": "noseSneerLeft",
    "Mouth_Roll_In_Lower": "mouthRollLower",
    "Mouth_Up_Upper_L": "mouthUpperUpLeft",
}
#: Mixamo/Fuse and Blender shape-key conventions (``.L``/``.R``, snake case) -> ARKit.
MIXAMO_AND_BLENDER = {
    "Smile_Left": "mouthSmileLeft",
    "Blink_Right": "eyeBlinkRight",
    "BrowsDown_Left": "browDownLeft",
    "BrowsUp_Right": "browOuterUpRight",
    "EyesWide_Left": "eyeWideLeft",
    "Sneer_Right": "noseSneerRight",
    "smile.L": "mouthSmileLeft",
    "frown.R": "mouthFrownRight",
    "blink.L": "eyeBlinkLeft",
    "brow_up.R": "browOuterUpRight",
    "jaw_open": "jawOpen",
}


@pytest.mark.parametrize(
    ("profile", "names"),
    [("vrm", VROID), ("arkit", CHARACTER_CREATOR), ("arkit", MIXAMO_AND_BLENDER)],
    ids=["vroid", "character-creator", "mixamo-blender"],
)
def test_exporter_names_map_to_profile_targets(profile: str, names: dict[str, str]) -> None:
    """Each exporter's names are matched to the profile target that moves the same feature."""
    fitted = retarget(profile, list(names))
    assert dict(fitted.matches) == names
    assert fitted.unmatched == ()


def test_vroid_emotions_are_driven() -> None:
    """A VRoid mesh gets gains for the predicted emotions and the talking mouth."""
    fitted = retarget("vrm", list(VROID))
    rig = fitted.rig
    row = {name: rig.gains[i] for i, name in enumerate(rig.targets)}
    driven = ("Fcl_ALL_Joy", "Fcl_ALL_Angry", "Fcl_ALL_Sorrow", "Fcl_ALL_Surprised", "Fcl_MTH_A")
    for name in driven:
        assert row[name].any(), name


def test_oculus_visemes_open_the_mouth_without_arkit() -> None:
    """A head with only Oculus visemes talks through viseme_aa under every profile; with
    ARKit's jawOpen present as well, viseme_aa is left out so the jaw is not driven twice."""
    oculus = ["viseme_sil", "viseme_PP", "viseme_aa", "viseme_E", "viseme_O"]
    for profile in ("emotion", "arkit", "vrm"):
        assert "viseme_aa" in retarget(profile, oculus).rig.targets, profile
    both = retarget("arkit", ["jawOpen", "mouthSmileLeft", *oculus])
    assert "viseme_aa" in both.unmatched
