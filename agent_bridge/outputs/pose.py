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
  vectors, following ``FRotationMatrix``'s layout.
"""

from __future__ import annotations

import math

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


def power(q: Quat, s: float) -> Quat:
    """The rotation ``q`` scaled to the fraction ``s`` of its angle, about the same axis.

    ``power(q, a)`` and ``power(q, b)`` commute and compose to ``power(q, a + b)``, which is how
    a head rotation is shared between the neck and the head bone.
    """
    x, y, z, w = normalised(q)
    if w < 0.0:  # the short way round
        x, y, z, w = -x, -y, -z, -w
    half = math.acos(min(1.0, w))
    sin_half = math.sin(half)
    if sin_half < 1e-9:
        return IDENTITY
    k = math.sin(half * s) / sin_half
    return (x * k, y * k, z * k, math.cos(half * s))


def gltf_to_unity(q: Quat) -> Quat:
    """A rotation in glTF's frame as the same rotation in Unity's (mirror ``x -> -x``)."""
    return (q[0], -q[1], -q[2], q[3])


def gltf_to_unity_position(p: Vec3) -> Vec3:
    """A position in glTF's frame (metres) as the same point in Unity's."""
    return (-p[0], p[1], p[2])


def _to_unreal(v: Vec3) -> Vec3:
    # Unreal forward +X = glTF +Z; Unreal right +Y = the character's right = glTF -X; up +Z = +Y.
    return (v[2], -v[0], v[1])


def unreal_yaw_pitch_roll(q: Quat) -> Vec3:
    """The rotation ``q`` (glTF frame) as Unreal ``FRotator`` angles, degrees.

    Returns:
        ``(yaw, pitch, roll)``: yaw positive when the face turns to its own right, pitch positive
        when it looks up, roll positive when the top of the head tilts to its right.
    """
    q = normalised(q)
    fx, fy, fz = _to_unreal(rotate(q, (0.0, 0.0, 1.0)))  # forward
    _rx, _ry, rz = _to_unreal(rotate(q, (-1.0, 0.0, 0.0)))  # the character's right
    _ux, _uy, uz = _to_unreal(rotate(q, (0.0, 1.0, 0.0)))  # up
    # FRotationMatrix rows: forward = (cP cY, cP sY, sP), right.z = -sR cP, up.z = cR cP.
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, fz))))
    yaw = math.degrees(math.atan2(fy, fx))
    roll = math.degrees(math.atan2(-rz, uz))
    return (yaw, pitch, roll)


def from_axis_angle(axis: Vec3, degrees: float) -> Quat:
    """The rotation by ``degrees`` about ``axis`` (right-hand rule in a right-handed frame)."""
    ax, ay, az = axis
    n = math.sqrt(ax * ax + ay * ay + az * az)
    half = math.radians(degrees) / 2.0
    s = math.sin(half) / n
    return (ax * s, ay * s, az * s, math.cos(half))
