"""glTF 2.0 in and out for morph-target meshes.

Writing goes through pygltflib; the writer fills accessor ``min``/``max`` itself (glTF 2.0 section
3.6.2.5 requires them on POSITION accessors, morph targets included, and pygltflib leaves them
empty). Reading is our own strict parser over plain JSON, so untrusted files meet named size
limits and every failure is one :class:`~morph_gpu.errors.GltfError`:

- ``.glb`` (binary container, section 4.4) and ``.gltf`` (JSON with ``data:`` URIs or files beside
  it);
- every mesh instanced by the default scene's node tree, node transforms (TRS or matrix) baked in;
- morph targets on several meshes and primitives, sparse accessors (section 3.6.2.3), normalized
  integer attributes;
- target names from ``mesh.extras.targetNames`` (the three.js convention), else ``target{i}``.

Not read: skins, animations, textures, cameras; primitives that are not triangles, strips or fans.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from morph_gpu.errors import GltfError
from morph_gpu.model import F32, Material, MorphMesh, MorphModel, Primitive

#: Security limits for untrusted assets.
MAX_FILE_BYTES = 512 * 1024 * 1024
MAX_ACCESSOR_ELEMENTS = 16_000_000
MAX_TOTAL_VERTICES = 8_000_000
MAX_TARGETS = 512
MAX_NODES = 100_000
MAX_NODE_DEPTH = 128
MAX_JSON_BYTES = 64 * 1024 * 1024

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_COMPONENT = {
    5120: (np.int8, 127.0),
    5121: (np.uint8, 255.0),
    5122: (np.int16, 32767.0),
    5123: (np.uint16, 65535.0),
    5125: (np.uint32, 4294967295.0),
    5126: (np.float32, 1.0),
}
_TYPE_SIZE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: Required extensions whose absence of support does not change geometry we read: quantized
#: attributes are plain normalized accessors; material and texture extensions only change looks.
_UNDERSTOOD_REQUIRED = frozenset(
    {
        "KHR_mesh_quantization",
        "KHR_materials_unlit",
        "KHR_texture_transform",
        "KHR_materials_emissive_strength",
        "KHR_texture_basisu",
    }
)
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963


# --- writing --------------------------------------------------------------------------------------
def to_glb(model: MorphModel) -> bytes:
    """Serialise a model as a binary glTF (one buffer, one node per mesh).

    Targets are written as POSITION and NORMAL deltas, names in ``mesh.extras.targetNames``;
    vertex colours as COLOR_0. Every accessor carries ``min`` and ``max``.

    Returns:
        The ``.glb`` bytes.
    """
    import pygltflib as g

    blob = bytearray()
    views: list[Any] = []
    accessors: list[Any] = []

    def add(array: npt.NDArray[Any], kind: str, component: int, target: int | None) -> int:
        data = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        views.append(
            g.BufferView(buffer=0, byteOffset=len(blob), byteLength=data.nbytes, target=target)
        )
        blob.extend(data.tobytes())
        flat = data.reshape(data.shape[0], -1)
        is_float = component == 5126
        lo = [float(v) if is_float else int(v) for v in flat.min(axis=0)]
        hi = [float(v) if is_float else int(v) for v in flat.max(axis=0)]
        accessors.append(
            g.Accessor(
                bufferView=len(views) - 1,
                componentType=component,
                count=int(data.shape[0]),
                type=kind,
                min=lo,
                max=hi,
            )
        )
        return len(accessors) - 1

    def add_target(deltas: npt.NDArray[np.float32]) -> int:
        """A morph-target accessor, sparse when most vertices do not move (section 3.6.2.3)."""
        moving = np.flatnonzero(np.any(deltas != 0.0, axis=1))
        if moving.size == 0:
            # No bufferView: the accessor reads as zeros (section 3.6.2.1), no bytes stored
            # (a target that moves one primitive leaves the others' still).
            accessors.append(
                g.Accessor(
                    componentType=5126,
                    count=int(deltas.shape[0]),
                    type="VEC3",
                    byteOffset=None,
                    min=[0.0, 0.0, 0.0],
                    max=[0.0, 0.0, 0.0],
                )
            )
            return len(accessors) - 1
        if moving.size >= 0.6 * deltas.shape[0]:
            return add(deltas, "VEC3", 5126, _ARRAY_BUFFER)
        small = deltas.shape[0] <= 65536
        idx = moving.astype(np.uint16 if small else np.uint32)
        values = np.ascontiguousarray(deltas[moving], dtype=np.float32)
        views_at = []
        for data in (idx, values):
            while len(blob) % 4:
                blob.append(0)
            views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=data.nbytes))
            blob.extend(data.tobytes())
            views_at.append(len(views) - 1)
        lo = [float(v) for v in deltas.min(axis=0)]
        hi = [float(v) for v in deltas.max(axis=0)]
        sparse = g.Sparse(
            count=int(moving.size),
            indices=g.AccessorSparseIndices(
                bufferView=views_at[0], componentType=5123 if small else 5125
            ),
            values=g.AccessorSparseValues(bufferView=views_at[1]),
        )
        accessors.append(
            g.Accessor(
                componentType=5126,
                count=int(deltas.shape[0]),
                type="VEC3",
                byteOffset=None,
                min=lo,
                max=hi,
                sparse=sparse,
            )
        )
        return len(accessors) - 1

    materials: list[Any] = []
    material_index: dict[Material, int] = {}
    meshes = []
    for mesh in model.meshes:
        prims = []
        for prim in mesh.primitives:
            mat = prim.material
            if mat not in material_index:
                material_index[mat] = len(materials)
                materials.append(
                    g.Material(
                        name=mat.name,
                        doubleSided=mat.double_sided,
                        pbrMetallicRoughness=g.PbrMetallicRoughness(
                            baseColorFactor=list(mat.base_color),
                            metallicFactor=mat.metallic,
                            roughnessFactor=mat.roughness,
                        ),
                    )
                )
            attrs = g.Attributes(
                POSITION=add(prim.positions.astype(np.float32), "VEC3", 5126, _ARRAY_BUFFER),
                NORMAL=add(prim.normals.astype(np.float32), "VEC3", 5126, _ARRAY_BUFFER),
            )
            if prim.colors is not None:
                attrs.COLOR_0 = add(prim.colors.astype(np.float32), "VEC3", 5126, _ARRAY_BUFFER)
            targets = [
                {
                    "POSITION": add_target(tp.astype(np.float32)),
                    "NORMAL": add_target(tn.astype(np.float32)),
                }
                for tp, tn in zip(prim.target_positions, prim.target_normals, strict=True)
            ]
            indices = add(
                prim.indices.astype(np.uint32).reshape(-1), "SCALAR", 5125, _ELEMENT_ARRAY_BUFFER
            )
            prims.append(
                g.Primitive(
                    attributes=attrs,
                    indices=indices,
                    mode=4,
                    material=material_index[mat],
                    targets=targets or None,
                )
            )
        weights = [0.0] * len(mesh.target_names) if mesh.target_names else None
        meshes.append(
            g.Mesh(
                name=mesh.name,
                primitives=prims,
                weights=weights,
                extras={"targetNames": list(mesh.target_names)},
            )
        )
    while len(blob) % 4:
        blob.append(0)
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="emomorph morph_gpu"),
        scene=0,
        scenes=[g.Scene(nodes=list(range(len(meshes))))],
        nodes=[g.Node(mesh=i, name=m.name) for i, m in enumerate(model.meshes)],
        meshes=meshes,
        materials=materials,
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
    )
    gltf.set_binary_blob(bytes(blob))
    return bytes(b"".join(gltf.save_to_bytes()))


# --- reading --------------------------------------------------------------------------------------
def read_glb_or_gltf(data: bytes, *, base_dir: Path | None = None) -> MorphModel:
    """Parse a ``.glb`` or ``.gltf`` asset from bytes.

    Args:
        data: the file's bytes; binary when it starts with ``glTF``, JSON otherwise.
        base_dir: folder for a ``.gltf``'s external buffers; ``None`` allows only ``data:`` URIs.

    Returns:
        Every mesh of the default scene in world space.

    Raises:
        GltfError: malformed, truncated, over a limit, inconsistent, non-finite positions, or no
            morph targets anywhere.
    """
    if len(data) > MAX_FILE_BYTES:
        raise GltfError(f"file of {len(data)} bytes exceeds MAX_FILE_BYTES={MAX_FILE_BYTES}")
    try:
        doc, binary = _container(data)
        return _Reader(doc, binary, base_dir).model()
    except GltfError:
        raise
    except (
        KeyError,
        TypeError,
        ValueError,
        IndexError,
        AttributeError,
        OverflowError,
        struct.error,
        binascii.Error,
        RecursionError,
        MemoryError,
    ) as exc:
        raise GltfError(f"malformed glTF: {type(exc).__name__}: {exc}") from exc


def load(path: str | Path) -> MorphModel:
    """Read a ``.glb`` or ``.gltf`` file (external buffers resolved beside it).

    Raises:
        GltfError: as :func:`read_glb_or_gltf`, or the file cannot be read.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise GltfError(f"{p}: {size} bytes exceeds MAX_FILE_BYTES={MAX_FILE_BYTES}")
        data = p.read_bytes()
    except OSError as exc:
        raise GltfError(f"cannot read {p}: {exc}") from exc
    return read_glb_or_gltf(data, base_dir=p.parent)


def _container(data: bytes) -> tuple[dict[str, Any], bytes | None]:
    if data[:4] == b"glTF":
        if len(data) < 12:
            raise GltfError("truncated GLB header")
        magic, version, length = struct.unpack_from("<III", data, 0)
        if magic != _GLB_MAGIC or version != 2:
            raise GltfError(f"GLB version {version} is not 2")
        if length > len(data):
            raise GltfError(f"truncated GLB: header says {length} bytes, file has {len(data)}")
        offset, chunks = 12, []
        while offset + 8 <= length:
            chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
            start = offset + 8
            if start + chunk_len > length:
                raise GltfError("truncated GLB chunk")
            chunks.append((chunk_type, data[start : start + chunk_len]))
            offset = start + chunk_len + (-chunk_len % 4)
        if not chunks or chunks[0][0] != _CHUNK_JSON:
            raise GltfError("GLB does not start with a JSON chunk")
        binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == _CHUNK_BIN else None
        return _json(chunks[0][1]), binary
    return _json(data), None


def _json(raw: bytes) -> dict[str, Any]:
    if len(raw) > MAX_JSON_BYTES:
        raise GltfError(f"JSON of {len(raw)} bytes exceeds MAX_JSON_BYTES={MAX_JSON_BYTES}")
    try:
        doc = json.loads(raw.decode("utf-8").rstrip(" \x00"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GltfError(f"not glTF JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise GltfError("glTF JSON is not an object")
    version = str(_obj(doc.get("asset"), "asset").get("version", ""))
    if not version.startswith("2."):
        raise GltfError(f"glTF version {version!r} is not 2.x")
    required = doc.get("extensionsRequired", [])
    if not isinstance(required, list):
        raise GltfError("extensionsRequired must be a list")
    unsupported = [str(e) for e in required if e not in _UNDERSTOOD_REQUIRED]
    if unsupported:
        # Compressed geometry (Draco, meshopt) cannot be read without its decoder.
        raise GltfError(f"the asset requires unsupported extensions: {', '.join(unsupported)}")
    return doc


def _obj(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise GltfError(f"{where} must be an object")
    return value


def _int(value: Any, where: str, lo: int = 0, hi: int = 2**53) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise GltfError(f"{where} must be an integer in {lo}..{hi}, got {value!r}")
    return value


def _item(doc: dict[str, Any], kind: str, index: Any) -> dict[str, Any]:
    items = doc.get(kind)
    if not isinstance(items, list):
        raise GltfError(f"{kind} is missing")
    i = _int(index, f"{kind} index", 0, len(items) - 1) if items else -1
    if i < 0:
        raise GltfError(f"{kind} is empty")
    return _obj(items[i], f"{kind}[{i}]")


class _Reader:
    def __init__(self, doc: dict[str, Any], binary: bytes | None, base_dir: Path | None) -> None:
        self.doc = doc
        self.binary = binary
        self.base_dir = base_dir
        self._buffers: dict[int, bytes] = {}
        self._vertices = 0

    # buffers and accessors
    def buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buf = _item(self.doc, "buffers", index)
        length = _int(buf.get("byteLength"), "buffer.byteLength", 1, MAX_FILE_BYTES)
        uri = buf.get("uri")
        if uri is None:
            if self.binary is None or index != 0:
                raise GltfError(f"buffer {index} has no uri and there is no GLB binary chunk")
            data = self.binary
        elif not isinstance(uri, str):
            raise GltfError("buffer.uri must be a string")
        elif uri.startswith("data:"):
            _, _, payload = uri.partition(",")
            data = base64.b64decode(payload, validate=True)
        else:
            data = self._external(uri)
        if len(data) < length:
            raise GltfError(f"buffer {index} has {len(data)} bytes, byteLength says {length}")
        self._buffers[index] = data
        return data

    def _external(self, uri: str) -> bytes:
        if self.base_dir is None:
            raise GltfError(f"external buffer {uri!r} needs a file path (use load())")
        base = self.base_dir.resolve()
        path = (base / uri).resolve()
        if base not in path.parents:
            raise GltfError(f"buffer uri {uri!r} points outside the asset's folder")
        try:
            if path.stat().st_size > MAX_FILE_BYTES:
                raise GltfError(f"buffer {uri!r} exceeds MAX_FILE_BYTES")
            return path.read_bytes()
        except OSError as exc:
            raise GltfError(f"cannot read buffer {uri!r}: {exc}") from exc

    def _view_bytes(
        self, view_index: Any, offset: int, count: int, elem_bytes: int, comp_bytes: int
    ) -> tuple[bytes, int, int]:
        view = _item(self.doc, "bufferViews", view_index)
        data = self.buffer(_int(view.get("buffer"), "bufferView.buffer"))
        v_off = _int(view.get("byteOffset", 0), "bufferView.byteOffset")
        v_len = _int(view.get("byteLength"), "bufferView.byteLength", 1)
        stride = _int(view.get("byteStride", elem_bytes), "bufferView.byteStride", 1, 252)
        stride = max(stride, elem_bytes)
        if v_off + v_len > len(data):
            raise GltfError("bufferView runs past the end of its buffer")
        need = offset + (count - 1) * stride + elem_bytes if count else 0
        if need > v_len:
            raise GltfError(f"accessor needs {need} bytes, its bufferView has {v_len}")
        if (v_off + offset) % comp_bytes:
            raise GltfError("accessor is not aligned to its component size")
        return data, v_off + offset, stride

    def accessor(self, index: Any, *, expect: tuple[str, ...] | None = None) -> npt.NDArray[Any]:
        acc = _item(self.doc, "accessors", index)
        kind = acc.get("type")
        if kind not in _TYPE_SIZE or (expect and kind not in expect):
            raise GltfError(f"accessor type {kind!r} not allowed here (expected {expect})")
        component = acc.get("componentType")
        if component not in _COMPONENT:
            raise GltfError(f"accessor componentType {component!r} unknown")
        dtype, scale = _COMPONENT[component]
        width = _TYPE_SIZE[kind]
        count = _int(acc.get("count"), "accessor.count", 1, MAX_ACCESSOR_ELEMENTS)
        if count * width > MAX_ACCESSOR_ELEMENTS:
            raise GltfError(f"accessor of {count} x {width} exceeds MAX_ACCESSOR_ELEMENTS")
        comp_bytes = np.dtype(dtype).itemsize
        elem_bytes = comp_bytes * width
        if "bufferView" in acc:
            offset = _int(acc.get("byteOffset", 0), "accessor.byteOffset")
            data, start, stride = self._view_bytes(
                acc["bufferView"], offset, count, elem_bytes, comp_bytes
            )
            raw = np.ndarray(
                (count, width),
                dtype=np.dtype(dtype).newbyteorder("<"),
                buffer=data,
                offset=start,
                strides=(stride, comp_bytes),
            )
            out = raw.astype(np.float64 if component != 5125 else np.int64)
        else:
            out = np.zeros((count, width), dtype=np.float64)
        if acc.get("normalized") and component != 5126:
            out = np.maximum(out / scale, -1.0)
        if "sparse" in acc:
            out = self._sparse(
                _obj(acc["sparse"], "accessor.sparse"),
                out,
                dtype,
                scale,
                bool(acc.get("normalized")),
            )
        return out

    def _sparse(
        self,
        sparse: dict[str, Any],
        out: npt.NDArray[Any],
        dtype: Any,
        scale: float,
        normalized: bool,
    ) -> npt.NDArray[Any]:
        count = _int(sparse.get("count"), "sparse.count", 1, out.shape[0])
        idx_info = _obj(sparse.get("indices"), "sparse.indices")
        idx_comp = idx_info.get("componentType")
        if idx_comp not in (5121, 5123, 5125):
            raise GltfError("sparse.indices.componentType must be an unsigned integer type")
        idx_dtype = _COMPONENT[idx_comp][0]
        isz = np.dtype(idx_dtype).itemsize
        data, start, _ = self._view_bytes(
            idx_info.get("bufferView"),
            _int(idx_info.get("byteOffset", 0), "byteOffset"),
            count,
            isz,
            isz,
        )
        indices = np.frombuffer(
            data, dtype=np.dtype(idx_dtype).newbyteorder("<"), count=count, offset=start
        ).astype(np.int64)
        if indices.size and (indices.max() >= out.shape[0]):
            raise GltfError("sparse index out of range")
        val_info = _obj(sparse.get("values"), "sparse.values")
        width = out.shape[1]
        csz = np.dtype(dtype).itemsize
        data, start, _ = self._view_bytes(
            val_info.get("bufferView"),
            _int(val_info.get("byteOffset", 0), "byteOffset"),
            count,
            csz * width,
            csz,
        )
        values = (
            np.frombuffer(
                data, dtype=np.dtype(dtype).newbyteorder("<"), count=count * width, offset=start
            )
            .reshape(count, width)
            .astype(np.float64)
        )
        if normalized and scale != 1.0:
            values = np.maximum(values / scale, -1.0)
        out = out.astype(np.float64, copy=True)
        out[indices] = values
        return out

    # scene
    def model(self) -> MorphModel:
        nodes = self.doc.get("nodes", [])
        if not isinstance(nodes, list) or len(nodes) > MAX_NODES:
            raise GltfError(f"nodes must be a list of at most MAX_NODES={MAX_NODES}")
        roots = self._roots(nodes)
        meshes: list[MorphMesh] = []
        stack = [(r, np.eye(4), 0) for r in reversed(roots)]
        visits = 0
        while stack:
            index, parent, depth = stack.pop()
            visits += 1
            if depth > MAX_NODE_DEPTH or visits > MAX_NODES:
                raise GltfError(f"node graph deeper than {MAX_NODE_DEPTH} or cyclic")
            node = _item(self.doc, "nodes", index)
            world = parent @ _node_matrix(node)
            if "mesh" in node:
                meshes.append(self.mesh(node["mesh"], world))
            children = node.get("children", [])
            if not isinstance(children, list):
                raise GltfError("node.children must be a list")
            stack.extend((c, world, depth + 1) for c in reversed(children))
        if not any(m.target_names for m in meshes):
            raise GltfError("the asset has no morph targets (no mesh primitive has targets)")
        return MorphModel(tuple(meshes))

    def _roots(self, nodes: list[Any]) -> list[int]:
        scenes = self.doc.get("scenes")
        if isinstance(scenes, list) and scenes:
            scene = _item(self.doc, "scenes", self.doc.get("scene", 0))
            roots = scene.get("nodes", [])
            if not isinstance(roots, list):
                raise GltfError("scene.nodes must be a list")
            return [_int(r, "scene node", 0, len(nodes) - 1) for r in roots]
        children = {
            c
            for n in nodes
            if isinstance(n, dict)
            for c in n.get("children", [])
            if isinstance(c, int)
        }
        return [i for i in range(len(nodes)) if i not in children]

    def mesh(self, index: Any, world: npt.NDArray[np.float64]) -> MorphMesh:
        mesh = _item(self.doc, "meshes", index)
        prims_json = mesh.get("primitives")
        if not isinstance(prims_json, list) or not prims_json:
            raise GltfError("mesh.primitives must be a non-empty list")
        counts = set()
        prims = []
        for p in prims_json:
            prim = self.primitive(_obj(p, "primitive"), world)
            if prim is not None:
                counts.add(prim.target_count)
                prims.append(prim)
        if len(counts) > 1:
            raise GltfError(f"primitives of mesh {index} have different target counts {counts}")
        count = counts.pop() if counts else 0
        extras = mesh.get("extras")
        names_json = extras.get("targetNames") if isinstance(extras, dict) else None
        if (
            isinstance(names_json, list)
            and len(names_json) == count
            and all(isinstance(n, str) for n in names_json)
        ):
            names = tuple(names_json)
        else:
            names = tuple(f"target{i}" for i in range(count))
        if len(set(names)) != len(names):
            raise GltfError(f"mesh {index} repeats a target name")
        return MorphMesh(str(mesh.get("name", f"mesh{index}")), names, tuple(prims))

    def primitive(self, prim: dict[str, Any], world: npt.NDArray[np.float64]) -> Primitive | None:
        mode = prim.get("mode", 4)
        if mode not in (4, 5, 6):
            return None  # points and lines carry no face
        attrs = _obj(prim.get("attributes"), "primitive.attributes")
        if "POSITION" not in attrs:
            raise GltfError("primitive has no POSITION")
        pos = self.accessor(attrs["POSITION"], expect=("VEC3",))
        n = pos.shape[0]
        self._vertices += n
        if self._vertices > MAX_TOTAL_VERTICES:
            raise GltfError(f"more than MAX_TOTAL_VERTICES={MAX_TOTAL_VERTICES} vertices")
        if not np.all(np.isfinite(pos)):
            raise GltfError("POSITION contains NaN or infinity")
        tris = self.triangles(prim, n, mode)
        normals = (
            self._same_count(attrs, "NORMAL", n, ("VEC3",))
            if "NORMAL" in attrs
            else _smooth_normals(pos, tris)
        )
        colors = None
        if "COLOR_0" in attrs:
            colors = self._same_count(attrs, "COLOR_0", n, ("VEC3", "VEC4"))[:, :3]
        targets_json = prim.get("targets", [])
        if not isinstance(targets_json, list) or len(targets_json) > MAX_TARGETS:
            raise GltfError(
                f"primitive.targets must be a list of at most MAX_TARGETS={MAX_TARGETS}"
            )
        t_pos = np.zeros((len(targets_json), n, 3))
        t_nrm = np.zeros((len(targets_json), n, 3))
        for t, target_json in enumerate(targets_json):
            target = _obj(target_json, "morph target")
            if "POSITION" in target:
                t_pos[t] = self._same_count(target, "POSITION", n, ("VEC3",))
            if "NORMAL" in target:
                t_nrm[t] = self._same_count(target, "NORMAL", n, ("VEC3",))
        if not (np.all(np.isfinite(t_pos)) and np.all(np.isfinite(t_nrm))):
            raise GltfError("a morph target contains NaN or infinity")
        if not np.all(np.isfinite(normals)):
            raise GltfError("NORMAL contains NaN or infinity")
        return _baked(pos, normals, tris, t_pos, t_nrm, colors, self.material(prim), world)

    def _same_count(
        self, attrs: dict[str, Any], name: str, n: int, expect: tuple[str, ...]
    ) -> npt.NDArray[np.float64]:
        values = self.accessor(attrs[name], expect=expect).astype(np.float64)
        if values.shape[0] != n:
            raise GltfError(f"{name} has {values.shape[0]} elements, POSITION has {n}")
        return values

    def triangles(self, prim: dict[str, Any], n: int, mode: int) -> npt.NDArray[np.int64]:
        if "indices" in prim:
            idx = self.accessor(prim["indices"], expect=("SCALAR",))[:, 0]
            if not np.all(np.isfinite(idx)) or np.any(idx < 0) or np.any(idx >= n):
                raise GltfError(f"index out of range for {n} vertices")
            idx = idx.astype(np.int64)
        else:
            idx = np.arange(n, dtype=np.int64)
        if mode == 4:
            usable = idx.size - idx.size % 3
            return idx[:usable].reshape(-1, 3)
        if idx.size < 3:
            return np.zeros((0, 3), dtype=np.int64)
        k = np.arange(idx.size - 2)
        if mode == 5:  # strip: flip every other triangle to keep the winding
            a = np.where(k % 2 == 0, idx[k], idx[k + 1])
            b = np.where(k % 2 == 0, idx[k + 1], idx[k])
            return np.stack([a, b, idx[k + 2]], axis=1)
        return np.stack([np.full(k.size, idx[0]), idx[k + 1], idx[k + 2]], axis=1)

    def material(self, prim: dict[str, Any]) -> Material:
        if "material" not in prim:
            return Material("default")
        mat = _item(self.doc, "materials", prim["material"])
        pbr = mat.get("pbrMetallicRoughness", {})
        pbr = pbr if isinstance(pbr, dict) else {}
        base = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
        if not (
            isinstance(base, list)
            and len(base) == 4
            and all(isinstance(v, int | float) and math.isfinite(v) for v in base)
        ):
            base = [1.0, 1.0, 1.0, 1.0]
        rough = pbr.get("roughnessFactor", 1.0)
        metal = pbr.get("metallicFactor", 1.0)
        rough = float(rough) if isinstance(rough, int | float) and math.isfinite(rough) else 1.0
        metal = float(metal) if isinstance(metal, int | float) and math.isfinite(metal) else 1.0
        return Material(
            str(mat.get("name", "material")),
            (float(base[0]), float(base[1]), float(base[2]), float(base[3])),
            roughness=min(max(rough, 0.0), 1.0),
            metallic=min(max(metal, 0.0), 1.0),
            double_sided=bool(mat.get("doubleSided", False)),
        )


def _node_matrix(node: dict[str, Any]) -> npt.NDArray[np.float64]:
    if "matrix" in node:
        m = np.asarray(node["matrix"], dtype=np.float64)
        if m.shape != (16,) or not np.all(np.isfinite(m)):
            raise GltfError("node.matrix must be 16 finite numbers")
        return np.asarray(m.reshape(4, 4).T)  # glTF stores column-major
    t = np.asarray(node.get("translation", [0.0, 0.0, 0.0]), dtype=np.float64)
    r = np.asarray(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), dtype=np.float64)
    s = np.asarray(node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64)
    if t.shape != (3,) or r.shape != (4,) or s.shape != (3,):
        raise GltfError("node translation/rotation/scale have the wrong length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r)) and np.all(np.isfinite(s))):
        raise GltfError("node transform is not finite")
    norm = float(np.linalg.norm(r))
    x, y, z, w = r / norm if norm > 0 else (0.0, 0.0, 0.0, 1.0)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rot * s[None, :]
    m[:3, 3] = t
    return m


def _unit(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(np.where(length > 1e-20, v / np.maximum(length, 1e-20), v))


def _smooth_normals(pos: npt.NDArray[np.float64], tris: npt.NDArray[np.int64]) -> F32:
    normals = np.zeros_like(pos)
    if tris.size:
        face = np.cross(pos[tris[:, 1]] - pos[tris[:, 0]], pos[tris[:, 2]] - pos[tris[:, 0]])
        for i in range(3):
            np.add.at(normals, tris[:, i], face)
    return np.asarray(_unit(normals), dtype=np.float32)


def _baked(  # noqa: PLR0917 - one call site, every array is a distinct role
    pos: npt.NDArray[np.float64],
    normals: npt.NDArray[Any],
    tris: npt.NDArray[np.int64],
    t_pos: npt.NDArray[np.float64],
    t_nrm: npt.NDArray[np.float64],
    colors: npt.NDArray[np.float64] | None,
    material: Material,
    world: npt.NDArray[np.float64],
) -> Primitive:
    """Bake the node's world matrix into positions, normals and both kinds of delta."""
    linear = world[:3, :3]
    normal_matrix = np.linalg.inv(linear).T if abs(np.linalg.det(linear)) > 1e-30 else linear
    w_pos = pos @ linear.T + world[:3, 3]
    n0 = np.asarray(normals, dtype=np.float64)
    w_nrm = _unit(n0 @ normal_matrix.T)
    w_tpos = t_pos @ linear.T
    w_tnrm = _unit((n0[None] + t_nrm) @ normal_matrix.T) - w_nrm[None] if t_nrm.size else t_nrm
    if np.linalg.det(linear) < 0:
        tris = tris[:, ::-1]  # a mirroring transform flips the winding (glTF 2.0 section 3.5.3)
    return Primitive(
        positions=w_pos.astype(np.float32),
        normals=w_nrm.astype(np.float32),
        indices=tris.astype(np.uint32),
        target_positions=w_tpos.astype(np.float32).reshape(t_pos.shape),
        target_normals=np.asarray(w_tnrm, dtype=np.float32).reshape(t_pos.shape),
        colors=None if colors is None else colors.astype(np.float32),
        material=material,
    )
