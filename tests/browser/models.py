"""Small glTF test avatars for the browser tests, built in memory.

A procedural head (an ellipsoid with coloured eyes, brows and lips) whose morph targets move those
features, so a driven face looks different on screen from a neutral one. Three variants:

* :func:`emotion_head`: targets named as the ``emotion`` rig profile (happy … mouthOpen).
* :func:`arkit_head`: ARKit blendshapes under the name variants exporters produce
  (``blendShape1.mouthSmile_L``, ``Face.browInnerUp``, ``JawOpen``), spread over two meshes
  (the head and a jaw) the way real avatars split them.
* :func:`unmatched_model`: morph targets that no rig profile knows.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import pygltflib

F32 = npt.NDArray[np.float32]
#: glTF component type and target codes (glTF 2.0 section 3.6.2 and 3.6.2.1).
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963

# Feature centres on the front (+z) of the head, in head units (x right, y up).
_EYE = (0.30, 0.16)
_BROW = (0.30, 0.36)
_MOUTH_Y = -0.40
_MOUTH_HALF_WIDTH = 0.26


def _sphere(lat: int = 72, lon: int = 96) -> tuple[F32, npt.NDArray[np.uint32]]:
    """A UV ellipsoid (head proportions) and its triangles."""
    theta = np.linspace(0.0, np.pi, lat + 1)
    phi = np.linspace(-np.pi, np.pi, lon + 1)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    x = 0.78 * np.sin(tt) * np.sin(pp)
    y = 1.0 * np.cos(tt)
    z = 0.86 * np.sin(tt) * np.cos(pp)
    positions = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float32)
    quads = []
    for i in range(lat):
        for j in range(lon):
            a = i * (lon + 1) + j
            b = a + lon + 1
            quads += [(a, b, a + 1), (a + 1, b, b + 1)]
    return positions, np.asarray(quads, dtype=np.uint32)


def _bump(p: F32, cx: float, cy: float, sigma: float) -> npt.NDArray[np.float64]:
    """Gaussian weight around (cx, cy) on the front of the head, zero on the back."""
    front = np.clip(p[:, 2] * 4.0, 0.0, 1.0)
    d2 = (p[:, 0] - cx) ** 2 + (p[:, 1] - cy) ** 2
    return np.asarray(front * np.exp(-d2 / (2.0 * sigma**2)))


def _colors(p: F32) -> F32:
    """Skin with dark eyes and brows and red lips, as vertex colours (linear RGB)."""
    skin = np.array([0.80, 0.55, 0.42])
    color = np.tile(skin, (len(p), 1))
    front = p[:, 2] > 0.2
    ex, ey = _EYE
    bx, by = _BROW
    for side in (1.0, -1.0):
        eye = front & (((p[:, 0] - side * ex) / 0.11) ** 2 + ((p[:, 1] - ey) / 0.06) ** 2 < 1.0)
        color[eye] = (0.95, 0.95, 0.95)
        iris = front & (((p[:, 0] - side * ex) ** 2 + (p[:, 1] - ey) ** 2) < 0.045**2)
        color[iris] = (0.05, 0.12, 0.25)
        brow = front & (np.abs(p[:, 0] - side * bx) < 0.14) & (np.abs(p[:, 1] - by) < 0.025)
        color[brow] = (0.12, 0.07, 0.04)
    lips = (
        front
        & (np.abs(p[:, 0]) < _MOUTH_HALF_WIDTH)
        & (np.abs(p[:, 1] - _MOUTH_Y) < 0.045 * (1 - (p[:, 0] / _MOUTH_HALF_WIDTH) ** 2) + 0.012)
    )
    color[lips] = (0.55, 0.08, 0.10)
    return color.astype(np.float32)


def _delta(
    p: F32, moves: Sequence[tuple[npt.NDArray[np.float64], tuple[float, float, float]]]
) -> F32:
    """Sum of (weight field x displacement) terms."""
    out = np.zeros_like(p, dtype=np.float64)
    for weight, (dx, dy, dz) in moves:
        out += weight[:, None] * np.array([dx, dy, dz])
    return out.astype(np.float32)


def _feature_fields(p: F32) -> dict[str, Callable[[float], npt.NDArray[np.float64]]]:
    mx, my = _MOUTH_HALF_WIDTH, _MOUTH_Y
    bx, by = _BROW
    return {
        "corner": lambda s: _bump(p, s * mx, my, 0.08),
        "brow_inner": lambda s: _bump(p, s * 0.16, by, 0.08),
        "brow_outer": lambda s: _bump(p, s * 0.44, by, 0.08),
        "brow": lambda s: _bump(p, s * bx, by, 0.11),
        "cheek": lambda s: _bump(p, s * 0.36, -0.16, 0.10),
        "eye_lid": lambda s: _bump(p, s * _EYE[0], _EYE[1] + 0.07, 0.06),
    }


def _jaw(p: F32) -> npt.NDArray[np.float64]:
    """The chin and lower lip, below the mouth line."""
    front = np.clip(p[:, 2] * 4.0, 0.0, 1.0)
    below = np.clip((_MOUTH_Y - p[:, 1]) / 0.05 + 0.3, 0.0, 1.0)
    return np.asarray(front * below * np.exp(-(p[:, 0] ** 2) / (2 * 0.3**2)))


def _emotion_targets(p: F32) -> dict[str, F32]:
    f = _feature_fields(p)
    both = {name: field(1.0) + field(-1.0) for name, field in f.items()}
    return {
        "happy": _delta(p, [(both["corner"], (0, 0.09, 0.02)), (both["cheek"], (0, 0.04, 0.05))])
        + _outward(p, both["corner"], 0.05),
        "sad": _delta(
            p,
            [
                (both["corner"], (0, -0.09, 0)),
                (both["brow_inner"], (0, 0.07, 0)),
                (both["brow_outer"], (0, -0.04, 0)),
            ],
        ),
        "angry": _delta(p, [(both["brow"], (0, -0.07, 0.02)), (both["brow_inner"], (0, -0.05, 0))])
        + _outward(p, both["brow_inner"], -0.05)
        + _outward(p, both["corner"], -0.03),
        "afraid": _delta(
            p,
            [
                (both["brow_inner"], (0, 0.10, 0)),
                (both["brow"], (0, 0.05, 0)),
                (_jaw(p), (0, -0.05, 0)),
            ],
        )
        + _outward(p, both["corner"], 0.07),
        "surprised": _delta(
            p,
            [
                (both["brow"], (0, 0.12, 0)),
                (both["eye_lid"], (0, 0.03, 0)),
                (_jaw(p), (0, -0.14, -0.02)),
            ],
        ),
        "mouthOpen": _delta(p, [(_jaw(p), (0, -0.11, -0.02))]),
    }


def _outward(p: F32, weight: npt.NDArray[np.float64], amount: float) -> F32:
    """Moves weighted vertices away from (amount > 0) or towards the face's mid-line."""
    out = np.zeros_like(p)
    out[:, 0] = (weight * np.sign(p[:, 0]) * amount).astype(np.float32)
    return out


def _arkit_targets(p: F32) -> dict[str, F32]:
    f = _feature_fields(p)
    targets: dict[str, F32] = {}
    for suffix, s in (("Left", 1.0), ("Right", -1.0)):
        targets[f"mouthSmile{suffix}"] = _delta(p, [(f["corner"](s), (s * 0.04, 0.09, 0.02))])
        targets[f"mouthFrown{suffix}"] = _delta(p, [(f["corner"](s), (0, -0.09, 0))])
        targets[f"browDown{suffix}"] = _delta(p, [(f["brow"](s), (-s * 0.03, -0.08, 0.02))])
        targets[f"browOuterUp{suffix}"] = _delta(p, [(f["brow_outer"](s), (0, 0.09, 0))])
        targets[f"eyeWide{suffix}"] = _delta(p, [(f["eye_lid"](s), (0, 0.04, 0))])
        targets[f"cheekSquint{suffix}"] = _delta(p, [(f["cheek"](s), (0, 0.04, 0.04))])
    targets["browInnerUp"] = _delta(
        p, [(f["brow_inner"](1.0) + f["brow_inner"](-1.0), (0, 0.09, 0))]
    )
    targets["jawOpen"] = _delta(p, [(_jaw(p), (0, -0.12, -0.02))])
    return targets


#: How the ARKit avatar spells its head targets: the variants seen in real exports.
ARKIT_HEAD_NAMES: dict[str, str] = {
    "mouthSmileLeft": "blendShape1.mouthSmile_L",
    "mouthSmileRight": "blendShape1.mouthSmile_R",
    "mouthFrownLeft": "blendShape1.mouthFrown_L",
    "mouthFrownRight": "blendShape1.mouthFrown_R",
    "browDownLeft": "Face.browDown_L",
    "browDownRight": "Face.browDown_R",
    "browInnerUp": "Face.browInnerUp",
    "browOuterUpLeft": "Face.browOuterUp_L",
    "browOuterUpRight": "Face.browOuterUp_R",
    "eyeWideLeft": "eyeWide_L",
    "eyeWideRight": "eyeWide_R",
    "cheekSquintLeft": "cheekSquint_L",
    "cheekSquintRight": "cheekSquint_R",
    "jawOpen": "JawOpen",
}
#: The jaw mesh's single target, spelled another way again.
ARKIT_JAW_NAME = "blendShape2.jawOpen"


class _GlbBuilder:
    """Collects meshes into one GLB (binary glTF, glTF 2.0 section 4.4)."""

    def __init__(self) -> None:
        self.gltf = pygltflib.GLTF2(
            asset=pygltflib.Asset(version="2.0", generator="emomorph tests")
        )
        self.gltf.scene = 0
        self.gltf.scenes = [pygltflib.Scene(nodes=[])]
        self.blob = bytearray()

    def _accessor(self, array: npt.NDArray[np.generic], kind: str, target: int) -> int:
        data = np.ascontiguousarray(array)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = pygltflib.BufferView(
            buffer=0, byteOffset=len(self.blob), byteLength=data.nbytes, target=target
        )
        self.blob += data.tobytes()
        self.gltf.bufferViews.append(view)
        accessor = pygltflib.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1,
            componentType=_UINT if data.dtype == np.uint32 else _FLOAT,
            count=int(data.shape[0]) if kind != "SCALAR" else int(data.size),
            type=kind,
        )
        if kind == "VEC3" and data.dtype == np.float32:
            accessor.min = [float(v) for v in data.min(axis=0)]
            accessor.max = [float(v) for v in data.max(axis=0)]
        self.gltf.accessors.append(accessor)
        return len(self.gltf.accessors) - 1

    def add_mesh(
        self,
        name: str,
        positions: F32,
        indices: npt.NDArray[np.uint32],
        targets: dict[str, F32],
        colors: F32 | None,
        base_color: Sequence[float],
        translation: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Adds a mesh with its morph targets (names in ``extras.targetNames``) and a node."""
        self.gltf.materials.append(
            pygltflib.Material(
                name=f"{name}-material",
                pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                    baseColorFactor=[*base_color, 1.0], metallicFactor=0.0, roughnessFactor=0.55
                ),
            )
        )
        attributes = pygltflib.Attributes(
            POSITION=self._accessor(positions, "VEC3", _ARRAY_BUFFER),
            NORMAL=self._accessor(_normals(positions, indices), "VEC3", _ARRAY_BUFFER),
        )
        if colors is not None:
            attributes.COLOR_0 = self._accessor(colors, "VEC3", _ARRAY_BUFFER)
        primitive = pygltflib.Primitive(
            attributes=attributes,
            indices=self._accessor(indices.reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER),
            material=len(self.gltf.materials) - 1,
            targets=[
                {"POSITION": self._accessor(d, "VEC3", _ARRAY_BUFFER)} for d in targets.values()
            ],
        )
        self.gltf.meshes.append(
            pygltflib.Mesh(
                name=name,
                primitives=[primitive],
                weights=[0.0] * len(targets),
                extras={"targetNames": list(targets)},
            )
        )
        self.gltf.nodes.append(
            pygltflib.Node(name=name, mesh=len(self.gltf.meshes) - 1, translation=list(translation))
        )
        self.gltf.scenes[0].nodes.append(len(self.gltf.nodes) - 1)

    def glb(self) -> bytes:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.gltf.buffers = [pygltflib.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        data = b"".join(self.gltf.save_to_bytes())
        assert data[:4] == b"glTF" and struct.unpack_from("<I", data, 8)[0] == len(data)
        return data


def _normals(positions: F32, indices: npt.NDArray[np.uint32]) -> F32:
    """Area-weighted vertex normals."""
    a, b, c = (positions[indices[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(positions)
    for k in range(3):
        np.add.at(normals, indices[:, k], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fallback = positions / np.maximum(np.linalg.norm(positions, axis=1, keepdims=True), 1e-9)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-12), fallback).astype(
        np.float32
    )


def emotion_head() -> bytes:
    """A GLB head whose targets are the ``emotion`` profile's names."""
    positions, indices = _sphere()
    builder = _GlbBuilder()
    builder.add_mesh(
        "Head", positions, indices, _emotion_targets(positions), _colors(positions), (1.0, 1.0, 1.0)
    )
    return builder.glb()


def arkit_head() -> bytes:
    """A GLB avatar with ARKit blendshapes under exporter name variants, on two meshes."""
    positions, indices = _sphere()
    arkit = _arkit_targets(positions)
    builder = _GlbBuilder()
    builder.add_mesh(
        "Head",
        positions,
        indices,
        {ARKIT_HEAD_NAMES[name]: delta for name, delta in arkit.items()},
        _colors(positions),
        (1.0, 1.0, 1.0),
    )
    jaw_positions, jaw_indices = _sphere(12, 16)
    jaw_positions = (jaw_positions * np.array([0.2, 0.04, 0.05], dtype=np.float32)).astype(
        np.float32
    )
    jaw_delta = np.zeros_like(jaw_positions)
    jaw_delta[:, 1] = -0.1
    builder.add_mesh(
        "Teeth",
        jaw_positions,
        jaw_indices,
        {ARKIT_JAW_NAME: jaw_delta},
        None,
        (0.95, 0.93, 0.88),
        translation=(0.0, _MOUTH_Y - 0.02, 0.62),
    )
    return builder.glb()


def unmatched_model() -> bytes:
    """A GLB with morph targets no rig profile drives."""
    positions, indices = _sphere(24, 32)
    wobble = (positions * np.float32(0.2)).astype(np.float32)
    squash = np.zeros_like(positions)
    squash[:, 1] = -positions[:, 1] * 0.3
    builder = _GlbBuilder()
    builder.add_mesh(
        "Blob", positions, indices, {"Key 1": wobble, "squash": squash}, None, (0.4, 0.6, 0.9)
    )
    return builder.glb()
