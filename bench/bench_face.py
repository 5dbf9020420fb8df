"""The default face's render cost, against an earlier face: ``python -m bench face``.

Both faces are drawn by the same renderer on the same EGL context at 512 x 512, the loops
interleaved (``bench.bench_render._costs``), with weights that change every frame (a random
third of the targets active, as when an utterance drives the face); the cost is the median CPU
time per frame (this process and llvmpipe's threads) with read-back. The earlier face is a GLB
named by ``EMOMORPH_BENCH_OLD_FACE`` (for example the face of an older commit, written with
``emomorph face --out``); without it only the current face is measured. The posed rows turn the
head and the eyes on every frame (the vertex shader's pose, :mod:`morph_gpu.pose`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.bench_render import _costs
from morph_gpu import default_face, default_face_glb, load
from morph_gpu.face import build_face
from morph_gpu.model import MorphModel
from morph_gpu.pose import quat_about
from morph_gpu.render import Renderer, create_context
from schemas.channels import Pose

TITLE = "The default face: render cost of the sculpted face against the earlier one"


def _weights(count: int, frames: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.0, 1.0, (frames, count)).astype(np.float32)
    w[rng.uniform(size=w.shape) < 2 / 3] = 0.0
    return w


def _loop(renderer: Renderer, posed: bool) -> Callable[[], None]:
    w = _weights(len(renderer.target_names), 64)
    poses = [
        Pose(
            head=quat_about((0.2, 1.0, 0.1), 12.0 * np.sin(i / 7)),
            eyes=quat_about((1.0, 0.4, 0.0), 10.0 * np.cos(i / 5)),
        )
        for i in range(64)
    ]
    state = {"i": 0}

    def step() -> None:
        i = state["i"] % 64
        state["i"] += 1
        renderer.render(w[i], poses[i] if posed else None)

    return step


def _describe(model: MorphModel) -> tuple[int, int, int]:
    prims = [p for m in model.meshes for p in m.primitives]
    return sum(p.vertex_count for p in prims), len(model.target_names), len(prims)


def run(quick: bool) -> str:
    """Measure and return the Markdown section."""
    seconds = 1.0 if quick else 6.0
    load_start = os.getloadavg()[0]
    faces: dict[str, MorphModel] = {}
    old = os.environ.get("EMOMORPH_BENCH_OLD_FACE")
    if old:
        faces["earlier face"] = load(Path(old))
    faces["sculpted face"] = default_face()
    c0 = time.process_time()
    build_face()
    build_s = time.process_time() - c0
    ctx = create_context()
    rows = []
    try:
        for antialias in ("fxaa", "msaa"):
            renderers = {
                name: Renderer(m, 512, 512, antialias=antialias, context=ctx)
                for name, m in faces.items()
            }
            steps: dict[str, Callable[[], None]] = {}
            for name, r in renderers.items():
                steps[f"{name}|False"] = _loop(r, False)
                if name == "sculpted face":
                    steps[f"{name}|True"] = _loop(r, True)
            for key, (_, ms) in _costs(steps, seconds).items():
                name, posed = key.split("|")
                rows.append((antialias, name, posed == "True", ms))
            for r in renderers.values():
                r.close()
    finally:
        ctx.release()
    load_end = os.getloadavg()[0]
    lines = [
        "Drawn and read back at 512 x 512 on llvmpipe, a random third of the targets active "
        "and changing every frame; median CPU ms per frame (this process and llvmpipe's "
        "threads), loops interleaved. "
        f"Building the sculpted face from scratch took {build_s:.1f} s of CPU in this run "
        "(the face cache keeps it between processes). "
        f"Load average (1 min): {load_start:.1f} at the start, {load_end:.1f} at the end, on "
        f"{os.cpu_count()} cores shared with other work; run under `nice -n 10`.",
        "",
        "| face | vertices | targets | primitives | GLB |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    sizes = {"sculpted face": len(default_face_glb())}
    if old:
        sizes["earlier face"] = Path(old).stat().st_size
    for name, model in faces.items():
        v, t, p = _describe(model)
        lines.append(f"| {name} | {v:,} | {t} | {p} | {sizes[name] / 1e6:.1f} MB |")
    lines += [
        "",
        "| antialiasing | face | pose | CPU ms / frame |",
        "| --- | --- | --- | ---: |",
    ]
    for antialias, name, turning, ms in rows:
        pose = "head and eyes turning" if turning else "none"
        lines.append(f"| {antialias} | {name} | {pose} | {ms:.1f} |")
    return "\n".join(lines)
