"""glTF reader and writer: round trip, several meshes, sparse targets, transforms, bad input."""

from __future__ import annotations

import base64
import contextlib
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from morph_gpu.errors import GltfError, MorphError
from morph_gpu.gltf import MAX_TARGETS, load, read_glb_or_gltf, to_glb
from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive


def _tri_prim(offset: float, targets: int, name: str = "m") -> Primitive:
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32) + offset
    nrm = np.tile(np.array([0, 0, 1], np.float32), (3, 1))
    tp = np.zeros((targets, 3, 3), np.float32)
    for t in range(targets):
        tp[t, t % 3] = [0.0, 0.0, 0.1 * (t + 1)]
    return Primitive(
        pos, nrm, np.array([[0, 1, 2]], np.uint32), tp, np.zeros_like(tp), material=Material(name)
    )


def _two_mesh_model() -> MorphModel:
    return MorphModel(
        (
            MorphMesh("head", ("a", "b"), (_tri_prim(0, 2, "skin"), _tri_prim(2, 2, "eye"))),
            MorphMesh("teeth", ("b", "c", "d"), (_tri_prim(5, 3),)),
        )
    )


def _gltf_json(doc: dict[str, Any], blob: bytes) -> bytes:
    doc["buffers"] = [
        {
            "byteLength": len(blob),
            "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
        }
    ]
    return json.dumps(doc).encode()


def _sparse_doc() -> tuple[dict[str, Any], bytes]:
    """A .gltf with one triangle, a node transform, and a sparse morph target on vertex 2."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    sparse_idx = np.array([2], np.uint16).tobytes() + b"\0\0"
    sparse_val = np.array([[0, 0, 0.5]], np.float32).tobytes()
    blob = pos + sparse_idx + sparse_val
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"children": [1], "translation": [0, 0, 1]}, {"mesh": 0, "scale": [2, 2, 2]}],
        "meshes": [
            {
                "primitives": [{"attributes": {"POSITION": 0}, "targets": [{"POSITION": 1}]}],
                "extras": {"targetNames": ["jawOpen"]},
            }
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": 3,
                "type": "VEC3",
                "min": [0, 0, 0],
                "max": [1, 1, 0],
            },
            {
                "componentType": 5126,
                "count": 3,
                "type": "VEC3",
                "sparse": {
                    "count": 1,
                    "indices": {"bufferView": 1, "componentType": 5123},
                    "values": {"bufferView": 2},
                },
            },
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 2},
            {"buffer": 0, "byteOffset": 40, "byteLength": 12},
        ],
    }
    return doc, blob


def test_round_trip_keeps_meshes_names_and_deltas() -> None:
    """Writing then reading gives the same meshes, target names and deltas."""
    model = _two_mesh_model()
    back = read_glb_or_gltf(to_glb(model))
    assert [m.target_names for m in back.meshes] == [("a", "b"), ("b", "c", "d")]
    assert back.target_names == ("a", "b", "c", "d")
    for mine, theirs in zip(model.meshes, back.meshes, strict=True):
        for p, q in zip(mine.primitives, theirs.primitives, strict=True):
            np.testing.assert_array_equal(p.positions, q.positions)
            np.testing.assert_array_equal(p.target_positions, q.target_positions)
            assert q.material.name == p.material.name


def test_writer_sets_accessor_min_max() -> None:
    """Every accessor of a written file has min and max (required for POSITION by the spec)."""
    data = to_glb(_two_mesh_model())
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_len])
    assert all("min" in a and "max" in a for a in doc["accessors"])


def test_sparse_target_and_node_transforms(tmp_path: Path) -> None:
    """A sparse target is expanded; the node chain's scale and translation are baked in."""
    doc, blob = _sparse_doc()
    path = tmp_path / "avatar.gltf"
    path.write_bytes(_gltf_json(doc, blob))
    model = load(path)
    prim = model.meshes[0].primitives[0]
    assert model.target_names == ("jawOpen",)
    np.testing.assert_allclose(prim.positions[1], [2, 0, 1])
    np.testing.assert_allclose(prim.target_positions[0], [[0, 0, 0], [0, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(prim.normals[0], [0, 0, 1], atol=1e-6)


def test_external_buffer_beside_the_file(tmp_path: Path) -> None:
    """A .gltf whose buffer is a file in the same folder loads; one outside is refused."""
    doc, blob = _sparse_doc()
    (tmp_path / "avatar.bin").write_bytes(blob)
    doc["buffers"] = [{"byteLength": len(blob), "uri": "avatar.bin"}]
    (tmp_path / "a.gltf").write_text(json.dumps(doc))
    assert load(tmp_path / "a.gltf").vertex_count == 3
    doc["buffers"][0]["uri"] = "../escape.bin"
    (tmp_path / "b.gltf").write_text(json.dumps(doc))
    with pytest.raises(GltfError, match="outside"):
        load(tmp_path / "b.gltf")


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["meshes"][0]["primitives"][0].pop("targets"), "no morph targets"),
        (lambda d: d["accessors"][0].update(count=4), "needs"),
        (lambda d: d["accessors"][1].update(count=2), "sparse index out of range"),
        (
            lambda d: (
                d["accessors"].append(dict(d["accessors"][0]))
                or d["meshes"][0]["primitives"][0]["attributes"].update(NORMAL=2)
                or d["accessors"][2].update(count=2)
            ),
            "NORMAL has 2 elements",
        ),
        (lambda d: d["accessors"][0].update(count=10**9), "integer"),
        (lambda d: d["nodes"][1].update(children=[0]), "cyclic"),
        (
            lambda d: d["meshes"][0]["primitives"][0].update(targets=[{}] * (MAX_TARGETS + 1)),
            "MAX_TARGETS",
        ),
        (lambda d: d["asset"].update(version="1.0"), "version"),
        (lambda d: d["accessors"][0].update(type="VEC9"), "type"),
        (lambda d: d.update(extensionsRequired=["KHR_draco_mesh_compression"]), "unsupported"),
    ],
)
def test_bad_assets_raise_gltf_error(mutate: Any, message: str) -> None:
    """Missing targets, mismatched counts, cycles and absurd sizes raise a clear GltfError."""
    doc, blob = _sparse_doc()
    mutate(doc)
    with pytest.raises(GltfError, match=message):
        read_glb_or_gltf(_gltf_json(doc, blob))


def test_nan_position_is_rejected() -> None:
    """A NaN in POSITION is refused."""
    doc, blob = _sparse_doc()
    blob = np.array([[np.nan, 0, 0]], np.float32).tobytes() + blob[12:]
    with pytest.raises(GltfError, match="NaN"):
        read_glb_or_gltf(_gltf_json(doc, blob))


def test_truncated_glb_is_rejected() -> None:
    """Every truncation of a valid GLB raises GltfError."""
    data = to_glb(_two_mesh_model())
    for cut in (0, 3, 11, 12, 20, len(data) // 2, len(data) - 4):
        with pytest.raises(GltfError):
            read_glb_or_gltf(data[:cut])


_VALID_GLB = to_glb(_two_mesh_model())


@settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_fuzz_random_bytes(data: bytes) -> None:
    """Random bytes (also behind a GLB magic) only ever raise MorphError subclasses."""
    for blob in (data, b"glTF" + data):
        with contextlib.suppress(MorphError):
            read_glb_or_gltf(blob)


@settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(_VALID_GLB) - 1), st.integers(0, 255), st.integers(0, len(_VALID_GLB)))
def test_fuzz_mutated_glb(position: int, value: int, cut: int) -> None:
    """A GLB with one byte changed and a truncation reads or raises MorphError, nothing else."""
    data = bytearray(_VALID_GLB)
    data[position] = value
    with contextlib.suppress(MorphError):
        read_glb_or_gltf(bytes(data[: max(cut, position + 1)]))


def _json_values() -> st.SearchStrategy[Any]:
    return st.recursive(
        st.none()
        | st.booleans()
        | st.integers(-(2**40), 2**40)
        | st.floats()
        | st.text(max_size=8),
        lambda children: (
            st.lists(children, max_size=4)
            | st.dictionaries(st.text(max_size=8), children, max_size=4)
        ),
        max_leaves=12,
    )


@settings(max_examples=200, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["accessors", "bufferViews", "meshes", "nodes", "scenes"]),
    st.integers(0, 2),
    st.text(max_size=12),
    _json_values(),
)
def test_fuzz_mutated_json(section: str, index: int, key: str, value: Any) -> None:
    """Replacing a field of the JSON chunk with arbitrary JSON raises only MorphError."""
    doc, blob = _sparse_doc()
    items = doc[section]
    if index < len(items):
        target = items[index]
        keys = [*target.keys(), key]
        target[keys[len(key) % len(keys)]] = value
    else:
        doc[section] = value
    with contextlib.suppress(MorphError):
        read_glb_or_gltf(_gltf_json(doc, blob))
