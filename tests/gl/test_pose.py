"""The renderer's pose: GL equals the numpy reference, the head turns and the neck base stays."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from morph_gpu import blend_normals, blend_positions, default_face
from morph_gpu.face import TARGET_NAMES
from morph_gpu.pose import apply_pose, quat_about
from morph_gpu.render import Renderer
from schemas.channels import Pose

pytestmark = pytest.mark.gl

POSES = {
    "head": Pose(head=quat_about((0.2, 1.0, 0.1), 15.0)),
    "eyes": Pose(eyes=quat_about((1.0, 0.5, 0.0), -20.0)),
    "both": Pose(head=quat_about((1.0, -0.3, 0.0), -12.0), eyes=quat_about((0, 1, 0), 18.0)),
}


@pytest.fixture(scope="module")
def renderer(gl_context: Any) -> Any:
    """A small renderer of the default face on the shared context."""
    with Renderer(default_face(), 96, 96, antialias="none", context=gl_context) as r:
        yield r


@pytest.mark.parametrize("which", sorted(POSES))
def test_gl_pose_matches_numpy(renderer: Renderer, which: str) -> None:
    """Posed, blended positions and normals read back from the GL shader equal the numpy
    reference (blend, then morph_gpu.pose.apply_pose) within 2e-5 (float32 arithmetic)."""
    rng = np.random.default_rng(3)
    w = rng.uniform(0.0, 1.0, len(TARGET_NAMES)).astype(np.float32)
    w[rng.uniform(size=w.size) < 0.5] = 0.0
    pose = POSES[which]
    gpu = renderer.blended(w, pose)
    prims = default_face().meshes[0].primitives
    moved = 0.0
    for i, ((pos, nrm), prim) in enumerate(zip(gpu, prims, strict=True)):
        ref_pos = blend_positions(prim.positions, prim.target_positions, w)
        ref_nrm = blend_normals(prim.normals, prim.target_normals, w)
        want_pos, want_nrm = apply_pose(renderer.pose_rig, i, ref_pos, ref_nrm, pose)
        np.testing.assert_allclose(pos, want_pos, atol=2e-5, rtol=0)
        np.testing.assert_allclose(nrm, want_nrm, atol=2e-5, rtol=0)
        moved = max(moved, float(np.abs(want_pos - ref_pos).max()))
    assert moved > 2e-3  # the pose did something worth comparing


def test_head_turn_moves_the_nose_and_keeps_the_neck_base(renderer: Renderer) -> None:
    """Turning the head 15 degrees to its left (+y) moves the nose tip toward +x by about
    sin(15 degrees) of its distance from the pivot; the bottom of the neck stays."""
    skin_rest = default_face().meshes[0].primitives[0].positions
    pos, _ = renderer.blended(None, Pose(head=quat_about((0, 1, 0), 15.0)))[0]
    tip = int(np.argmax(skin_rest[:, 2]))
    pivot = np.asarray(renderer.pose_rig.head_pivot)
    reach = np.hypot(*(skin_rest[tip] - pivot)[[0, 2]])
    expected = reach * np.sin(np.radians(15))
    assert pos[tip, 0] - skin_rest[tip, 0] == pytest.approx(expected, rel=0.05)
    base = skin_rest[:, 1] < renderer.pose_rig.neck[0]
    assert base.sum() > 100
    np.testing.assert_allclose(pos[base], skin_rest[base], atol=1e-6)


def test_no_pose_and_an_empty_pose_draw_the_rest_frame(renderer: Renderer) -> None:
    """pose=None and Pose() give the same image as before poses existed; a head turn differs."""
    w = renderer.weights_by_name({"happy": 1.0})
    rest = renderer.render(w)
    np.testing.assert_array_equal(renderer.render(w, Pose()), rest)
    turned = renderer.render(w, POSES["head"])
    assert np.mean(np.any(turned != rest, axis=2)) > 0.05
