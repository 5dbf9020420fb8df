"""Angles to the pose's quaternions (glTF's frame: +Y up, +Z out of the face, right-handed).

Conventions, from the face's own point of view: *yaw* turns it to its left (about +Y), *pitch*
tips it down (about +X, which points to the face's left), *roll* tilts its top toward its right
shoulder (about +Z). The head rotation is yaw, then pitch, then roll, each about the axes the
previous ones moved (q = q_yaw * q_pitch * q_roll).
"""

from __future__ import annotations

import math
from math import cos, sin

from schemas.channels import Quat

_HALF_RAD = math.pi / 360.0  # degrees to half-angle radians


def quat_from_angles(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> Quat:
    """The unit quaternion (x, y, z, w) for yaw, pitch and roll in degrees."""
    hy = yaw_deg * _HALF_RAD
    hp = pitch_deg * _HALF_RAD
    hr = roll_deg * _HALF_RAD
    cy, sy = cos(hy), sin(hy)
    cp, sp = cos(hp), sin(hp)
    if hr == 0.0:  # the eyes: no roll
        return (cy * sp, sy * cp, -sy * sp, cy * cp)
    cr, sr = cos(hr), sin(hr)
    # q_y(yaw) * q_x(pitch) * q_z(roll), each (x, y, z, w); the four pair products once each
    cy_sp, sy_cp, cy_cp, sy_sp = cy * sp, sy * cp, cy * cp, sy * sp
    return (
        cy_sp * cr + sy_cp * sr,
        sy_cp * cr - cy_sp * sr,
        cy_cp * sr - sy_sp * cr,
        cy_cp * cr + sy_sp * sr,
    )


def forward(q: Quat) -> tuple[float, float, float]:
    """Where the face's forward (+Z) points after the rotation ``q``."""
    x, y, z, w = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def angle_between(a: Quat, b: Quat) -> float:
    """The rotation angle from ``a`` to ``b``, in degrees."""
    dot = abs(sum(p * q for p, q in zip(a, b, strict=True)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))
