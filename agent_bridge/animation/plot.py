"""One utterance in one figure: its sentence magnitudes and what the face does over time.

The figure is what a person looks at to judge the feel of the animation: bars of each sentence's
five magnitudes, the emotion channels as the engine smooths them (sentence spans shaded), the
talking mouth over the voice envelope, and the weight curves of a rig profile. Needs matplotlib
(the ``plot`` extra), imported only when a plot is drawn.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from agent_bridge.animation.channels import CHANNELS
from agent_bridge.animation.engine import Engine, EngineConfig
from agent_bridge.animation.profiles import Profile, load_profile
from schemas import EMOTIONS, Analysis

#: Colours per emotion, used in every panel (colour-blind-safe Okabe-Ito palette).
EMOTION_COLOURS = {
    "happy": "#E69F00",
    "sad": "#0072B2",
    "angry": "#D55E00",
    "afraid": "#CC79A7",
    "surprised": "#009E73",
}
#: Most weight curves drawn; the targets with the highest peaks are chosen.
MAX_CURVES = 10


def plot_utterance(
    analysis: Analysis,
    out_path: str | os.PathLike[str],
    profile: str | os.PathLike[str] | Profile = "arkit",
    config: EngineConfig | None = None,
    fps: float = 100.0,
) -> Path:
    """Draw ``analysis`` as the engine animates it and save the figure (PNG, SVG, PDF by suffix).

    Args:
        analysis: the utterance (sentences with magnitudes, and the voice envelope).
        out_path: file to write; the format follows its suffix.
        profile: rig profile for the weight panel: a built-in name, a file, or a Profile.
        config: engine tuning (defaults as the bridge uses them).
        fps: sampling rate of the curves.

    Returns:
        The path written.

    Raises:
        ModuleNotFoundError: matplotlib is not installed (``pip install emomorph[plot]``).
    """
    # matplotlib is an optional dependency (the plot extra), imported only when drawing.
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    rig = prof.rig()
    engine = Engine(config)
    engine.feed(analysis, 0.0)
    rest = engine.rest_time() or analysis.duration
    times = np.arange(-0.2, rest + 0.3, 1.0 / fps)
    frames = [engine.channels_at(t) for t in times]
    channels = np.array([c.as_tuple() for c in frames])
    limits = np.array([c.mouth_limit for c in frames])
    weights = np.array([rig.weights(c) for c in frames])

    fig = plt.figure(figsize=(11, 10), constrained_layout=True)
    grid = fig.add_gridspec(4, 1, height_ratios=[1.0, 1.3, 1.0, 1.6])
    bars = fig.add_subplot(grid[0])
    emotions_ax = fig.add_subplot(grid[1])
    mouth_ax = fig.add_subplot(grid[2], sharex=emotions_ax)
    weights_ax = fig.add_subplot(grid[3], sharex=emotions_ax)
    title = (
        f"{analysis.agent} / {analysis.utterance} - {analysis.duration:.2f} s, "
        f"model {analysis.model}, mouth: {engine.config.mouth}, rig: {prof.name}"
    )
    fig.suptitle(title, fontsize=11)

    _draw_magnitudes(bars, analysis)
    level = mouth_ax.twinx()
    # The envelope's axis lies behind the mouth's, so the mouth panel's spans go on it.
    for ax, shade in ((emotions_ax, emotions_ax), (mouth_ax, level), (weights_ax, weights_ax)):
        for s in analysis.sentences:
            shade.axvspan(s.start, s.end, color="0.92", zorder=0)
        ax.axvline(analysis.duration, color="0.5", lw=0.8, ls=":")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for e, name in enumerate(EMOTIONS):
        emotions_ax.plot(times, channels[:, e], color=EMOTION_COLOURS[name], lw=1.8, label=name)
    emotions_ax.plot(times, limits, color="0.3", lw=1, ls="--", label="mouth-region limit")
    emotions_ax.set_ylabel("emotion channel")
    emotions_ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    emotions_ax.set_title("channels (grey: sentence spans; dotted: end of audio)", fontsize=9)

    env_t = np.arange(len(analysis.envelope_db)) / analysis.envelope_rate
    (envelope_line,) = level.plot(
        env_t, analysis.envelope_db, color="#56B4E9", lw=1.2, label="voice envelope"
    )
    level.set_ylabel("voice envelope, dBFS", color="#3a8fc0")
    level.set_ylim(max(-100.0, engine.config.envelope_floor_db - 20.0), 5.0)
    (mouth_line,) = mouth_ax.plot(
        times, channels[:, CHANNELS.index("mouthOpen")], color="black", lw=1.4, label="mouthOpen"
    )
    mouth_ax.set_zorder(level.get_zorder() + 1)
    mouth_ax.patch.set_visible(False)
    mouth_ax.set_ylabel("mouthOpen")
    mouth_ax.legend(
        [mouth_line, envelope_line],
        ["mouthOpen", "voice envelope"],
        loc="upper left",
        bbox_to_anchor=(1.08, 1.0),
        fontsize=8,
    )

    _draw_weights(weights_ax, times, weights, rig.targets)
    weights_ax.set_xlabel("time since playback start, s")
    weights_ax.set_ylabel(f"{prof.name} weight")
    plt.setp(emotions_ax.get_xticklabels(), visible=False)
    plt.setp(mouth_ax.get_xticklabels(), visible=False)

    out = Path(out_path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _draw_magnitudes(ax: Any, analysis: Analysis) -> None:
    count = len(analysis.sentences)
    if count == 0:
        ax.text(
            0.5,
            0.5,
            "no sentences (no speech found)",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        ax.set_axis_off()
        return
    width = 0.8 / len(EMOTIONS)
    for e, name in enumerate(EMOTIONS):
        values = [getattr(s.magnitudes, name) for s in analysis.sentences]
        ax.bar(
            np.arange(count) + (e - 2) * width,
            values,
            width,
            color=EMOTION_COLOURS[name],
            label=name,
        )
    ax.set_xticks(np.arange(count))
    ax.set_xticklabels(
        [f"sentence {s.index}\n{s.start:.2f}-{s.end:.2f} s" for s in analysis.sentences], fontsize=8
    )
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("magnitude")
    ax.set_title("predicted magnitudes per sentence", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def _draw_weights(ax: Any, times: Any, weights: Any, targets: tuple[str, ...]) -> None:
    # Left/Right twins move together; draw one of each distinct curve, highest peaks first.
    seen: set[bytes] = set()
    order = np.argsort(-weights.max(axis=0), kind="stable")
    drawn = 0
    for j in order:
        curve = weights[:, j]
        if not curve.any():
            break
        key = np.round(curve, 6).tobytes()
        if key in seen:
            continue
        seen.add(key)
        twins = [
            t
            for i, t in enumerate(targets)
            if np.array_equal(np.round(weights[:, i], 6), np.round(curve, 6))
        ]
        label = twins[0] if len(twins) == 1 else f"{twins[0]} (+{len(twins) - 1})"
        ax.plot(times, curve, lw=1.3, label=label)
        drawn += 1
        if drawn == MAX_CURVES:
            break
    if drawn:
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax.set_title("rig weights (distinct curves, highest peaks first)", fontsize=9)
