"""Shortcuts that must give exactly what the plain computation gives: the emotion layer's
settled states, the viseme smoothing done with numpy, and numpy scalars taken as plain floats."""

from __future__ import annotations

import math
import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent_bridge.animation import Engine, EngineConfig, load_profile
from agent_bridge.animation.layers import EmotionLayer, FaceDraft, Timeline, Utterance
from agent_bridge.animation.layers.emotion import _arrival
from agent_bridge.animation.layers.visemes import _hann, coarticulate
from schemas import Analysis, Magnitudes, SentenceAnalysis
from schemas.channels import CHANNEL_INDEX, CHANNELS
from schemas.messages import EMOTIONS, VISEMES

PP = VISEMES.index("PP")


def every_ramp(layer: EmotionLayer, t: float) -> tuple[list[float], float]:
    """The emotion channels and the gate at ``t`` from the ramps alone, no shortcut."""
    i = sum(1 for when in layer._times if when <= t) - 1
    ramps = layer._ramps[i] if i >= 0 else layer._initial
    out = []
    for t0, x0, g, inv in ramps:
        u = (t - t0) * inv
        v = g if u >= 1.0 else x0 + (g - x0) * (u * u * (3.0 - 2.0 * u))
        out.append(1.0 if v > 1.0 else (v if v > 0.0 else 0.0))
    return out[: len(EMOTIONS)], out[len(EMOTIONS)]


def timeline(seed: int) -> Timeline:
    rng = random.Random(seed)
    utts, starts = [], []
    begin = rng.uniform(-5.0, 5.0)
    for k in range(rng.randint(1, 3)):
        spans, mags, at = [], [], rng.uniform(0.0, 0.5)
        for _ in range(rng.randint(0, 4)):
            end = at + rng.uniform(0.05, 2.0)
            spans.append((at, end))
            mags.append(tuple(rng.choice([0.0, 1.0, rng.random()]) for _ in EMOTIONS))
            at = end + rng.uniform(0.0, 0.6)
        confidences = tuple(rng.choice([None, rng.random()]) for _ in spans)
        utts.append(
            Utterance(
                f"u{k}", begin, tuple(spans), tuple(mags), at, (), 100.0, confidences=confidences
            )  # type: ignore[arg-type]
        )
        starts.append(begin)
        begin += rng.uniform(0.1, at + 1.0)
    return Timeline(utts, starts, [*starts[1:], math.inf])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    attack=st.sampled_from([0.3, 0.07, 1.0 / 3.0, 0.123456789]),
    blend=st.sampled_from([0.2, 0.01, 0.7]),
)
def test_settled_states_give_every_ramps_values_bit_for_bit(
    seed: int, attack: float, blend: float
) -> None:
    layer = EmotionLayer(EngineConfig(attack_s=attack, blend_s=blend))
    layer.layout(timeline(seed))
    rng = random.Random(seed)
    times = [rng.uniform(-6.0, 20.0) for _ in range(300)]
    # Right at each ramp's arrival, and one ulp either side of it.
    for state in (layer._initial, *layer._ramps):
        for ramp in state:
            at = _arrival(ramp)
            if math.isfinite(at):
                times += [math.nextafter(at, -math.inf), at, math.nextafter(at, math.inf)]
    slots = [CHANNEL_INDEX[e] for e in EMOTIONS]
    for t in times:
        face = FaceDraft(len(CHANNELS))
        layer.sample(t, 0, face)
        emotions, gate = every_ramp(layer, t)
        assert [face.values[s] for s in slots] == emotions
        assert face.gate == gate


def test_arrival_is_the_first_float_at_which_a_ramp_holds() -> None:
    for t0, duration in [(0.0, 0.3), (12.345, 0.2), (-3.3, 1.0 / 3.0), (1e6, 0.5)]:
        inv = 1.0 / duration
        at = _arrival((t0, 0.0, 1.0, inv))
        assert (at - t0) * inv >= 1.0
        assert (math.nextafter(at, -math.inf) - t0) * inv < 1.0
    assert _arrival((5.0, 0.4, 0.4, 0.0)) == -math.inf


def smoothed_by_loop(track: list[tuple[float, ...]], rate: float) -> list[tuple[float, ...]]:
    """The coarticulation kernel frame by frame in plain floats (edges held), clamped."""
    taps = _hann(rate)
    half, n = len(taps) // 2, len(track)
    out = []
    for i in range(n):
        frame = []
        for j in range(len(track[0])):
            acc = 0.0
            for k, w in enumerate(taps):
                acc += w * track[min(n - 1, max(0, i + k - half))][j]
            frame.append(1.0 if acc > 1.0 else (acc if acc > 0.0 else 0.0))
        out.append(tuple(frame))
    return out


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.sampled_from([1, 2, 5, 9, 40]),
    rate=st.sampled_from([100.0, 50.0, 30.0, 10.0, 1.0]),
)
def test_numpy_smoothing_is_the_frame_by_frame_loop_bit_for_bit(
    seed: int, n: int, rate: float
) -> None:
    rng = random.Random(seed)
    # No PP at all, so no closure is made and the smoothing alone is compared.
    frames = [
        tuple(0.0 if j == PP else rng.choice([0.0, rng.randint(0, 255) / 255]) for j in range(15))
        for _ in range(n)
    ]
    assert coarticulate(frames, rate) == smoothed_by_loop(frames, rate)


def sentences_of(rng: random.Random, scalar: type) -> tuple[SentenceAnalysis, ...]:
    """Three random sentences whose magnitudes and confidences are of type ``scalar``."""
    out, at = [], rng.uniform(0.0, 0.3)
    for i in range(3):
        end = at + rng.uniform(0.2, 1.5)
        mags = Magnitudes(*(scalar(rng.choice([0.0, 1.0, rng.random()])) for _ in EMOTIONS))
        sure = rng.choice([None, scalar(rng.random())])
        out.append(SentenceAnalysis(i, at, end, mags, confidence=sure))
        at = end + rng.uniform(0.0, 0.5)
    return tuple(out)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_numpy_scalar_magnitudes_give_the_frames_of_plain_floats(seed: int) -> None:
    """Magnitudes and confidences given as numpy scalars (``Magnitudes(*array)``) animate
    exactly as the same numbers as floats, fed or streamed, and the channels hold plain floats
    (a numpy scalar would make every frame's arithmetic slower)."""
    rigs = [load_profile(name).rig() for name in ("arkit", "vrm")]
    faces = []
    for scalar in (float, np.float64):
        rng = random.Random(seed)
        sentences = sentences_of(rng, scalar)
        envelope = tuple(rng.uniform(-80.0, -20.0) for _ in range(500))
        fed = Analysis("a", "fed", 5.0, sentences, 100.0, envelope, "test")
        engine = Engine(seed=seed)
        engine.feed(fed, 0.0)
        engine.begin("streamed", 4.0)
        engine.extend("streamed", 4.5, sentences=sentences_of(rng, scalar)[:1])
        frames = []
        for t in [rng.uniform(-1.0, 12.0) for _ in range(200)]:
            ch = engine.channels_at(t)
            assert all(type(v) is float for v in ch.values)
            assert type(ch.mouth_limit) is float
            frames.append(
                (ch.values, ch.mouth_limit, ch.pose, [r.weights(ch).tobytes() for r in rigs])
            )
        faces.append(frames)
    assert faces[0] == faces[1]
