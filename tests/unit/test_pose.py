"""The numpy pose reference: quaternion rotation, the head's share over the neck, eye pivots."""

from __future__ import annotations

import numpy as np
import pytest

from morph_gpu.errors import RenderError
from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive
from morph_gpu.pose import apply_pose, head_share, quat_about, rig_for, rotate, scaled, unit_quat
from schemas.channels import Pose


def _matrix(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    """Rodrigues' rotation matrix, an independent reference for the quaternion arithmetic."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)
    return np.asarray(np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx)


@pytest.mark.parametrize(
    ("axis", "degrees"), [((0, 1, 0), 20.0), ((1, 0, 0), -12.0), ((0.3, -0.5, 0.8), 75.0)]
)
def test_rotate_matches_a_rotation_matrix(axis: tuple[float, float, float], degrees: float) -> None:
    """rotate(quat_about(axis, a), v) equals Rodrigues' matrix times v."""
    v = np.random.default_rng(0).normal(size=(50, 3))
    got = rotate(np.asarray(quat_about(axis, degrees)), v)
    np.testing.assert_allclose(got, v @ _matrix(axis, degrees).T, atol=1e-12)


def test_yaw_turns_the_face_toward_plus_x() -> None:
    """A positive turn about +y takes +z (out of the face) toward +x, as glTF's frame says."""
    out = rotate(np.asarray(quat_about((0, 1, 0), 90.0)), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(out, [[1.0, 0.0, 0.0]], atol=1e-12)


def test_scaled_runs_from_identity_to_the_rotation() -> None:
    """Share 0 is the identity, share 1 the rotation itself, and in between the angle grows."""
    q = unit_quat(quat_about((0, 1, 0), 30.0))
    s = scaled(q, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(s[0], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(s[2], q, atol=1e-12)
    angle = 2 * np.degrees(np.arccos(s[1, 3]))
    assert 14.0 < angle < 16.0


def test_unit_quat_normalises_and_refuses_bad_input() -> None:
    """Quaternions are normalised with w >= 0; NaN, wrong length and zero length raise."""
    np.testing.assert_allclose(unit_quat((0.0, 0.0, 0.0, -2.0)), [0, 0, 0, 1])
    for bad in ((0.0, 0.0, float("nan"), 1.0), (0.0, 0.0, 0.0, 0.0)):
        with pytest.raises(RenderError):
            unit_quat(bad)
    with pytest.raises(RenderError):
        unit_quat((1.0, 0.0, 0.0))  # type: ignore[arg-type]


def _toy() -> MorphModel:
    """A column of vertices from y=-0.3 to 0.1 (moving above y=-0.1) and two 'eyes' at x=+-0.03."""
    ys = np.linspace(-0.3, 0.1, 41)
    column = np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], axis=1).astype(np.float32)
    deltas = np.zeros((1, 41, 3), np.float32)
    deltas[0, ys > -0.1, 2] = 0.001
    tri = np.array([[0, 1, 2]], np.uint32)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (41, 1))
    body = Primitive(column, nrm, tri, deltas, np.zeros_like(deltas), material=Material("skin"))
    eyes = np.array(
        [[0.03, 0.0, 0.08], [0.03, 0.0, 0.10], [-0.03, 0.0, 0.08], [-0.03, 0.0, 0.1]], np.float32
    )
    eye_nrm = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    eye = Primitive(
        eyes, eye_nrm, np.array([[0, 1, 2]], np.uint32), np.zeros((1, 4, 3), np.float32),
        np.zeros((1, 4, 3), np.float32), material=Material("eye"),
    )  # fmt: skip
    return MorphModel((MorphMesh("toy", ("t",), (body, eye)),))


def test_rig_finds_the_neck_and_the_eyes() -> None:
    """The head's share is 0 at the base of the neck and 1 at the chin; eye centres are found."""
    model = _toy()
    rig = rig_for(model)
    share = head_share(rig, model.meshes[0].primitives[0].positions[:, 1].astype(np.float64))
    assert share[0] == 0.0 and share[-1] == 1.0 and np.all(np.diff(share) >= 0)
    assert rig.eyes is not None
    np.testing.assert_allclose(rig.eyes[0], (0.03, 0.0, 0.09), atol=1e-6)
    np.testing.assert_allclose(rig.eyes[1], (-0.03, 0.0, 0.09), atol=1e-6)
    assert rig.eye_primitives == (False, True)


def test_eyes_turn_about_their_own_centres() -> None:
    """Turning the eyes 90 degrees about +y moves each eye's front point to its centre's +x side
    at the same distance; the body does not move."""
    model = _toy()
    rig = rig_for(model)
    eye = model.meshes[0].primitives[1]
    pose = Pose(eyes=quat_about((0, 1, 0), 90.0))
    pos, nrm = apply_pose(rig, 1, eye.positions, eye.normals, pose)
    np.testing.assert_allclose(pos[1], (0.04, 0.0, 0.09), atol=1e-7)
    np.testing.assert_allclose(pos[3], (-0.02, 0.0, 0.09), atol=1e-7)
    np.testing.assert_allclose(nrm[0], (1.0, 0.0, 0.0), atol=1e-7)
    body = model.meshes[0].primitives[0]
    same, _ = apply_pose(rig, 0, body.positions, body.normals, pose)
    np.testing.assert_array_equal(same, body.positions.astype(np.float64))
