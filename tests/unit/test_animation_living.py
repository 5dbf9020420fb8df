"""The living face: blink statistics, bounded smooth gaze and head, head motion that follows the
voice, emotion in lids, gaze and posture, determinism across processes and frame rates."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from agent_bridge.animation import Engine, EngineConfig, agent_seed
from agent_bridge.animation.errors import ConfigError
from agent_bridge.animation.layers import (
    SPEECH_LAYERS,
    EyesLayer,
    EyesSettings,
    HeadLayer,
    HeadSettings,
)
from agent_bridge.animation.layers.rotation import angle_between, forward, quat_from_angles
from tests.unit.test_animation_engine import make_analysis

FPS = 60.0


def _closures(lids: np.ndarray, dt: float) -> list[tuple[int, float]]:
    """(onset index, seconds at >= 0.5) of every closure in a lid track."""
    closed = lids >= 0.5
    edges = np.flatnonzero(np.diff(closed.astype(np.int8)))
    out = []
    i = 0
    while i + 1 < len(edges):
        if closed[edges[i] + 1]:
            out.append((int(edges[i]) + 1, (edges[i + 1] - edges[i]) * dt))
            i += 2
        else:
            i += 1
    return out


def _track(engine: Engine, t0: float, seconds: float, fps: float = FPS) -> list:
    return [engine.channels_at(t0 + k / fps) for k in range(int(seconds * fps))]


def _speech(seconds: float, utterance: str = "talk", mags: tuple[float, ...] = (0.2,) * 5):
    """Sentences of 2.5 s with 0.5 s pauses, for ``seconds``."""
    spans = [(s, s + 2.5, mags) for s in np.arange(0.2, seconds - 2.6, 3.0)]
    return make_analysis(utterance, seconds, spans, seed=3)


def test_idle_blinks_at_a_human_rate_and_shape() -> None:
    """Five minutes idle: 12-24 blinks a minute, median closure 80-200 ms, each closing faster
    than it opens, the lids open again between any two closures."""
    engine = Engine(seed=agent_seed("robot"))
    frames = _track(engine, 1_000_000.0, 300.0)
    lids = np.array([f["eyeBlinkLeft"] for f in frames])
    assert np.array_equal(lids, [f["eyeBlinkRight"] for f in frames])
    closures = _closures(lids, 1.0 / FPS)
    rate = len(closures) / 5.0
    assert 12.0 <= rate <= 24.0, rate
    median = float(np.median([d for _, d in closures]))
    assert 0.08 <= median <= 0.2, median
    for (a, _), (b, _) in itertools.pairwise(closures):
        assert lids[a:b].min() < 0.2  # reopened before the next closure
    # Closing (0.1 -> 0.9) is faster than opening (0.9 -> 0.1) in a typical blink.
    onset = closures[len(closures) // 2][0]
    window = lids[onset - 20 : onset + 40]
    top = int(np.argmax(window))
    rise = np.count_nonzero((window[:top] > 0.1) & (window[:top] < 0.9))
    fall = np.count_nonzero((window[top:] > 0.1) & (window[top:] < 0.9))
    assert rise < fall


def test_fewer_blinks_while_speaking_and_when_surprised() -> None:
    """Inside sentences the blink rate drops; the surprise of what is said lowers it more."""
    rates = {}
    for name, mags in (("calm", (0.1, 0.0, 0.0, 0.0, 0.0)), ("surprised", (0, 0, 0, 0, 1.0))):
        engine = Engine(seed=7)
        engine.feed(_speech(600.0, mags=mags), 0.0)
        lids = np.array([f["eyeBlinkLeft"] for f in _track(engine, 0.0, 600.0, 30.0)])
        rates[name] = len(_closures(lids, 1 / 30)) / 10.0
    idle = np.array([f["eyeBlinkLeft"] for f in _track(Engine(seed=7), 5000.0, 600.0, 30.0)])
    rates["idle"] = len(_closures(idle, 1 / 30)) / 10.0
    assert rates["surprised"] < rates["calm"] < rates["idle"], rates


def test_sad_lids_are_heavier_and_the_gaze_goes_down() -> None:
    """While sad, the lids rest lower and the eyes look down."""
    engine = Engine(seed=1)
    engine.feed(make_analysis("s", 6.0, [(0.2, 5.8, (0.0, 1.0, 0.0, 0.0, 0.0))]), 0.0)
    face = engine.channels_at(4.0)
    assert face.sad > 0.9
    lids = [engine.channels_at(3.0 + k / 30)["eyeBlinkLeft"] for k in range(60)]
    assert min(lids) >= 0.2
    assert face["eyeLookDown"] > 0.2 and face["eyeLookUp"] == 0.0
    assert face.pose is not None and face.pose.eyes is not None
    assert forward(face.pose.eyes)[1] < -0.15  # the eyes' forward points down


@pytest.mark.parametrize("seconds", [120.0])
def test_gaze_and_head_stay_bounded_and_smooth(seconds: float) -> None:
    """Over idle time and speech: every head angle within 15 degrees, the head never faster
    than 60 degrees a second, the eyes' saccades under 600."""
    engine = Engine(seed=5)
    engine.feed(_speech(60.0, mags=(0.9, 0.0, 0.8, 0.0, 0.9)), 10.0)
    frames = _track(engine, 0.0, seconds)
    heads = [f.pose.head for f in frames]
    eyes = [f.pose.eyes for f in frames]
    rest = quat_from_angles(0.0, 0.0)
    assert max(angle_between(rest, q) for q in heads) < 15.0
    head_speed = [angle_between(a, b) * FPS for a, b in itertools.pairwise(heads)]
    eye_speed = [angle_between(a, b) * FPS for a, b in itertools.pairwise(eyes)]
    assert max(head_speed) < 60.0, max(head_speed)
    assert max(eye_speed) < 600.0, max(eye_speed)
    for q in heads + eyes:
        assert math.isclose(sum(c * c for c in q), 1.0, abs_tol=1e-9)
    values = np.array([f.values for f in frames])
    assert np.isfinite(values).all() and values.min() >= 0.0 and values.max() <= 1.0


def test_head_motion_follows_the_voice() -> None:
    """The head's angular speed rises with the voice's energy (r >= 0.3 on syllable speech)."""
    analysis = _speech(40.0)
    engine = Engine(seed=2, settings={"head": HeadSettings(drift_scale=0.0)})
    engine.feed(analysis, 0.0)
    frames = _track(engine, 0.0, 40.0, 100.0)
    heads = [f.pose.head for f in frames]
    speed = np.array([angle_between(a, b) for a, b in itertools.pairwise(heads)])
    energy = 10.0 ** (np.array(analysis.envelope_db[: len(speed)]) / 20.0)
    r = float(np.corrcoef(speed, energy)[0, 1])
    assert r >= 0.3, r


def test_a_stream_nods_only_from_when_a_syllable_is_known() -> None:
    """A streamed envelope moves the head from when it is known, never before."""
    analysis = _speech(8.0)
    streamed = Engine(seed=4, settings={"head": HeadSettings(drift_scale=0.0)})
    streamed.begin("talk", 0.0)
    shown_before = [streamed.channels_at(k / 30).pose.head for k in range(90)]
    streamed.extend("talk", 3.0, envelope_db=analysis.envelope_db[:250])
    assert [streamed.channels_at(k / 30).pose.head for k in range(90)] == shown_before
    moved = [streamed.channels_at(3.0 + k / 30).pose.head for k in range(30)]
    assert len(set(moved)) > 1


def test_same_face_in_two_processes_and_at_any_frame_rate() -> None:
    """The living face is a pure function of the seed and t: another interpreter (another hash
    seed) gives the same frames, and 30 fps samples the 60 fps trajectory."""
    script = textwrap.dedent(
        """
        from agent_bridge.animation import Engine, agent_seed
        e = Engine(seed=agent_seed("robot"))
        print([e.channels_at(1e6 + k / 7).values[6:] for k in range(200)])
        print([e.channels_at(1e6 + k / 7).pose.head for k in range(200)])
        """
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", script],
            capture_output=True,
            text=True,
            check=True,
            env={"PYTHONHASHSEED": str(h), "PATH": ""},
        ).stdout
        for h in (1, 2)
    ]
    assert runs[0] == runs[1]
    engine = Engine(seed=agent_seed("robot"))
    sixty = _track(engine, 100.0, 20.0, 60.0)
    thirty = _track(Engine(seed=agent_seed("robot")), 100.0, 20.0, 30.0)
    assert thirty == sixty[::2]


def test_agents_differ_and_the_paper_face_is_still() -> None:
    """Two agents blink at different times; the speech-only engine never moves at rest."""
    a = [f["eyeBlinkLeft"] for f in _track(Engine(seed=agent_seed("a")), 0.0, 60.0, 30.0)]
    b = [f["eyeBlinkLeft"] for f in _track(Engine(seed=agent_seed("b")), 0.0, 60.0, 30.0)]
    assert a != b
    still = Engine(layers=SPEECH_LAYERS)
    assert all(f.pose is None and not any(f.values) for f in _track(still, 0.0, 5.0, 30.0))


def test_each_behaviour_turns_off() -> None:
    """enabled = false drops a layer's output; head off leaves pose.head absent."""
    settings = {"eyes": EyesSettings(enabled=False), "head": HeadSettings(enabled=False)}
    engine = Engine(seed=3, settings=settings)
    frames = _track(engine, 0.0, 30.0, 30.0)
    assert all(f.pose is None and f["eyeBlinkLeft"] == 0.0 for f in frames)
    with pytest.raises(ConfigError, match="rest_rate"):
        EyesSettings(rest_rate=100.0)
    with pytest.raises(ConfigError, match="limit_deg"):
        HeadSettings(limit_deg=20.0)
    with pytest.raises(TypeError, match="EyesSettings"):
        EyesLayer(EngineConfig(), HeadSettings())
    with pytest.raises(TypeError, match="HeadSettings"):
        HeadLayer(EngineConfig(), EyesSettings())
