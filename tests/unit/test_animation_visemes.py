"""The viseme layer: closures, coarticulation without flicker, streams, handover and rest."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from agent_bridge.animation import Engine, EngineConfig, load_profile
from agent_bridge.animation.layers.visemes import VISEME_CHANNELS, coarticulate
from schemas import VISEMES, Analysis, Magnitudes, SentenceAnalysis, VisemeTrack

PP = VISEMES.index("PP")
AA = VISEMES.index("aa")
SIL = VISEMES.index("sil")


def one_hot(index: int, weight: float = 1.0) -> list[float]:
    """A frame whose viseme ``index`` has ``weight`` and silence the rest."""
    frame = [0.0] * len(VISEMES)
    frame[index] = weight
    frame[SIL if index != SIL else AA] += 1.0 - weight
    return frame


def analysis(frames: list[list[float]], utterance: str = "u1") -> Analysis:
    """An analysis of ``len(frames) / 100`` s with one sentence and the given viseme track."""
    duration = len(frames) / 100
    return Analysis(
        agent="a",
        utterance=utterance,
        duration=duration,
        sentences=(SentenceAnalysis(0, 0.0, duration, Magnitudes(happy=0.6)),),
        envelope_rate=100.0,
        envelope_db=tuple(-20.0 for _ in frames),
        model="test",
        visemes=VisemeTrack.from_weights(frames, 100.0),
    )


def speech_with_closures(seed: int = 1) -> tuple[list[list[float]], list[range]]:
    """Open vowels with bilabial closures of 1 to 4 frames (PP on top, 0.55-0.9) between."""
    rng = random.Random(seed)
    frames: list[list[float]] = [one_hot(SIL) for _ in range(20)]
    runs = []
    for _ in range(12):
        frames += [one_hot(rng.choice([AA, 11, 13]), 0.8) for _ in range(rng.randint(8, 20))]
        length = rng.randint(1, 4)
        runs.append(range(len(frames), len(frames) + length))
        frames += [one_hot(PP, rng.uniform(0.55, 0.9)) for _ in range(length)]
    frames += [one_hot(SIL) for _ in range(20)]
    return frames, runs


def test_closures_reach_half_on_pp_frames() -> None:
    """Every bilabial closure in the track, even one 10 ms frame, shuts the lips to >= 0.5."""
    frames, runs = speech_with_closures()
    engine = Engine()
    engine.feed(analysis(frames), start=0.0)
    for run in runs:
        peak = max(engine.channels_at(i / 100)["viseme_PP"] for i in run)
        assert peak >= 0.5, run
    # And the arkit rig closes the lips there (mouthClose), over the loudness jaw.
    rig = load_profile("arkit").rig()
    close = rig.targets.index("mouthClose")
    for run in runs:
        assert max(rig.weights(engine.channels_at(i / 100))[close] for i in run) >= 0.5


def test_no_flicker_bounded_change_finite_in_unit_range() -> None:
    """A track that jumps between random visemes every frame moves no channel by more than
    0.34 per 60 fps frame (0.2 per 10 ms); every value is finite and in [0, 1]."""
    rng = random.Random(7)
    frames = []
    for _ in range(400):
        raw = [rng.random() ** 4 for _ in VISEMES]
        total = sum(raw)
        frames.append([v / total for v in raw])
    engine = Engine()
    engine.feed(analysis(frames), start=1.0)
    previous = None
    for k in range(int(6.0 * 60)):
        ch = engine.channels_at(k / 60)
        values = [ch[c] for c in VISEME_CHANNELS]
        assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values)
        if previous is not None:
            assert max(abs(a - b) for a, b in zip(values, previous, strict=True)) <= 0.34
        previous = values
    # The raw track itself does jump: the bound is the layer's doing.
    raw_jump = max(abs(a[j] - b[j]) for a, b in itertools.pairwise(frames) for j in range(15))
    assert raw_jump > 0.6


def test_coarticulation_blends_neighbours_and_anticipates() -> None:
    """Rounding for an /o/ starts before the vowel and lingers after it (zero phase)."""
    o = VISEMES.index("O")
    frames = [one_hot(AA, 0.9)] * 30 + [one_hot(o, 0.9)] * 10 + [one_hot(AA, 0.9)] * 30
    track = coarticulate(frames, 100.0)
    assert 0.0 < track[28][o] < track[35][o]  # anticipated
    assert 0.0 < track[41][o] < track[35][o]  # carried over
    assert track[35][o] == pytest.approx(0.9, abs=0.01)
    assert all(abs(a[o] - b[o]) <= 0.2 + 1e-9 for a, b in itertools.pairwise(track))


def test_without_visemes_the_mouth_is_the_envelope_only() -> None:
    """An analysis without a track (an old message) shows no viseme channel and the same
    mouthOpen as an engine without the viseme layer."""
    frames, _ = speech_with_closures()
    plain = analysis(frames)
    old = Analysis(**{**plain.__dict__, "visemes": None})
    engine, speech = Engine(), Engine.speech_only()
    engine.feed(old, start=0.0)
    speech.feed(old, start=0.0)
    for k in range(0, 300, 7):
        ch = engine.channels_at(k / 100)
        assert all(ch[c] == 0.0 for c in VISEME_CHANNELS)
        assert ch.mouthOpen == speech.channels_at(k / 100).mouthOpen


def test_stream_shows_visemes_from_its_finish_without_changing_the_past() -> None:
    """A stream shows no visemes until its final analysis; frames before the finish are
    unchanged by it, and from a release after it the lips are those of a plain feed."""
    frames, _ = speech_with_closures()
    final = analysis(frames)
    finish_at = 1.5
    stream = Engine()
    stream.begin("u1", 0.0)
    before = [stream.channels_at(k / 100) for k in range(150)]
    stream.finish(final, finish_at)
    fed = Engine()
    fed.feed(final, start=0.0)
    for k in range(150):
        now = stream.channels_at(k / 100)
        assert [now[c] for c in VISEME_CHANNELS] == [before[k][c] for c in VISEME_CHANNELS]
        assert all(now[c] == 0.0 for c in VISEME_CHANNELS)
    release = EngineConfig().mouth_release_s
    for k in range(int((finish_at + release) * 100) + 1, len(frames)):
        a, b = stream.channels_at(k / 100), fed.channels_at(k / 100)
        assert [a[c] for c in VISEME_CHANNELS] == pytest.approx([b[c] for c in VISEME_CHANNELS])


def test_handover_is_continuous_and_rest_is_zero() -> None:
    """An interrupting utterance takes the lips over without a jump; at rest every viseme is 0."""
    frames, _ = speech_with_closures(3)
    engine = Engine()
    engine.feed(analysis(frames, "u1"), start=0.0)
    engine.feed(analysis(frames[40:], "u2"), start=1.003)
    previous = None
    for k in range(int(0.95 * 600), int(1.1 * 600)):
        ch = engine.channels_at(k / 600)
        values = [ch[c] for c in VISEME_CHANNELS]
        if previous is not None:
            assert max(abs(a - b) for a, b in zip(values, previous, strict=True)) <= 0.1
        previous = values
    rest = engine.rest_time()
    assert rest is not None and math.isfinite(rest)
    assert all(engine.channels_at(rest)[c] == 0.0 for c in VISEME_CHANNELS)
    last_frame = 1.003 + (len(frames) - 40 - 1) / 100
    assert engine.channels_at(last_frame)["viseme_sil"] > 0.9  # the track ends at rest (sil)


def test_oculus_profile_drives_viseme_targets_one_to_one() -> None:
    """The oculus rig's viseme_* targets are the viseme channels; emotion reaches the ARKit
    smile beside them, limited while talking."""
    frames, runs = speech_with_closures()
    engine = Engine()
    engine.feed(analysis(frames), start=0.0)
    rig = load_profile("oculus").rig()
    t = runs[3][0] / 100
    ch = engine.channels_at(t)
    w = dict(zip(rig.targets, rig.weights(ch), strict=True))
    assert w["viseme_PP"] == pytest.approx(ch["viseme_PP"])
    assert 0.0 < w["mouthSmileLeft"] <= ch.mouth_limit + 1e-12


# streams fed frames as they are computed -------------------------------------------------------
#: Streamed lips fed before they are needed equal the whole feed's within this (measured: 0,
#: the same arithmetic frame by frame).
PIECES_TOLERANCE = 1e-12


def lips(engine: Engine, t: float) -> list[float]:
    ch = engine.channels_at(t)
    return [ch[c] for c in VISEME_CHANNELS]


def streamed(
    frames: list[list[float]], known: list[float], seed: int = 0
) -> tuple[Engine, list[float]]:
    """An engine given ``frames`` in random pieces of 1-12 frames (as the analysis message
    would carry them), each piece at the ``known`` time of its first frame; and those times."""
    weights = VisemeTrack.from_weights(frames, 100.0).weights()
    rng = random.Random(seed)
    engine = Engine()
    engine.begin("u1", 0.0)
    ats = []
    i = 0
    while i < len(frames):
        j = min(len(frames), i + rng.randint(1, 12))
        ats.append(known[i])
        assert engine.extend("u1", known[i], visemes=weights[i:j])
        i = j
    return engine, ats


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stream_fed_in_pieces_before_needed_equals_the_whole_feed(seed: int) -> None:
    """Frames given in random pieces before their time (each piece 60 ms before its first
    frame, the kernel's reach ahead included), then the final analysis: the lips equal a plain
    feed of the analysis at every 1/600 s, within PIECES_TOLERANCE."""
    frames, _ = speech_with_closures(seed)
    final = analysis(frames)
    fed = Engine()
    fed.feed(final, start=0.0)
    n = len(frames)
    engine, _ = streamed(frames, [i / 100 - 0.06 for i in range(n)], seed)
    assert engine.finish(final, (n - 12) / 100)
    for k in range(int((n / 100 + 0.3) * 600)):
        a, b = lips(engine, k / 600), lips(fed, k / 600)
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= PIECES_TOLERANCE, k


@pytest.mark.parametrize("late_s", [0.0, 0.03, 0.1])
def test_streamed_lips_keep_the_past_and_never_jump_at_a_seam(late_s: float) -> None:
    """Frames that come late (``late_s`` after their time): no extension changes the lips
    before its ``at``, and between two samples 1/600 s apart the lips move no more than a whole
    track's do plus the seam's easing (0.04; a jump would be 0.2 or more)."""
    frames, _ = speech_with_closures(4)
    n = len(frames)
    known = [i / 100 + late_s for i in range(n)]
    weights = VisemeTrack.from_weights(frames, 100.0).weights()
    engine = Engine()
    engine.begin("u1", 0.0)
    rng = random.Random(3)
    i = 0
    while i < n:
        j = min(n, i + rng.randint(1, 12))
        at = known[j - 1]
        times = [at - d for d in (0.0001, 0.003, 0.02, 0.05)]
        before = [lips(engine, t) for t in times]
        engine.extend("u1", at, visemes=weights[i:j])
        assert [lips(engine, t) for t in times] == before
        i = j
    fed = Engine()
    fed.feed(analysis(frames), start=0.0)
    steps, whole_steps = [], []
    previous = lips(engine, 0.0)
    previous_fed = lips(fed, 0.0)
    for k in range(1, int((n / 100 + 0.3) * 600)):
        now, now_fed = lips(engine, k / 600), lips(fed, k / 600)
        steps.append(max(abs(a - b) for a, b in zip(now, previous, strict=True)))
        whole_steps.append(max(abs(a - b) for a, b in zip(now_fed, previous_fed, strict=True)))
        previous, previous_fed = now, now_fed
    assert max(steps) <= 0.04, (max(steps), max(whole_steps))
    assert max(whole_steps) <= 0.04


def test_streamed_lips_move_before_the_finish_and_the_final_track_joins_them() -> None:
    """A stream fed its frames shows closures before its finish (viseme_PP over 0.5 during a
    run); a final track one quantisation step off the streamed one moves the lips by no more
    than that step (1/255) while the track lasts; a release after the finish they are the
    final track's as a plain feed shows it."""
    frames, runs = speech_with_closures(5)
    n = len(frames)
    # Known early (the engine keeps "known" monotonic, so a finish at 1.0 s must come after
    # every piece for the join to be in the middle of the track).
    engine, _ = streamed(frames, [min(i / 100 - 0.06, 0.9) for i in range(n)])
    only_streamed = [lips(engine, k / 100) for k in range(n)]
    closed = [only_streamed[r.start + 1][PP] for r in runs]
    assert min(closed) >= 0.5
    # The final analysis's bytes differ by one step where a rounding tie fell the other way.
    data = bytearray(VisemeTrack.from_weights(frames, 100.0).data)
    for k in range(7, len(data), 37):
        data[k] = data[k] + 1 if data[k] < 128 else data[k] - 1
    final = Analysis(**{**analysis(frames).__dict__, "visemes": VisemeTrack(100.0, bytes(data))})
    finish_at = 1.0
    assert engine.finish(final, finish_at)
    for k in range(n):
        now = lips(engine, k / 100)
        if k / 100 < finish_at:
            assert now == only_streamed[k]
        assert max(abs(a - b) for a, b in zip(now, only_streamed[k], strict=True)) <= 1 / 255
    fed = Engine()
    fed.feed(final, start=0.0)
    release = EngineConfig().mouth_release_s
    for k in range(int((finish_at + release) * 100) + 1, n + 30):
        assert lips(engine, k / 100) == pytest.approx(lips(fed, k / 100), abs=1e-12)


def test_extend_checks_viseme_frames() -> None:
    """A frame without 15 weights, or with a NaN, is a ValueError; weights are clamped."""
    engine = Engine()
    engine.begin("u1", 0.0)
    with pytest.raises(ValueError, match="15 weights"):
        engine.extend("u1", 0.0, visemes=[[0.5] * 14])
    with pytest.raises(ValueError, match="finite"):
        engine.extend("u1", 0.0, visemes=[[math.nan] * 15])
    assert not engine.extend("other", 0.0, visemes=[[0.0] * 15])
