"""The moderngl renderer: GPU blend equals the numpy reference, images match a golden frame."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from morph_gpu import blend_normals, blend_positions, default_face
from morph_gpu.errors import RenderError, WeightError
from morph_gpu.face import TARGET_NAMES
from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive
from morph_gpu.render import Camera, Renderer

pytestmark = pytest.mark.gl

GOLDEN = Path(__file__).parent / "golden" / "face_happy_128.png"
GOLDEN_EDGE_AA = Path(__file__).parent / "golden" / "face_happy_128_fxaa.png"


@pytest.fixture(scope="module")
def renderer(gl_context: Any) -> Any:
    """A 128x128 renderer of the default face on the shared context, 4x MSAA (the golden frame's
    antialiasing, pinned: the default depends on the driver)."""
    with Renderer(default_face(), 128, 128, antialias="msaa", context=gl_context) as r:
        yield r


def _weights(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.0, 1.0, len(TARGET_NAMES)).astype(np.float32)
    w[rng.uniform(size=w.size) < 0.4] = 0.0
    return w


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gpu_blend_matches_numpy(renderer: Renderer, seed: int) -> None:
    """Transform-feedback positions and normals equal the numpy blend within 1e-5."""
    w = _weights(seed)
    gpu = renderer.blended(w)
    prims = default_face().meshes[0].primitives
    assert len(gpu) == len(prims)
    for (pos, nrm), prim in zip(gpu, prims, strict=True):
        ref_pos = blend_positions(prim.positions, prim.target_positions, w)
        ref_nrm = blend_normals(prim.normals, prim.target_normals, w)
        np.testing.assert_allclose(pos, ref_pos, atol=1e-5, rtol=0)
        np.testing.assert_allclose(nrm, ref_nrm, atol=1e-5, rtol=0)


def test_neutral_blend_is_identity(renderer: Renderer) -> None:
    """With no weights the GPU returns the neutral mesh exactly."""
    for (pos, _), prim in zip(
        renderer.blended(None), default_face().meshes[0].primitives, strict=True
    ):
        np.testing.assert_array_equal(pos, prim.positions)


def _assert_matches_golden(img: np.ndarray, path: Path) -> None:
    if os.environ.get("EMOMORPH_REGEN_GOLDEN") == "1":
        Image.fromarray(img, "RGBA").save(path, optimize=True)
    golden = np.asarray(Image.open(path).convert("RGBA"))
    assert golden.shape == img.shape
    diff = np.abs(img.astype(np.int16) - golden.astype(np.int16))
    assert diff.mean() < 1.0
    assert np.mean(diff.max(axis=2) > 24) < 0.005


def test_golden_image(renderer: Renderer) -> None:
    """The happy face at 128x128, 4x MSAA, matches the committed golden PNG within a tolerance."""
    assert renderer.antialias == "msaa"
    img = renderer.render(renderer.weights_by_name({"happy": 1.0}))
    assert img.shape == (128, 128, 4)
    _assert_matches_golden(img, GOLDEN)


def _luma_range(img: np.ndarray) -> np.ndarray:
    """Each pixel's luma range over itself and its four neighbours (edges clamped), 0..1."""
    luma = img[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
    p = np.pad(luma, 1, mode="edge")
    cross = np.stack([p[1:-1, 1:-1], p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, 2:], p[1:-1, :-2]])
    return np.asarray(cross.max(axis=0) - cross.min(axis=0))


def test_edge_filter_leaves_flat_regions_alone(gl_context: Any) -> None:
    """antialias="fxaa" on the face: pixels away from edges are the single-sample frame's
    exactly; edge pixels change."""
    model = default_face()
    frames = {}
    for mode in ("fxaa", "none"):
        with Renderer(model, 160, 160, antialias=mode, context=gl_context) as r:
            assert r.antialias == mode
            frames[mode] = r.render(r.weights_by_name({"happy": 1.0})).astype(np.int16)
    flat = _luma_range(frames["none"].astype(np.uint8)) < 0.03
    assert 0.5 < flat.mean() < 0.995
    np.testing.assert_array_equal(frames["fxaa"][flat], frames["none"][flat])
    changed = np.abs(frames["fxaa"] - frames["none"]).max(axis=2) > 8
    assert changed[~flat].mean() > 0.1


def _triangle() -> MorphModel:
    """A flat triangle facing the camera whose three edges run at different angles."""
    pos = np.array([[-0.15, -0.12, 0.0], [0.17, -0.05, 0.0], [-0.02, 0.16, 0.0]], np.float32)
    nrm = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (3, 1))
    zeros = np.zeros((1, 3, 3), np.float32)
    prim = Primitive(
        pos, nrm, np.array([[0, 1, 2]], np.uint32), zeros, zeros, material=Material("flat")
    )
    return MorphModel((MorphMesh("triangle", ("t0",), (prim,)),))


def test_edge_filter_approaches_coverage(gl_context: Any) -> None:
    """On a triangle's edges the filtered frame is far closer to 8x MSAA (close to exact
    coverage) than the single-sample frame is."""
    model = _triangle()
    camera = Camera(target=(0.0, 0.0, 0.0), distance=1.0, pitch=0.0)
    frames = {}
    for mode, samples in (("msaa", 8), ("fxaa", 1), ("none", 1)):
        with Renderer(
            model, 96, 96, antialias=mode, samples=samples, camera=camera, context=gl_context
        ) as r:
            frames[mode] = r.render(None)[..., :3].astype(np.float64)
    edge = np.abs(frames["none"] - frames["msaa"]).max(axis=2) > 8
    assert edge.sum() > 100
    off_fxaa = np.abs(frames["fxaa"] - frames["msaa"])[edge].mean()
    off_none = np.abs(frames["none"] - frames["msaa"])[edge].mean()
    assert off_fxaa < 0.6 * off_none, (off_fxaa, off_none)


def test_golden_image_edge_filter(gl_context: Any) -> None:
    """The happy face at 128x128 with the post-process filter matches its golden PNG."""
    with Renderer(default_face(), 128, 128, antialias="fxaa", context=gl_context) as r:
        img = r.render(r.weights_by_name({"happy": 1.0}))
    _assert_matches_golden(img, GOLDEN_EDGE_AA)


def test_antialias_auto_follows_the_rasteriser(gl_context: Any) -> None:
    """auto is the edge filter on a software rasteriser, MSAA on a GPU; samples <= 1 with msaa
    is none; an unknown mode is a RenderError."""
    name = str(gl_context.info.get("GL_RENDERER", "")).lower()
    software = any(s in name for s in ("llvmpipe", "softpipe", "swiftshader", "swrast"))
    model = default_face()
    with Renderer(model, 32, 32, context=gl_context) as r:
        assert r.antialias == ("fxaa" if software else "msaa")
        assert r.samples == (0 if software else min(4, int(gl_context.max_samples)))
    with Renderer(model, 32, 32, antialias="msaa", samples=0, context=gl_context) as r:
        assert (r.antialias, r.samples) == ("none", 0)
    with pytest.raises(RenderError):
        Renderer(model, 32, 32, antialias="smaa", context=gl_context)


def test_expression_changes_pixels(renderer: Renderer) -> None:
    """Each emotion target at weight 1 changes the picture against neutral."""
    neutral = renderer.render(None).astype(np.int16)
    for name in ("happy", "sad", "angry", "afraid", "surprised", "mouthOpen"):
        img = renderer.render(renderer.weights_by_name({name: 1.0})).astype(np.int16)
        changed = np.mean(np.abs(img - neutral).max(axis=2) > 16)
        assert changed > 0.002, name


def test_face_is_framed_and_opaque(renderer: Renderer) -> None:
    """The head fills a good part of the frame and stays off the left and right borders."""
    img = renderer.render(None)
    bg = np.array([round(c * 255) for c in renderer.background[:3]])
    face = np.abs(img[..., :3].astype(int) - bg).max(axis=2) > 12
    assert 0.25 < face.mean() < 0.8
    assert not face[:, 0].any()
    assert not face[:, -1].any()


def test_batch_equals_single_frames(renderer: Renderer) -> None:
    """render_batch gives the same frames as render, in order."""
    ws = np.stack([_weights(3), _weights(4)])
    batch = renderer.render_batch(ws)
    assert batch.shape == (2, 128, 128, 4)
    np.testing.assert_array_equal(batch[1], renderer.render(ws[1]))


def test_nan_weight_is_rejected_and_out_of_range_clamped(renderer: Renderer) -> None:
    """NaN raises WeightError; 2.0 renders like 1.0 (clamped)."""
    w = np.zeros(len(TARGET_NAMES), np.float32)
    w[0] = np.nan
    with pytest.raises(WeightError):
        renderer.render(w)
    w[0] = 2.0
    one = w.copy()
    one[0] = 1.0
    np.testing.assert_array_equal(renderer.render(w), renderer.render(one))


def test_bad_size_is_a_render_error(gl_context: Any) -> None:
    """A zero or huge frame size is refused before any GL allocation."""
    with pytest.raises(RenderError):
        Renderer(default_face(), 0, 10, context=gl_context)
    with pytest.raises(RenderError):
        Renderer(default_face(), 100_000, 10, context=gl_context)


def test_cpu_and_gpu_blend_paths_draw_the_same(gl_context: Any) -> None:
    """morph="cpu" (numpy into buffers) and morph="gpu" (delta textures) give the same frame."""
    model = default_face()
    w = _weights(5)
    with Renderer(model, 96, 96, context=gl_context, morph="gpu") as gpu:
        a = gpu.render(w).astype(np.int16)
    with Renderer(model, 96, 96, context=gl_context, morph="cpu") as cpu:
        b = cpu.render(w).astype(np.int16)
    assert np.abs(a - b).max() <= 3
