"""Head and eye rotations, from the engine's glTF frame into the frames other engines use.

Pure functions on unit quaternions ``(x, y, z, w)``; no I/O, no clock.

The engine's pose is in glTF's frame: right-handed, +Y up, +Z out of the face (the face looks
along +Z), so the character's own left is +X. Two receivers want other frames:

- **Unity** (the VMC protocol): left-handed, +Y up, +Z forward, +X the character's right. The
  avatar faces +Z in both, so the change of frame is the mirror ``x -> -x`` (what UniVRM does
  between Unity and VRM 1.0, "Invert X-axis"). A rotation by angle ``a`` about axis ``n``
  becomes a rotation by ``-a`` about the mirrored axis ``(-nx, ny, nz)``, which for a quaternion
  is ``(x, y, z, w) -> (x, -y, -z, w)``; positions become ``(-x, y, z)``.
- **Unreal** (Live Link curves): left-handed, +Z up, +X forward, +Y the character's right, and
  angles as an ``FRotator``: yaw about +Z (positive turns the face to its own right), pitch about
  +Y (positive looks up), roll about +X (positive tilts the top of the head toward its right
  shoulder). :func:`unreal_yaw_pitch_roll` reads them off the rotated forward, right and up
  vectors (entries of the rotation matrix), following ``FRotationMatrix``'s layout.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from schemas.channels import Quat

Vec3 = tuple[float, float, float]

IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``v`` rotated by ``q`` (``q v q*``), in whatever frame both are written in."""
    x, y, z, w = q
    vx, vy, vz = v
    # t = 2 (q.xyz x v); v' = v + w t + q.xyz x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def normalised(q: Quat) -> Quat:
    """``q`` scaled to unit length (identity for a zero or non-finite quaternion)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not math.isfinite(n) or n < 1e-12:
        return IDENTITY
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _axis_half_angle(q: Quat) -> tuple[float, float, float, float, float] | None:
    """``q`` as (x, y, z, half angle, sine of it) taking the short way round; ``None`` for a
    rotation too small to have an axis."""
    x, y, z, w = normalised(q)
    if w < 0.0:  # the short way round
        x, y, z, w = -x, -y, -z, -w
    half = math.acos(min(1.0, w))
    sin_half = math.sin(half)
    if sin_half < 1e-9:
        return None
    return x, y, z, half, sin_half


def power(q: Quat, s: float) -> Quat:
    """The rotation ``q`` scaled to the fraction ``s`` of its angle, about the same axis.

    ``power(q, a)`` and ``power(q, b)`` commute and compose to ``power(q, a + b)``, which is how
    a head rotation is shared between the neck and the head bone.
    """
    axis = _axis_half_angle(q)
    if axis is None:
        return IDENTITY
    x, y, z, half, sin_half = axis
    k = math.sin(half * s) / sin_half
    return (x * k, y * k, z * k, math.cos(half * s))


def split(q: Quat, share: float) -> tuple[Quat, Quat]:
    """``(power(q, share), power(q, 1 - share))``: ``q`` shared between two bones about its
    axis, computed together (one arc cosine)."""
    axis = _axis_half_angle(q)
    if axis is None:
        return IDENTITY, IDENTITY
    x, y, z, half, sin_half = axis
    first, second = half * share, half * (1.0 - share)
    k1, k2 = math.sin(first) / sin_half, math.sin(second) / sin_half
    return (x * k1, y * k1, z * k1, math.cos(first)), (x * k2, y * k2, z * k2, math.cos(second))


def gltf_to_unity(q: Quat) -> Quat:
    """A rotation in glTF's frame as the same rotation in Unity's (mirror ``x -> -x``)."""
    return (q[0], -q[1], -q[2], q[3])


def gltf_to_unity_position(p: Vec3) -> Vec3:
    """A position in glTF's frame (metres) as the same point in Unity's."""
    return (-p[0], p[1], p[2])


def unreal_yaw_pitch_roll(q: Quat) -> Vec3:
    """The rotation ``q`` (glTF frame) as Unreal ``FRotator`` angles, degrees.

    Returns:
        ``(yaw, pitch, roll)``: yaw positive when the face turns to its own right, pitch positive
        when it looks up, roll positive when the top of the head tilts to its right.
    """
    x, y, z, w = normalised(q)
    # The rotated forward (glTF +Z), the character's right (glTF -X) and up (glTF +Y) in
    # Unreal's axes (forward +X = glTF +Z, right +Y = glTF -X, up +Z = glTF +Y), read straight
    # off the rotation matrix of q: forward = (R22, -R02, R12), right.z = -R10, up.z = R11.
    forward_x = 1.0 - 2.0 * (x * x + y * y)
    forward_y = -2.0 * (x * z + y * w)
    forward_z = 2.0 * (y * z - x * w)
    right_z = -2.0 * (x * y + z * w)
    up_z = 1.0 - 2.0 * (x * x + z * z)
    # FRotationMatrix rows: forward = (cP cY, cP sY, sP), right.z = -sR cP, up.z = cR cP.
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, forward_z))))
    yaw = math.degrees(math.atan2(forward_y, forward_x))
    roll = math.degrees(math.atan2(-right_z, up_z))
    return (yaw, pitch, roll)


def from_axis_angle(axis: Vec3, degrees: float) -> Quat:
    """The rotation by ``degrees`` about ``axis`` (right-hand rule in a right-handed frame)."""
    ax, ay, az = axis
    n = math.sqrt(ax * ax + ay * ay + az * az)
    half = math.radians(degrees) / 2.0
    s = math.sin(half) / n
    return (ax * s, ay * s, az * s, math.cos(half))


# Many rotations at once -------------------------------------------------------------------------
# The functions above on ``n x 4`` arrays of quaternions (rows ``(x, y, z, w)``), for the outputs
# that encode a whole tick at once, bit for bit: the arithmetic is numpy's, operation by operation
# the same (IEEE rounding makes each the same), and every function that numpy computes its own
# way is the math module's, mapped over the rows (numpy's arccos, arcsin and arctan2 differ from
# glibc's in the last bit for about one argument in ten; sin, cos, sqrt and degrees agree).


def _map(
    function: Callable[..., float], *columns: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    return np.fromiter(
        map(function, *(c.tolist() for c in columns)), dtype=np.float64, count=len(columns[0])
    )


def normalised_batch(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """:func:`normalised` of every row."""
    n = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
    bad = ~np.isfinite(n) | (n < 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q / n[:, None]
    if bad.any():
        out[bad] = IDENTITY
    return out


def split_batch(
    q: npt.NDArray[np.float64], share: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """:func:`split` of every row."""
    u = normalised_batch(q)
    u[u[:, 3] < 0.0] *= -1.0  # the short way round
    half = _map(math.acos, np.minimum(1.0, u[:, 3]))
    sin_half = np.sin(half)
    small = sin_half < 1e-9
    first, second = half * share, half * (1.0 - share)
    with np.errstate(divide="ignore", invalid="ignore"):
        k1, k2 = np.sin(first) / sin_half, np.sin(second) / sin_half
    a = np.empty_like(u)
    b = np.empty_like(u)
    a[:, :3] = u[:, :3] * k1[:, None]
    b[:, :3] = u[:, :3] * k2[:, None]
    a[:, 3], b[:, 3] = np.cos(first), np.cos(second)
    if small.any():
        a[small] = IDENTITY
        b[small] = IDENTITY
    return a, b


def gltf_to_unity_batch(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """:func:`gltf_to_unity` of every row (a new array)."""
    out = q.copy()
    out[:, 1:3] *= -1.0
    return out


def unreal_yaw_pitch_roll_batch(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """:func:`unreal_yaw_pitch_roll` of every row: ``n x 3`` (yaw, pitch, roll), degrees."""
    u = normalised_batch(q)
    x, y, z, w = u[:, 0], u[:, 1], u[:, 2], u[:, 3]
    forward_x = 1.0 - 2.0 * (x * x + y * y)
    forward_y = -2.0 * (x * z + y * w)
    forward_z = 2.0 * (y * z - x * w)
    right_z = -2.0 * (x * y + z * w)
    up_z = 1.0 - 2.0 * (x * x + z * z)
    out = np.empty((len(u), 3), dtype=np.float64)
    out[:, 0] = np.degrees(_map(math.atan2, forward_y, forward_x))
    out[:, 1] = np.degrees(_map(math.asin, np.maximum(-1.0, np.minimum(1.0, forward_z))))
    out[:, 2] = np.degrees(_map(math.atan2, -right_z, up_z))
    return out
