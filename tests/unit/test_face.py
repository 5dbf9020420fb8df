"""The default face: size, names, smooth normals, symmetric targets, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from morph_gpu import TARGET_NAMES, default_face, default_face_glb, read_glb_or_gltf, to_glb
from morph_gpu.face import ARKIT_TARGETS, EMOTION_TARGETS, VRM_TARGETS, build_face


def test_face_has_enough_vertices_and_all_targets() -> None:
    """At least 5,000 vertices; every ARKit, emotion and VRM target named in order."""
    model = default_face()
    assert model.vertex_count >= 5000
    assert model.target_names == TARGET_NAMES == ARKIT_TARGETS + EMOTION_TARGETS + VRM_TARGETS
    for name in ("browInnerUp", "jawOpen", "mouthPucker", "happy", "mouthOpen"):
        assert name in model.target_names


def test_every_target_moves_the_skin() -> None:
    """Each target displaces some skin vertex by at least a millimetre."""
    skin = default_face().meshes[0].primitives[0]
    moved = np.abs(skin.target_positions).max(axis=(1, 2))
    assert np.all(moved > 1e-3), [n for n, m in zip(TARGET_NAMES, moved, strict=True) if m <= 1e-3]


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
