"""Renderer throughput: frames per second at 512x512, ours beside a raw moderngl loop.

Synthetic spheres of 10k and 100k vertices with 6 and 52 morph targets, every target active (the
worst case for our active-target list). Loops on the same EGL context and mesh:

- the peer raw loop, a minimal Lambert shader, at 4x MSAA and without antialiasing:
  ``raw attributes`` (6 targets) has the deltas as vertex attributes, the paper's approach,
  which GL_MAX_VERTEX_ATTRIBS (16) caps; ``raw static`` (52 targets) does no morphing at all
  (the floor any renderer pays);
- :class:`morph_gpu.render.Renderer` as it comes (``antialias="auto"``, ``morph="auto"``), and
  with each antialiasing mode set, lit (our shading) or with the raw loop's Lambert fragment
  shader swapped in, plus the delta-texture path (``morph="gpu"``).

Every row's overhead is against the peer at the same MSAA sample count, so a Lambert row's
overhead is our machinery alone (the morph through numpy or the delta textures, uploads, state
changes, the edge filter where used), and a lit row's adds our shading choice.

The loops run interleaved, several rounds each, so a burst of load from other jobs hits all of
them. Cost is CPU time per frame (``time.process_time``: this process and llvmpipe's threads),
the median over all frames; fps is from the fastest frame. Overhead is morph_gpu's CPU time per
frame over the peer raw loop's, for the same target count where the raw loop can do it. numpy
blend time is the reference blend at 100k vertices.

Two more tables on the default face: what a process pays to get it (a fresh interpreter each,
cold build with the cache off, then a cache hit), and the MJPEG render worker's frame rate
(render process, changing weights, so every frame is drawn and encoded).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from morph_gpu.blend import blend_normals, blend_positions
from morph_gpu.model import Material, MorphMesh, MorphModel, Primitive
from morph_gpu.render import Camera, Renderer, create_context

TITLE = "Renderer (morph_gpu)"
SIZE = 512

_RAW_VS = """
#version 330
uniform mat4 u_view_proj;
uniform float u_w[16];
in vec3 in_pos;
in vec3 in_nrm;
%DECL%
out vec3 v_nrm;
void main() {
    vec3 p = in_pos;
    %SUM%
    v_nrm = in_nrm;
    gl_Position = u_view_proj * vec4(p, 1.0);
}
"""
_RAW_FS = """
#version 330
in vec3 v_nrm;
out vec4 frag;
void main() {
    float lambert = max(dot(normalize(v_nrm), vec3(0.3, 0.5, 0.8)), 0.0);
    frag = vec4(vec3(0.2 + 0.8 * lambert), 1.0);
}
"""


def sphere_model(vertices: int, targets: int, seed: int = 0) -> MorphModel:
    """A UV sphere of about `vertices` vertices with `targets` smooth random morph targets."""
    rows = int(np.sqrt(vertices / 2))
    cols = vertices // rows
    th, ph = np.meshgrid(
        np.linspace(0.01, np.pi - 0.01, rows),
        np.linspace(0, 2 * np.pi, cols, endpoint=False),
        indexing="ij",
    )
    nrm = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(
        -1, 3
    )
    pos = nrm * 0.1
    idx = np.arange(rows * cols).reshape(rows, cols)
    c = np.arange(cols)
    tris = np.concatenate(
        [
            np.stack([idx[r, c], idx[r + 1, c], idx[r + 1, (c + 1) % cols]], 1)
            for r in range(rows - 1)
        ]
        + [
            np.stack([idx[r, c], idx[r + 1, (c + 1) % cols], idx[r, (c + 1) % cols]], 1)
            for r in range(rows - 1)
        ]
    )
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(targets, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    bumps = np.exp(-np.sum((nrm[None] - centres[:, None]) ** 2, -1) / 0.1)
    t_pos = (bumps[..., None] * nrm[None] * 0.02).astype(np.float32)
    t_nrm = np.zeros_like(t_pos)
    prim = Primitive(
        pos.astype(np.float32),
        nrm.astype(np.float32),
        tris.astype(np.uint32),
        t_pos,
        t_nrm,
        material=Material("bench"),
    )
    return MorphModel((MorphMesh("sphere", tuple(f"t{i}" for i in range(targets)), (prim,)),))


def _costs(steps: dict[str, Callable[[], None]], seconds: float) -> dict[str, tuple[float, float]]:
    """(fps from the fastest frame, median CPU ms per frame) of each loop, run interleaved."""
    for step in steps.values():
        step()  # warm-up: shader compile, first allocation
    rounds = 4
    wall: dict[str, list[float]] = {name: [] for name in steps}
    cpu: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(rounds):
        for name, step in steps.items():
            end = time.perf_counter() + seconds / rounds
            while time.perf_counter() < end or len(wall[name]) < 3:
                c0, t0 = time.process_time(), time.perf_counter()
                step()
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
    # The fastest frame: on a shared machine other jobs only ever add wall time; CPU time is
    # what a frame costs whatever else runs.
    return {n: (1.0 / min(wall[n]), 1e3 * float(np.median(cpu[n]))) for n in steps}


class _RawLoop:
    """A minimal moderngl draw loop on the same context and framebuffer setup."""

    def __init__(self, ctx: Any, model: MorphModel, targets: int, samples: int) -> None:
        prim = model.meshes[0].primitives[0]
        decl = "\n".join(f"in vec3 in_t{i};" for i in range(targets))
        total = "\n    ".join(f"p += u_w[{i}] * in_t{i};" for i in range(targets))
        self.ctx = ctx
        self.prog = ctx.program(
            vertex_shader=_RAW_VS.replace("%DECL%", decl).replace("%SUM%", total),
            fragment_shader=_RAW_FS,
        )
        self.buffers = [ctx.buffer(prim.positions.tobytes()), ctx.buffer(prim.normals.tobytes())]
        content = [(self.buffers[0], "3f", "in_pos"), (self.buffers[1], "3f", "in_nrm")]
        for i in range(targets):
            self.buffers.append(ctx.buffer(prim.target_positions[i].tobytes()))
            content.append((self.buffers[-1], "3f", f"in_t{i}"))
        self.ibo = ctx.buffer(prim.indices.tobytes())
        self.vao = ctx.vertex_array(self.prog, content, index_buffer=self.ibo, index_element_size=4)
        size = (SIZE, SIZE)
        self.samples = samples
        self.color = ctx.renderbuffer(size, 4, samples=samples)
        self.depth = ctx.depth_renderbuffer(size, samples=samples)
        self.fbo_ms = ctx.framebuffer([self.color], self.depth)
        self.resolve_rb = ctx.renderbuffer(size, 4)
        self.fbo = ctx.framebuffer([self.resolve_rb]) if samples else self.fbo_ms
        cam = Camera.framing(model)
        self.prog["u_view_proj"].write(cam.view_projection(1.0))
        if targets:
            self.prog["u_w"].value = [0.5] * self.prog["u_w"].array_length

    def frame(self, read: bool) -> None:
        self.fbo_ms.use()
        self.fbo_ms.clear(0.1, 0.1, 0.1, 1.0, depth=1.0)
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self.vao.render()
        if self.samples:
            self.ctx.copy_framebuffer(self.fbo, self.fbo_ms)
        if read:
            self.fbo.read(components=4)
        else:
            self.ctx.finish()

    def release(self) -> None:
        for obj in [
            self.vao,
            self.ibo,
            *self.buffers,
            self.prog,
            *({self.fbo_ms, self.fbo}),
            self.color,
            self.depth,
            self.resolve_rb,
        ]:
            obj.release()


_LAMBERT_FS = """
#version 330
uniform vec4 u_base_color;
in vec3 v_nrm;
#ifdef VERTEX_COLOR
in vec3 v_col;
#else
const vec3 v_col = vec3(1.0);
#endif
out vec4 frag;
void main() {
    // The peer's shading; the renderer skips the uniforms of ours that this does not read.
    float lambert = max(dot(normalize(v_nrm), vec3(0.3, 0.5, 0.8)), 0.0);
    frag = vec4(vec3(0.2 + 0.8 * lambert) * v_col * u_base_color.rgb, 1.0);
}
"""


#: Our variants: label -> (antialias, samples, Lambert shader, morph, also with read-back).
_VARIANTS: dict[str, tuple[str, int, bool, str, bool]] = {
    "as it comes": ("auto", 4, False, "auto", True),
    "msaa, lit": ("msaa", 4, False, "auto", True),
    "msaa, Lambert": ("msaa", 4, True, "auto", False),
    "none, lit": ("none", 4, False, "auto", False),
    "none, Lambert": ("none", 4, True, "auto", True),
    "fxaa, Lambert": ("fxaa", 4, True, "auto", False),
    "none, Lambert, morph=gpu": ("none", 4, True, "gpu", False),
}


def _renderer(ctx: Any, model: MorphModel, variant: tuple[str, int, bool, str, bool]) -> Renderer:
    import morph_gpu.render as render_module

    antialias, samples, lambert, morph, _ = variant
    shader = render_module._DRAW_FS
    if lambert:
        render_module._DRAW_FS = _LAMBERT_FS
    try:
        return Renderer(
            model, SIZE, SIZE, antialias=antialias, samples=samples, context=ctx, morph=morph
        )
    finally:
        render_module._DRAW_FS = shader


def _aa_label(antialias: str, samples: int) -> str:
    return f"{samples}x MSAA" if antialias == "msaa" else antialias


def _measure(ctx: Any, vertices: int, targets: int, seconds: float) -> list[tuple[Any, ...]]:
    """Rows (vertices, targets, read-back, label, AA, fps, CPU ms, peer, peer AA, peer fps,
    peer CPU ms) for one mesh and target count."""
    model = sphere_model(vertices, targets)
    weights = np.full(targets, 0.5, np.float32)
    attributes = targets <= 14
    peer = "raw attributes" if attributes else "raw static"
    raws = {
        samples: _RawLoop(ctx, model, targets if attributes else 0, samples) for samples in (4, 0)
    }
    renderers = {label: _renderer(ctx, model, v) for label, v in _VARIANTS.items()}
    rows = []
    try:
        for read in (False, True):
            steps: dict[str, Callable[[], None]] = {
                f"peer {samples}": lambda read=read, loop=loop: loop.frame(read)
                for samples, loop in raws.items()
            }
            for label, r in renderers.items():
                if read and not _VARIANTS[label][4]:
                    continue

                def ours(r: Renderer = r, read: bool = read) -> None:
                    if read:
                        r.render(weights)
                    else:
                        r.draw(weights)
                        ctx.finish()

                steps[label] = ours
            costs = _costs(steps, seconds)
            for label, r in renderers.items():
                if label not in costs:
                    continue
                peer_samples = 4 if r.antialias == "msaa" else 0
                rows.append(
                    (
                        vertices,
                        targets,
                        "yes" if read else "no",
                        label,
                        _aa_label(r.antialias, r.samples),
                        *costs[label],
                        peer,
                        _aa_label("msaa" if peer_samples else "none", peer_samples),
                        *costs[f"peer {peer_samples}"],
                    )
                )
    finally:
        for r in renderers.values():
            r.close()
        for loop in raws.values():
            loop.release()
    return rows


_FACE_PROBE = (
    "import time; t = time.process_time(); w = time.perf_counter(); import morph_gpu; "
    "morph_gpu.default_face(); print(time.process_time() - t, time.perf_counter() - w)"
)


def face_costs(runs: int) -> list[tuple[str, float, float]]:
    """(case, CPU s, wall s) for getting ``default_face()`` in a fresh process: cache off (the
    build), then a warm cache (fastest of ``runs``)."""
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        for case, env in (
            ("build (cache off)", {"EMOMORPH_FACE_CACHE": "0"}),
            ("first use, empty cache (build + write)", {"XDG_CACHE_HOME": cache}),
            ("cache hit", {"XDG_CACHE_HOME": cache}),
        ):
            best = None
            for _ in range(runs if case == "cache hit" else 1):
                out = subprocess.run(
                    [sys.executable, "-c", _FACE_PROBE],
                    env={**os.environ, "OMP_NUM_THREADS": "1", **env},
                    capture_output=True,
                    check=True,
                    text=True,
                    timeout=600,
                )
                cpu, wall = (float(v) for v in out.stdout.split())
                best = (cpu, wall) if best is None or cpu < best[0] else best
            assert best is not None
            rows.append((case, *best))
    return rows


_WORKER_AA = {"msaa": "4x MSAA", "none": "no antialiasing", "fxaa": "edge filter (fxaa)"}


def mjpeg_rates(seconds: float) -> list[tuple[str, int, float, float]]:
    """(mode, side, frames/s, mean JPEG bytes) of the render worker, weights changing."""
    from morph_gpu.mjpeg import RenderWorker

    rows = []
    for antialias, side in (
        ("msaa", 160),
        ("msaa", 320),
        ("none", 320),
        ("fxaa", 160),
        ("fxaa", 320),
    ):
        with RenderWorker(isolation="process", antialias=antialias, samples=4) as worker:
            names = worker.target_names
            weights = np.zeros(len(names), np.float32)
            worker.render_jpeg(weights, (side, side))
            count, size, k = 0, 0, 0
            end = time.perf_counter() + seconds
            began = time.perf_counter()
            while time.perf_counter() < end:
                k += 1
                weights[names.index("mouthOpen")] = (k % 10) / 10
                weights[names.index("happy")] = (k % 7) / 7
                size += len(worker.render_jpeg(weights, (side, side)))
                count += 1
            rate = count / (time.perf_counter() - began)
            mode = f"render process, {_WORKER_AA[antialias]}"
            rows.append((mode, side, rate, size / max(count, 1)))
    return rows


def run(quick: bool) -> str:
    """Measure and return the Markdown section."""
    seconds = 0.4 if quick else 1.5
    ctx = create_context()
    renderer_name = ctx.info.get("GL_RENDERER", "unknown")
    rows: list[tuple[Any, ...]] = []
    try:
        for vertices in (10_000, 100_000):
            for targets in (6, 52):
                rows += _measure(ctx, vertices, targets, seconds)
        blend_rows = []
        # One BLAS thread: on a shared 2-core machine OpenBLAS's threads only oversubscribe.
        limits = threadpool_limits(limits=1)
        for targets in (6, 52):
            prim = sphere_model(100_000, targets).meshes[0].primitives[0]
            w = np.full(targets, 0.5, np.float32)
            times = []
            for _ in range(5 if quick else 20):
                t0 = time.perf_counter()
                blend_positions(prim.positions, prim.target_positions, w)
                times.append(time.perf_counter() - t0)
            t_pos = min(times) * 1e3
            times = []
            for _ in range(5 if quick else 20):
                t0 = time.perf_counter()
                blend_normals(prim.normals, prim.target_normals, w)
                times.append(time.perf_counter() - t0)
            blend_rows.append((prim.vertex_count, targets, t_pos, min(times) * 1e3))
        limits.restore_original_limits()
    finally:
        ctx.release()
    faces = face_costs(2 if quick else 3)
    streams = mjpeg_rates(2.0 if quick else 5.0)

    load = os.getloadavg()
    lines = [
        f"GL renderer `{renderer_name}`, {platform.machine()}, {SIZE}x{SIZE}, every target "
        "active at weight 0.5; loops interleaved; CPU ms per frame is the median (this process "
        "and llvmpipe's threads), fps the fastest frame"
        f"{' (quick run)' if quick else ''}; load average {load[0]:.2f} / {load[1]:.2f} / "
        f"{load[2]:.2f} (1 / 5 / 15 min) at the end of the run. morph_gpu rows: antialiasing "
        '(`as it comes` is `antialias="auto"`), and lit (our shading) or with the peer\'s '
        "Lambert fragment shader. Overhead: morph_gpu's CPU time per frame over the peer raw "
        "loop's at the same MSAA sample count (raw attributes: the paper's deltas as vertex "
        "attributes; raw static: no morphing, for target counts over the 16-attribute limit); "
        "on Lambert rows it is our machinery alone.",
        "",
        "| vertices | targets | read-back | morph_gpu | AA | fps | CPU ms | peer | peer AA "
        "| peer fps | peer CPU ms | overhead |",
        "| ---: | ---: | :---: | --- | --- | ---: | ---: | --- | --- | ---: | ---: | ---: |",
    ]
    for v, t, read, name, aa, fps, ms, peer, peer_aa, pfps, pms in rows:
        over = (ms / pms - 1.0) * 100.0
        lines.append(
            f"| {v:,} | {t} | {read} | {name} | {aa} | {fps:.1f} | {ms:.1f} | {peer} "
            f"| {peer_aa} | {pfps:.1f} | {pms:.1f} | {over:+.0f} % |"
        )
    lines += [
        "",
        "numpy reference blend (`morph_gpu.blend`), all targets active, one BLAS thread, "
        "fastest of the runs:",
        "",
        "| vertices | targets | positions ms | normals (renormalised) ms |",
        "| ---: | ---: | ---: | ---: |",
    ]
    lines += [f"| {v:,} | {t} | {p:.2f} | {n:.2f} |" for v, t, p, n in blend_rows]
    lines += [
        "",
        "The default face in a fresh process (`import morph_gpu; default_face()`, one BLAS "
        "thread; cache hit: fastest of the runs):",
        "",
        "| case | CPU s | wall s |",
        "| --- | ---: | ---: |",
    ]
    lines += [f"| {case} | {cpu:.2f} | {wall:.2f} |" for case, cpu, wall in faces]
    lines += [
        "",
        "MJPEG render worker (`RenderWorker(isolation='process')`, the default face, weights "
        "changing every frame so each is drawn and encoded, JPEG quality 80), frames back to back:",
        "",
        "| worker | side px | frames/s | JPEG bytes |",
        "| --- | ---: | ---: | ---: |",
    ]
    lines += [f"| {m} | {side} | {rate:.1f} | {size:,.0f} |" for m, side, rate, size in streams]
    return "\n".join(lines) + "\n"
