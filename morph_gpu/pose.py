"""Head and eye rotations applied to a blended mesh: the numpy reference for the renderer's pose.

A pose (:class:`schemas.channels.Pose`) gives unit quaternions ``(x, y, z, w)`` in glTF's frame
(+y up, +z out of the face) relative to the rest pose: ``head`` for the head, ``eyes`` for both
eyeballs. Our models are flat meshes without a skeleton, so :func:`rig_for` finds what to turn:

- the head turns about a pivot at the top of the neck; a vertex's share of the turn rises
  smoothly with its height (after morphing, before turning), from 0 at the base of the neck
  to 1 at the jaw, so the neck bends instead of shearing (each vertex turns by the rotation
  scaled by its share: the normalised interpolation between identity and the rotation);
- an eyeball (a primitive whose material name contains "eye") turns about its own centre; each
  vertex belongs to the eye on its side of the face.

Order, for every vertex: morph, then the eye turn, then the head turn (so the eyes ride with
the head). A face may also look with shapes (ARKit's ``eyeLook*``, VRM's ``look*`` targets);
where a pose turns its eyeballs, :func:`gaze_once` leaves those out, so the eyes turn once.
The renderer's vertex shader does the same arithmetic in float32
(the ``pose()`` function of :mod:`morph_gpu.render`); ``tests/gl`` compares the two.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from morph_gpu.errors import RenderError
from morph_gpu.model import F32, MorphModel
from schemas.channels import IDENTITY, Pose, Quat

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PoseRig:
    """Where a model's head and eyes turn.

    Attributes:
        head_pivot: the point the head turns about (top of the neck), metres.
        neck: heights (low, high): below `low` nothing turns, above `high` all of it.
        eyes: centres of the left (+x) and right eyeball, or None when the model has no eyes.
        eye_primitives: for each primitive in model order, whether it is an eyeball.
        mid_x: the face's middle; eye vertices with x above it belong to the left eye.
        look_targets: indices of the model's targets that turn the eyes by shape.
    """

    head_pivot: tuple[float, float, float]
    neck: tuple[float, float]
    eyes: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    eye_primitives: tuple[bool, ...]
    mid_x: float
    look_targets: tuple[int, ...] = ()


def rig_for(model: MorphModel) -> PoseRig:
    """Pivots and weights for `model`, from its shape (see the module docstring).

    The head is what morphs (the region :meth:`morph_gpu.render.Camera.framing` frames): the
    lowest moving vertex is taken as the chin, and the neck below it bends over 0.45 head heights.
    """
    prims = [p for m in model.meshes for p in m.primitives]
    moving = []
    for p in prims:
        if p.target_count:
            mask = np.any(np.abs(p.target_positions) > 2e-4, axis=(0, 2))
            moving.append(p.positions[mask])
    every = np.concatenate([p.positions for p in prims]).astype(np.float64)
    pts = np.concatenate(moving).astype(np.float64) if moving else every
    if not pts.shape[0]:
        pts = every
    chin = float(pts[:, 1].min())
    top = float(every[:, 1].max())
    head = max(top - chin, 1e-6)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid_x = float(0.5 * (lo[0] + hi[0]))
    # Behind the middle of the face, a fifth of a head above the chin: about the top of the spine.
    pivot = (mid_x, chin + 0.2 * head, float(lo[2] + 0.35 * (hi[2] - lo[2])))
    neck = (chin - 0.45 * head, chin + 0.1 * head)
    flags = tuple("eye" in p.material.name.lower() for p in prims)
    eyes = None
    eye_pts = [p.positions for p, is_eye in zip(prims, flags, strict=True) if is_eye]
    if eye_pts:
        e = np.concatenate(eye_pts).astype(np.float64)
        left, right = e[e[:, 0] > mid_x], e[e[:, 0] <= mid_x]
        if left.shape[0] and right.shape[0]:
            centres = [0.5 * (s.min(axis=0) + s.max(axis=0)) for s in (left, right)]
            eyes = (
                (float(centres[0][0]), float(centres[0][1]), float(centres[0][2])),
                (float(centres[1][0]), float(centres[1][1]), float(centres[1][2])),
            )
    look = tuple(i for i, name in enumerate(model.target_names) if _LOOK_TARGET.match(name))
    return PoseRig(pivot, neck, eyes, flags, mid_x, look)


#: Targets that turn the eyes by shape: ARKit's eyeLook* and VRM's look* presets.
_LOOK_TARGET = re.compile(r"^(eyeLook(Up|Down|In|Out)(Left|Right)|look(Up|Down|Left|Right))$")


def gaze_once(
    rig: PoseRig, weights: npt.ArrayLike | None, pose: Pose | None
) -> npt.ArrayLike | None:
    """``weights`` with the look targets at 0 when ``pose`` turns the eyeballs.

    A frame carries the gaze twice (``pose.eyes`` and the eyeLook channels, for rigs that look
    with shapes); a face with eyeballs to turn takes the pose, so the eyes do not turn twice.
    Weights of the wrong shape are returned as given (the renderer reports them).
    """
    look = rig.look_targets
    if weights is None or pose is None or pose.eyes is None or rig.eyes is None or not look:
        return weights
    w = np.array(weights, dtype=np.float32)
    if w.ndim != 1 or w.size <= look[-1]:
        return weights
    w[list(look)] = 0.0
    return w


def unit_quat(q: Quat | None) -> npt.NDArray[np.float64]:
    """`q` as a float64 array, normalised, with w >= 0 (the shorter way round); None = identity.

    Raises:
        RenderError: not four finite numbers, or of zero length.
    """
    a = np.asarray(IDENTITY if q is None else q, dtype=np.float64)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise RenderError(f"a pose quaternion is four finite numbers (x, y, z, w), not {q!r}")
    n = float(np.linalg.norm(a))
    if n < 1e-9:
        raise RenderError("a pose quaternion of zero length")
    a = a / n
    return -a if a[3] < 0 else a


def rotate(q: npt.NDArray[np.float64], v: F64) -> F64:
    """Rotate vectors `v` (N, 3) by unit quaternions `q` ((4,) or (N, 4), x y z w)."""
    u = np.broadcast_to(q[..., :3], v.shape)
    w = np.broadcast_to(q[..., 3:4], (*v.shape[:-1], 1))
    t = 2.0 * np.cross(u, v)
    return np.asarray(v + w * t + np.cross(u, t))


def head_share(rig: PoseRig, y: F64) -> F64:
    """Each vertex's share of the head's turn, from its height (smoothstep over the neck)."""
    lo, hi = rig.neck
    t = np.clip((y - lo) / (hi - lo), 0.0, 1.0)
    return np.asarray(t * t * (3.0 - 2.0 * t))


def scaled(q: npt.NDArray[np.float64], share: F64) -> F64:
    """Per-vertex rotations: the normalised interpolation from identity to `q` by `share`."""
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    mixed = ident[None] + share[:, None] * (q[None] - ident[None])
    return np.asarray(mixed / np.linalg.norm(mixed, axis=1, keepdims=True))


def apply_pose(
    rig: PoseRig,
    primitive: int,
    positions: F32,
    normals: F32,
    pose: Pose | None,
) -> tuple[F64, F64]:
    """Turn one primitive's blended `positions` and `normals` by `pose` (float64 results).

    Args:
        rig: from :func:`rig_for` of the model the primitive belongs to.
        primitive: its index among the model's primitives (in model order).
        positions, normals: the blended vertices, (N, 3).
        pose: the rotations; None or empty parts leave the vertices as they are.
    """
    pos = np.asarray(positions, dtype=np.float64).copy()
    nrm = np.asarray(normals, dtype=np.float64).copy()
    if pose is None:
        return pos, nrm
    share = head_share(rig, pos[:, 1])
    if pose.eyes is not None and rig.eyes is not None and rig.eye_primitives[primitive]:
        q = unit_quat(pose.eyes)
        left = pos[:, 0] > rig.mid_x
        centre = np.where(left[:, None], np.asarray(rig.eyes[0]), np.asarray(rig.eyes[1]))
        pos = rotate(q, pos - centre) + centre
        nrm = rotate(q, nrm)
    if pose.head is not None:
        q = unit_quat(pose.head)
        per_vertex = scaled(q, share)
        pivot = np.asarray(rig.head_pivot)
        pos = rotate(per_vertex, pos - pivot) + pivot
        nrm = rotate(per_vertex, nrm)
    return pos, nrm


def quat_about(axis: tuple[float, float, float], degrees: float) -> Quat:
    """The unit quaternion (x, y, z, w) turning `degrees` about `axis` (right-handed)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    half = np.radians(degrees) / 2.0
    s = float(np.sin(half))
    return (float(a[0]) * s, float(a[1]) * s, float(a[2]) * s, float(np.cos(half)))
