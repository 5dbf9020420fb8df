"""The living face: blink statistics over idle minutes, and head motion against real speech.

Targets (issue "A living face"): over 5 minutes idle 12-24 blinks a minute with a median closure
of 80-200 ms; during speech the head's angular speed correlates with the voice's energy envelope
(r >= 0.3 on RAVDESS) and no head angle passes 15 degrees. Run: ``python -m bench living``.
"""

from __future__ import annotations

import csv
import itertools
import statistics
from pathlib import Path

import numpy as np

from agent_bridge.animation import Engine, agent_seed
from agent_bridge.animation.layers import HeadSettings
from agent_bridge.animation.layers.rotation import angle_between, quat_from_angles
from bench.common import RAVDESS as DATA
from predictor import extract_audio, predict

TITLE = "Living face: blinks at rest, head motion with the voice"
ROOT = Path(__file__).resolve().parents[1]


def _closures(lids: np.ndarray, dt: float) -> list[float]:
    closed = lids >= 0.5
    edges = np.flatnonzero(np.diff(closed.astype(np.int8)))
    out = []
    for a, b in itertools.pairwise(edges):
        if closed[a + 1] and not closed[b + 1]:
            out.append((b - a) * dt)
    return out


def _idle(agents: list[str], minutes: float, fps: float) -> list[str]:
    rows = []
    for agent in agents:
        engine = Engine(seed=agent_seed(agent))
        n = int(minutes * 60 * fps)
        lids = np.array([engine.channels_at(1e6 + k / fps)["eyeBlinkLeft"] for k in range(n)])
        closures = _closures(lids, 1 / fps)
        rate = len(closures) / minutes
        median = statistics.median(closures) * 1000 if closures else float("nan")
        ok = 12 <= rate <= 24 and 80 <= median <= 200
        rows.append(f"| `{agent}` | {rate:.1f} | {median:.0f} | {'met' if ok else 'NOT met'} |")
    return rows


def _speech_files(limit: int) -> list[Path]:
    with (DATA / "labels.csv").open() as f:
        rows = list(csv.DictReader(f))
    # Every fourth row across actors and emotions, so the set is spread and reproducible.
    return [DATA / r["path"] for r in rows[:: max(1, len(rows) // limit)]][:limit]


def _head_against_voice(files: list[Path]) -> tuple[list[float], float]:
    """Per file: Pearson r of head angular speed (100 Hz) with the RMS energy envelope."""
    rs, largest = [], 0.0
    rest = quat_from_angles(0.0, 0.0)
    for path in files:
        analysis = predict(extract_audio(path.read_bytes()), agent="bench", utterance=path.stem)
        engine = Engine(seed=agent_seed("bench"), settings={"head": HeadSettings(drift_scale=0.0)})
        engine.feed(analysis, 0.0)
        n = len(analysis.envelope_db)
        heads = [engine.channels_at(k / analysis.envelope_rate).pose.head for k in range(n)]
        speed = np.array([angle_between(a, b) for a, b in itertools.pairwise(heads)])
        energy = 10.0 ** (np.array(analysis.envelope_db[1:]) / 20.0)
        if speed.std() > 0 and energy.std() > 0:
            rs.append(float(np.corrcoef(speed, energy)[0, 1]))
        largest = max(largest, *(angle_between(rest, q) for q in heads))
    return rs, largest


def run(quick: bool) -> str:
    minutes = 1.0 if quick else 5.0
    agents = ["robot", "alice", "bob"] if quick else ["robot", "alice", "bob", "carol", "dave"]
    lines = [
        f"Idle: {minutes:g} minutes per agent at 30 fps, no utterance; a blink is a closure of "
        "the lid channel to >= 0.5, its length the time at >= 0.5.",
        "",
        "| agent (seed) | blinks per minute | median closure (ms) | target 12-24 / 80-200 |",
        "| --- | ---: | ---: | --- |",
        *_idle(agents, minutes, 30.0),
    ]
    if not (DATA / "labels.csv").exists():
        lines += ["", f"RAVDESS not found at {DATA}: the speech rows were not measured."]
        return "\n".join(lines)
    files = _speech_files(12 if quick else 60)
    rs, largest = _head_against_voice(files)
    lines += [
        "",
        f"Speech: {len(files)} RAVDESS files (every n-th row of labels.csv, all actors and "
        "emotions), analysed by the shipped model and fed to an engine with drift off (drift is "
        "idle motion, not the voice's); per file, Pearson r between the head's angular speed "
        "and the RMS energy (both at 100 Hz).",
        "",
        "| measure | value | target |",
        "| --- | ---: | --- |",
        f"| r, median over files | {statistics.median(rs):.2f} | >= 0.3 |",
        f"| r, lowest / highest | {min(rs):.2f} / {max(rs):.2f} | - |",
        f"| files with r >= 0.3 | {sum(r >= 0.3 for r in rs)} of {len(rs)} | - |",
        f"| largest head angle from rest (deg) | {largest:.1f} | <= 15 |",
    ]
    return "\n".join(lines)
