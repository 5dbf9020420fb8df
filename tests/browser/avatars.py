"""Full-body test avatars in the shapes people bring: a Ready Player Me-style glTF and VRoid-style
VRM 0.x / 1.0 files, built from numbers (no third-party art, so no licence but the project's).

Every avatar is one skinned humanoid standing in a T-pose (the pose exporters write), about 1.6 m
tall, facing +Z (VRM 0.x: -Z, as that version's files do), with

* a head (the ellipsoid of :mod:`tests.browser.models`, painted eyes, brows and lips) carrying
  the morph targets of its style, skinned to the head bone;
* a torso, arms and legs skinned rigidly to their bones, so a relaxed arm pose is visible;
* a short ponytail on a three-bone chain (VRM: spring bones);
* eye bones (glTF) for gaze.

Styles:

* ``rpm``: Ready Player Me naming: meshes ``Wolf3D_Head``/``Wolf3D_Body``, Mixamo-like bones
  (``Hips``, ``Spine2``, ``LeftArm``, ``LeftEye``), ARKit blendshapes and Oculus ``viseme_*``.
* ``vroid``: VRoid Studio naming: bones ``J_Bip_C_Head``…, a ``Face`` mesh with ``Fcl_ALL_Joy``,
  ``Fcl_MTH_A``, ``Fcl_EYE_Close``…; with ``vrm="0"`` or ``vrm="1"`` the VRM extension binds
  them to expression presets (VRM 0.x ``blendShapeMaster``, VRM 1.0 ``VRMC_vrm.expressions``),
  and adds spring bones, lookAt and MToon materials.

:func:`write_glb` packs the JSON and binary chunks (glTF 2.0 section 4.4).
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from PIL import Image

from tests.browser.models import (
    _EYE,
    _arkit_targets,
    _colors,
    _emotion_targets,
    _feature_fields,
    _jaw,
    _normals,
    _sphere,
)

F32 = npt.NDArray[np.float32]
Style = Literal["rpm", "vroid"]
VrmVersion = Literal["0", "1"] | None

# glTF component types and buffer-view targets (glTF 2.0 sections 3.6.2 and 3.6.2.1).
_FLOAT, _UINT, _USHORT = 5126, 5125, 5123
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963

#: Head size: the models.py ellipsoid is 1.56 x 2 x 1.72 units; this makes it 0.19 m tall.
HEAD_SCALE = 0.095
#: Latitude and longitude steps of the head: coarse enough to keep each file near 1 MB (every
#: morph target stores a position delta per vertex).
HEAD_GRID = (40, 56)
#: Where the head's centre sits above the head bone, metres.
HEAD_ABOVE_BONE = 0.09


@dataclass(frozen=True)
class Bone:
    """A joint of the skeleton: its name per style, parent and offset from it (metres, +Z front)."""

    role: str  # the VRM humanoid bone name, or ``hair0``… for the ponytail
    parent: str | None
    offset: tuple[float, float, float]
    rpm: str
    vroid: str


#: The skeleton in T-pose. Left is +X (the avatar faces +Z).
SKELETON: tuple[Bone, ...] = (
    Bone("hips", None, (0.0, 0.95, 0.0), "Hips", "J_Bip_C_Hips"),
    Bone("spine", "hips", (0.0, 0.10, 0.0), "Spine", "J_Bip_C_Spine"),
    Bone("chest", "spine", (0.0, 0.15, 0.0), "Spine2", "J_Bip_C_Chest"),
    Bone("neck", "chest", (0.0, 0.22, 0.0), "Neck", "J_Bip_C_Neck"),
    Bone("head", "neck", (0.0, 0.08, 0.0), "Head", "J_Bip_C_Head"),
    Bone("leftEye", "head", (0.028, 0.105, 0.075), "LeftEye", "J_Adj_L_FaceEye"),
    Bone("rightEye", "head", (-0.028, 0.105, 0.075), "RightEye", "J_Adj_R_FaceEye"),
    Bone("leftShoulder", "chest", (0.04, 0.18, 0.0), "LeftShoulder", "J_Bip_L_Shoulder"),
    Bone("leftUpperArm", "leftShoulder", (0.12, 0.0, 0.0), "LeftArm", "J_Bip_L_UpperArm"),
    Bone("leftLowerArm", "leftUpperArm", (0.26, 0.0, 0.0), "LeftForeArm", "J_Bip_L_LowerArm"),
    Bone("leftHand", "leftLowerArm", (0.24, 0.0, 0.0), "LeftHand", "J_Bip_L_Hand"),
    Bone("rightShoulder", "chest", (-0.04, 0.18, 0.0), "RightShoulder", "J_Bip_R_Shoulder"),
    Bone("rightUpperArm", "rightShoulder", (-0.12, 0.0, 0.0), "RightArm", "J_Bip_R_UpperArm"),
    Bone("rightLowerArm", "rightUpperArm", (-0.26, 0.0, 0.0), "RightForeArm", "J_Bip_R_LowerArm"),
    Bone("rightHand", "rightLowerArm", (-0.24, 0.0, 0.0), "RightHand", "J_Bip_R_Hand"),
    Bone("leftUpperLeg", "hips", (0.09, -0.05, 0.0), "LeftUpLeg", "J_Bip_L_UpperLeg"),
    Bone("leftLowerLeg", "leftUpperLeg", (0.0, -0.42, 0.0), "LeftLeg", "J_Bip_L_LowerLeg"),
    Bone("leftFoot", "leftLowerLeg", (0.0, -0.40, 0.0), "LeftFoot", "J_Bip_L_Foot"),
    Bone("rightUpperLeg", "hips", (-0.09, -0.05, 0.0), "RightUpLeg", "J_Bip_R_UpperLeg"),
    Bone("rightLowerLeg", "rightUpperLeg", (0.0, -0.42, 0.0), "RightLeg", "J_Bip_R_LowerLeg"),
    Bone("rightFoot", "rightLowerLeg", (0.0, -0.40, 0.0), "RightFoot", "J_Bip_R_Foot"),
    Bone("hair0", "head", (0.0, 0.17, -0.085), "Hair0", "J_Sec_Hair1_01"),
    Bone("hair1", "hair0", (0.0, -0.06, -0.03), "Hair1", "J_Sec_Hair1_02"),
    Bone("hair2", "hair1", (0.0, -0.07, -0.01), "Hair2", "J_Sec_Hair1_03"),
)
_ROLE = {bone.role: bone for bone in SKELETON}

#: Limbs drawn as boxes between a bone and its child: (bone, child, half-width x, half-depth z).
_LIMBS: tuple[tuple[str, str, float, float], ...] = (
    ("leftUpperArm", "leftLowerArm", 0.04, 0.04),
    ("leftLowerArm", "leftHand", 0.033, 0.033),
    ("rightUpperArm", "rightLowerArm", 0.04, 0.04),
    ("rightLowerArm", "rightHand", 0.033, 0.033),
    ("leftUpperLeg", "leftLowerLeg", 0.06, 0.06),
    ("leftLowerLeg", "leftFoot", 0.045, 0.045),
    ("rightUpperLeg", "rightLowerLeg", 0.06, 0.06),
    ("rightLowerLeg", "rightFoot", 0.045, 0.045),
    ("neck", "head", 0.035, 0.035),
    ("hair0", "hair1", 0.025, 0.02),
    ("hair1", "hair2", 0.022, 0.018),
)


def _world(role: str) -> npt.NDArray[np.float64]:
    bone = _ROLE[role]
    own = np.array(bone.offset, dtype=np.float64)
    return own if bone.parent is None else own + _world(bone.parent)


def _box(
    a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], hx: float, hz: float
) -> tuple[F32, npt.NDArray[np.uint32]]:
    """A box from point a to point b (any direction), hx/hz its half sizes across."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    d = axis / length
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    corners = []
    for t in (0.0, 1.0):
        for su, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            corners.append(a + axis * t + u * su * hx + w * sw * hz)
    # Unshared corners per face, so each face gets a flat normal.
    faces = ((0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0))
    positions: list[npt.NDArray[np.float64]] = []
    triangles: list[tuple[int, int, int]] = []
    for face in faces:
        base = len(positions)
        positions += [corners[i] for i in face]
        triangles += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
    return np.asarray(positions, dtype=np.float32), np.asarray(triangles, dtype=np.uint32)


def _torso() -> tuple[F32, npt.NDArray[np.uint32], npt.NDArray[np.int64]]:
    """Hips, waist and chest as three stacked boxes; the bone index of each vertex's box."""
    parts = (
        ("hips", _world("hips") + np.array([0.0, -0.08, 0.0]), _world("spine"), 0.15, 0.09),
        ("spine", _world("spine"), _world("chest"), 0.13, 0.085),
        ("chest", _world("chest"), _world("neck"), 0.16, 0.095),
    )
    pos, tri, owner = [], [], []
    roles = [bone.role for bone in SKELETON]
    for role, a, b, hx, hz in parts:
        p, t = _box(np.asarray(a), np.asarray(b), hx, hz)
        tri.append(t + sum(len(x) for x in pos))
        pos.append(p)
        owner.append(np.full(len(p), roles.index(role)))
    return np.concatenate(pos), np.concatenate(tri), np.concatenate(owner)


def _limbs() -> tuple[F32, npt.NDArray[np.uint32], npt.NDArray[np.int64]]:
    pos, tri, owner = [], [], []
    roles = [bone.role for bone in SKELETON]
    for role, child, hx, hz in _LIMBS:
        p, t = _box(_world(role), _world(child), hx, hz)
        tri.append(t + sum(len(x) for x in pos))
        pos.append(p)
        owner.append(np.full(len(p), roles.index(role)))
    # Hands and feet: short boxes past the last joint.
    for role, reach, hx, hz in (
        ("leftHand", (0.09, 0, 0), 0.045, 0.02),
        ("rightHand", (-0.09, 0, 0), 0.045, 0.02),
        ("leftFoot", (0, -0.07, 0.12), 0.045, 0.035),
        ("rightFoot", (0, -0.07, 0.12), 0.045, 0.035),
    ):
        a = _world(role)
        p, t = _box(a, a + np.array(reach), hx, hz)
        tri.append(t + sum(len(x) for x in pos))
        pos.append(p)
        owner.append(np.full(len(p), roles.index(role)))
    return np.concatenate(pos), np.concatenate(tri), np.concatenate(owner)


def _eye_targets(p: F32) -> dict[str, F32]:
    """Blink (each eye's painted region squashed onto its mid-line) and gaze (irises shifted)."""
    front = np.clip(p[:, 2] * 4.0, 0.0, 1.0)
    ex, ey = _EYE
    out: dict[str, F32] = {}
    for side, s in (("Left", 1.0), ("Right", -1.0)):
        near = front * np.exp(-(((p[:, 0] - s * ex) / 0.14) ** 2 + ((p[:, 1] - ey) / 0.10) ** 4))
        close = np.zeros_like(p)
        close[:, 1] = -(p[:, 1] - ey) * 0.92 * near
        close[:, 2] = 0.02 * near
        out[f"blink{side}"] = close.astype(np.float32)
    iris = front * (
        np.exp(-(((p[:, 0] - ex) ** 2 + (p[:, 1] - ey) ** 2) / (2 * 0.05**2)))
        + np.exp(-(((p[:, 0] + ex) ** 2 + (p[:, 1] - ey) ** 2) / (2 * 0.05**2)))
    )
    for name, (dx, dy) in {
        "lookLeft": (0.05, 0.0),
        "lookRight": (-0.05, 0.0),
        "lookUp": (0.0, 0.035),
        "lookDown": (0.0, -0.035),
    }.items():
        shift = np.zeros_like(p)
        shift[:, 0], shift[:, 1] = iris * dx, iris * dy
        out[name] = shift.astype(np.float32)
    return out


def _visemes(p: F32) -> dict[str, F32]:
    """Oculus visemes as jaw drops and mouth-corner moves of different sizes."""
    f = _feature_fields(p)
    corners = f["corner"](1.0) + f["corner"](-1.0)
    jaw = _jaw(p)

    def shape(open_: float, wide: float) -> F32:
        d = np.zeros_like(p, dtype=np.float64)
        d[:, 1] = -open_ * jaw
        d[:, 0] = wide * corners * np.sign(p[:, 0])
        return d.astype(np.float32)

    return {
        "viseme_sil": shape(0.0, 0.0),
        "viseme_PP": shape(0.0, -0.02),
        "viseme_FF": shape(0.03, 0.0),
        "viseme_DD": shape(0.05, 0.01),
        "viseme_aa": shape(0.12, 0.02),
        "viseme_E": shape(0.06, 0.05),
        "viseme_I": shape(0.04, 0.06),
        "viseme_O": shape(0.09, -0.05),
        "viseme_U": shape(0.04, -0.07),
    }


def head_targets(style: Style, p: F32) -> dict[str, F32]:
    """The head's morph targets, in head units, named as the style's exporter names them."""
    emotion = _emotion_targets(p)
    eyes = _eye_targets(p)
    if style == "rpm":
        arkit = _arkit_targets(p)
        arkit["eyeBlinkLeft"], arkit["eyeBlinkRight"] = eyes["blinkLeft"], eyes["blinkRight"]
        for name, source in (
            ("eyeLookOutLeft", "lookLeft"),
            ("eyeLookInRight", "lookLeft"),
            ("eyeLookUpLeft", "lookUp"),
            ("eyeLookDownLeft", "lookDown"),
        ):
            arkit[name] = eyes[source]
        return {**arkit, **_visemes(p)}
    visemes = _visemes(p)
    return {
        "Fcl_ALL_Neutral": np.zeros_like(p),
        "Fcl_ALL_Angry": emotion["angry"],
        "Fcl_ALL_Fun": (emotion["happy"] * 0.6).astype(np.float32),
        "Fcl_ALL_Joy": emotion["happy"],
        "Fcl_ALL_Sorrow": emotion["sad"],
        "Fcl_ALL_Surprised": emotion["surprised"],
        "Fcl_EYE_Close": (eyes["blinkLeft"] + eyes["blinkRight"]).astype(np.float32),
        "Fcl_EYE_Close_L": eyes["blinkLeft"],
        "Fcl_EYE_Close_R": eyes["blinkRight"],
        "Fcl_EYE_Look_L": eyes["lookLeft"],
        "Fcl_EYE_Look_R": eyes["lookRight"],
        "Fcl_EYE_Look_U": eyes["lookUp"],
        "Fcl_EYE_Look_D": eyes["lookDown"],
        "Fcl_MTH_A": visemes["viseme_aa"],
        "Fcl_MTH_I": visemes["viseme_I"],
        "Fcl_MTH_U": visemes["viseme_U"],
        "Fcl_MTH_E": visemes["viseme_E"],
        "Fcl_MTH_O": visemes["viseme_O"],
    }


#: VRM presets and the VRoid shape each binds (VRM 1.0 names; VRM 0.x names beside them).
VRM_PRESETS: dict[str, tuple[str, str]] = {
    "happy": ("joy", "Fcl_ALL_Joy"),
    "angry": ("angry", "Fcl_ALL_Angry"),
    "sad": ("sorrow", "Fcl_ALL_Sorrow"),
    "relaxed": ("fun", "Fcl_ALL_Fun"),
    "surprised": ("surprised", "Fcl_ALL_Surprised"),
    "aa": ("a", "Fcl_MTH_A"),
    "ih": ("i", "Fcl_MTH_I"),
    "ou": ("u", "Fcl_MTH_U"),
    "ee": ("e", "Fcl_MTH_E"),
    "oh": ("o", "Fcl_MTH_O"),
    "blink": ("blink", "Fcl_EYE_Close"),
    "blinkLeft": ("blink_l", "Fcl_EYE_Close_L"),
    "blinkRight": ("blink_r", "Fcl_EYE_Close_R"),
    "lookLeft": ("lookleft", "Fcl_EYE_Look_L"),
    "lookRight": ("lookright", "Fcl_EYE_Look_R"),
    "lookUp": ("lookup", "Fcl_EYE_Look_U"),
    "lookDown": ("lookdown", "Fcl_EYE_Look_D"),
}


def _texture_png(size: int = 256) -> bytes:
    """The head's paint (skin, eyes, brows, lips) baked into an equirectangular texture that
    matches the UVs of :func:`_head_uvs`."""
    v, u = np.meshgrid(
        (np.arange(size // 2) + 0.5) / (size // 2), (np.arange(size) + 0.5) / size, indexing="ij"
    )
    theta, phi = v * np.pi, (u * 2.0 - 1.0) * np.pi
    p = np.stack(
        [0.78 * np.sin(theta) * np.sin(phi), np.cos(theta), 0.86 * np.sin(theta) * np.cos(phi)],
        axis=-1,
    ).reshape(-1, 3)
    linear = _colors(p.astype(np.float32)).reshape(size // 2, size, 3)
    srgb = np.where(linear <= 0.0031308, linear * 12.92, 1.055 * linear ** (1 / 2.4) - 0.055)
    out = io.BytesIO()
    Image.fromarray((np.clip(srgb, 0, 1) * 255).astype(np.uint8)).save(out, "PNG")
    return out.getvalue()


def _head_uvs(lat: int, lon: int) -> F32:
    theta = np.linspace(0.0, 1.0, lat + 1)
    phi = np.linspace(0.0, 1.0, lon + 1)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([pp, tt], axis=-1).reshape(-1, 2).astype(np.float32)


@dataclass
class GltfWriter:
    """glTF JSON and one binary buffer, built up by the avatar functions."""

    gltf: dict[str, Any] = field(
        default_factory=lambda: {
            "asset": {"version": "2.0", "generator": "emomorph tests/browser/avatars.py"},
            "scene": 0,
            "scenes": [{"nodes": []}],
            "nodes": [],
            "meshes": [],
            "materials": [],
            "accessors": [],
            "bufferViews": [],
            "buffers": [],
        }
    )
    blob: bytearray = field(default_factory=bytearray)

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        entry: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            entry["target"] = target
        self.blob += data
        self.gltf["bufferViews"].append(entry)
        return len(self.gltf["bufferViews"]) - 1

    def accessor(self, array: npt.NDArray[Any], kind: str, target: int | None = None) -> int:
        data = np.ascontiguousarray(array)
        component = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint32): _UINT}.get(
            data.dtype, _USHORT
        )
        entry: dict[str, Any] = {
            "bufferView": self.view(data.tobytes(), target),
            "componentType": component,
            "count": int(data.shape[0]) if kind != "SCALAR" else int(data.size),
            "type": kind,
        }
        if kind == "VEC3" and component == _FLOAT:
            entry["min"] = [float(x) for x in data.min(axis=0)]
            entry["max"] = [float(x) for x in data.max(axis=0)]
        self.gltf["accessors"].append(entry)
        return len(self.gltf["accessors"]) - 1

    def material(self, name: str, color: tuple[float, float, float], texture: int | None) -> int:
        pbr: dict[str, Any] = {
            "baseColorFactor": [*color, 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": 0.6,
        }
        if texture is not None:
            pbr["baseColorTexture"] = {"index": texture}
        self.gltf["materials"].append({"name": name, "pbrMetallicRoughness": pbr})
        return len(self.gltf["materials"]) - 1

    def png_texture(self, png: bytes) -> int:
        self.gltf.setdefault("images", []).append(
            {"bufferView": self.view(png), "mimeType": "image/png"}
        )
        self.gltf.setdefault("samplers", []).append({"magFilter": 9729, "minFilter": 9987})
        self.gltf.setdefault("textures", []).append(
            {"source": len(self.gltf["images"]) - 1, "sampler": len(self.gltf["samplers"]) - 1}
        )
        return len(self.gltf["textures"]) - 1

    def mesh(
        self,
        name: str,
        positions: F32,
        indices: npt.NDArray[np.uint32],
        material: int,
        joints: npt.NDArray[np.int64],
        *,
        targets: dict[str, F32] | None = None,
        colors: F32 | None = None,
        uvs: F32 | None = None,
    ) -> int:
        """Adds a mesh skinned rigidly (one joint per vertex, weight 1) and its node; returns
        the mesh index."""
        attributes = {
            "POSITION": self.accessor(positions, "VEC3", _ARRAY_BUFFER),
            "NORMAL": self.accessor(_normals(positions, indices), "VEC3", _ARRAY_BUFFER),
            "JOINTS_0": self.accessor(
                np.stack([joints, *([np.zeros_like(joints)] * 3)], axis=1).astype(np.uint16),
                "VEC4",
                _ARRAY_BUFFER,
            ),
            "WEIGHTS_0": self.accessor(
                np.tile(np.array([1, 0, 0, 0], np.float32), (len(positions), 1)),
                "VEC4",
                _ARRAY_BUFFER,
            ),
        }
        if colors is not None:
            attributes["COLOR_0"] = self.accessor(colors, "VEC3", _ARRAY_BUFFER)
        if uvs is not None:
            attributes["TEXCOORD_0"] = self.accessor(uvs, "VEC2", _ARRAY_BUFFER)
        primitive: dict[str, Any] = {
            "attributes": attributes,
            "indices": self.accessor(indices.reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER),
            "material": material,
        }
        mesh: dict[str, Any] = {"name": name, "primitives": [primitive]}
        if targets:
            primitive["targets"] = [
                {"POSITION": self.accessor(d, "VEC3", _ARRAY_BUFFER)} for d in targets.values()
            ]
            mesh["weights"] = [0.0] * len(targets)
            mesh["extras"] = {"targetNames": list(targets)}
        self.gltf["meshes"].append(mesh)
        self.gltf["nodes"].append({"name": name, "mesh": len(self.gltf["meshes"]) - 1, "skin": 0})
        self.gltf["scenes"][0]["nodes"].append(len(self.gltf["nodes"]) - 1)
        return len(self.gltf["meshes"]) - 1


def write_glb(gltf: dict[str, Any], blob: bytes) -> bytes:
    """A GLB file: header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    body = bytearray(blob)
    while len(body) % 4:
        body.append(0)
    gltf = {**gltf, "buffers": [{"byteLength": len(body)}]}
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(body)
    return b"".join(
        [
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<I4s", len(text), b"JSON"),
            text,
            struct.pack("<I4s", len(body), b"BIN\x00"),
            bytes(body),
        ]
    )


def humanoid(
    style: Style,
    vrm: VrmVersion = None,
    *,
    textured: bool = False,
    grid: tuple[int, int] = HEAD_GRID,
) -> bytes:
    """A full-body avatar of ``style`` as GLB bytes (a ``.vrm`` when ``vrm`` is given);
    ``grid`` (latitude, longitude steps of the head) sets its size: (120, 160) makes ~10 MB."""
    w = GltfWriter()
    names = [getattr(bone, style) for bone in SKELETON]
    roles = [bone.role for bone in SKELETON]
    for bone, name in zip(SKELETON, names, strict=True):
        w.gltf["nodes"].append({"name": name, "translation": list(bone.offset)})
    for i, bone in enumerate(SKELETON):
        if bone.parent is None:
            w.gltf["scenes"][0]["nodes"].append(i)
        else:
            w.gltf["nodes"][roles.index(bone.parent)].setdefault("children", []).append(i)
    # Bind pose = the nodes' rest transforms (translations only), so each inverse bind matrix
    # is a translation by minus the joint's world position (column-major).
    inverse = np.tile(np.eye(4, dtype=np.float32), (len(SKELETON), 1, 1))
    for i, bone in enumerate(SKELETON):
        inverse[i, 3, :3] = -_world(bone.role)
    w.gltf["skins"] = [
        {
            "joints": list(range(len(SKELETON))),
            "skeleton": 0,
            "inverseBindMatrices": w.accessor(inverse.reshape(len(SKELETON), 16), "MAT4"),
        }
    ]

    sphere, faces = _sphere(*grid)
    head_at = _world("head") + np.array([0.0, HEAD_ABOVE_BONE, 0.0])
    head_positions = (sphere * HEAD_SCALE + head_at).astype(np.float32)
    targets = {
        name: (delta * HEAD_SCALE).astype(np.float32)
        for name, delta in head_targets(style, sphere).items()
    }
    texture = w.png_texture(_texture_png()) if textured else None
    skin = w.material("Skin", (1.0, 1.0, 1.0), texture)
    head_mesh = w.mesh(
        "Wolf3D_Head" if style == "rpm" else "Face",
        head_positions,
        faces,
        skin,
        np.full(len(sphere), roles.index("head")),
        targets=targets,
        colors=None if textured else _colors(sphere),
        uvs=_head_uvs(*grid) if textured else None,
    )
    cloth = w.material("Outfit", (0.18, 0.32, 0.55) if style == "rpm" else (0.55, 0.2, 0.3), None)
    positions, triangles, owner = _torso()
    limb_positions, limb_triangles, limb_owner = _limbs()
    w.mesh(
        "Wolf3D_Body" if style == "rpm" else "Body",
        np.concatenate([positions, limb_positions]),
        np.concatenate([triangles, limb_triangles + len(positions)]),
        cloth,
        np.concatenate([owner, limb_owner]),
    )
    if vrm == "1":
        _vrm1(w, names, roles, head_mesh, targets)
    elif vrm == "0":
        _vrm0(w, roles, head_mesh, targets)
    return write_glb(w.gltf, bytes(w.blob))


def _mtoon1(w: GltfWriter) -> None:
    """VRM 1.0 materials as MToon (VRMC_materials_mtoon) with a warm shade colour."""
    for material in w.gltf["materials"]:
        base = material["pbrMetallicRoughness"]["baseColorFactor"]
        material["extensions"] = {
            "KHR_materials_unlit": {},
            "VRMC_materials_mtoon": {
                "specVersion": "1.0",
                "shadeColorFactor": [base[0] * 0.72, base[1] * 0.6, base[2] * 0.62],
                "shadingShiftFactor": -0.1,
                "shadingToonyFactor": 0.85,
                "giEqualizationFactor": 0.9,
                "outlineWidthMode": "none",
            },
        }
    w.gltf["extensionsUsed"] = [
        "KHR_materials_unlit",
        "VRMC_materials_mtoon",
        "VRMC_vrm",
        "VRMC_springBone",
    ]


def _vrm1(
    w: GltfWriter, names: list[str], roles: list[str], head_mesh: int, targets: dict[str, F32]
) -> None:
    """VRMC_vrm 1.0 (humanoid, expressions by preset with override rules, bone lookAt) and
    VRMC_springBone (the ponytail), after the VRM 1.0 specification."""
    head_node = len(SKELETON)  # the Face node comes right after the bones
    order = list(targets)
    preset: dict[str, Any] = {}
    for name, (_, shape) in VRM_PRESETS.items():
        entry: dict[str, Any] = {
            "morphTargetBinds": [{"node": head_node, "index": order.index(shape), "weight": 1.0}],
            "isBinary": name.startswith("blink"),
            "overrideBlink": "none",
            "overrideLookAt": "none",
            "overrideMouth": "none",
        }
        # The emotion presets hold the eyes' own shape: VRoid's defaults block blinking under
        # happy/angry/sad/surprised and blend the mouth visemes under them.
        if name in ("happy", "angry", "sad", "surprised", "relaxed"):
            entry["overrideBlink"] = "block"
            entry["overrideMouth"] = "blend"
        preset[name] = entry
    w.gltf["extensions"] = {
        "VRMC_vrm": {
            "specVersion": "1.0",
            "meta": {
                "name": "emomorph test avatar (VRoid style, VRM 1.0)",
                "version": "1",
                "authors": ["emomorph"],
                "licenseUrl": "https://vrm.dev/licenses/1.0/",
                "avatarPermission": "everyone",
                "commercialUsage": "corporation",
                "allowRedistribution": True,
                "modification": "allowModificationRedistribution",
                "creditNotation": "unnecessary",
            },
            "humanoid": {
                "humanBones": {
                    role: {"node": roles.index(role)}
                    for role in roles
                    if not role.startswith("hair")
                }
            },
            "expressions": {"preset": preset},
            "lookAt": {
                "type": "bone",
                "offsetFromHeadBone": [0.0, 0.105, 0.075],
                "rangeMapHorizontalInner": {"inputMaxValue": 90, "outputScale": 25},
                "rangeMapHorizontalOuter": {"inputMaxValue": 90, "outputScale": 25},
                "rangeMapVerticalDown": {"inputMaxValue": 90, "outputScale": 20},
                "rangeMapVerticalUp": {"inputMaxValue": 90, "outputScale": 20},
            },
        },
        "VRMC_springBone": {
            "specVersion": "1.0",
            "springs": [
                {
                    "name": "ponytail",
                    "joints": [
                        {
                            "node": roles.index(role),
                            "hitRadius": 0.02,
                            "stiffness": 0.6,
                            "gravityPower": 0.4,
                            "gravityDir": [0.0, -1.0, 0.0],
                            "dragForce": 0.4,
                        }
                        for role in ("hair0", "hair1", "hair2")
                    ],
                }
            ],
        },
    }
    del names, head_mesh  # node indices address the face; kept in the signature for symmetry
    _mtoon1(w)


def _vrm0(w: GltfWriter, roles: list[str], head_mesh: int, targets: dict[str, F32]) -> None:
    """The VRM 0.x extension (humanoid, blendShapeMaster, firstPerson lookAt by bone,
    secondaryAnimation, MToon material properties). VRM 0.x files face -Z, so the whole avatar
    is turned half a circle about +Y first."""
    _turn_around(w)
    order = list(targets)
    groups = [
        {
            "name": v0.capitalize(),
            "presetName": v0,
            "binds": [{"mesh": head_mesh, "index": order.index(shape), "weight": 100}],
            "materialValues": [],
            "isBinary": name.startswith("blink"),
        }
        for name, (v0, shape) in VRM_PRESETS.items()
    ]
    curve = {"curve": [0, 0, 0, 1, 1, 1, 1, 0], "xRange": 90, "yRange": 20}
    w.gltf["extensions"] = {
        "VRM": {
            "exporterVersion": "emomorph-tests",
            "specVersion": "0.0",
            "meta": {
                "title": "emomorph test avatar (VRoid style, VRM 0.x)",
                "version": "1",
                "author": "emomorph",
                "allowedUserName": "Everyone",
                "violentUssageName": "Allow",
                "sexualUssageName": "Allow",
                "commercialUssageName": "Allow",
                "licenseName": "CC0",
            },
            "humanoid": {
                "humanBones": [
                    {"bone": role, "node": roles.index(role), "useDefaultValues": True}
                    for role in roles
                    if not role.startswith("hair")
                ]
            },
            "blendShapeMaster": {"blendShapeGroups": groups},
            "firstPerson": {
                "firstPersonBone": roles.index("head"),
                "firstPersonBoneOffset": {"x": 0, "y": 0.105, "z": -0.075},
                "lookAtTypeName": "Bone",
                "lookAtHorizontalInner": curve,
                "lookAtHorizontalOuter": curve,
                "lookAtVerticalDown": curve,
                "lookAtVerticalUp": curve,
            },
            "secondaryAnimation": {
                "boneGroups": [
                    {
                        "comment": "ponytail",
                        "stiffiness": 0.6,
                        "gravityPower": 0.4,
                        "gravityDir": {"x": 0, "y": -1, "z": 0},
                        "dragForce": 0.4,
                        "center": -1,
                        "hitRadius": 0.02,
                        "bones": [roles.index("hair0")],
                        "colliderGroups": [],
                    }
                ],
                "colliderGroups": [],
            },
            "materialProperties": [
                {
                    "name": material["name"],
                    "shader": "VRM/MToon",
                    "renderQueue": 2000,
                    "floatProperties": {"_ShadeShift": -0.1, "_ShadeToony": 0.85},
                    "vectorProperties": {
                        "_Color": material["pbrMetallicRoughness"]["baseColorFactor"],
                        "_ShadeColor": [
                            *(
                                0.65 * c
                                for c in material["pbrMetallicRoughness"]["baseColorFactor"][:3]
                            ),
                            1.0,
                        ],
                    },
                    "textureProperties": (
                        {"_MainTex": material["pbrMetallicRoughness"]["baseColorTexture"]["index"]}
                        if "baseColorTexture" in material["pbrMetallicRoughness"]
                        else {}
                    ),
                    "keywordMap": {},
                    "tagMap": {"RenderType": "Opaque"},
                }
                for material in w.gltf["materials"]
            ],
        }
    }
    w.gltf["extensionsUsed"] = ["VRM"]


def _turn_around(w: GltfWriter) -> None:
    """Rotates the avatar half a circle about +Y in its data (x -> -x, z -> -z): node
    translations, vertex positions and normals, morph deltas and inverse bind matrices."""
    for node in w.gltf["nodes"]:
        if "translation" in node:
            x, y, z = node["translation"]
            node["translation"] = [-x, y, -z]
    flip = np.array([-1.0, 1.0, -1.0], dtype=np.float32)
    vec3_views: set[int] = set()
    for mesh in w.gltf["meshes"]:
        for primitive in mesh["primitives"]:
            for key in ("POSITION", "NORMAL"):
                vec3_views.add(primitive["attributes"][key])
            for target in primitive.get("targets", []):
                vec3_views.add(target["POSITION"])
    for index in vec3_views:
        accessor = w.gltf["accessors"][index]
        view = w.gltf["bufferViews"][accessor["bufferView"]]
        start, length = view["byteOffset"], view["byteLength"]
        data = np.frombuffer(bytes(w.blob[start : start + length]), np.float32).reshape(-1, 3)
        turned = (data * flip).astype(np.float32)
        w.blob[start : start + length] = turned.tobytes()
        accessor["min"] = [float(v) for v in turned.min(axis=0)]
        accessor["max"] = [float(v) for v in turned.max(axis=0)]
    matrices = w.gltf["accessors"][w.gltf["skins"][0]["inverseBindMatrices"]]
    view = w.gltf["bufferViews"][matrices["bufferView"]]
    start, length = view["byteOffset"], view["byteLength"]
    data = np.frombuffer(bytes(w.blob[start : start + length]), np.float32).reshape(-1, 16).copy()
    data[:, 12] *= -1.0  # column-major: elements 12..14 are the translation
    data[:, 14] *= -1.0
    w.blob[start : start + length] = data.tobytes()
