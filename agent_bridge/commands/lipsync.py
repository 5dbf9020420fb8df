"""``emomorph lipsync FILE...``: the 15 Oculus viseme weights of audio files, frame by frame."""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path
from typing import Any

from agent_bridge.commands._output import file_failed, plot_path, write_plot
from agent_bridge.commands._output import say as _say

NAME = "lipsync"
HELP = "viseme weights (the 15 Oculus visemes) of audio files, frame by frame"
ORDER = 35
MAX_FPS = 1000


def _fps(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= value <= MAX_FPS:
        raise argparse.ArgumentTypeError(f"{value} is outside 1..{MAX_FPS}")
    return value


def register(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``emomorph lipsync``."""
    parser.add_argument("files", nargs="+", metavar="FILE", help="audio files (WAV, FLAC, ...)")
    parser.add_argument(
        "--json",
        action="store_true",
        help='one JSON object per line per file: {"file", "fps", "visemes", "frames"}',
    )
    parser.add_argument(
        "--fps", type=_fps, default=100, metavar="N", help="frames per second (default 100)"
    )
    parser.add_argument(
        "--plot",
        metavar="OUT.png",
        help="also draw each file's spectrogram with its viseme track under it (needs "
        "matplotlib); with several files their number is added: OUT-1.png, OUT-2.png, ...",
    )
    parser.add_argument("--model", metavar="PATH", help="viseme model (default: the shipped one)")


def file_result(path: str, frames: Any, fps: int) -> dict[str, Any]:
    """The JSON line of one file; weights rounded to 4 decimals."""
    from predictor.visemes import VISEMES
    from schemas import rounding

    return {
        "file": path,
        "fps": fps,
        "visemes": list(VISEMES),
        "frames": [[rounding.weight(v) for v in row] for row in frames],
    }


def runs(frames: Any, fps: int) -> list[tuple[float, float, str]]:
    """Stretches of one top viseme: ``(start_s, end_s, name)``."""
    import numpy as np

    from predictor.visemes import VISEMES

    top = np.argmax(frames, axis=1) if len(frames) else np.zeros(0, int)
    out: list[tuple[float, float, str]] = []
    start = 0
    for i in range(1, len(top) + 1):
        if i == len(top) or top[i] != top[start]:
            out.append((start / fps, i / fps, VISEMES[int(top[start])]))
            start = i
    return out


def _summary(path: str, frames: Any, fps: int) -> str:
    spoken = [(s, e, v) for s, e, v in runs(frames, fps) if e - s >= 0.03 or v != "sil"]
    sequence = " ".join(v for _, _, v in spoken)
    return f"{path}  ({len(frames) / fps:.2f} s, {len(frames)} frames at {fps} fps)\n  {sequence}"


def plot_track(samples: Any, weights: Any, out: Path, title: str) -> None:
    """Spectrogram (0-8 kHz) over the viseme weights (one row per viseme) and the top viseme."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from predictor.audio import ANALYSIS_RATE
    from predictor.visemes import FRAME_RATE_HZ, VISEMES

    duration = len(samples) / ANALYSIS_RATE
    fig, (ax_s, ax_v) = plt.subplots(
        2, 1, figsize=(max(8.0, duration * 3.0), 6.5), sharex=True, height_ratios=(1.0, 1.2)
    )
    # Power spectrogram, 25 ms Hann windows every 10 ms, shown over the 80 dB under its peak.
    x = np.asarray(samples, np.float64)
    hop, win = ANALYSIS_RATE // FRAME_RATE_HZ, ANALYSIS_RATE // 40
    x = np.pad(x, (0, max(0, win - len(x))))
    starts = np.arange(0, max(len(x) - win, 0) + 1, hop)
    frames = np.stack([x[s : s + win] for s in starts]) * np.hanning(win)
    db = 10.0 * np.log10(np.abs(np.fft.rfft(frames, axis=1)) ** 2 + 1e-12)
    ax_s.imshow(
        db.T,
        aspect="auto",
        origin="lower",
        cmap="magma",
        vmin=db.max() - 80.0,
        vmax=db.max(),
        extent=(0.0, len(x) / ANALYSIS_RATE, 0.0, ANALYSIS_RATE / 2),
    )
    ax_s.set_ylabel("Hz")
    ax_s.set_title(title)
    ax_v.imshow(
        weights.T,
        aspect="auto",
        origin="upper",
        interpolation="nearest",
        cmap="Greens",
        vmin=0.0,
        vmax=1.0,
        extent=(
            -0.5 / FRAME_RATE_HZ,
            (len(weights) - 0.5) / FRAME_RATE_HZ,
            len(VISEMES) - 0.5,
            -0.5,
        ),
    )
    ax_v.set_yticks(range(len(VISEMES)), VISEMES)
    for start, end, name in runs(weights, FRAME_RATE_HZ):
        if name != "sil" and end - start >= 0.03:
            ax_v.text((start + end) / 2, -0.9, name, ha="center", va="bottom", fontsize=7)
    ax_v.set_xlabel("seconds")
    ax_v.set_xlim(0.0, duration)
    ax_v.set_ylim(len(VISEMES) - 0.5, -1.6)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    """Viseme tracks of every file; errors are reported per file and make the exit status 1."""
    from predictor import PredictorError
    from predictor.audio import decode_audio
    from predictor.visemes import (
        load_default_viseme_model,
        load_viseme_model,
        resample_track,
        viseme_track,
    )

    try:
        model = load_viseme_model(args.model) if args.model else load_default_viseme_model()
    except PredictorError as exc:
        _say(f"emomorph lipsync: {exc}", err=True)
        return 2
    if args.plot:
        import importlib.util

        if importlib.util.find_spec("matplotlib") is None:
            _say(
                "emomorph lipsync: --plot needs matplotlib (pip install 'emomorph[plot]')", err=True
            )
            return 2
    status = 0
    for index, path in enumerate(args.files):
        try:
            audio = decode_audio(Path(path).read_bytes(), name=path)
        except (OSError, PredictorError) as exc:
            status = 1
            file_failed(path, exc, as_json=args.json)
            continue
        weights = viseme_track(audio.samples, model)
        frames = resample_track(weights, args.fps)
        if args.json:
            _say(json.dumps(file_result(path, frames, args.fps), separators=(",", ":")))
        else:
            _say(_summary(path, frames, args.fps))
        if args.plot:
            out = plot_path(args.plot, index, len(args.files))
            draw = partial(plot_track, audio.samples, weights, title=f"{path} ({model.id})")
            if not write_plot(draw, out, path):
                status = 1
    return status
