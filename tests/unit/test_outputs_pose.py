"""Frame conversions of head and eye rotations (glTF to Unity and to Unreal angles)."""

from __future__ import annotations

import math
import random

import pytest

from agent_bridge.outputs.pose import (
    IDENTITY,
    from_axis_angle,
    gltf_to_unity,
    gltf_to_unity_position,
    normalised,
    power,
    rotate,
    split,
    unreal_yaw_pitch_roll,
)


def _random_quat(rng: random.Random) -> tuple[float, float, float, float]:
    return normalised((rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1)))


def _close(a: tuple[float, ...], b: tuple[float, ...], tol: float = 1e-9) -> bool:
    return all(abs(x - y) < tol for x, y in zip(a, b, strict=True))


def test_unity_conversion_is_conjugation_by_the_x_mirror() -> None:
    """Rotating then mirroring equals mirroring then rotating by the converted quaternion."""
    rng = random.Random(7)
    for _ in range(200):
        q = _random_quat(rng)
        v = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        lhs = gltf_to_unity_position(rotate(q, v))
        rhs = rotate(gltf_to_unity(q), gltf_to_unity_position(v))
        assert _close(lhs, rhs)


def test_head_turning_to_its_left_is_a_negative_unity_yaw() -> None:
    """A face turning to its own left in glTF turns toward Unity's -X, the character's left."""
    q = from_axis_angle((0.0, 1.0, 0.0), 30.0)  # glTF: +Z toward +X, the character's left
    forward = rotate(gltf_to_unity(q), (0.0, 0.0, 1.0))
    assert forward[0] == pytest.approx(-math.sin(math.radians(30)))
    assert gltf_to_unity(q)[1] < 0  # Unity's yaw by the left-hand rule is negative here


def test_nodding_down_keeps_its_sign_in_unity() -> None:
    """Pitch about the ear-to-ear axis: the chin goes down (-Y) in both frames."""
    q = from_axis_angle((1.0, 0.0, 0.0), 20.0)  # glTF: +Z toward -Y, a nod down
    forward = rotate(gltf_to_unity(q), (0.0, 0.0, 1.0))
    assert forward[1] == pytest.approx(-math.sin(math.radians(20)))


@pytest.mark.parametrize(
    ("axis", "degrees", "expected"),
    [
        ((0.0, 1.0, 0.0), -25.0, (25.0, 0.0, 0.0)),  # turn to its own right: Unreal yaw +
        ((1.0, 0.0, 0.0), -15.0, (0.0, 15.0, 0.0)),  # look up: pitch +
        ((0.0, 0.0, 1.0), 10.0, (0.0, 0.0, 10.0)),  # top of head toward its right: roll +
    ],
)
def test_unreal_angles_single_axis(
    axis: tuple[float, float, float], degrees: float, expected: tuple[float, float, float]
) -> None:
    """One rotation about one axis shows up as one FRotator angle with the documented sign."""
    assert unreal_yaw_pitch_roll(from_axis_angle(axis, degrees)) == pytest.approx(
        expected, abs=1e-9
    )


def test_roll_sign_matches_the_right_ear_going_down() -> None:
    """Positive roll: the character's right ear (glTF -X) moves down."""
    q = from_axis_angle((0.0, 0.0, 1.0), 10.0)
    right_ear = rotate(q, (-1.0, 0.0, 0.0))
    assert right_ear[1] < 0
    assert unreal_yaw_pitch_roll(q)[2] > 0


def test_power_splits_a_rotation_into_commuting_parts() -> None:
    """Neck and head shares compose back to the whole head rotation."""
    rng = random.Random(3)
    for _ in range(50):
        q = _random_quat(rng)
        a, b = power(q, 0.4), power(q, 0.6)
        v = (0.3, -0.2, 0.9)
        whole = rotate(q, v)
        assert _close(rotate(a, rotate(b, v)), whole, 1e-9)
        assert _close(rotate(b, rotate(a, v)), whole, 1e-9)
    assert power(IDENTITY, 0.5) == IDENTITY


def test_split_is_both_powers_at_once() -> None:
    """``split`` gives exactly the two powers the VMC neck and head bones used to compute."""
    rng = random.Random(5)
    for _ in range(50):
        q, share = _random_quat(rng), rng.random()
        assert split(q, share) == (power(q, share), power(q, 1.0 - share))
    assert split(IDENTITY, 0.4) == (IDENTITY, IDENTITY)


def test_unreal_angles_read_the_rotated_axes() -> None:
    """The angles taken from the rotation matrix agree with rotating forward, right and up."""
    rng = random.Random(7)
    for _ in range(50):
        q = _random_quat(rng)
        yaw, pitch, roll = unreal_yaw_pitch_roll(q)
        fx, fy, fz = rotate(q, (0.0, 0.0, 1.0))  # glTF forward
        assert math.degrees(math.asin(fy)) == pytest.approx(pitch, abs=1e-9)
        assert math.degrees(math.atan2(-fx, fz)) == pytest.approx(yaw, abs=1e-9)
        right_y = rotate(q, (-1.0, 0.0, 0.0))[1]
        up_y = rotate(q, (0.0, 1.0, 0.0))[1]
        assert math.degrees(math.atan2(-right_y, up_y)) == pytest.approx(roll, abs=1e-9)
