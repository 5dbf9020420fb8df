"""Headless moderngl renderer: morph targets blended on the GPU, lit, antialiased, read back.

Theory of operation
-------------------
The paper passes each morph target to its GLSL shader as a vertex attribute, so the target count
is capped by ``GL_MAX_VERTEX_ATTRIBS`` (16 on most drivers). Here every primitive's deltas live in
two float textures (positions, normals), texel ``target * N + vertex``; a small texture lists only
the targets whose weight is non-zero as (index, weight) pairs. The vertex shader walks that list,
so the count is bounded by texture size alone and a frame costs O(active targets). On a software
rasteriser (llvmpipe) that loop runs emulated on the CPU, where numpy's BLAS blend is several
times faster, so ``morph="auto"`` streams the numpy blend into vertex buffers there instead.

The same morph code runs in a second program that writes each vertex's blended position and
normal to its own texel of two float render targets (transform feedback returned zeros on
Mesa 22.3 llvmpipe through moderngl 5.13, so we read pixels instead): :meth:`Renderer.blended`
reads them back so tests can compare the GPU with :mod:`morph_gpu.blend` (within 1e-5).

Antialiasing is MSAA (a multisampled framebuffer, resolved) or a post-process edge filter on a
single-sample frame (``"fxaa"``, :data:`_EDGE_AA_FS`): llvmpipe shades every MSAA sample, so
there the filter adds a sixth of what 4x MSAA adds to a frame of the default face (7.5 against
50 ms of CPU at 512 x 512); ``antialias="auto"`` picks it on software rasterisers and MSAA on
a GPU. Frames are read back as W x H RGBA, top row first. The context
is a standalone EGL context (no display needed); Mesa's llvmpipe is enough. Weights follow
:mod:`morph_gpu.blend`'s rule: NaN or infinity is a :class:`~morph_gpu.errors.WeightError`,
finite values are clamped into [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from morph_gpu.blend import blend_normals, blend_positions, sanitize_weights
from morph_gpu.errors import RenderError, RenderUnavailable
from morph_gpu.model import F32, MorphModel, Primitive
from morph_gpu.pose import PoseRig, rig_for, unit_quat
from schemas.channels import Pose

#: Width of the delta textures in texels; 4096 is within every GL 3.3 driver's limit.
_DELTA_ROW = 4096
#: GL_RENDERER substrings of rasterisers that run on the CPU.
_SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swiftshader", "swrast")
#: Antialiasing modes of :class:`Renderer` (``"auto"`` resolves to one of them).
ANTIALIAS_MODES = ("msaa", "fxaa", "none")
#: Steps of the edge filter's walk along an edge (1, 1, 2, 2, 4, 4, 8, 8 pixels: 30 in all).
_EDGE_SEARCH_STEPS = 8
#: Largest frame side we allocate (a security limit for sizes from the network).
MAX_SIDE = 4096

_MORPH_GLSL = """
uniform sampler2D u_pos_deltas;
uniform sampler2D u_nrm_deltas;
uniform sampler2D u_active;   // (target index, weight) for each active target
uniform int u_active_count;
uniform int u_vertex_count;

in vec3 in_pos;
in vec3 in_nrm;

vec3 fetch_delta(sampler2D tex, int texel) {
    return texelFetch(tex, ivec2(texel % %ROW%, texel / %ROW%), 0).xyz;
}

void morph(out vec3 pos, out vec3 nrm) {
    pos = in_pos;
    nrm = in_nrm;
    for (int k = 0; k < u_active_count; ++k) {
        vec2 tw = texelFetch(u_active, ivec2(k, 0), 0).xy;
        int texel = int(tw.x + 0.5) * u_vertex_count + gl_VertexID;
        pos += tw.y * fetch_delta(u_pos_deltas, texel);
        nrm += tw.y * fetch_delta(u_nrm_deltas, texel);
    }
    float len = length(nrm);
    nrm = len > 1e-12 ? nrm / len : in_nrm;
}

// Pose (morph_gpu.pose is the numpy reference): eyeballs turn about their centres, then the
// head about the top of the neck, each vertex by its share of the turn (a smoothstep of its
// height over the neck, normalised interpolation from identity).
uniform vec4 u_head_q;      // unit quaternion (x, y, z, w), w >= 0; identity when undriven
uniform vec3 u_head_pivot;
uniform vec2 u_neck;        // heights where the head's share of the turn starts and is full
uniform vec4 u_eye_q;
uniform vec3 u_eye_left;    // eyeball centres (+x and -x side)
uniform vec3 u_eye_right;
uniform float u_mid_x;
uniform int u_is_eye;       // this primitive is an eyeball
uniform int u_posed;        // 1: the head is turned, 2: the eyes are (undriven parts stay exact)

vec3 quat_rotate(vec4 q, vec3 v) {
    vec3 t = 2.0 * cross(q.xyz, v);
    return v + q.w * t + cross(q.xyz, t);
}

void pose(inout vec3 pos, inout vec3 nrm) {
    float s = clamp((pos.y - u_neck.x) / (u_neck.y - u_neck.x), 0.0, 1.0);
    s = s * s * (3.0 - 2.0 * s);
    if ((u_posed & 2) != 0 && u_is_eye != 0) {
        vec3 centre = pos.x > u_mid_x ? u_eye_left : u_eye_right;
        pos = quat_rotate(u_eye_q, pos - centre) + centre;
        nrm = quat_rotate(u_eye_q, nrm);
    }
    if ((u_posed & 1) != 0) {
        vec4 q = normalize(mix(vec4(0.0, 0.0, 0.0, 1.0), u_head_q, s));
        pos = quat_rotate(q, pos - u_head_pivot) + u_head_pivot;
        nrm = quat_rotate(q, nrm);
    }
}
""".replace("%ROW%", str(_DELTA_ROW))

_DRAW_VS = (
    "#version 330\n"
    + _MORPH_GLSL
    + """
uniform mat4 u_view_proj;
#ifdef VERTEX_COLOR
in vec3 in_col;
out vec3 v_col;
#endif
out vec3 v_pos;
out vec3 v_nrm;
void main() {
    vec3 pos; vec3 nrm;
    morph(pos, nrm);
    pose(pos, nrm);
    v_pos = pos;
    v_nrm = nrm;
#ifdef VERTEX_COLOR
    v_col = in_col;
#endif
    gl_Position = u_view_proj * vec4(pos, 1.0);
}
"""
)

# Read-back pass: each vertex becomes one point on the pixel (id % row, id / row) of two float
# render targets, so blended positions and normals come back exactly as the shader computed them.
_READBACK_VS = (
    "#version 330\n"
    + _MORPH_GLSL
    + """
uniform ivec2 u_target_size;
flat out vec3 v_pos;
flat out vec3 v_nrm;
void main() {
    vec3 pos; vec3 nrm;
    morph(pos, nrm);
    pose(pos, nrm);
    v_pos = pos;
    v_nrm = nrm;
    ivec2 pixel = ivec2(gl_VertexID % u_target_size.x, gl_VertexID / u_target_size.x);
    gl_Position = vec4((vec2(pixel) + 0.5) / vec2(u_target_size) * 2.0 - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
}
"""
)

_READBACK_FS = """
#version 330
flat in vec3 v_pos;
flat in vec3 v_nrm;
layout(location = 0) out vec4 out_pos;
layout(location = 1) out vec4 out_nrm;
void main() {
    out_pos = vec4(v_pos, 1.0);
    out_nrm = vec4(v_nrm, 1.0);
}
"""

# Three-point lighting (key, fill, rim) with a sky/ground ambient; Blinn-Phong specular whose
# exponent follows roughness, Schlick Fresnel with F0 = 0.04 (dielectric), wrap diffuse on skin
# as a cheap stand-in for subsurface scattering; Reinhard tone map, then gamma 1/2.2.
#
# The gamma curve is a degree-5 polynomial in sqrt(c) (coefficients fitted to c^(1/2.2) on
# [0, 1], weighted minimax; largest error 0.43/255, under one output step) rather than pow():
# three pow() per fragment were a quarter of the shading cost on llvmpipe, which shades every
# MSAA sample (docs/benchmarks/render.md).
_DRAW_FS = """
#version 330
uniform vec4 u_base_color;
uniform float u_shininess;    // Blinn-Phong exponent from roughness, computed per draw
uniform float u_spec_norm;    // (shininess + 8) / (8 pi), energy normalisation
uniform float u_wrap;
uniform float u_wrap_norm;    // 1 / (1 + u_wrap), per draw: llvmpipe does not hoist uniform math
uniform int u_double_sided;
uniform vec3 u_eye;
in vec3 v_pos;
in vec3 v_nrm;
#ifdef VERTEX_COLOR
in vec3 v_col;
#else
const vec3 v_col = vec3(1.0);  // no colour attribute: one varying less to set up and interpolate
#endif
out vec4 frag;

float diffuse(vec3 n, vec3 l) {
    return max((dot(n, l) + u_wrap) * u_wrap_norm, 0.0);
}

vec3 key_light(vec3 n, vec3 v, vec3 albedo, vec3 l, vec3 radiance) {
    vec3 h = normalize(l + v);
    float f = 1.0 - max(dot(h, v), 0.0);
    float f2 = f * f;
    float fres = 0.04 + 0.96 * f2 * f2 * f;
    float spec = fres * u_spec_norm * pow(max(dot(n, h), 0.0), u_shininess);
    return radiance * (albedo * diffuse(n, l) + spec * max(dot(n, l), 0.0));
}

void main() {
    vec3 n = normalize(v_nrm);
    vec3 albedo = u_base_color.rgb * v_col;
    if (!gl_FrontFacing) {
        n = -n;
        // The inside of a closed surface (seen through an open mouth) is in shadow.
        if (u_double_sided == 0) albedo *= vec3(0.10, 0.04, 0.04);
    }
    vec3 v = normalize(u_eye - v_pos);
    vec3 c = vec3(0.0);
    // Only the key light is specular; fill and rim are diffuse (they barely show highlights).
    c += key_light(n, v, albedo, vec3(-0.5090, 0.5090, 0.6941), vec3(2.4, 2.3, 2.15));
    c += albedo * diffuse(n, vec3(0.8018, 0.1069, 0.5880)) * vec3(0.55, 0.60, 0.70);
    c += albedo * diffuse(n, vec3(0.1907, 0.4767, -0.8581)) * vec3(0.9, 0.9, 1.0);
    vec3 sky = mix(vec3(0.10, 0.09, 0.08), vec3(0.24, 0.26, 0.30), 0.5 + 0.5 * n.y);
    c += albedo * sky;
    c = c / (1.0 + c);
    vec3 s = sqrt(c);
    c = s * (1.37743916 + s * (-1.6184976 + s * (3.3341722 + s * (-3.3123079 + s * 1.22086682))));
    frag = vec4(c, u_base_color.a);
}
"""


# Post-process antialiasing (our own edge-aware filter in the spirit of FXAA). The frame is drawn
# with one sample per pixel into a texture; this pass looks at each pixel's luma neighbourhood:
#
# 1. Pixels whose 3x3 cross has little luma contrast are copied unchanged (most of the frame:
#    flat shading inside surfaces), so texture detail away from edges is not softened.
# 2. Otherwise the edge is horizontal or vertical, whichever the second differences across rows
#    or across columns say is stronger, and the pixel looks toward the neighbour across the edge
#    that differs more from it.
# 3. From the midpoint between the two it walks along the edge both ways (bilinear samples there
#    average both sides) until the luma leaves the edge's mean by a quarter of the step: those are
#    the staircase step's ends. A pixel near an end of the step, on the side whose colour the step
#    turns into, is blended toward the other side by how close it is (0.5 at the end, 0 in the
#    middle), which turns the staircase into a ramp.
# 4. Single-pixel features (a thin highlight) get a smaller blend from the difference to their
#    neighbourhood mean, capped so that eyes and lips keep their contrast.
#
# The blend is one bilinear sample offset across the edge by that fraction of a pixel.
_FULLSCREEN_VS = """
#version 330
void main() {
    // One triangle covering the viewport: (-1,-1), (3,-1), (-1,3).
    vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

_EDGE_AA_FS = """
#version 330
uniform sampler2D u_frame;  // the single-sample frame, bilinear, clamped to its edges
uniform vec2 u_texel;       // 1 / frame size
uniform ivec2 u_last;       // frame size - 1
out vec4 frag;

const float CONTRAST_MIN = 0.04;   // below this luma range a pixel is not on an edge
const float CONTRAST_REL = 0.12;   // ... nor below this share of the brightest neighbour
const float SUBPIXEL_CAP = 0.5;    // most a lone pixel is pulled toward its neighbours
// Search steps along an edge: a uniform, not a constant, so the compiler keeps a real loop (an
// unrolled one becomes masked straight-line code that llvmpipe runs for every pixel).
uniform int u_search_steps;

float luma(vec4 c) { return dot(c.rgb, vec3(0.299, 0.587, 0.114)); }
// textureLod: no derivatives for a level of detail (there are no mipmaps), cheaper on llvmpipe.
float luma_at(vec2 uv) { return luma(textureLod(u_frame, uv, 0.0)); }
// Unfiltered fetches for the neighbourhood (far cheaper than bilinear samples on llvmpipe),
// clamped at the frame's border.
float luma_px(ivec2 p) { return luma(texelFetch(u_frame, clamp(p, ivec2(0), u_last), 0)); }

void main() {
    vec2 uv = gl_FragCoord.xy * u_texel;
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 centre = texelFetch(u_frame, px, 0);
    float c = luma(centre);
    float n = luma_px(px + ivec2(0, 1));
    float s = luma_px(px + ivec2(0, -1));
    float e = luma_px(px + ivec2(1, 0));
    float w = luma_px(px + ivec2(-1, 0));
    float lo = min(c, min(min(n, s), min(e, w)));
    float hi = max(c, max(max(n, s), max(e, w)));
    float range = hi - lo;
    // No early return: llvmpipe runs the search loop below for every lane of a block unless
    // each lane's own loop condition is false, so flat pixels start with the search done.
    bool flat_ = range < max(CONTRAST_MIN, hi * CONTRAST_REL);
    float ne = luma_px(px + ivec2(1, 1));
    float nw = luma_px(px + ivec2(-1, 1));
    float se = luma_px(px + ivec2(1, -1));
    float sw = luma_px(px + ivec2(-1, -1));

    // Step 2: which way the edge runs, and which side of it this pixel looks at.
    // Second differences down the three columns (a horizontal edge) and along the three rows.
    float down_cols = 2.0 * abs(n - 2.0 * c + s) + abs(nw - 2.0 * w + sw)
        + abs(ne - 2.0 * e + se);
    float along_rows = 2.0 * abs(e - 2.0 * c + w) + abs(nw - 2.0 * n + ne)
        + abs(sw - 2.0 * s + se);
    bool horizontal = down_cols >= along_rows;
    vec2 along = horizontal ? vec2(u_texel.x, 0.0) : vec2(0.0, u_texel.y);
    vec2 across = horizontal ? vec2(0.0, u_texel.y) : vec2(u_texel.x, 0.0);
    float pos_side = horizontal ? n : e;
    float neg_side = horizontal ? s : w;
    float other = pos_side;
    if (abs(neg_side - c) > abs(pos_side - c)) {
        across = -across;
        other = neg_side;
    }
    float gradient = abs(other - c);
    float edge_luma = 0.5 * (c + other);

    // Step 3: the ends of this step of the staircase.
    vec2 mid = uv + 0.5 * across;
    float limit = 0.25 * gradient;
    vec2 uv_p = mid;
    vec2 uv_n = mid;
    float end_p = 0.0;
    float end_n = 0.0;
    bool done_p = flat_;
    bool done_n = flat_;
    for (int i = 0; i < u_search_steps && !(done_p && done_n); ++i) {
        vec2 step = float(1 << (i / 2)) * along;  // 1, 1, 2, 2, 4, 4, 8, 8 pixels
        if (!done_p) {
            uv_p += step;
            end_p = luma_at(uv_p) - edge_luma;
            done_p = abs(end_p) >= limit;
        }
        if (!done_n) {
            uv_n -= step;
            end_n = luma_at(uv_n) - edge_luma;
            done_n = abs(end_n) >= limit;
        }
    }
    float dist_p = horizontal ? (uv_p.x - uv.x) / u_texel.x : (uv_p.y - uv.y) / u_texel.y;
    float dist_n = horizontal ? (uv.x - uv_n.x) / u_texel.x : (uv.y - uv_n.y) / u_texel.y;
    bool nearer_p = dist_p < dist_n;
    float end_delta = nearer_p ? end_p : end_n;
    // Blend only on the side the step turns into: the end's luma lies across the edge mean from
    // this pixel's.
    float edge_blend = ((c - edge_luma) < 0.0) != (end_delta < 0.0)
        ? 0.5 - min(dist_p, dist_n) / (dist_p + dist_n)
        : 0.0;

    // Step 4: lone pixels.
    float mean = (2.0 * (n + s + e + w) + (ne + nw + se + sw)) / 12.0;
    float lone = clamp(abs(mean - c) / range, 0.0, 1.0);
    lone = lone * lone * (3.0 - 2.0 * lone);
    float blend = max(edge_blend, SUBPIXEL_CAP * lone * lone);
    frag = flat_ ? centre : textureLod(u_frame, uv + blend * across, 0.0);
}
"""


def _with_vertex_color(source: str, colors: bool) -> str:
    """The draw shader source for primitives with (``VERTEX_COLOR`` defined) or without vertex
    colours; the define goes right after the ``#version`` line."""
    head, _, body = source.lstrip().partition("\n")
    return f"{head}\n{'#define VERTEX_COLOR 1' if colors else ''}\n{body}"


def create_context() -> Any:
    """A standalone OpenGL 3.3+ context through EGL (no display, works on Mesa llvmpipe).

    Returns:
        A ``moderngl.Context``; release it with ``.release()`` when done.

    Raises:
        RenderUnavailable: moderngl or EGL is missing, or the driver offers no GL 3.3.
    """
    try:
        import moderngl
    except ImportError as exc:
        raise RenderUnavailable(f"moderngl is not installed: {exc}") from exc
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)  # type: ignore[arg-type]
    except Exception as exc:
        raise RenderUnavailable(
            "cannot create an EGL OpenGL 3.3 context (install libegl1, libegl-mesa0 and "
            f"libgl1-mesa-dri, or a GPU driver with EGL): {exc}"
        ) from exc
    return ctx


@dataclass(frozen=True)
class Camera:
    """A perspective camera looking at `target` from `distance` metres.

    Attributes:
        target: the point looked at (world space, metres).
        distance: metres from target to the eye.
        fov_y: vertical field of view, degrees.
        yaw: degrees about +y (positive turns the camera toward +x).
        pitch: degrees above the horizontal.
    """

    target: tuple[float, float, float]
    distance: float
    fov_y: float = 24.0
    yaw: float = 0.0
    pitch: float = 4.0

    @classmethod
    def framing(cls, model: MorphModel, margin: float = 1.12, **kwargs: float) -> Camera:
        """Frame the part of the model that morphs (a face), widened by `margin`.

        Vertices with a non-zero delta in any target are what moves; that is the face on a full
        avatar. A model without any moving vertex is framed whole.
        """
        moving = []
        for mesh in model.meshes:
            for prim in mesh.primitives:
                if prim.target_count:
                    mask = np.any(np.abs(prim.target_positions) > 2e-4, axis=(0, 2))
                    moving.append(prim.positions[mask])
        lo, hi = model.bounds()
        if moving and sum(m.shape[0] for m in moving):
            # Everything above the lowest moving vertex: the whole head, not the neck or body.
            pts = np.concatenate(moving)
            floor = float(pts[:, 1].min())
            every = np.concatenate([p.positions for m in model.meshes for p in m.primitives])
            every = every[every[:, 1] >= floor]
            lo, hi = every.min(axis=0), every.max(axis=0)
        centre = 0.5 * (lo + hi)
        half = float(max(hi[0] - lo[0], hi[1] - lo[1])) * 0.5 * margin
        fov = kwargs.get("fov_y", 24.0)
        # Distance to the front of the box, so the half extent fills half the view.
        distance = half / math.tan(math.radians(fov) / 2.0) + float(hi[2] - centre[2])
        target = (float(centre[0]), float(centre[1]), float(centre[2]))
        return cls(target=target, distance=distance, **kwargs)

    def eye(self) -> npt.NDArray[np.float64]:
        """Eye position in world space."""
        yaw, pitch = math.radians(self.yaw), math.radians(self.pitch)
        direction = np.array(
            [math.cos(pitch) * math.sin(yaw), math.sin(pitch), math.cos(pitch) * math.cos(yaw)]
        )
        return np.asarray(self.target) + self.distance * direction

    def view_projection(self, aspect: float) -> npt.NDArray[np.float32]:
        """Column-major 4x4 view-projection matrix as GLSL expects (bytes in column order)."""
        eye = self.eye()
        forward = np.asarray(self.target) - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = right, up, -forward
        view[:3, 3] = -view[:3, :3] @ eye
        near, far = self.distance * 0.2, self.distance * 5.0
        f = 1.0 / math.tan(math.radians(self.fov_y) / 2.0)
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = f / aspect, f
        proj[2, 2] = (far + near) / (near - far)
        proj[2, 3] = 2 * far * near / (near - far)
        proj[3, 2] = -1.0
        return np.ascontiguousarray((proj @ view).T, dtype=np.float32)


@dataclass
class _GpuPrimitive:
    prim: Primitive
    mesh_targets: npt.NDArray[np.int64]  # global weight index of each of the mesh's targets
    program: Any  # the draw program (with or without vertex colours)
    vao: Any
    feedback_vao: Any
    active: Any
    resources: list[Any]
    # The "cpu" blend path: numpy-blended positions and normals streamed into these each frame.
    cpu_vao: Any = None
    cpu_buffers: tuple[Any, Any] | None = None


class Renderer:
    """Draws a :class:`~morph_gpu.model.MorphModel` at given weights into RGBA images.

    Use as a context manager, or call :meth:`close`. One renderer may be used from one thread at a
    time (the thread that owns its GL context).

    Args:
        model: what to draw; weights are indexed by ``model.target_names``.
        width, height: frame size in pixels (1 to :data:`MAX_SIDE`).
        antialias: ``"msaa"`` (multisampling, ``samples`` per pixel), ``"fxaa"`` (one sample
            per pixel, then a post-process edge filter), ``"none"``, or ``"auto"`` (default):
            fxaa on a software rasteriser (llvmpipe, softpipe, SwiftShader: GL_RENDERER), which
            shades every MSAA sample on the CPU, msaa on a GPU, which resolves it in hardware.
            The mode in use is :attr:`antialias`.
        samples: MSAA samples when the mode is msaa (clamped to the driver's maximum; 0 or 1
            means no antialiasing). Ignored by the other modes.
        camera: defaults to :meth:`Camera.framing` of the model.
        background: RGBA clear colour in 0..1 (written as is, i.e. sRGB).
        morph: where to blend for drawing: ``"gpu"`` (delta textures in the vertex shader),
            ``"cpu"`` (the numpy blend streamed into vertex buffers), or ``"auto"``: cpu on a
            software rasteriser (llvmpipe, softpipe, SwiftShader), where numpy's BLAS is several
            times faster than the emulated shader loop, gpu otherwise. :meth:`blended` always
            reads back the GPU path.
        context: a moderngl context to share (e.g. one per test session); by default the renderer
            creates and owns its own.

    Raises:
        RenderUnavailable: no context can be created.
        RenderError: the size is out of range or the model does not fit the GPU's limits.
    """

    def __init__(
        self,
        model: MorphModel,
        width: int = 512,
        height: int = 512,
        *,
        antialias: str = "auto",
        samples: int = 4,
        camera: Camera | None = None,
        background: tuple[float, float, float, float] = (0.17, 0.18, 0.21, 1.0),
        context: Any | None = None,
        morph: str = "auto",
    ) -> None:
        if not (1 <= width <= MAX_SIDE and 1 <= height <= MAX_SIDE):
            raise RenderError(f"frame size {width}x{height} outside 1..{MAX_SIDE}")
        self.model = model
        self.target_names = model.target_names
        self.width, self.height = width, height
        self.camera = camera or Camera.framing(model)
        #: Where a pose turns the head and the eyes (:func:`morph_gpu.pose.rig_for`).
        self.pose_rig: PoseRig = rig_for(model)
        self.background = background
        self._owns_context = context is None
        self.ctx = create_context() if context is None else context
        if morph not in ("auto", "gpu", "cpu"):
            raise RenderError(f"morph must be auto, gpu or cpu, not {morph!r}")
        if antialias != "auto" and antialias not in ANTIALIAS_MODES:
            raise RenderError(f"antialias must be auto, msaa, fxaa or none, not {antialias!r}")
        renderer = str(self.ctx.info.get("GL_RENDERER", "")).lower()
        software = any(name in renderer for name in _SOFTWARE_RENDERERS)
        #: Where targets are blended for drawing: "gpu" (delta textures in the vertex shader) or
        #: "cpu" (numpy, streamed into vertex buffers; faster when the GPU is emulated on the CPU).
        self.morph = ("cpu" if software else "gpu") if morph == "auto" else morph
        if antialias == "auto":
            antialias = "fxaa" if software else "msaa"
        if antialias == "msaa" and samples <= 1:
            antialias = "none"
        #: The antialiasing in use: "msaa", "fxaa" or "none" (``"auto"`` resolved).
        self.antialias = antialias
        self._resources: list[Any] = []
        try:
            self._build(samples)
        except RenderError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise RenderError(f"GL setup failed: {exc}") from exc

    # --- setup ----------------------------------------------------------------------------------
    def _keep(self, obj: Any) -> Any:
        self._resources.append(obj)
        return obj

    def _build(self, samples: int) -> None:
        ctx = self.ctx
        # Two draw programs: with vertex colours, and without (one varying less per fragment).
        self._draw_programs = {
            colors: self._keep(
                ctx.program(
                    vertex_shader=_with_vertex_color(_DRAW_VS, colors),
                    fragment_shader=_with_vertex_color(_DRAW_FS, colors),
                )
            )
            for colors in (True, False)
        }
        self._feedback = self._keep(
            ctx.program(vertex_shader=_READBACK_VS, fragment_shader=_READBACK_FS)
        )
        for prog in (*self._draw_programs.values(), self._feedback):
            for name, unit in (("u_pos_deltas", 0), ("u_nrm_deltas", 1), ("u_active", 2)):
                if name in prog:
                    prog[name].value = unit
        #: MSAA samples per pixel actually used (0 unless the mode is msaa).
        self.samples = min(samples, int(ctx.max_samples)) if self.antialias == "msaa" else 0
        if self.antialias == "msaa" and self.samples <= 1:
            self.antialias, self.samples = "none", 0
        size = (self.width, self.height)
        # _fbo_draw is what the scene is drawn into, _fbo what read() reads: the same framebuffer
        # without antialiasing, the MSAA resolve target, or the edge filter's output.
        self._edge_aa: tuple[Any, Any, Any] | None = None
        if self.antialias == "fxaa":
            frame = self._keep(ctx.texture(size, 4))
            frame.filter = (ctx.LINEAR, ctx.LINEAR)
            frame.repeat_x = frame.repeat_y = False
            colour = frame
        else:
            colour = self._keep(ctx.renderbuffer(size, 4, samples=self.samples))
        self._fbo_draw = self._keep(
            ctx.framebuffer(
                color_attachments=[colour],
                depth_attachment=self._keep(ctx.depth_renderbuffer(size, samples=self.samples)),
            )
        )
        self._fbo = (
            self._fbo_draw
            if self.antialias == "none"
            else self._keep(
                ctx.framebuffer(color_attachments=[self._keep(ctx.renderbuffer(size, 4))])
            )
        )
        if self.antialias == "fxaa":
            prog = self._keep(
                ctx.program(vertex_shader=_FULLSCREEN_VS, fragment_shader=_EDGE_AA_FS)
            )
            prog["u_frame"].value = 0
            prog["u_texel"].value = (1.0 / self.width, 1.0 / self.height)
            prog["u_last"].value = (self.width - 1, self.height - 1)
            prog["u_search_steps"].value = _EDGE_SEARCH_STEPS
            self._edge_aa = (prog, self._keep(ctx.vertex_array(prog, [])), frame)
        index = {name: i for i, name in enumerate(self.target_names)}
        self._prims: list[_GpuPrimitive] = []
        for mesh in self.model.meshes:
            mesh_targets = np.array([index[n] for n in mesh.target_names], dtype=np.int64)
            for prim in mesh.primitives:
                self._prims.append(self._upload(prim, mesh_targets))

    def _delta_texture(self, deltas: F32) -> Any:
        texels = deltas.reshape(-1, 3)
        rows = max(1, -(-texels.shape[0] // _DELTA_ROW))
        limit = int(self.ctx.info.get("GL_MAX_TEXTURE_SIZE", 8192))
        if rows > limit:
            raise RenderError(
                f"{texels.shape[0]} morph texels need {rows} rows, over GL_MAX_TEXTURE_SIZE {limit}"
            )
        padded = np.zeros((rows * _DELTA_ROW, 3), dtype=np.float32)
        padded[: texels.shape[0]] = texels
        tex = self.ctx.texture((_DELTA_ROW, rows), 3, padded.tobytes(), dtype="f4")
        tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        return self._keep(tex)

    def _upload(self, prim: Primitive, mesh_targets: npt.NDArray[np.int64]) -> _GpuPrimitive:
        ctx = self.ctx
        n = prim.vertex_count
        prog = self._draw_programs[prim.colors is not None]
        pos = self._keep(ctx.buffer(np.ascontiguousarray(prim.positions, np.float32).tobytes()))
        nrm = self._keep(ctx.buffer(np.ascontiguousarray(prim.normals, np.float32).tobytes()))
        colour: list[tuple[Any, str, str]] = []
        if prim.colors is not None:
            col = self._keep(ctx.buffer(np.ascontiguousarray(prim.colors, np.float32).tobytes()))
            colour = [(col, "3f", "in_col")]
        ibo = self._keep(ctx.buffer(np.ascontiguousarray(prim.indices, np.uint32).tobytes()))
        t = max(prim.target_count, 1)
        shape = (t, n, 3)
        tp = prim.target_positions if prim.target_count else np.zeros(shape, np.float32)
        tn = prim.target_normals if prim.target_count else np.zeros(shape, np.float32)
        pos_tex = self._delta_texture(tp)
        nrm_tex = self._delta_texture(tn)
        active = self._keep(ctx.texture((t, 1), 2, dtype="f4"))
        active.filter = (ctx.NEAREST, ctx.NEAREST)
        vao = self._keep(
            ctx.vertex_array(
                prog,
                [(pos, "3f", "in_pos"), (nrm, "3f", "in_nrm"), *colour],
                index_buffer=ibo,
                index_element_size=4,
            )
        )
        feedback_vao = self._keep(
            ctx.vertex_array(self._feedback, [(pos, "3f", "in_pos"), (nrm, "3f", "in_nrm")])
        )
        gp = _GpuPrimitive(prim, mesh_targets, prog, vao, feedback_vao, active, [pos_tex, nrm_tex])
        if self.morph == "cpu":
            cpu_pos = self._keep(ctx.buffer(reserve=n * 12, dynamic=True))
            cpu_nrm = self._keep(ctx.buffer(reserve=n * 12, dynamic=True))
            gp.cpu_buffers = (cpu_pos, cpu_nrm)
            gp.cpu_vao = self._keep(
                ctx.vertex_array(
                    prog,
                    [(cpu_pos, "3f", "in_pos"), (cpu_nrm, "3f", "in_nrm"), *colour],
                    index_buffer=ibo,
                    index_element_size=4,
                )
            )
        return gp

    # --- per frame ------------------------------------------------------------------------------
    def _bind_weights(self, gp: _GpuPrimitive, weights: F32, prog: Any) -> None:
        local = weights[gp.mesh_targets] if gp.mesh_targets.size else np.zeros(0, np.float32)
        active = np.flatnonzero(local)
        pairs = np.zeros((max(gp.prim.target_count, 1), 2), dtype=np.float32)
        pairs[: active.size, 0] = active
        pairs[: active.size, 1] = local[active]
        gp.active.write(pairs.tobytes())
        gp.resources[0].use(0)
        gp.resources[1].use(1)
        gp.active.use(2)
        prog["u_active_count"].value = int(active.size)
        prog["u_vertex_count"].value = gp.prim.vertex_count

    def _weights(self, weights: npt.ArrayLike | None) -> F32:
        if weights is None:
            return np.zeros(len(self.target_names), dtype=np.float32)
        return sanitize_weights(weights, len(self.target_names))

    def weights_by_name(self, named: dict[str, float]) -> F32:
        """A weight vector from a name -> weight mapping; unknown names are ignored."""
        w = np.zeros(len(self.target_names), dtype=np.float32)
        for i, name in enumerate(self.target_names):
            if name in named:
                w[i] = named[name]
        return w

    def _bind_pose(self, prog: Any, pose: Pose | None, primitive: int) -> None:
        """Set the pose uniforms of `prog` for one primitive (identity where undriven)."""
        rig = self.pose_rig
        head = unit_quat(pose.head if pose is not None else None)
        eyes = unit_quat(pose.eyes if pose is not None and rig.eyes is not None else None)
        centres = rig.eyes or ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        values = {
            "u_head_q": tuple(float(v) for v in head),
            "u_head_pivot": rig.head_pivot,
            "u_neck": rig.neck,
            "u_eye_q": tuple(float(v) for v in eyes),
            "u_eye_left": centres[0],
            "u_eye_right": centres[1],
            "u_mid_x": rig.mid_x,
            "u_is_eye": int(rig.eye_primitives[primitive] and rig.eyes is not None),
            "u_posed": int(pose is not None and pose.head is not None)
            + 2 * int(pose is not None and pose.eyes is not None and rig.eyes is not None),
        }
        for name, value in values.items():
            if name in prog:
                prog[name].value = value

    def draw(self, weights: npt.ArrayLike | None = None, pose: Pose | None = None) -> None:
        """Draw one frame into the framebuffer without reading it back (see :meth:`read`).

        `pose` turns the head and the eyes (unit quaternions in glTF's frame, relative to rest;
        :mod:`morph_gpu.pose`); None draws the rest pose.
        """
        w = self._weights(weights)
        ctx = self.ctx
        self._fbo_draw.use()
        ctx.viewport = (0, 0, self.width, self.height)
        r, g, b, a = self.background
        self._fbo_draw.clear(r, g, b, a, depth=1.0)
        ctx.enable(ctx.DEPTH_TEST)
        ctx.disable(ctx.CULL_FACE)
        view_proj = self.camera.view_projection(self.width / self.height)
        eye = tuple(float(v) for v in self.camera.eye())
        for prog in self._draw_programs.values():
            prog["u_view_proj"].write(view_proj)
            if "u_eye" in prog:
                prog["u_eye"].value = eye
        for i, gp in enumerate(self._prims):
            mat = gp.prim.material
            prog = gp.program
            self._bind_pose(prog, pose, i)
            shininess = max(2.0 / max(mat.roughness**4, 1e-4) - 2.0, 1.0)
            wrap = 0.35 if mat.name == "skin" else 0.0
            material = {
                "u_base_color": mat.base_color,
                "u_shininess": shininess,
                "u_spec_norm": (shininess + 8.0) / (8.0 * math.pi),
                "u_wrap": wrap,
                "u_wrap_norm": 1.0 / (1.0 + wrap),
                "u_double_sided": int(mat.double_sided),
            }
            # A fragment shader that does not read one (a simpler one swapped in, as the
            # benchmark does) has it optimised away.
            for name, value in material.items():
                if name in prog:
                    prog[name].value = value
            if gp.cpu_vao is not None and gp.cpu_buffers is not None:
                local = w[gp.mesh_targets] if gp.mesh_targets.size else np.zeros(0, np.float32)
                prim = gp.prim
                gp.cpu_buffers[0].write(
                    blend_positions(prim.positions, prim.target_positions, local).tobytes()
                )
                gp.cpu_buffers[1].write(
                    blend_normals(prim.normals, prim.target_normals, local).tobytes()
                )
                # The vertices arrive blended: no active targets (a uniform, no texture upload).
                prog["u_active_count"].value = 0
                gp.cpu_vao.render(ctx.TRIANGLES)
            else:
                self._bind_weights(gp, w, prog)
                gp.vao.render(ctx.TRIANGLES)
        if self.antialias == "msaa":
            ctx.copy_framebuffer(self._fbo, self._fbo_draw)
        elif self._edge_aa is not None:
            _, quad, frame = self._edge_aa
            self._fbo.use()
            ctx.disable(ctx.DEPTH_TEST)
            frame.use(0)
            quad.render(ctx.TRIANGLES, vertices=3)

    def read(self) -> npt.NDArray[np.uint8]:
        """The last drawn frame as (H, W, 4) RGBA, top row first."""
        data = self._fbo.read(components=4, alignment=1)
        img = np.frombuffer(data, dtype=np.uint8).reshape(self.height, self.width, 4)
        return np.ascontiguousarray(img[::-1])

    def render(
        self, weights: npt.ArrayLike | None = None, pose: Pose | None = None
    ) -> npt.NDArray[np.uint8]:
        """Draw and read back one frame at `weights` (by ``target_names``; None = neutral),
        turned by `pose` (None = rest)."""
        self.draw(weights, pose)
        return self.read()

    def render_batch(
        self, weights: npt.ArrayLike, poses: Sequence[Pose | None] | None = None
    ) -> npt.NDArray[np.uint8]:
        """Render F frames from an (F, T) weight array (and F poses) into (F, H, W, 4)."""
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 2:
            raise RenderError(f"expected an (F, T) weight array, got shape {w.shape}")
        if poses is not None and len(poses) != w.shape[0]:
            raise RenderError(f"{len(poses)} poses for {w.shape[0]} frames")
        out = np.empty((w.shape[0], self.height, self.width, 4), dtype=np.uint8)
        for i, row in enumerate(w):
            out[i] = self.render(row, None if poses is None else poses[i])
        return out

    def blended(
        self, weights: npt.ArrayLike | None = None, pose: Pose | None = None
    ) -> list[tuple[F32, F32]]:
        """GPU-blended and posed (positions, normals) per primitive, read back from float
        render targets.

        The same shader code as :meth:`draw` writes each vertex's result to its own texel, so
        this is what the GPU draws, for comparison with :mod:`morph_gpu.blend` and
        :func:`morph_gpu.pose.apply_pose`.
        """
        w = self._weights(weights)
        ctx = self.ctx
        out = []
        for i, gp in enumerate(self._prims):
            n = gp.prim.vertex_count
            size = (min(n, _DELTA_ROW), -(-n // _DELTA_ROW))
            targets = [ctx.texture(size, 4, dtype="f4") for _ in range(2)]
            fbo = ctx.framebuffer(color_attachments=targets)
            try:
                fbo.use()
                ctx.viewport = (0, 0, *size)
                fbo.clear(0.0, 0.0, 0.0, 0.0)
                ctx.disable(ctx.DEPTH_TEST | ctx.BLEND)
                self._bind_weights(gp, w, self._feedback)
                self._bind_pose(self._feedback, pose, i)
                self._feedback["u_target_size"].value = size
                gp.feedback_vao.render(ctx.POINTS, vertices=n)
                pos, nrm = (
                    np.frombuffer(fbo.read(components=4, attachment=i, dtype="f4"), np.float32)
                    .reshape(-1, 4)[:n, :3]
                    .copy()
                    for i in range(2)
                )
            finally:
                fbo.release()
                for tex in targets:
                    tex.release()
            out.append((pos, nrm))
        return out

    def close(self) -> None:
        """Release every GL object (and the context when the renderer created it)."""
        for obj in reversed(self._resources):
            obj.release()
        self._resources.clear()
        if self._owns_context and self.ctx is not None:
            self.ctx.release()
            self.ctx = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def save_png(image: npt.NDArray[np.uint8], path: str | Sequence[str]) -> None:
    """Write an (H, W, 4) RGBA frame as PNG (Pillow)."""
    from PIL import Image

    Image.fromarray(image, "RGBA").save(str(path), optimize=True)
