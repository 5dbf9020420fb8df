"""The default face: a stylised human head built procedurally, with ARKit and emotion targets.

Theory of operation
-------------------
The head is a signed distance field (SDF): smooth unions of ellipsoids and capsules for cranium,
jaw, cheekbones, brow ridge, nose, lips, ears and neck, with eye sockets and a lip crease carved
out (Quilez's polynomial smooth minimum). The skin mesh is a latitude-longitude grid of rays cast
from a point inside the head; sphere tracing from outside gives the outermost surface along each
ray, so the skin is one watertight sheet with grid topology. The grid is denser across the face
than at the back, and one grid row runs exactly along the lip line: the vertices of that row
between the mouth corners are doubled, one copy for the upper lip and one for the lower, so the
mouth can open. Eyeballs, brows, teeth and the mouth's inside are separate primitives.

Morph targets are displacement fields over space (Gaussian falloffs around facial landmarks,
rotations of the jaw about the temporomandibular axis and of the lids about the eyeball centre),
evaluated on every primitive's vertices. ARKit names follow Apple's
``ARFaceAnchor.BlendShapeLocation`` (Left = the character's left, +x here). The emotion targets
are Ekman's prototypes (FACS, Ekman & Friesen 1978) as sums of the AU-style fields:
happy = AU6+AU12, sad = AU1+AU4+AU15, angry = AU4+AU5+AU7+AU23, afraid =
AU1+AU2+AU4+AU5+AU20+AU26, surprised = AU1+AU2+AU5+AU26. Everything is plain float64 numpy, so
the output is bit-for-bit deterministic.

Coordinates: metres, +y up, +z out of the face (glTF 2.0 section 3.4), the head centred near the
origin.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive

F64 = npt.NDArray[np.float64]

#: ARKit blendshapes this face provides (those the ``arkit`` rig profile drives, plus blinks).
ARKIT_TARGETS: tuple[str, ...] = (
    "browInnerUp",
    "browDownLeft",
    "browDownRight",
    "browOuterUpLeft",
    "browOuterUpRight",
    "eyeWideLeft",
    "eyeWideRight",
    "eyeSquintLeft",
    "eyeSquintRight",
    "eyeBlinkLeft",
    "eyeBlinkRight",
    "cheekSquintLeft",
    "cheekSquintRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthPressLeft",
    "mouthPressRight",
    "noseSneerLeft",
    "noseSneerRight",
    "jawOpen",
    "mouthFunnel",
    "mouthPucker",
    "mouthRollLower",
    "mouthRollUpper",
    "eyeLookUpLeft",
    "eyeLookUpRight",
    "eyeLookDownLeft",
    "eyeLookDownRight",
    "eyeLookInLeft",
    "eyeLookInRight",
    "eyeLookOutLeft",
    "eyeLookOutRight",
    "mouthClose",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
)
#: The paper's per-emotion meshes (the ``emotion`` rig profile).
EMOTION_TARGETS: tuple[str, ...] = ("happy", "sad", "angry", "afraid", "surprised", "mouthOpen")
#: VRM 1.0 expression presets beyond the emotions (visemes and blink), for the ``vrm`` profile.
VRM_TARGETS: tuple[str, ...] = (
    "aa",
    "ih",
    "ou",
    "ee",
    "oh",
    "blink",
    "blinkLeft",
    "blinkRight",
    "lookUp",
    "lookDown",
    "lookLeft",
    "lookRight",
)
#: The 15 Oculus / Ready Player Me visemes (``schemas.VISEMES`` order), for the ``oculus`` profile.
VISEME_TARGETS: tuple[str, ...] = tuple(
    f"viseme_{v}"
    for v in ("sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR", "aa", "E", "I", "O", "U")
)
TARGET_NAMES: tuple[str, ...] = ARKIT_TARGETS + EMOTION_TARGETS + VRM_TARGETS + VISEME_TARGETS

#: Composed targets (emotions, VRM visemes) as weighted sums of the AU-style fields.
RECIPES: dict[str, dict[str, float]] = {
    "happy": {
        "mouthSmileLeft": 1.0,
        "mouthSmileRight": 1.0,
        "cheekSquintLeft": 1.0,
        "cheekSquintRight": 1.0,
        "eyeSquintLeft": 0.35,
        "eyeSquintRight": 0.35,
        "jawOpen": 0.12,
    },
    "sad": {
        "browInnerUp": 1.0,
        "_browTogether": 0.6,
        "mouthFrownLeft": 1.0,
        "mouthFrownRight": 1.0,
        "_lidDroop": 0.5,
        "_chinRaise": 0.7,
    },
    "angry": {
        # AU4 carries anger at a glance, so the brows go lower and closer than browDown alone.
        "browDownLeft": 1.3,
        "browDownRight": 1.3,
        "_browTogether": 0.9,
        "eyeSquintLeft": 0.9,
        "eyeSquintRight": 0.9,
        "eyeWideLeft": 0.3,
        "eyeWideRight": 0.3,
        "mouthPressLeft": 1.0,
        "mouthPressRight": 1.0,
        "noseSneerLeft": 0.7,
        "noseSneerRight": 0.7,
        "mouthFrownLeft": 0.35,
        "mouthFrownRight": 0.35,
    },
    "afraid": {
        "browInnerUp": 1.0,
        "browOuterUpLeft": 0.5,
        "browOuterUpRight": 0.5,
        "_browTogether": 1.0,
        "eyeWideLeft": 1.0,
        "eyeWideRight": 1.0,
        "mouthStretchLeft": 1.0,
        "mouthStretchRight": 1.0,
        "jawOpen": 0.3,
    },
    "surprised": {
        "browInnerUp": 1.0,
        "browOuterUpLeft": 1.0,
        "browOuterUpRight": 1.0,
        "eyeWideLeft": 1.0,
        "eyeWideRight": 1.0,
        "jawOpen": 0.85,
        "mouthFunnel": 0.2,
    },
    # Speech-sized: about 10 degrees of jaw; "aa" below is the wide-open vowel.
    "mouthOpen": {"jawOpen": 0.6, "_upperLipRaise": 0.4},
    # VRM visemes, by lip shape: open, spread, rounded.
    "aa": {"jawOpen": 1.0, "_upperLipRaise": 0.3},
    "ih": {"jawOpen": 0.25, "mouthStretchLeft": 0.4, "mouthStretchRight": 0.4},
    "ou": {"mouthPucker": 0.9, "jawOpen": 0.2},
    "ee": {
        "jawOpen": 0.15,
        "mouthStretchLeft": 0.7,
        "mouthStretchRight": 0.7,
        "mouthSmileLeft": 0.2,
        "mouthSmileRight": 0.2,
    },
    "oh": {"mouthFunnel": 0.8, "jawOpen": 0.45},
    "blink": {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0},
    "blinkLeft": {"eyeBlinkLeft": 1.0},
    "blinkRight": {"eyeBlinkRight": 1.0},
    # VRM's gaze presets; left is the character's left (+x), as for ARKit's names.
    "lookUp": {"eyeLookUpLeft": 1.0, "eyeLookUpRight": 1.0},
    "lookDown": {"eyeLookDownLeft": 1.0, "eyeLookDownRight": 1.0},
    "lookLeft": {"eyeLookOutLeft": 1.0, "eyeLookInRight": 1.0},
    "lookRight": {"eyeLookInLeft": 1.0, "eyeLookOutRight": 1.0},
    # The Oculus visemes as whole mouth poses (jaw included), after Meta's reference shapes:
    # a rig blends them by weight, as OVRLipSync does. sil is the rest pose itself.
    "viseme_sil": {},
    # p b m: lips shut, pressed and a little rolled in, the jaw at rest.
    "viseme_PP": {
        "mouthPressLeft": 0.8,
        "mouthPressRight": 0.8,
        "mouthRollLower": 0.25,
        "mouthRollUpper": 0.25,
        "_chinRaise": 0.4,
    },
    # f v: the lower lip tucked under the upper teeth, the upper lip lifted off them.
    "viseme_FF": {
        "jawOpen": 0.12,
        "mouthRollLower": 0.9,
        "mouthUpperUpLeft": 0.5,
        "mouthUpperUpRight": 0.5,
    },
    # th: the jaw a little down, lips parted (the tongue tip stays behind the teeth here).
    "viseme_TH": {"jawOpen": 0.25, "mouthLowerDownLeft": 0.4, "mouthLowerDownRight": 0.4},
    # t d, k g, n: small openings, slightly spread.
    "viseme_DD": {
        "jawOpen": 0.25,
        "mouthStretchLeft": 0.25,
        "mouthStretchRight": 0.25,
        "mouthLowerDownLeft": 0.3,
        "mouthLowerDownRight": 0.3,
    },
    "viseme_kk": {"jawOpen": 0.32, "mouthStretchLeft": 0.3, "mouthStretchRight": 0.3},
    "viseme_nn": {
        "jawOpen": 0.18,
        "mouthStretchLeft": 0.15,
        "mouthStretchRight": 0.15,
        "mouthLowerDownLeft": 0.2,
        "mouthLowerDownRight": 0.2,
    },
    # ch j sh: lips pushed forward and flared, teeth showing.
    "viseme_CH": {
        "jawOpen": 0.15,
        "mouthFunnel": 0.6,
        "mouthPucker": 0.3,
        "mouthUpperUpLeft": 0.4,
        "mouthUpperUpRight": 0.4,
        "mouthLowerDownLeft": 0.4,
        "mouthLowerDownRight": 0.4,
    },
    # s z: teeth together, lips spread and parted over them.
    "viseme_SS": {
        "jawOpen": 0.06,
        "mouthStretchLeft": 0.6,
        "mouthStretchRight": 0.6,
        "mouthUpperUpLeft": 0.4,
        "mouthUpperUpRight": 0.4,
        "mouthLowerDownLeft": 0.4,
        "mouthLowerDownRight": 0.4,
    },
    # r: rounded a little, the jaw a little down.
    "viseme_RR": {"jawOpen": 0.2, "mouthPucker": 0.5, "mouthFunnel": 0.35},
    # The vowels: aa open, E and I spread (I more, with the jaw closer), O and U rounded (O a
    # funnel over an open jaw, U a tight pucker over a nearly closed one).
    "viseme_aa": {"jawOpen": 0.6, "_upperLipRaise": 0.4},
    "viseme_E": {
        "jawOpen": 0.35,
        "mouthStretchLeft": 0.6,
        "mouthStretchRight": 0.6,
        "mouthUpperUpLeft": 0.3,
        "mouthUpperUpRight": 0.3,
    },
    "viseme_I": {
        "jawOpen": 0.18,
        "mouthStretchLeft": 0.9,
        "mouthStretchRight": 0.9,
        "mouthUpperUpLeft": 0.4,
        "mouthUpperUpRight": 0.4,
        "mouthLowerDownLeft": 0.3,
        "mouthLowerDownRight": 0.3,
    },
    "viseme_O": {"jawOpen": 0.32, "mouthFunnel": 1.0, "mouthPucker": 0.3},
    "viseme_U": {"jawOpen": 0.12, "mouthPucker": 1.0, "mouthFunnel": 0.45},
}

# --- landmarks (metres) --------------------------------------------------------------------------
_RAY_ORIGIN = np.array([0.0, -0.005, 0.0])
#: Below this elevation (radians) the grid's rays start from lower down the neck.
_NECK_ELEVATION = -0.75
_EYE_CENTRE = np.array([0.031, 0.0145, 0.0692])  # left eye; the right one mirrors x
_EYE_RADIUS = 0.0125
_LIP_Y = -0.047  # the lip line at the front
_LIP_Z = 0.0925
_MOUTH_HALF_WIDTH = 0.0245
_JAW_PIVOT = np.array([0.0, 0.0, -0.005])  # temporomandibular axis, parallel to x
_JAW_OPEN_RAD = 0.30  # about 17 degrees, a wide-open jaw

# Grid resolution: rows (elevation) x columns (azimuth); 160 x 176 = 28,160 skin vertices.
_ROWS = 160
_COLS = 176

#: Deltas below these are stored as exact zeros: 10 micrometres, and 0.002 of a unit normal.
_POSITION_EPS = 1e-5
_NORMAL_EPS = 2e-3

_SKIN_SRGB = (0.87, 0.66, 0.55)
_LIP_SRGB = (0.74, 0.40, 0.40)


def _linear(srgb: tuple[float, float, float]) -> F64:
    """sRGB to linear (IEC 61966-2-1 transfer function)."""
    c = np.asarray(srgb, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# --- signed distance field ------------------------------------------------------------------------
def _ellipsoid(
    p: F64, centre: tuple[float, float, float], radii: tuple[float, float, float]
) -> F64:
    """Approximate ellipsoid SDF (Quilez's bound: k0 * (k0 - 1) / k1)."""
    r = np.asarray(radii)
    q = (p - np.asarray(centre)) / r
    k0 = np.sqrt(np.einsum("...i,...i->...", q, q))
    q1 = q / r
    k1 = np.sqrt(np.einsum("...i,...i->...", q1, q1))
    return np.asarray(k0 * (k0 - 1.0) / np.maximum(k1, 1e-12))


def _capsule(p: F64, a: tuple[float, float, float], b: tuple[float, float, float], r: float) -> F64:
    """Capsule SDF: distance to segment ab minus r."""
    pa = p - np.asarray(a)
    ba = np.asarray(b) - np.asarray(a)
    h = np.clip((pa @ ba) / (ba @ ba), 0.0, 1.0)
    return np.asarray(np.linalg.norm(pa - h[..., None] * ba, axis=-1) - r)


def _smin(a: F64, b: F64, k: float) -> F64:
    """Polynomial smooth minimum with blend radius k (Quilez)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return np.asarray(b * (1 - h) + a * h - k * h * (1 - h))


def _smax(a: F64, b: F64, k: float) -> F64:
    """Smooth maximum (smooth subtraction when b is a negated SDF)."""
    return -_smin(-a, -b, k)


def _mirror(p: F64) -> F64:
    """Fold x so that left/right features need one definition: |x|."""
    q = p.copy()
    q[..., 0] = np.abs(q[..., 0])
    return q


def _elliptic_capsule(
    p: F64, a: tuple[float, float, float], b: tuple[float, float, float], rx: float, rz: float
) -> F64:
    """A capsule whose cross-section is an ellipse (rx across, rz deep): a capsule in x-scaled
    space, scaled back (a bound, like the ellipsoid's, good enough for sphere tracing)."""
    s = np.array([rz / rx, 1.0, 1.0])
    a_s = tuple(float(v) for v in np.asarray(a) * s)
    b_s = tuple(float(v) for v in np.asarray(b) * s)
    return _capsule(p * s, a_s, b_s, rz) * min(1.0, rx / rz)  # type: ignore[arg-type]


def head_sdf(p: F64) -> F64:
    """Signed distance (metres, approximate) to the skin surface; negative inside."""
    m = _mirror(p)
    d = _ellipsoid(p, (0.0, 0.036, -0.010), (0.074, 0.083, 0.091))  # cranium
    d = _smin(d, _ellipsoid(p, (0.0, -0.050, -0.058), (0.050, 0.040, 0.034)), 0.03)  # occiput
    d = _smin(d, _ellipsoid(p, (0.0, -0.012, 0.030), (0.059, 0.056, 0.054)), 0.03)  # mid-face
    # The mandible: ramus up to the ear, the angle, the body along the jawline to the chin.
    d = _smin(d, _capsule(m, (0.050, -0.012, 0.000), (0.049, -0.066, -0.002), 0.008), 0.016)
    d = _smin(d, _capsule(m, (0.049, -0.066, -0.002), (0.010, -0.093, 0.060), 0.0085), 0.02)
    d = _smin(d, _ellipsoid(p, (0.0, -0.048, 0.018), (0.050, 0.044, 0.050)), 0.02)  # lower face
    d = _smin(d, _ellipsoid(p, (0.0, -0.087, 0.075), (0.021, 0.016, 0.016)), 0.016)  # chin
    d = _smin(d, _ellipsoid(p, (0.0, -0.052, 0.056), (0.031, 0.030, 0.030)), 0.02)  # dental arch
    d = _smin(d, _ellipsoid(m, (0.041, 0.000, 0.054), (0.021, 0.014, 0.019)), 0.02)  # cheekbone
    d = _smin(d, _ellipsoid(m, (0.030, -0.030, 0.058), (0.020, 0.022, 0.022)), 0.02)  # cheek
    d = _smin(d, _ellipsoid(p, (0.0, 0.037, 0.070), (0.050, 0.013, 0.015)), 0.02)  # brow ridge
    d = _smin(d, _capsule(p, (0.0, 0.026, 0.083), (0.0, -0.008, 0.107), 0.0066), 0.012)  # nose
    d = _smin(d, _ellipsoid(p, (0.0, -0.012, 0.106), (0.0110, 0.0100, 0.0110)), 0.008)  # tip
    d = _smin(d, _ellipsoid(m, (0.0128, -0.018, 0.094), (0.0085, 0.0076, 0.0086)), 0.006)  # ala
    d = _smin(d, _ellipsoid(p, (0.0, -0.040, 0.087), (0.025, 0.0082, 0.010)), 0.010)  # upper lip
    d = _smin(d, _ellipsoid(p, (0.0, -0.0545, 0.0835), (0.021, 0.0088, 0.0115)), 0.010)  # lower
    d = _smin(d, _ellipsoid(m, (0.073, 0.004, -0.010), (0.009, 0.028, 0.016)), 0.008)  # ear
    # The neck leans forward as it rises, wider than deep near the shoulders; the
    # sternocleidomastoids run from behind the ears to the top of the breastbone.
    d = _smin(
        d, _elliptic_capsule(p, (0.0, -0.050, -0.020), (0.0, -0.240, -0.036), 0.056, 0.053), 0.03
    )
    d = _smin(d, _capsule(m, (0.050, -0.040, -0.028), (0.014, -0.200, 0.012), 0.006), 0.02)
    d = _smin(d, _ellipsoid(p, (0.0, -0.125, 0.024), (0.008, 0.010, 0.008)), 0.010)  # larynx
    # The neck's base widens into the shoulders (trapezius).
    d = _smin(d, _ellipsoid(m, (0.060, -0.255, -0.035), (0.060, 0.035, 0.048)), 0.04)
    # Eye sockets: a flattened ellipsoid in front of each eyeball, carved out of the skin.
    socket = _ellipsoid(m, (0.031, 0.0150, 0.0730), (0.0185, 0.0080, 0.0125))
    d = _smax(d, -socket, 0.0015)
    # Nostrils and the lip crease.
    d = _smax(d, -_ellipsoid(m, (0.0088, -0.0215, 0.099), (0.0035, 0.002, 0.004)), 0.002)
    # The groove between the lower lip and the chin (mentolabial sulcus).
    d = _smax(d, -_ellipsoid(p, (0.0, -0.0685, 0.0895), (0.016, 0.0045, 0.007)), 0.005)
    crease = _ellipsoid(p, (0.0, _LIP_Y, _LIP_Z + 0.0045), (_MOUTH_HALF_WIDTH, 0.0009, 0.0068))
    return _smax(d, -crease, 0.0015)


def _sdf_normal(p: F64) -> F64:
    """Unit outward normal from central differences of :func:`head_sdf`."""
    e = 1e-4
    g = np.stack(
        [head_sdf(p + np.eye(3)[i] * e) - head_sdf(p - np.eye(3)[i] * e) for i in range(3)],
        axis=-1,
    )
    return np.asarray(g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-12))


def _cast(directions: F64, origin: F64 = _RAY_ORIGIN) -> F64:
    """Outermost skin point along each ray (sphere tracing inward from 0.4 m, then bisection).

    `origin` is one point for every ray, or one per ray (N, 3).
    """
    t = np.full(directions.shape[0], 0.4)
    origin = np.broadcast_to(origin, directions.shape)
    active = np.arange(directions.shape[0])
    for _ in range(200):  # march only the rays still outside the surface
        if not active.size:
            break
        d = head_sdf(origin[active] + t[active, None] * directions[active])
        t[active] -= np.maximum(d, 2e-5) * 0.7
        active = active[d > 5e-5]
    lo = t - 2e-3
    hi = t + 2e-3
    for _ in range(22):  # bracket the crossing: inside at lo, outside at hi
        mid = 0.5 * (lo + hi)
        inside = head_sdf(origin + mid[:, None] * directions) < 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return np.asarray(origin + (0.5 * (lo + hi))[:, None] * directions)


def _project(p: F64, steps: int = 2) -> F64:
    """Newton steps onto the zero set of :func:`head_sdf` along its gradient."""
    for _ in range(steps):
        p = p - head_sdf(p)[..., None] * _sdf_normal(p)
    return p


def _relax(grid: F64, fixed_row: int, iterations: int = 5) -> F64:
    """Even out vertex spacing where rays graze the surface (nose sides, under the chin).

    Each pass moves every vertex part-way toward the mean of its four grid neighbours within the
    tangent plane, then projects it back onto the surface. The rows around the lip line stay, so
    the doubled vertices and the mouth keep sitting in the crease; so do the rows at the caps.
    """
    p = grid.copy()
    for _ in range(iterations):
        mean = 0.25 * (
            np.roll(p, 1, axis=1)
            + np.roll(p, -1, axis=1)
            + np.concatenate([p[:1], p[:-1]])
            + np.concatenate([p[1:], p[-1:]])
        )
        move = mean - p
        normal = _sdf_normal(p)
        move -= np.sum(move * normal, axis=-1, keepdims=True) * normal
        moved = _project(p + 0.6 * move)
        keep = [0, -1, *range(fixed_row - 4, fixed_row + 5)]
        moved[keep] = p[keep]
        p = moved
    return p


def _direction(elevation: F64, azimuth: F64) -> F64:
    """Unit vector for elevation (from the xz-plane) and azimuth (0 = +z, positive toward +x)."""
    c = np.cos(elevation)
    return np.stack([c * np.sin(azimuth), np.sin(elevation), c * np.cos(azimuth)], axis=-1)


def _warped(n: int, lo: float, hi: float, *foci: tuple[float, float, float]) -> F64:
    """n samples of [lo, hi], denser near each (focus, width, gain): a smooth density."""
    fine = np.linspace(lo, hi, 4096)
    density = np.ones_like(fine)
    for focus, width, gain in foci:
        density += (gain - 1.0) * np.exp(-(((fine - focus) / width) ** 2))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(fine))])
    return np.asarray(np.interp(np.linspace(0.0, cdf[-1], n), cdf, fine))


def _vertex_normals(positions: F64, triangles: npt.NDArray[np.int64]) -> F64:
    """Area-weighted smooth vertex normals."""
    a, b, c = (positions[triangles[:, i]] for i in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(positions)
    for i in range(3):
        np.add.at(normals, triangles[:, i], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.asarray(normals / np.maximum(length, 1e-20))


# --- parts ----------------------------------------------------------------------------------------
@dataclass
class _Part:
    """A primitive under construction, with what the deformation fields need to know."""

    name: str
    positions: F64
    triangles: npt.NDArray[np.int64]
    colors: F64 | None
    material: Material
    #: 1 where the vertex rides with the jaw, 0 where it stays with the skull.
    jaw: F64
    #: Whether soft-tissue fields (brows, cheeks, lips) move it; eyeballs and teeth are rigid.
    soft: bool
    #: Eyelids only: per vertex (side, 1 upper / -1 lower, column angle, row 0..1 from margin).
    lid: F64 | None = None


def _skin() -> tuple[_Part, float]:
    """The skin sheet with the doubled lip row; also returns the lip row's elevation."""
    lip_elev = float(np.arctan2(_LIP_Y - _RAY_ORIGIN[1], _LIP_Z - _RAY_ORIGIN[2]))
    eye_elev = float(np.arctan2(_EYE_CENTRE[1] - _RAY_ORIGIN[1], 0.083))
    below = _warped(_ROWS // 2, -1.35, lip_elev, (lip_elev, 0.30, 4.0))
    above = _warped(
        _ROWS - _ROWS // 2 + 1, lip_elev, 1.5, (lip_elev, 0.9, 3.0), (eye_elev, 0.08, 3.0)
    )[1:]
    elev = np.concatenate([below, above])
    lip_row = _ROWS // 2 - 1
    azim = _warped(_COLS + 1, -np.pi, np.pi, (0.0, 0.7, 3.5))[:-1]
    el, az = np.meshgrid(elev, azim, indexing="ij")
    origins, el = _neck_rays(el)
    dirs = _direction(el.ravel(), az.ravel())
    grid = _cast(dirs, origins.reshape(-1, 3)).reshape(_ROWS, _COLS, 3)
    pos = _relax(grid, fixed_row=_ROWS // 2 - 1).reshape(-1, 3)
    n_grid = _ROWS * _COLS
    idx = np.arange(n_grid).reshape(_ROWS, _COLS)
    corner_az = float(np.arctan2(_MOUTH_HALF_WIDTH * 0.97, _LIP_Z))
    slit_cols = np.flatnonzero(np.abs(azim) < corner_az)
    slit = idx[lip_row, slit_cols]
    # Triangles; quads between lip_row-1 and lip_row use the lower copy of slit vertices.
    lower_copy = np.arange(n_grid, n_grid + slit.size)
    remap = np.arange(n_grid)
    remap_lower = remap.copy()
    remap_lower[slit] = lower_copy
    tris = []
    cols = np.arange(_COLS)
    for r in range(_ROWS - 1):
        # The band just below the lip row attaches to the lower copy of the slit vertices.
        top_row = remap_lower if r == lip_row - 1 else remap
        a = remap[idx[r, cols]]
        b = remap[idx[r, (cols + 1) % _COLS]]
        c = top_row[idx[r + 1, (cols + 1) % _COLS]]
        d = top_row[idx[r + 1, cols]]
        tris.append(np.stack([a, b, c], axis=1))
        tris.append(np.stack([a, c, d], axis=1))
    # Caps at the poles (top of the head and the bottom of the neck).
    bottom = n_grid + slit.size
    top = bottom + 1
    pos_all = np.concatenate(
        [
            pos,
            pos[slit],
            [_cast(np.array([[0.0, -1.0, 0.0]]), origins[0, 0])[0]],
            [_cast(np.array([[0, 1.0, 0]]))[0]],
        ]
    )
    tris.append(np.stack([np.full(_COLS, bottom), idx[0, (cols + 1) % _COLS], idx[0, cols]], 1))
    tris.append(np.stack([np.full(_COLS, top), idx[-1, cols], idx[-1, (cols + 1) % _COLS]], 1))
    triangles = np.concatenate(tris).astype(np.int64)
    # Colour: skin, lip vermilion by a 2D outline around the lip line, a touch of cheek blush.
    x, y, z = pos_all[:, 0], pos_all[:, 1], pos_all[:, 2]
    u = np.clip(np.abs(x) / _MOUTH_HALF_WIDTH, 0.0, 1.5)
    bow = 0.0016 * np.exp(-((x / 0.004) ** 2))  # Cupid's bow dip at the philtrum
    upper_h = 0.0085 * np.sqrt(np.clip(1 - u**2, 0, 1)) ** 0.7 - bow
    lower_h = 0.0105 * np.sqrt(np.clip(1 - (np.abs(x) / (_MOUTH_HALF_WIDTH * 0.93)) ** 2, 0, 1))
    dy = y - _LIP_Y
    lip_edge = np.where(dy >= 0, upper_h - dy, lower_h + dy)
    lip = np.clip(lip_edge / 0.0012, 0.0, 1.0) * (z > 0.06)
    blush = np.exp(-(((np.abs(x) - 0.042) / 0.016) ** 2) - (((y + 0.018) / 0.014) ** 2)) * (z > 0)
    skin = _linear(_SKIN_SRGB)
    colours = skin[None] * (1 - lip[:, None]) + _linear(_LIP_SRGB)[None] * lip[:, None]
    colours = (
        colours * (1 - 0.10 * blush[:, None])
        + np.array([0.9, 0.2, 0.2]) * 0.10 * blush[:, None] * skin[None]
    )
    # Hair: a cap above a hairline that is high on the forehead and low at the nape.
    azimuth = np.arctan2(x, z)
    hairline = (
        0.072
        - 0.085 * (1 - np.cos(azimuth)) / 2
        - 0.018 * np.exp(-(((np.abs(azimuth) - 1.6) / 0.35) ** 2))
    )
    hair = np.clip((y - hairline) / 0.012 + 0.5, 0.0, 1.0)
    ear = np.exp(
        -(((np.abs(x) - 0.075) / 0.012) ** 2)
        - ((y - 0.004) / 0.03) ** 2
        - ((z + 0.006) / 0.02) ** 2
    )
    hair = hair * (1 - np.clip(ear * 3, 0, 1))
    colours = colours * (1 - hair[:, None]) + _linear((0.16, 0.10, 0.07))[None] * hair[:, None]
    jaw = _jaw_weight(pos_all)
    jaw[lower_copy] = _mouth_lens(pos_all[lower_copy, 0])
    jaw[slit] = 0.0
    material = Material("skin", (1.0, 1.0, 1.0, 1.0), roughness=0.55)
    return _Part("skin", pos_all, triangles, colours, material, jaw, True), lip_elev


def _neck_rays(elevation: F64) -> tuple[F64, F64]:
    """Ray origins and elevations for the grid: below the chin the origin slides down the neck
    and the rays level out, so the under-chin and the neck are sampled by rays that meet them
    head-on rather than grazing (one centre for the whole head stretched a web under the chin).
    """
    u = np.clip((_NECK_ELEVATION - elevation) / (_NECK_ELEVATION + 1.35), 0.0, 1.0)
    ease = u * u * (3 - 2 * u)
    origins = np.zeros((*elevation.shape, 3))
    origins[..., 1] = _RAY_ORIGIN[1] - 0.20 * ease
    origins[..., 2] = _RAY_ORIGIN[2] - 0.025 * ease
    levelled = np.where(u > 0, _NECK_ELEVATION + (elevation - _NECK_ELEVATION) * 0.35, elevation)
    return origins, levelled


def _mouth_lens(x: F64) -> F64:
    """Share of the jaw's motion the lower lip takes across the mouth: 1 mid-lip, 0 at a corner."""
    u = np.clip(np.abs(x) / _MOUTH_HALF_WIDTH, 0.0, 1.0)
    return np.asarray(1.0 - u**2.2)


def _jaw_weight(p: F64) -> F64:
    """How much each skull-side point follows the jaw: 1 below the lip line at the front, 0 above,
    a soft ramp up the cheek, fading toward the back of the neck."""
    rel = p - _JAW_PIVOT
    angle = np.arctan2(rel[:, 1], rel[:, 2])
    lip_angle = np.arctan2(_LIP_Y - _JAW_PIVOT[1], _LIP_Z - _JAW_PIVOT[2])
    ax = np.abs(p[:, 0])
    width = 0.02 + 0.35 * np.clip((ax - 0.012) / 0.04, 0, 1) ** 1.5
    start = lip_angle - 0.002 + 0.2 * np.clip((ax - 0.02) / 0.04, 0, 1)
    below = start - angle
    ramp = np.clip(below / width, 0.0, 1.0)
    ramp = ramp * ramp * (3 - 2 * ramp)
    # The lower lip itself drops by its lens profile (full in the middle, none at the corners),
    # so the mouth opens as an oval; the skin under it blends toward the rigid chin.
    lens = _mouth_lens(p[:, 0]) * np.clip(below / 0.002 + 1.0, 0.0, 1.0)
    ramp = lens + (1.0 - lens) * ramp
    front = np.clip((p[:, 2] + 0.01) / 0.05, 0.0, 1.0)
    # The chin moves whole; under the jaw the weight fades into the neck, which stays.
    neck = np.maximum(
        np.clip((p[:, 1] + 0.125) / 0.045, 0.0, 1.0), np.clip((p[:, 2] - 0.05) / 0.02, 0, 1)
    )
    return np.asarray(ramp * front * neck)


def _uv_sphere(centre: F64, radius: F64, rows: int, cols: int) -> tuple[F64, npt.NDArray[np.int64]]:
    """A sphere (or ellipsoid) with its poles on the z axis, so rings of latitude face forward."""
    polar = np.linspace(0.0, np.pi, rows)
    azim = np.linspace(0.0, 2 * np.pi, cols, endpoint=False)
    pl, az = np.meshgrid(polar, azim, indexing="ij")
    unit = np.stack([np.sin(pl) * np.cos(az), np.sin(pl) * np.sin(az), np.cos(pl)], axis=-1)
    pos = centre + unit.reshape(-1, 3) * radius
    idx = np.arange(rows * cols).reshape(rows, cols)
    c = np.arange(cols)
    tris = []
    for r in range(rows - 1):
        a, b = idx[r, c], idx[r, (c + 1) % cols]
        d, e = idx[r + 1, c], idx[r + 1, (c + 1) % cols]
        tris += [np.stack([a, d, e], 1), np.stack([a, e, b], 1)]
    return pos, np.concatenate(tris).astype(np.int64)


def _eyes() -> _Part:
    """Two eyeballs with iris and pupil as vertex colours, gazing slightly outward."""
    positions, triangles, colours = [], [], []
    offset = 0
    for side in (1.0, -1.0):
        centre = _EYE_CENTRE * np.array([side, 1.0, 1.0])
        pos, tri = _uv_sphere(np.zeros(3), np.full(3, _EYE_RADIUS), 28, 40)
        angle = np.arccos(np.clip(pos[:, 2] / _EYE_RADIUS, -1, 1))
        iris = np.clip((0.50 - angle) / 0.03, 0, 1)
        pupil = np.clip((0.22 - angle) / 0.02, 0, 1)
        ring = 0.6 + 0.4 * np.clip((angle - 0.25) / 0.25, 0, 1)
        sclera = _linear((0.93, 0.91, 0.88))
        iris_c = _linear((0.30, 0.42, 0.55)) * ring[:, None]
        col = sclera * (1 - iris[:, None]) + iris_c * iris[:, None]
        col = col * (1 - pupil[:, None]) + _linear((0.02, 0.02, 0.03)) * pupil[:, None]
        # A small outward gaze (3 degrees) so the eyes do not look cross-eyed.
        yaw = np.radians(3.0) * side
        rot = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        positions.append(pos @ rot.T + centre)
        triangles.append(tri + offset)
        colours.append(col)
        offset += pos.shape[0]
    pos_all = np.concatenate(positions)
    return _Part(
        "eyes",
        pos_all,
        np.concatenate(triangles),
        np.concatenate(colours),
        Material("eye", (1.0, 1.0, 1.0, 1.0), roughness=0.12),
        np.zeros(pos_all.shape[0]),
        False,
    )


# --- eyelids ------------------------------------------------------------------------------------
#: Eyelid shells: how far outside the eyeball they ride, and where their hidden far edges lie.
_LID_GAP = 0.0011
_LID_TOP = np.radians(78.0)
_LID_BOTTOM = np.radians(-58.0)
_LID_HALF_SPAN = np.radians(80.0)
_LOOKS = ("eyeLookUp", "eyeLookDown", "eyeLookIn", "eyeLookOut")
#: Gaze targets at weight 1, degrees (ARKit's eyeLook* at full weight is about this far).
_LOOK_DEGREES = {"eyeLookUp": 20.0, "eyeLookDown": 25.0, "eyeLookIn": 25.0, "eyeLookOut": 25.0}


def _lid_margins(beta: F64, side: float) -> tuple[F64, F64]:
    """Elevations (radians, from the eye's forward axis) of the upper and lower lid margins
    across the eye (`beta`, radians about +y, positive toward +x): an almond, the corners meeting
    at the canthi, the outer corner a little higher than the inner one."""
    c = np.clip(1.0 - (beta / np.radians(60.0)) ** 2, 0.0, 1.0) ** 0.7
    tilt = np.radians(2.5) * np.clip(side * beta / np.radians(60.0), -1.0, 1.0)
    return np.radians(1.5 + 25.0 * c) + tilt, np.radians(1.5 - 19.0 * c) + tilt


def _lid_point(side: float, alpha: F64, beta: F64, row: F64, upper: F64) -> F64:
    """A point of a lid shell: elevation alpha, column beta, row 0 (margin) to 1 (hidden edge).

    The shell is a sphere around the eyeball, `_LID_GAP` outside it, its margin rounded down onto
    the eyeball (the lid's thickness) and its far part flaring out to meet the skin; `upper` is
    1 for an upper lid, -1 for a lower one.
    """
    rounding = np.clip(row / 0.06, 0.0, 1.0)
    rounding = rounding * (2.0 - rounding)
    flare = np.where(upper > 0, 0.009, 0.004)  # the upper lid meets the skin under the brow
    radius = _EYE_RADIUS + 0.00015 + (_LID_GAP - 0.00015) * rounding + flare * row**1.5
    direction = _direction(alpha, beta)
    return np.asarray(_EYE_CENTRE * np.array([side, 1.0, 1.0]) + radius[:, None] * direction)


def _lid_alpha(lid: F64, upper_margin: F64, lower_margin: F64) -> F64:
    """Elevation of each lid vertex when the margins are at the given elevations."""
    up = lid[:, 1] > 0
    far = np.where(up, _LID_TOP, _LID_BOTTOM)
    margin = np.where(up, upper_margin, lower_margin)
    return np.asarray(margin + lid[:, 3] * (far - margin))


def _lids() -> _Part:
    """Upper and lower lids of both eyes: shells over the eyeball that slide to blink."""
    n_across, n_rows = 33, 14
    positions, triangles, lids = [], [], []
    offset = 0
    beta = np.linspace(-_LID_HALF_SPAN, _LID_HALF_SPAN, n_across)
    row = np.linspace(0.0, 1.0, n_rows) ** 1.6  # finer at the margin
    bb, rr = np.meshgrid(beta, row, indexing="ij")
    idx = np.arange(n_across * n_rows).reshape(n_across, n_rows)
    quads: list[tuple[int, int, int]] = []
    for i in range(n_across - 1):
        for j in range(n_rows - 1):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            quads += [(a, b, c), (a, c, d)]
    tri = np.array(quads, dtype=np.int64)
    for side in (1.0, -1.0):
        for upper in (1.0, -1.0):
            lid = np.stack(
                [np.full(bb.size, side), np.full(bb.size, upper), bb.ravel(), rr.ravel()], axis=1
            )
            up_m, lo_m = _lid_margins(lid[:, 2], side)
            alpha = _lid_alpha(lid, up_m, lo_m)
            positions.append(_lid_point(side, alpha, lid[:, 2], lid[:, 3], lid[:, 1]))
            # Outward-facing winding whichever way the rows run.
            triangles.append((tri if upper * side > 0 else tri[:, ::-1]) + offset)
            lids.append(lid)
            offset += bb.size
    pos_all = np.concatenate(positions)
    lid_all = np.concatenate(lids)
    # Skin colour; the upper margin dark (lashes and their shadow), the lower a little darker.
    lash = np.where(
        lid_all[:, 1] > 0,
        0.92 * np.clip((0.17 - lid_all[:, 3]) / 0.06, 0.0, 1.0),
        0.5 * np.clip((0.10 - lid_all[:, 3]) / 0.05, 0.0, 1.0),
    )
    skin = _linear(_SKIN_SRGB)
    colour = skin[None] * (1 - lash[:, None]) + _linear((0.06, 0.04, 0.035))[None] * lash[:, None]
    return _Part(
        "lids",
        pos_all,
        np.concatenate(triangles),
        colour,
        Material("skin", (1.0, 1.0, 1.0, 1.0), roughness=0.5, double_sided=True),
        np.zeros(pos_all.shape[0]),
        False,
        lid_all,
    )


def _lid_fields(p: F64, lid: F64, side: float, suffix: str) -> dict[str, F64]:
    """The lid targets of one eye: each moves the margins (degrees) and the rows follow."""
    mine = (lid[:, 0] == side)[:, None]
    up_m, lo_m = _lid_margins(lid[:, 2], side)
    closed = lo_m + 0.28 * (up_m - lo_m)
    # Moves fade toward the corners, which stay where they are.
    k = np.sqrt(np.clip(1.0 - (lid[:, 2] / np.radians(60.0)) ** 2, 0.0, 1.0))
    moves = {
        "eyeBlink": (closed - np.radians(2.0) - up_m, closed - lo_m),
        "eyeWide": (np.radians(10.0) * k, np.radians(-3.0) * k),
        "eyeSquint": (np.radians(-4.0) * k, np.radians(9.0) * k),
        "_lidDroop": (np.radians(-12.0) * k, 0.0 * k),
        # The lids follow the gaze up and down, the upper lid more than the lower.
        "eyeLookUp": (np.radians(9.0) * k, np.radians(4.0) * k),
        "eyeLookDown": (np.radians(-15.0) * k, np.radians(-6.0) * k),
    }
    out = {}
    for name, (d_up, d_lo) in moves.items():
        alpha = _lid_alpha(lid, up_m + d_up, lo_m + d_lo)
        moved = _lid_point(side, alpha, lid[:, 2], lid[:, 3], lid[:, 1])
        out[f"{name}{suffix}"] = (moved - p) * mine
    return out


def _look_fields(p: F64, side: float, suffix: str) -> dict[str, F64]:
    """Gaze targets of one eyeball: a rotation about its centre (up, down, in toward the nose,
    out toward the ear)."""
    centre = _EYE_CENTRE * np.array([side, 1.0, 1.0])
    mine = ((p[:, 0] > 0) == (side > 0))[:, None]
    rel = p - centre
    out = {}
    for name, degrees in _LOOK_DEGREES.items():
        angle = np.radians(degrees)
        c, s = np.cos(angle), np.sin(angle)
        moved = rel.copy()
        if name in ("eyeLookUp", "eyeLookDown"):
            s = s if name == "eyeLookUp" else -s  # up turns +z toward +y
            moved[:, 1] = rel[:, 1] * c + rel[:, 2] * s
            moved[:, 2] = -rel[:, 1] * s + rel[:, 2] * c
        else:
            # Out turns the left eye toward +x, the right toward -x; in is the other way.
            s = s * side * (1.0 if name == "eyeLookOut" else -1.0)
            moved[:, 0] = rel[:, 0] * c + rel[:, 2] * s
            moved[:, 2] = -rel[:, 0] * s + rel[:, 2] * c
        out[f"{name}{suffix}"] = (moved - rel) * mine
    return out


def _on_skin(xy: F64, lift: F64) -> tuple[F64, F64]:
    """Project front-view points (x, y) onto the skin along rays; lift them along the normal."""
    target = np.stack([xy[:, 0], xy[:, 1], np.full(xy.shape[0], 0.08)], axis=1)
    dirs = target - _RAY_ORIGIN
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    surface = _cast(dirs)
    normal = _sdf_normal(surface)
    return surface + normal * lift[:, None], normal


def _brows() -> _Part:
    """Two brows: raised strips on the skin, thick at the head and tapering to the tail."""
    n_along, n_across = 36, 9
    s = np.linspace(0.0, 1.0, n_along)
    v = np.linspace(-1.0, 1.0, n_across)
    ss, vv = np.meshgrid(s, v, indexing="ij")
    centre_x = 0.0115 + 0.044 * ss
    centre_y = 0.0285 + 0.0075 * np.sin(np.pi * np.clip(ss * 0.95, 0, 1)) ** 1.2 - 0.002 * ss
    half_width = 0.0036 * (1.0 - 0.6 * ss) + 0.0008
    positions, triangles = [], []
    idx = np.arange(n_along * n_across).reshape(n_along, n_across)
    quad = []
    for i in range(n_along - 1):
        for j in range(n_across - 1):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            quad += [(a, b, c), (a, c, d)]
    quads = np.array(quad, dtype=np.int64)
    offset = 0
    for side in (1.0, -1.0):
        x = side * centre_x
        y = centre_y + vv * half_width
        # Height profile: a dome across the brow, fading at both tips, edges just above the skin.
        tip = np.clip(ss / 0.08, 0, 1) * np.clip((1 - ss) / 0.15, 0, 1)
        lift = 0.0004 + 0.0016 * (1 - vv**2) * tip
        pts, _ = _on_skin(np.stack([x.ravel(), y.ravel()], axis=1), lift.ravel())
        positions.append(pts)
        tri = quads if side > 0 else quads[:, ::-1]
        triangles.append(tri + offset)
        offset += pts.shape[0]
    pos_all = np.concatenate(positions)
    colour = np.tile(_linear((0.23, 0.15, 0.10)), (pos_all.shape[0], 1))
    return _Part(
        "brows",
        pos_all,
        np.concatenate(triangles),
        colour,
        Material("brow", (1.0, 1.0, 1.0, 1.0), roughness=0.9, double_sided=True),
        np.zeros(pos_all.shape[0]),
        True,
    )


def _teeth_and_mouth() -> list[_Part]:
    """Upper and lower teeth (curved strips behind the lips), the tongue and the dark inside of
    the mouth."""
    parts = []
    n_x, n_y = 40, 6
    xs = np.linspace(-0.019, 0.019, n_x)
    for name, y0, y1, follows_jaw in (
        ("teethUpper", -0.0395, -0.0475, 0.0),
        ("teethLower", -0.0478, -0.0555, 1.0),
    ):
        ys = np.linspace(y0, y1, n_y)
        xx, yy = np.meshgrid(xs, ys, indexing="ij")
        zz = 0.0815 - 38.0 * xx**2
        pos = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
        idx = np.arange(n_x * n_y).reshape(n_x, n_y)
        quads: list[tuple[int, int, int]] = []
        for i in range(n_x - 1):
            for j in range(n_y - 1):
                a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
                quads += [(a, d, c), (a, c, b)]
        colour = np.tile(_linear((0.93, 0.91, 0.85)), (pos.shape[0], 1))
        shade = 1.0 - 0.5 * (np.abs(xx.ravel()) / 0.019) ** 2  # darker toward the molars
        parts.append(
            _Part(
                name,
                pos,
                np.array(quads, dtype=np.int64),
                colour * shade[:, None],
                Material("teeth", (1.0, 1.0, 1.0, 1.0), roughness=0.35, double_sided=True),
                np.full(pos.shape[0], follows_jaw),
                False,
            )
        )
    # The tongue lies on the floor of the mouth and rides with the jaw.
    pos, tri = _uv_sphere(np.array([0.0, -0.0545, 0.063]), np.array([0.016, 0.0050, 0.016]), 12, 20)
    shade = 0.75 + 0.25 * np.clip((pos[:, 2] - 0.045) / 0.03, 0.0, 1.0)
    parts.append(
        _Part(
            "tongue",
            pos,
            tri,
            np.tile(_linear((0.62, 0.30, 0.30)), (pos.shape[0], 1)) * shade[:, None],
            Material("tongue", (1, 1, 1, 1), roughness=0.45),
            np.ones(pos.shape[0]),
            False,
        )
    )
    pos, tri = _uv_sphere(np.array([0.0, -0.049, 0.054]), np.array([0.023, 0.015, 0.022]), 16, 24)
    jaw = np.clip((-0.046 - pos[:, 1]) / 0.01, 0, 1)
    colour = np.tile(_linear((0.10, 0.025, 0.03)), (pos.shape[0], 1))
    parts.append(
        _Part(
            "mouthInside",
            pos,
            tri,
            colour,
            Material("mouth", (1, 1, 1, 1), roughness=0.8),
            jaw,
            False,
        )
    )
    return parts


# --- deformation fields ---------------------------------------------------------------------------
def _bump(p: F64, centre: tuple[float, float, float], radii: tuple[float, float, float]) -> F64:
    """Gaussian falloff around a landmark."""
    q = (p - np.asarray(centre)) / np.asarray(radii)
    return np.asarray(np.exp(-np.sum(q * q, axis=-1)))


def _front(p: F64, z0: float = 0.03) -> F64:
    """1 on the face, 0 behind z0 - 0.02 (keeps fields off the back of the head)."""
    return np.asarray(np.clip((p[:, 2] - (z0 - 0.02)) / 0.02, 0.0, 1.0))


def _rotate_x(p: F64, pivot: F64, angle: F64) -> F64:
    """Displacement of points rotated about the x axis through pivot by per-point angles."""
    rel = p - pivot
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros_like(p)
    out[:, 1] = rel[:, 1] * c - rel[:, 2] * s - rel[:, 1]
    out[:, 2] = rel[:, 1] * s + rel[:, 2] * c - rel[:, 2]
    return out


def _lip_region(p: F64) -> F64:
    """1 over the lips out to a little past the corners, falling off over the skin around them
    (about 1.3 cm above and 1.6 cm below the lip line, 1.4 cm beyond a corner); 0 off the face's
    front. The lip shapes of the visemes (rounding, funnel, spread) act through it."""
    ax = np.abs(p[:, 0])
    across = np.exp(-((np.maximum(ax - 0.018, 0.0) / 0.014) ** 2))
    dy = p[:, 1] - _LIP_Y
    up_down = np.exp(-((dy / np.where(dy > 0, 0.013, 0.016)) ** 2))
    forward = np.clip((p[:, 2] - 0.055) / 0.02, 0.0, 1.0)
    return np.asarray(across * up_down * forward)


def _mouth_side(p: F64, side: float) -> F64:
    """Smooth selector of the character's left (side=1) or right (-1) half of the mouth."""
    return np.asarray(1.0 / (1.0 + np.exp(-side * p[:, 0] / 0.004)))


def _fields(part: _Part) -> dict[str, F64]:
    """Every basic deformation evaluated on one part's vertices: name -> (N, 3) displacement."""
    p = part.positions
    n = p.shape[0]
    zero = np.zeros((n, 3))
    out: dict[str, F64] = {}
    soft = 1.0 if part.soft else 0.0
    front = _front(p) * soft
    lower = part.jaw
    upper = 1.0 - lower
    corner_y = _LIP_Y - 0.001
    lips = _lip_region(p) * front

    def vec(dx: float | F64, dy: float | F64, dz: float | F64) -> F64:
        return np.stack(np.broadcast_arrays(np.asarray(dx, float) * np.ones(n), dy, dz), axis=1)

    g = _bump(p, (0.0, 0.030, 0.08), (0.020, 0.016, 0.05)) * front
    out["browInnerUp"] = vec(0.0, 0.0105 * g, 0.0008 * g)
    g = _bump(p, (0.0, 0.030, 0.08), (0.028, 0.014, 0.05)) * front
    out["_browTogether"] = vec(-np.tanh(p[:, 0] / 0.012) * 0.0050 * g, 0.0, 0.0006 * g)
    for side, suffix in ((1.0, "Left"), (-1.0, "Right")):
        g = _bump(p, (side * 0.027, 0.031, 0.07), (0.020, 0.014, 0.05)) * front
        gi = _bump(p, (side * 0.013, 0.029, 0.07), (0.011, 0.012, 0.05)) * front
        out[f"browDown{suffix}"] = vec(-side * 0.0050 * gi, -0.0065 * g - 0.0060 * gi, 0.0018 * g)
        g = _bump(p, (side * 0.048, 0.030, 0.06), (0.016, 0.016, 0.06)) * front
        out[f"browOuterUp{suffix}"] = vec(side * 0.0005 * g, 0.0090 * g, 0.0)
        # The lids are their own primitives (:func:`_lid_fields`); on the skin a squint only
        # pushes the cheek up under the eye.
        cheek_push = _bump(p, (side * 0.034, -0.002, 0.065), (0.016, 0.010, 0.05)) * front
        out[f"eyeSquint{suffix}"] = vec(0.0, 0.0012 * cheek_push, 0.0008 * cheek_push)
        for k in ("eyeWide", "eyeBlink", "_lidDroop", *_LOOKS):
            out[f"{k}{suffix}"] = zero
        if part.lid is not None:
            out.update(_lid_fields(part.positions, part.lid, side, suffix))
        if part.name == "eyes":
            out.update(_look_fields(part.positions, side, suffix))
        g = _bump(p, (side * 0.036, -0.014, 0.065), (0.018, 0.014, 0.05)) * front
        out[f"cheekSquint{suffix}"] = vec(side * 0.0008 * g, 0.0045 * g, 0.0022 * g)
        corner = (side * _MOUTH_HALF_WIDTH, corner_y, 0.080)
        g = _bump(p, corner, (0.016, 0.014, 0.05)) * front
        gl = g * (0.6 + 0.4 * lower)  # the lower lip follows the corner a bit more
        out[f"mouthSmile{suffix}"] = vec(side * 0.0070 * g, 0.0100 * g, -0.0050 * g) + vec(
            0.0, 0.0005 * gl, 0.0
        )
        g = _bump(p, corner, (0.013, 0.014, 0.05)) * front
        out[f"mouthFrown{suffix}"] = vec(side * 0.0008 * g, -0.0100 * g, -0.001 * g)
        # AU20: the lips drawn sideways to the ear over their whole length (not only the corner),
        # thinned as they stretch and pressed back onto the teeth; the cheek beside the corner
        # follows, less the farther out it is.
        half = lips * _mouth_side(p, side)
        out[f"mouthStretch{suffix}"] = vec(
            side * (0.40 * np.abs(p[:, 0]) + 0.0015) * half,
            (-0.28 * (p[:, 1] - _LIP_Y) - 0.0012 * np.abs(p[:, 0]) / _MOUTH_HALF_WIDTH) * half,
            -0.0030 * half,
        )
        g = _bump(p, (0.0, _LIP_Y, 0.085), (0.030, 0.011, 0.03)) * front * _mouth_side(p, side)
        # Roll the vermilion inward toward the lip line: thin, tight lips (AU24).
        out[f"mouthPress{suffix}"] = vec(0.0, -(p[:, 1] - _LIP_Y) * 0.55 * g, -0.0025 * g)
        g = _bump(p, (side * 0.012, -0.019, 0.09), (0.010, 0.012, 0.04)) * front
        gl = _bump(p, (side * 0.010, -0.036, 0.09), (0.010, 0.008, 0.04)) * front
        out[f"noseSneer{suffix}"] = vec(0.0, 0.0030 * g + 0.0015 * gl, 0.0006 * g)
    # Rounding (AU18, lip pucker): the corners drawn in toward the middle, the lips pushed
    # forward and thickened (their vermilion turned out), the lip line kept shut. Over the lips
    # the pull is proportional to x, so the mouth narrows as a whole (about 45 % of its width at
    # weight 1) instead of the corners bunching.
    ahead = np.exp(-((p[:, 0] / 0.020) ** 2)) * lips
    dy = p[:, 1] - _LIP_Y
    out["mouthPucker"] = vec(-0.46 * p[:, 0] * lips, 0.40 * dy * lips, 0.0100 * ahead)
    # Funnel (AU22): rounded less, flared forward, and opened in the middle as an oval (the
    # upper lip up, the lower lip down, nothing at the corners), so an /o/ shows a hole.
    opening = np.clip(1.0 - (p[:, 0] / (_MOUTH_HALF_WIDTH * 0.9)) ** 2, 0.0, 1.0) ** 1.5
    lip_lower = np.maximum(np.clip((_LIP_Y - p[:, 1]) / 0.002, 0.0, 1.0), lower)
    gap = np.where(lip_lower > 0.5, -0.0042, 0.0030) * opening * lips
    out["mouthFunnel"] = vec(-0.30 * p[:, 0] * lips, 0.30 * dy * lips + gap, 0.0080 * ahead)
    # Lips rolled in (AU28): the vermilion of one lip turns toward the lip line and back.
    g = _bump(p, (0.0, _LIP_Y, 0.085), (0.030, 0.012, 0.03)) * front
    lower_side = np.maximum(np.clip((_LIP_Y - p[:, 1]) / 0.002, 0.0, 1.0), lower)
    upper_side = (1.0 - lower_side) * (p[:, 1] >= _LIP_Y - 1e-4)
    roll = vec(0.0, -(p[:, 1] - _LIP_Y) * 0.6 * g, -0.0035 * g)
    out["mouthRollLower"] = roll * lower_side[:, None]
    out["mouthRollUpper"] = roll * upper_side[:, None]
    for side, suffix in ((1.0, "Left"), (-1.0, "Right")):
        # AU25 by one side: the lower lip pulled down, the upper lip raised (AU10), baring teeth.
        g = _bump(p, (side * 0.010, -0.055, 0.085), (0.013, 0.009, 0.03)) * front
        out[f"mouthLowerDown{suffix}"] = vec(0.0, -0.0042 * g, 0.0010 * g) * lower_side[:, None]
        g = _bump(p, (side * 0.010, -0.040, 0.088), (0.013, 0.008, 0.03)) * front
        out[f"mouthUpperUp{suffix}"] = vec(0.0, 0.0036 * g, 0.0010 * g) * upper_side[:, None]
    # Lips closed whatever the jaw does: undoes the jaw's pull on the lower lip (so jawOpen +
    # mouthClose is a closed mouth with the jaw down) and lowers the upper lip to meet it.
    g = np.clip(1.6 * _bump(p, (0.0, -0.054, 0.082), (0.055, 0.017, 0.05)), 0.0, 1.0) * front
    jaw_on_lips = _rotate_x(p, _JAW_PIVOT, _JAW_OPEN_RAD * lower)
    g_up = _bump(p, (0.0, -0.042, 0.088), (0.026, 0.007, 0.03)) * front * upper_side
    out["mouthClose"] = -jaw_on_lips * g[:, None] + vec(0.0, -0.0008 * g_up, 0.0)
    g = _bump(p, (0.0, -0.040, 0.09), (0.020, 0.008, 0.04)) * front
    out["_upperLipRaise"] = vec(0.0, 0.0025 * g * upper, 0.0)
    g = _bump(p, (0.0, -0.068, 0.07), (0.022, 0.016, 0.05)) * front
    gl = _bump(p, (0.0, -0.056, 0.085), (0.020, 0.006, 0.04)) * front * lower
    out["_chinRaise"] = vec(0.0, 0.0025 * g + 0.0015 * gl, 0.0015 * gl)
    # AU26: the lower jaw rotates about the temporomandibular axis.
    out["jawOpen"] = _rotate_x(p, _JAW_PIVOT, _JAW_OPEN_RAD * lower)
    return out


def _targets(fields: dict[str, F64]) -> list[F64]:
    """The public targets in TARGET_NAMES order, emotions composed from the basic fields."""
    # Private fields come in Left/Right pairs or as one; composed targets use them by base name.
    named = dict(fields)
    for k in ("_lidDroop",):
        named[k] = fields[f"{k}Left"] + fields[f"{k}Right"]
    out = []
    for name in TARGET_NAMES:
        if name in RECIPES:
            total = np.zeros_like(fields["jawOpen"])
            for part, weight in RECIPES[name].items():
                total = total + weight * named[part]
            out.append(total)
        else:
            out.append(named[name])
    return out


def build_face() -> MorphModel:
    """Build the default face (deterministic; a few seconds of numpy).

    Returns:
        One mesh ``face`` with primitives skin, eyes, brows, teeth and mouth, and the targets
        :data:`TARGET_NAMES`.
    """
    skin, _ = _skin()
    parts = [skin, _eyes(), _lids(), _brows(), *_teeth_and_mouth()]
    primitives = []
    for part in parts:
        normals = _vertex_normals(part.positions, part.triangles)
        deltas = _targets(_fields(part))
        t_pos = np.stack(deltas)
        t_nrm = np.stack(
            [_vertex_normals(part.positions + d, part.triangles) - normals for d in deltas]
        )
        # Exact zeros where nothing visible moves, so the file can store targets sparsely.
        t_pos[np.abs(t_pos) < _POSITION_EPS] = 0.0
        t_nrm[np.abs(t_nrm) < _NORMAL_EPS] = 0.0
        primitives.append(
            Primitive(
                positions=part.positions.astype(np.float32),
                normals=normals.astype(np.float32),
                indices=part.triangles.astype(np.uint32),
                target_positions=t_pos.astype(np.float32),
                target_normals=t_nrm.astype(np.float32),
                colors=None if part.colors is None else part.colors.astype(np.float32),
                material=part.material,
            )
        )
    return MorphModel((MorphMesh("face", TARGET_NAMES, tuple(primitives)),))


@functools.cache
def default_face_glb() -> bytes:
    """The default face as binary glTF (built once per machine: see :mod:`morph_gpu.face_cache`)."""
    from morph_gpu.face_cache import cached_glb
    from morph_gpu.gltf import to_glb

    return cached_glb(lambda: to_glb(build_face()))


@functools.cache
def default_face() -> MorphModel:
    """The default face, read from :func:`default_face_glb`: the same data viewers load."""
    from morph_gpu.gltf import read_glb_or_gltf

    return read_glb_or_gltf(default_face_glb())


FieldFn = Callable[[F64], F64]
