"""The layer seam: a layer added from outside the engine, precedence, and the channel checks."""

from __future__ import annotations

import math

import pytest

from agent_bridge.animation import Engine, EngineConfig, load_profile
from agent_bridge.animation.layers import DEFAULT_LAYERS, SPEECH_LAYERS, FaceDraft, Timeline
from schemas import Analysis, Magnitudes, SentenceAnalysis


class NodWhenHappy:
    """A toy layer: tilts the head by the happy channel the emotion layer wrote before it."""

    name = "nod"
    channels: tuple[str, ...] = ()
    living = False

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        self.laid_out = 0

    def layout(self, timeline: Timeline) -> None:
        self.laid_out += 1

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        half = 0.1 * face["happy"] / 2.0  # up to 0.1 rad about +X
        face.head = (math.sin(half), 0.0, 0.0, math.cos(half))

    def carry(self, index: int) -> object:
        return None

    def rest_time(self) -> float:
        return -math.inf


class Breathing:
    """A toy living layer: turns the eyes a little even when nothing is said."""

    name = "breathing"
    channels: tuple[str, ...] = ()
    living = True

    def __init__(self, config: EngineConfig, settings: object | None = None) -> None:
        pass

    def layout(self, timeline: Timeline) -> None:
        pass

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        face.eyes = (0.0, math.sin(0.01 * math.sin(t)), 0.0, math.cos(0.01 * math.sin(t)))

    def carry(self, index: int) -> object:
        return None

    def rest_time(self) -> float:
        return -math.inf


def _happy(utterance: str = "u1") -> Analysis:
    sentence = SentenceAnalysis(0, 0.2, 1.8, Magnitudes(1.0, 0.0, 0.0, 0.0, 0.0))
    return Analysis("a", utterance, 2.0, (sentence,), 100.0, (-30.0,) * 200, "test")


def test_a_toy_layer_reads_the_layers_before_it_and_drives_the_pose() -> None:
    """A layer registered from the test sees the emotion channels and sets pose.head."""
    engine = Engine(layers=(*SPEECH_LAYERS, NodWhenHappy))
    engine.feed(_happy(), 0.0)
    face = engine.channels_at(1.5)
    assert face.happy > 0.9
    assert face.pose is not None and face.pose.head is not None
    x, _, _, w = face.pose.head
    assert 2.0 * math.atan2(x, w) == pytest.approx(0.1 * face.happy)
    assert engine.channels_at(-5.0).pose is not None  # sampled before anything is shown too
    nod = engine.layers[-1]
    assert isinstance(nod, NodWhenHappy) and nod.laid_out >= 1


def test_without_a_pose_layer_nothing_drives_the_pose() -> None:
    """The speech layers leave pose absent, so frames stay version 1."""
    engine = Engine.speech_only()
    engine.feed(_happy(), 0.0)
    assert engine.channels_at(1.5).pose is None


def test_a_living_layer_is_sampled_at_rest() -> None:
    """A living layer keeps moving after the utterance layers are at rest."""
    engine = Engine(layers=(*SPEECH_LAYERS, Breathing))
    engine.feed(_happy(), 0.0)
    rest = engine.rest_time()
    assert rest is not None
    idle = engine.channels_at(rest + 10.0)
    assert idle.utterance is None and idle.happy == 0.0
    assert idle.pose is not None and idle.pose.eyes is not None
    assert Engine(layers=(*SPEECH_LAYERS, Breathing)).channels_at(3.0).pose is not None


def test_layers_keep_their_precedence_in_rig_weights() -> None:
    """The mouth-region rule still limits emotion under the talking mouth with layers."""
    engine = Engine(EngineConfig(mouth_region_limit=0.25))
    engine.feed(_happy(), 0.0)
    face = engine.channels_at(1.5)
    assert face.mouth_limit == pytest.approx(0.25)
    rig = load_profile("arkit").rig()
    weights = dict(zip(rig.targets, rig.weights(face), strict=True))
    assert weights["mouthSmileLeft"] <= 0.25 + 1e-12


def test_a_layer_writing_an_undeclared_channel_is_refused() -> None:
    """Channels are declared once in schemas; a layer cannot invent one."""

    class Stray(NodWhenHappy):
        channels = ("eyeTwinkle",)

    with pytest.raises(ValueError, match="undeclared channel 'eyeTwinkle'"):
        Engine(layers=(*DEFAULT_LAYERS, Stray))


def test_two_layers_cannot_own_one_channel() -> None:
    """Each channel has one writer, so precedence is never ambiguous."""

    class SecondMouth(NodWhenHappy):
        channels = ("mouthOpen",)

    with pytest.raises(ValueError, match="'mouthOpen' is written by mouth and nod"):
        Engine(layers=(*DEFAULT_LAYERS, SecondMouth))


def test_a_doubtful_sentence_moves_the_face_less() -> None:
    """A sentence below confidence_full moves emotion only that fraction of the way; one
    without a confidence, or above it, all the way."""
    faces = {}
    for confidence in (None, 0.07, 0.9):
        sentence = SentenceAnalysis(
            0, 0.2, 1.8, Magnitudes(1.0, 0.0, 0.0, 0.0, 0.0), confidence=confidence
        )
        analysis = Analysis("a", "u", 2.0, (sentence,), 100.0, (-30.0,) * 200, "test")
        engine = Engine.speech_only(EngineConfig(confidence_full=0.35))
        engine.feed(analysis, 0.0)
        faces[confidence] = engine.channels_at(1.5).happy
    assert faces[None] == faces[0.9] == pytest.approx(1.0)
    assert faces[0.07] == pytest.approx(0.2)
    undamped = Engine.speech_only(EngineConfig(confidence_full=0.0))
    sentence = SentenceAnalysis(0, 0.2, 1.8, Magnitudes(1.0, 0, 0, 0, 0), confidence=0.07)
    undamped.feed(Analysis("a", "u", 2.0, (sentence,), 100.0, (-30.0,) * 200, "test"), 0.0)
    assert undamped.channels_at(1.5).happy == pytest.approx(1.0)
