"""``emomorph render FILE --out OUT.mp4``: speech in, a rendered face video with the audio out.

Audio -> :func:`predictor.extract_audio` -> :func:`predictor.predict` (sentence magnitudes and the
voice envelope) -> :class:`agent_bridge.animation.Engine` (weights per frame, at the engine's
30 fps unless ``--fps`` says otherwise) -> :class:`morph_gpu.render.Renderer` -> ffmpeg (H.264 +
AAC with the original audio). When ``--out`` is a folder, or no ``ffmpeg`` is on PATH, frames
are written as PNGs (``frame_00000.png`` ...) instead and the audio is not muxed.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from agent_bridge.commands._output import say as _say

NAME = "render"
HELP = "render a face video from a speech file (predictor -> animation -> GL renderer)"
ORDER = 61


_VIDEO_SUFFIXES = {".mp4", ".mkv", ".mov", ".webm"}
#: Largest frame side and frame count accepted from the command line.
MAX_SIDE = 2048
MAX_FRAMES = 30 * 60 * 10


def _size(text: str) -> tuple[int, int]:
    try:
        w, _, h = text.lower().partition("x")
        size = (int(w), int(h or w))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be N or WxH, got {text!r}") from None
    if not all(16 <= v <= MAX_SIDE for v in size):
        raise argparse.ArgumentTypeError(f"each side must be within 16..{MAX_SIDE}")
    if any(v % 2 for v in size):
        raise argparse.ArgumentTypeError("sides must be even (H.264 with yuv420p needs it)")
    return size


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("file", type=Path, help="speech audio (WAV, FLAC, ...)")
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="OUT.mp4 (or .mkv/.mov/.webm) for a video, or a folder for PNGs",
    )
    parser.add_argument(
        "--model", type=Path, default=None, help="predictor model (default: the shipped model)"
    )
    parser.add_argument(
        "--profile",
        default="emotion",
        help="rig profile: emotion, arkit, vrm or a profile file (default emotion)",
    )
    parser.add_argument("--size", type=_size, default=(512, 512), help="N or WxH (default 512)")
    parser.add_argument(
        "--fps", type=float, default=None, help="frame rate (default: the engine's, 30)"
    )
    parser.add_argument(
        "--face",
        type=Path,
        default=None,
        help="a .glb/.gltf face to render (default: the built-in face)",
    )
    parser.add_argument(
        "--mouth",
        choices=("envelope", "oscillator"),
        default="envelope",
        help="talking mouth from the voice envelope or the paper's oscillator",
    )
    parser.add_argument(
        "--antialias",
        choices=("auto", "msaa", "fxaa", "none"),
        default="auto",
        help="antialiasing: auto (a post-process edge filter on a software rasteriser such as "
        "llvmpipe, 4x MSAA on a GPU), msaa, fxaa or none",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="the bridge's settings file: its [animation.eyes] and [animation.head] tune the "
        "living face (docs/BRIDGE.md)",
    )
    parser.add_argument(
        "--agent",
        default=None,
        help="animate as this agent: its seed (the blinks and nods the bridge shows it) and "
        "its [animation.agents.AGENT.*] settings (default: seed 0, no overrides)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.quiet, self.start = total, quiet, time.perf_counter()

    def update(self, done: int) -> None:
        if self.quiet or (done % 5 and done != self.total):
            return
        width = 30
        filled = int(width * done / max(self.total, 1))
        rate = done / max(time.perf_counter() - self.start, 1e-9)
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} frames, {rate:.1f} fps"
        )
        if done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _ffmpeg_command(
    ffmpeg: str, size: tuple[int, int], fps: float, audio: Path, out: Path
) -> list[str]:
    return [
        ffmpeg,
        "-hide_banner",
        "-loglevel",
        "error",
        "-y",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgba",
        "-s",
        f"{size[0]}x{size[1]}",
        "-r",
        f"{fps:g}",
        "-i",
        "-",
        "-i",
        str(audio),
        "-map",
        "0:v",
        "-map",
        "1:a",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-preset",
        "veryfast",
        "-crf",
        "20",
        "-c:a",
        "aac",
        "-b:a",
        "128k",
        "-movflags",
        "+faststart",
        str(out),
    ]


def run(args: argparse.Namespace) -> int:
    """Analyse, animate, render and write; 1 with one line on stderr on bad input."""
    import numpy as np

    import predictor
    from agent_bridge.analysis.backend import ShippedPredictor
    from agent_bridge.animation import (
        AnimationError,
        Engine,
        EngineConfig,
        agent_seed,
        load_profile,
        retarget,
    )
    from agent_bridge.config import load_config
    from agent_bridge.errors import ConfigError
    from morph_gpu import default_face, load
    from morph_gpu.errors import MorphError
    from morph_gpu.pose import gaze_once
    from morph_gpu.render import Renderer, save_png
    from schemas import EMOTIONS, validate_id
    from schemas.errors import SchemaError

    try:
        # The file alone (not the environment): a render depends on its arguments only.
        settings = load_config(config_file=args.config, environ={}).layers
        layers = settings.defaults if args.agent is None else settings.for_agent(args.agent)
        if args.agent is not None:
            validate_id(args.agent)
    except (ConfigError, SchemaError) as exc:
        _say(f"render: {exc}", err=True)
        return 2
    try:
        data = args.file.read_bytes()
        model = predictor.load_model(args.model) if args.model else None
        # As the bridge extracts it: the sentences' features and the viseme track for the lips.
        extraction = ShippedPredictor().extract_audio(data, name=args.file.name)
        analysis = predictor.predict(
            extraction, agent="render", utterance=args.file.stem, model=model
        )
        face = load(args.face) if args.face else default_face()
        fitted = retarget(load_profile(args.profile), face.target_names)
        config = EngineConfig(mouth=args.mouth)
    except (OSError, predictor.PredictorError, MorphError, AnimationError, ValueError) as exc:
        _say(f"render: {exc}", err=True)
        return 1
    if not fitted.rig.targets:
        _say(f"render: profile {args.profile!r} drives none of the face's targets", err=True)
        return 1
    fps = float(args.fps or config.fps)
    if not 1.0 <= fps <= 120.0:
        _say("render: --fps must be within 1..120", err=True)
        return 2
    seed = 0 if args.agent is None else agent_seed(args.agent)
    engine = Engine(config, settings=layers, seed=seed)
    engine.feed(analysis, 0.0)
    # Run past the audio until the face has relaxed to neutral.
    duration = float(analysis.duration) + config.relax_s + config.blend_s
    frames = min(math.ceil(duration * fps), MAX_FRAMES)
    index = {name: i for i, name in enumerate(face.target_names)}
    slots = np.array([index[name] for name in fitted.rig.targets], dtype=np.int64)
    for s in analysis.sentences:
        mags = ", ".join(
            f"{k} {v:.2f}" for k, v in zip(EMOTIONS, s.magnitudes.as_tuple(), strict=True)
        )
        _say(f"sentence {s.index}: {s.start:.2f}-{s.end:.2f} s: {mags}")

    as_video = args.out.suffix.lower() in _VIDEO_SUFFIXES
    ffmpeg = shutil.which("ffmpeg") if as_video else None
    folder = args.out if not as_video else args.out.with_suffix("")
    if as_video and ffmpeg is None:
        _say(
            f"render: no ffmpeg on PATH; writing PNG frames to {folder}/ without audio",
            err=True,
        )
    progress = _Progress(frames, args.quiet)
    weights = np.zeros(len(face.target_names), dtype=np.float32)
    proc: subprocess.Popen[bytes] | None = None
    try:
        with Renderer(face, *args.size, antialias=args.antialias) as renderer:
            if ffmpeg:
                proc = subprocess.Popen(  # noqa: S603 - fixed argv, no shell
                    _ffmpeg_command(ffmpeg, args.size, fps, args.file, args.out),
                    stdin=subprocess.PIPE,
                )
            else:
                folder.mkdir(parents=True, exist_ok=True)
            for i in range(frames):
                weights[:] = 0.0
                face_now = engine.channels_at(i / fps)
                weights[slots] = fitted.rig.weights(face_now)
                # Head and eye turns, when a layer drives them (morph_gpu.pose); the eyes
                # turn by the pose or by the look shapes, not both.
                pose = face_now.pose
                image = renderer.render(gaze_once(renderer.pose_rig, weights, pose), pose)
                if proc is not None and proc.stdin is not None:
                    proc.stdin.write(image.tobytes())
                else:
                    save_png(image, str(folder / f"frame_{i:05d}.png"))
                progress.update(i + 1)
    except MorphError as exc:
        _say(f"render: {exc}", err=True)
        return 1
    except BrokenPipeError:
        pass  # ffmpeg exited; its status below says why
    finally:
        if proc is not None:
            _close(proc)
    if proc is not None and proc.returncode != 0:
        _say(f"render: ffmpeg failed with status {proc.returncode}", err=True)
        return 1
    where = args.out if proc is not None else f"{folder}/ ({frames} PNG frames)"
    _say(
        f"wrote {where}: {frames} frames at {fps:g} fps, {args.size[0]}x{args.size[1]}, "
        f"profile {fitted.rig.profile or args.profile}"
    )
    return 0


def _close(proc: Any) -> None:
    if proc.stdin is not None:
        with contextlib.suppress(BrokenPipeError):
            proc.stdin.close()
    proc.wait(timeout=120)
