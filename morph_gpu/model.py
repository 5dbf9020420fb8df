"""In-memory morph-target models: what the glTF reader returns and the renderer draws.

Every array is ``float32`` (indices ``uint32``) and already in world space: the reader bakes node
transforms in, so blend and render never need a scene graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
U32 = npt.NDArray[np.uint32]


@dataclass(frozen=True)
class Material:
    """A metallic-roughness material (glTF 2.0 section 3.9.2), colours in linear RGB."""

    name: str
    base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    roughness: float = 0.6
    metallic: float = 0.0
    double_sided: bool = False


@dataclass(frozen=True)
class Primitive:
    """One triangle list with its morph targets.

    Attributes:
        positions: (N, 3) vertex positions, metres.
        normals: (N, 3) unit normals.
        indices: (M, 3) triangle vertex indices.
        target_positions: (T, N, 3) position deltas, target minus neutral.
        target_normals: (T, N, 3) normal deltas, target minus neutral.
        colors: (N, 3) linear vertex colours multiplied into the base colour, or ``None``.
        material: how the primitive is shaded.
    """

    positions: F32
    normals: F32
    indices: U32
    target_positions: F32
    target_normals: F32
    colors: F32 | None = None
    material: Material = field(default_factory=lambda: Material("default"))

    @property
    def vertex_count(self) -> int:
        """Number of vertices N."""
        return int(self.positions.shape[0])

    @property
    def target_count(self) -> int:
        """Number of morph targets T."""
        return int(self.target_positions.shape[0])


@dataclass(frozen=True)
class MorphMesh:
    """A glTF mesh: primitives sharing one list of morph targets (glTF 2.0 section 3.7.2.2)."""

    name: str
    target_names: tuple[str, ...]
    primitives: tuple[Primitive, ...]


@dataclass(frozen=True)
class MorphModel:
    """A whole asset: every mesh with morph targets, in world space."""

    meshes: tuple[MorphMesh, ...]

    @property
    def target_names(self) -> tuple[str, ...]:
        """Union of the meshes' target names, in order of first appearance."""
        seen: dict[str, None] = {}
        for mesh in self.meshes:
            for name in mesh.target_names:
                seen.setdefault(name, None)
        return tuple(seen)

    @property
    def vertex_count(self) -> int:
        """Total vertices over all primitives."""
        return sum(p.vertex_count for m in self.meshes for p in m.primitives)

    def bounds(self) -> tuple[F32, F32]:
        """Axis-aligned (min, max) corners of the neutral geometry."""
        pts = np.concatenate([p.positions for m in self.meshes for p in m.primitives])
        return pts.min(axis=0), pts.max(axis=0)
