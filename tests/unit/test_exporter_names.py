"""Morph-target names from the exporters people use reach the right profile targets."""

from __future__ import annotations

import numpy as np
import pytest

from agent_bridge.animation.profiles import load_profile, retarget
from morph_gpu.face import EMOTION_TARGETS, TARGET_NAMES, VRM_TARGETS
from schemas import VISEMES
from schemas.channels import CHANNEL_INDEX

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


#: Other exporters' viseme names -> the oculus profile's viseme_* targets.
OCULUS_ALIASES = {
    "vrchat": {
        "vrc.v_sil": "viseme_sil", "vrc.v_pp": "viseme_PP", "vrc.v_ff": "viseme_FF",
        "vrc.v_th": "viseme_TH", "vrc.v_dd": "viseme_DD", "vrc.v_kk": "viseme_kk",
        "vrc.v_ch": "viseme_CH", "vrc.v_ss": "viseme_SS", "vrc.v_nn": "viseme_nn",
        "vrc.v_rr": "viseme_RR", "vrc.v_aa": "viseme_aa", "vrc.v_e": "viseme_E",
        "vrc.v_ih": "viseme_I", "vrc.v_oh": "viseme_O", "vrc.v_ou": "viseme_U",
    },
    "vroid": {
        "Fcl_MTH_A": "viseme_aa", "Fcl_MTH_I": "viseme_I", "Fcl_MTH_U": "viseme_U",
        "Fcl_MTH_E": "viseme_E", "Fcl_MTH_O": "viseme_O",
    },
    "vrm1": {
        "aa": "viseme_aa", "ih": "viseme_I", "ou": "viseme_U", "ee": "viseme_E", "oh": "viseme_O",
    },
    "vrm0": {"A": "viseme_aa", "I": "viseme_I", "U": "viseme_U", "E": "viseme_E", "O": "viseme_O"},
    "preston-blair": {
        "MBP": "viseme_PP", "FV": "viseme_FF", "WQ": "viseme_U", "AI": "viseme_aa",
        "rest": "viseme_sil",
    },
    "character-creator": {
        "B_M_P": "viseme_PP", "F_V": "viseme_FF", "Th": "viseme_TH", "T_L_D_N": "viseme_DD",
        "K_G_H_NG": "viseme_kk", "Ch_J": "viseme_CH", "S_Z": "viseme_SS", "Er": "viseme_RR",
        "Ah": "viseme_aa", "EE": "viseme_E", "Ih": "viseme_I", "Oh": "viseme_O",
        "W_OO": "viseme_U",
    },
    "character-creator-extended": {
        "V_Explosive": "viseme_PP", "V_Dental_Lip": "viseme_FF", "V_Affricate": "viseme_CH",
        "V_Open": "viseme_aa", "V_Wide": "viseme_I", "V_Tight_O": "viseme_U",
    },
    "prefixed": {
        "V_PP": "viseme_PP", "BS_viseme_O": "viseme_O", "Head.viseme_U": "viseme_U",
        "VISEME_AA": "viseme_aa",
    },
}  # fmt: skip


@pytest.mark.parametrize("names", OCULUS_ALIASES.values(), ids=OCULUS_ALIASES.keys())
def test_oculus_profile_takes_other_exporters_viseme_names(names: dict[str, str]) -> None:
    """Each exporter's viseme names reach the oculus target of the same viseme, and each such
    mesh name gets exactly that viseme's gains (its own channel at 1)."""
    fitted = retarget("oculus", list(names))
    assert dict(fitted.matches) == names
    assert fitted.unmatched == ()
    rig = fitted.rig
    direct = retarget("oculus", sorted(set(names.values()))).rig
    for name, target in names.items():
        row = rig.gains[rig.targets.index(name)]
        np.testing.assert_array_equal(row, direct.gains[direct.targets.index(target)])


def test_oculus_alias_is_not_used_beside_the_viseme_name() -> None:
    """A mesh with both viseme_aa and the VRM aa (the default face has both) is driven through
    viseme_aa only; aa is reported as unmatched, so the open mouth is not added twice."""
    fitted = retarget("oculus", ["viseme_aa", "aa", "Fcl_MTH_O", "viseme_O", "ih"])
    assert fitted.rig.targets == ("viseme_aa", "viseme_O", "ih")
    assert fitted.unmatched == ("aa", "Fcl_MTH_O")


def test_oculus_covers_the_default_face() -> None:
    """On the default face's names the oculus profile finds every target it drives (the 15
    viseme_* and the ARKit shapes); only the paper's emotion meshes and the VRM presets are
    left, which it does not drive."""
    fitted = retarget("oculus", TARGET_NAMES)
    assert fitted.missing == ()
    assert all(f"viseme_{v}" in fitted.rig.targets for v in VISEMES)
    assert set(fitted.unmatched) == set(EMOTION_TARGETS) | set(VRM_TARGETS)


def test_oculus_bilabial_takes_the_loudness_jaw_back() -> None:
    """PP (p b m) lowers jawOpen by as much as full loudness raises it, so a closure shuts the
    lips over a loud voice; the other visemes leave jawOpen alone."""
    rig = load_profile("oculus").rig()
    jaw = rig.gains[rig.targets.index("jawOpen")]
    assert jaw[CHANNEL_INDEX["mouthOpen"]] == pytest.approx(0.3)
    assert jaw[CHANNEL_INDEX["viseme_PP"]] == pytest.approx(-0.3)
    others = [CHANNEL_INDEX[f"viseme_{v}"] for v in VISEMES if v != "PP"]
    assert not jaw[others].any()
