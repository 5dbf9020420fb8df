"""The default face: size, names, smooth normals, symmetric targets, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from morph_gpu import TARGET_NAMES, default_face, default_face_glb, read_glb_or_gltf, to_glb
from morph_gpu.face import ARKIT_TARGETS, EMOTION_TARGETS, VISEME_TARGETS, VRM_TARGETS, build_face


def test_face_has_enough_vertices_and_all_targets() -> None:
    """At least 5,000 vertices; every ARKit, emotion, VRM and Oculus viseme target named in
    order."""
    model = default_face()
    assert model.vertex_count >= 5000
    names = ARKIT_TARGETS + EMOTION_TARGETS + VRM_TARGETS + VISEME_TARGETS
    assert model.target_names == TARGET_NAMES == names
    for name in ("browInnerUp", "jawOpen", "mouthPucker", "happy", "mouthOpen"):
        assert name in model.target_names


def test_every_target_moves_the_face() -> None:
    """Each target displaces some vertex (skin, lids, eyes, teeth) by at least a millimetre,
    except viseme_sil, which is the rest pose (Oculus' silence) and moves nothing."""
    prims = default_face().meshes[0].primitives
    moved = np.max([np.abs(p.target_positions).max(axis=(1, 2)) for p in prims], axis=0)
    sil = TARGET_NAMES.index("viseme_sil")
    assert moved[sil] == 0.0
    moving = [(n, m) for n, m in zip(TARGET_NAMES, moved, strict=True) if n != "viseme_sil"]
    assert all(m > 1e-3 for _, m in moving), [n for n, m in moving if m <= 1e-3]


def _part(name: str, nth: int = 0) -> int:
    names = [p.material.name for p in default_face().meshes[0].primitives]
    return [i for i, n in enumerate(names) if n == name][nth]


@pytest.mark.parametrize(
    "name",
    [
        "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthStretchLeft",
        "mouthStretchRight", "mouthPressLeft", "mouthPressRight", "mouthRollLower",
        "mouthRollUpper", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
        "mouthUpperUpRight", "mouthSmileLeft", "mouthSmileRight",
    ],
)  # fmt: skip
def test_mouth_shapes_move_the_lips(name: str) -> None:
    """Every mouth shape a viseme can drive moves the lips (skin within 2 cm of the lip line's
    middle) by at least a millimetre, and leaves the eyes alone."""
    skin = default_face().meshes[0].primitives[0]
    lips = np.linalg.norm(skin.positions - np.array([0.0, -0.047, 0.09]), axis=1) < 0.02
    delta = skin.target_positions[TARGET_NAMES.index(name)]
    assert np.linalg.norm(delta[lips], axis=1).max() > 1e-3
    eyes = default_face().meshes[0].primitives[_part("eye")]
    assert np.abs(eyes.target_positions[TARGET_NAMES.index(name)]).max() == 0.0


def test_mouth_close_closes_an_open_jaw() -> None:
    """jawOpen + mouthClose (ARKit's pairing) brings the lower lip's middle back within a
    millimetre of where it rests, while jawOpen alone drops it by more than 5 mm."""
    skin = default_face().meshes[0].primitives[0]
    jaw = skin.target_positions[TARGET_NAMES.index("jawOpen")]
    close = skin.target_positions[TARGET_NAMES.index("mouthClose")]
    p = skin.positions
    lower_lip = (np.abs(p[:, 0]) < 0.008) & (p[:, 1] < -0.049) & (p[:, 1] > -0.058)
    lower_lip &= p[:, 2] > 0.085
    assert lower_lip.sum() >= 3
    assert np.linalg.norm(jaw[lower_lip], axis=1).min() > 5e-3
    assert np.linalg.norm((jaw + close)[lower_lip], axis=1).max() < 1e-3


def test_blink_closes_the_lids_over_the_pupil() -> None:
    """Along the left eye's middle column: at rest no lid covers elevations -15 to +24 degrees
    (the eye is open); with eyeBlinkLeft the upper lid's margin comes down to or past the lower
    lid's in front of the pupil (each lid a continuous shell from its margin to its hidden edge,
    so the eye is covered), still outside the eyeball; the right lids do not move."""
    lids = default_face().meshes[0].primitives[_part("skin", 1)]  # the skin, then the lids
    assert lids.vertex_count < 5000
    delta = lids.target_positions[TARGET_NAMES.index("eyeBlinkLeft")]
    left = lids.positions[:, 0] > 0
    assert np.abs(delta[~left]).max() == 0.0
    centre = np.array([0.031, 0.0145, 0.0692])
    middle = left & (np.abs(lids.positions[:, 0] - centre[0]) < 0.0015)

    def elevation(points: np.ndarray) -> np.ndarray:
        rel = points[middle] - centre
        return np.degrees(np.arctan2(rel[:, 1], rel[:, 2]))

    rest = elevation(lids.positions)
    assert not np.any((rest > -15.0) & (rest < 24.0))
    upper = rest > 0
    blinked = lids.positions + delta
    closed = elevation(blinked)
    upper_margin, lower_margin = closed[upper].min(), closed[~upper].max()
    assert -15.0 < lower_margin < 24.0 and -15.0 < upper_margin < 24.0
    assert upper_margin <= lower_margin + 0.5
    radius = np.linalg.norm(blinked[middle] - centre, axis=1)
    assert radius.min() > 0.0125


@pytest.mark.parametrize(
    ("name", "axis", "sign"),
    [
        ("eyeLookUpLeft", 1, 1.0),
        ("eyeLookDownLeft", 1, -1.0),
        ("eyeLookOutLeft", 0, 1.0),
        ("eyeLookInLeft", 0, -1.0),
        ("eyeLookOutRight", 0, -1.0),
        ("eyeLookInRight", 0, 1.0),
    ],
)
def test_gaze_targets_turn_the_pupil(name: str, axis: int, sign: float) -> None:
    """An eyeLook target moves that eye's pupil (its front-most vertex) by at least 3 mm the
    right way (up, down, out toward its ear, in toward the nose) and leaves the other eye."""
    eyes = default_face().meshes[0].primitives[_part("eye")]
    side = 1.0 if name.endswith("Left") else -1.0
    mine = eyes.positions[:, 0] * side > 0
    pupil = np.flatnonzero(mine)[np.argmax(eyes.positions[mine, 2])]
    delta = eyes.target_positions[TARGET_NAMES.index(name)]
    assert delta[pupil, axis] * sign > 3e-3
    assert np.abs(delta[~mine]).max() == 0.0


def test_normals_are_unit_and_point_outward() -> None:
    """Skin normals have unit length and point away from the head's centre."""
    skin = default_face().meshes[0].primitives[0]
    np.testing.assert_allclose(np.linalg.norm(skin.normals, axis=1), 1.0, atol=1e-5)
    outward = np.sum((skin.positions - skin.positions.mean(axis=0)) * skin.normals, axis=1) > 0
    assert outward.mean() > 0.98


def test_left_and_right_targets_mirror() -> None:
    """browDownLeft moves the +x side as browDownRight moves the -x side."""
    skin = default_face().meshes[0].primitives[0]
    left = skin.target_positions[TARGET_NAMES.index("browDownLeft")]
    right = skin.target_positions[TARGET_NAMES.index("browDownRight")]
    side = skin.positions[:, 0]
    assert np.abs(left[side > 0.01]).sum() > 10 * np.abs(left[side < -0.01]).sum()
    assert np.abs(right[side < -0.01]).sum() > 10 * np.abs(right[side > 0.01]).sum()
    np.testing.assert_allclose(np.abs(left).sum(), np.abs(right).sum(), rtol=0.02)


def test_served_bytes_read_back_to_the_same_face() -> None:
    """default_face_glb() parses back to the in-memory face."""
    back = read_glb_or_gltf(default_face_glb())
    assert back.target_names == TARGET_NAMES
    for p, q in zip(default_face().meshes[0].primitives, back.meshes[0].primitives, strict=True):
        np.testing.assert_array_equal(p.target_positions, q.target_positions)


@pytest.mark.slow
def test_build_is_deterministic() -> None:
    """A fresh build writes byte-identical glTF to the served (possibly cached) face, and the
    face read back from it keeps the built arrays (the reader renormalises normals and bakes
    normal deltas against them: within the 0.002 below which the builder stores zeros)."""
    built = build_face()
    again = hashlib.sha256(to_glb(built)).hexdigest()
    assert again == hashlib.sha256(default_face_glb()).hexdigest()
    for p, q in zip(built.meshes[0].primitives, default_face().meshes[0].primitives, strict=True):
        np.testing.assert_array_equal(p.positions, q.positions)
        np.testing.assert_array_equal(p.indices, q.indices)
        np.testing.assert_array_equal(p.target_positions, q.target_positions)
        np.testing.assert_allclose(p.normals, q.normals, atol=1e-6)
        np.testing.assert_allclose(p.target_normals, q.target_normals, atol=2.5e-3)


def _lip_pairs() -> np.ndarray:
    """The doubled lip-line vertices as (upper copy, lower copy) index pairs, ordered by x: at
    rest each pair shares one position (the mouth is shut), and the pairs span the slit from
    corner to corner."""
    p = default_face().meshes[0].primitives[0].positions
    front = np.flatnonzero((p[:, 2] > 0.06) & (np.abs(p[:, 1] + 0.047) < 0.01))
    _, inverse, counts = np.unique(p[front], axis=0, return_inverse=True, return_counts=True)
    pairs = []
    for k in np.flatnonzero(counts == 2):
        a, b = front[np.flatnonzero(inverse.ravel() == k)]
        pairs.append((a, b) if a < b else (b, a))  # the lower copies come after the grid
    out = np.array(pairs)
    return out[np.argsort(p[out[:, 0], 0])]


def _mouth_width(delta: np.ndarray) -> float:
    """Distance between the slit's two end pairs (the mouth corners) after adding ``delta``."""
    p = default_face().meshes[0].primitives[0].positions + delta
    pairs = _lip_pairs()
    return float(np.linalg.norm(p[pairs[-1, 0]] - p[pairs[0, 0]]))


def _lip_gap(delta: np.ndarray) -> float:
    """Largest vertical opening between the upper and lower lip line after ``delta``."""
    p = default_face().meshes[0].primitives[0].positions + delta
    pairs = _lip_pairs()
    return float(np.max(p[pairs[:, 0], 1] - p[pairs[:, 1], 1]))


def test_viseme_lip_shapes_round_spread_and_close() -> None:
    """At weight 1 the rounded visemes narrow the mouth (U to under 55 % of its width, O under
    70 %), the spread ones widen it (I by 30 %, E by 20 %), PP keeps the lips shut (gap under
    0.1 mm), and aa and O open them (over 15 mm and 10 mm between the lips)."""
    skin = default_face().meshes[0].primitives[0]

    def delta(name: str) -> np.ndarray:
        return np.asarray(skin.target_positions[TARGET_NAMES.index(name)], dtype=np.float64)

    rest = _mouth_width(np.zeros_like(delta("viseme_U")))
    assert len(_lip_pairs()) >= 20
    assert 0.04 < rest < 0.055
    assert _mouth_width(delta("viseme_U")) < 0.55 * rest
    assert _mouth_width(delta("viseme_O")) < 0.70 * rest
    assert _mouth_width(delta("viseme_I")) > 1.30 * rest
    assert _mouth_width(delta("viseme_E")) > 1.20 * rest
    assert _lip_gap(delta("viseme_PP")) < 1e-4
    assert _lip_gap(delta("viseme_aa")) > 15e-3
    assert _lip_gap(delta("viseme_O")) > 10e-3
