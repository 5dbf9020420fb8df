"""Faces with morph targets: glTF in and out, the default face, numpy blend, moderngl renderer.

Public API:
    default_face_glb(): the default face as ``.glb`` bytes (built once per machine, cached).
    default_face(): the same face as a :class:`MorphModel`.
    read_glb_or_gltf(data), load(path): read an avatar's morph targets.
    to_glb(model): write a model.
    blend_positions, blend_normals, sanitize_weights: the numpy reference blend.
    Renderer, Camera, create_context (in :mod:`morph_gpu.render`, imports moderngl lazily).
"""

from __future__ import annotations

from morph_gpu.blend import blend_normals, blend_positions, sanitize_weights
from morph_gpu.errors import GltfError, MorphError, RenderError, RenderUnavailable, WeightError
from morph_gpu.face import TARGET_NAMES, default_face, default_face_glb
from morph_gpu.gltf import load, read_glb_or_gltf, to_glb
from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive

__all__ = [
    "TARGET_NAMES",
    "GltfError",
    "Material",
    "MorphError",
    "MorphMesh",
    "MorphModel",
    "Primitive",
    "RenderError",
    "RenderUnavailable",
    "WeightError",
    "blend_normals",
    "blend_positions",
    "default_face",
    "default_face_glb",
    "load",
    "read_glb_or_gltf",
    "sanitize_weights",
    "to_glb",
]
