"""The viseme estimator: labels, scores, the model file, the stream, weight ranges."""

from __future__ import annotations

import json

import numpy as np
import pytest

from predictor.api import quantised_viseme_bytes
from predictor.audio import StreamResampler, prepare_samples, resample
from predictor.errors import ModelFileError
from predictor.visemes import (
    FRAME_RATE_HZ,
    HOP,
    LOOKAHEAD_S,
    MOUTH_CLASS_OF,
    STREAM_TOLERANCE,
    VISEMES,
    VisemeStream,
    load_default_viseme_model,
    load_viseme_model,
    resample_track,
    viseme_track,
)
from predictor.visemes_corpus import Segment, UnknownPhoneError, frame_labels, to_visemes
from predictor.visemes_metrics import anchors_in_order, closures, score_classes, score_track

RATE = 16_000


def _speechlike(seconds: float, seed: int) -> np.ndarray:
    """Voiced bursts (a 120 Hz pulse train through two moving resonances) between pauses."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    pulses = (np.sin(2 * np.pi * 120 * t) > 0.99).astype(float)
    from scipy.signal import lfilter

    x = np.zeros(n)
    for f in (500.0, 1500.0):
        r = 0.97
        a = [1, -2 * r * np.cos(2 * np.pi * f / RATE), r * r]
        x += lfilter([1.0], a, pulses)
    gate = (np.sin(2 * np.pi * 1.3 * t) > -0.2).astype(float)
    x = x * gate + 0.01 * rng.standard_normal(n)
    return 0.3 * x / np.max(np.abs(x))


def test_diphthongs_split_and_h_takes_the_next_shape() -> None:
    """ "ay" is two visemes (open, then I); "hh" takes the next phone's viseme; pauses are sil."""
    segs = to_visemes([(0.0, 0.1, "pau"), (0.1, 0.15, "hh"), (0.15, 0.35, "ay"), (0.35, 0.4, "m")])
    assert [s.viseme for s in segs] == ["sil", "aa", "aa", "I", "PP"]
    assert segs[2].end == pytest.approx(0.25)
    with pytest.raises(UnknownPhoneError):
        to_visemes([(0.0, 0.1, "qq")])


def test_frame_labels_and_boundary_distance() -> None:
    """Frame i at i/100 s gets the viseme of the segment holding it and its distance to the
    nearest boundary."""
    labels, dist = frame_labels([Segment(0.0, 0.05, "sil"), Segment(0.05, 0.12, "PP")], 15)
    assert [VISEMES[k] for k in labels[:6]] == ["sil"] * 5 + ["PP"]
    assert VISEMES[labels[13]] == "sil"  # after the last segment
    assert dist[5] == pytest.approx(0.0)
    assert dist[8] == pytest.approx(0.03)


def test_scores_skip_boundary_frames_and_count_closures() -> None:
    """Frames within 20 ms of a boundary are not scored; a closure counts when PP shows within
    20 ms of the /p b m/ stretch."""
    pp, aa = VISEMES.index("PP"), VISEMES.index("aa")
    labels = np.array([0] * 10 + [pp] * 6 + [aa] * 10)
    _, dist = frame_labels(
        [Segment(0.0, 0.10, "sil"), Segment(0.10, 0.16, "PP"), Segment(0.16, 0.26, "aa")], 26
    )
    weights = np.zeros((26, 15))
    weights[:, 0] = 1.0  # silence everywhere ...
    weights[18:, :] = 0.0
    weights[18:, aa] = 1.0  # ... then the vowel, late
    s = score_track(weights, labels, dist)
    assert s.closures == 1
    assert s.closures_caught == 0
    scored = int(s.confusion.sum())
    assert scored == int(np.sum(dist >= 0.02))
    weights[17, :] = 0.0
    weights[17, pp] = 1.0  # PP 10 ms after the stretch: within the margin
    assert score_track(weights, labels, dist).closures_caught == 1
    perfect = np.asarray(MOUTH_CLASS_OF)[labels]
    assert score_classes(perfect, labels, dist).accuracy == 1.0


def test_anchor_order_and_closures() -> None:
    """The anchors must come in order; a short PP run is still a closure."""
    names = ["sil"] * 5 + ["I"] * 5 + ["aa"] * 5 + ["PP"] * 2 + ["O"] * 5
    w = np.zeros((len(names), 15))
    w[np.arange(len(names)), [VISEMES.index(v) for v in names]] = 1.0
    assert anchors_in_order(w, ("spread", "open", "closed", "rounded"))
    assert not anchors_in_order(w, ("open", "spread"))
    assert closures(w) == [(0.15, 0.17)]


def test_shipped_model_loads_and_rejects_tampering(tmp_path) -> None:
    """The shipped model loads; a changed array, another format version or a truncated file
    are ModelFileErrors that name the file."""
    model = load_default_viseme_model()
    base = tmp_path / "m"
    npz, js = model.save(base)
    again = load_viseme_model(base)
    assert again.id == model.id
    meta = json.loads(js.read_text())
    meta["format_version"] = 99
    js.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="format version"):
        load_viseme_model(base)
    model.save(base)
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["b1"] = arrays["b1"] + 1.0
    np.savez(npz, **arrays)
    with pytest.raises(ModelFileError, match="SHA-256"):
        load_viseme_model(base)
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(ModelFileError, match=str(base)):
        load_viseme_model(base)


def test_weights_are_finite_in_unit_interval_and_sum_to_one() -> None:
    """Speech-like sound, silence, full-scale noise and a click: every weight in [0, 1]."""
    rng = np.random.default_rng(3)
    signals = [
        _speechlike(1.0, 1),
        np.zeros(RATE // 2),
        np.clip(rng.standard_normal(RATE // 2), -1, 1),
        np.r_[np.zeros(800), 1.0, np.zeros(800)],
        np.zeros(10),
    ]
    for x in signals:
        w = viseme_track(x)
        assert w.shape == (-(-len(x) // HOP), 15)
        assert np.isfinite(w).all()
        assert w.min() >= 0.0
        assert w.max() <= 1.0
        assert np.allclose(w.sum(axis=1), 1.0)


def test_stream_equals_whole() -> None:
    """Fed in random chunks (1 sample to 0.2 s) the track equals the whole-file track."""
    x = _speechlike(3.0, 2)
    whole = viseme_track(x)
    rng = np.random.default_rng(5)
    for _ in range(3):
        chunks = list(rng.integers(1, 3200, size=60))
        streamed = viseme_track(x, chunks=chunks)
        assert streamed.shape == whole.shape
        assert np.max(np.abs(streamed - whole)) <= STREAM_TOLERANCE


def test_stream_emits_a_frame_once_its_lookahead_arrived() -> None:
    """Frame 0 comes out once LOOKAHEAD_S of audio is in, not a sample earlier."""
    x = _speechlike(0.5, 4)
    need = round(LOOKAHEAD_S * RATE)
    stream = VisemeStream(load_default_viseme_model())
    assert len(stream.feed(x[: need - 1])) == 0
    assert len(stream.feed(x[need - 1 : need])) == 1
    assert LOOKAHEAD_S <= 0.060
    rest = stream.feed(x[need:])
    tail = stream.finish()
    assert 1 + len(rest) + len(tail) == -(-len(x) // HOP)
    with pytest.raises(ValueError, match="finished"):
        stream.feed(x[:10])


@pytest.mark.parametrize("rate", [8_000, 11_025, 22_050, 24_000, 44_100, 48_000])
def test_stream_resampler_gives_the_whole_resampling(rate: int) -> None:
    """Fed in random chunks (1 sample to 0.2 s), the resampler gives the samples
    ``resample`` gives the whole audio (resample_poly), within float rounding."""
    rng = np.random.default_rng(rate)
    x = rng.normal(0.0, 0.3, 2 * rate + 37)
    whole = resample(x, rate)
    for _ in range(2):
        r = StreamResampler(rate)
        parts, pos = [], 0
        while pos < len(x):
            n = int(rng.integers(1, rate // 5))
            parts.append(r.feed(x[pos : pos + n]))
            pos += n
        parts.append(r.finish())
        streamed = np.concatenate(parts)
        assert streamed.shape == whole.shape
        assert np.max(np.abs(streamed - whole)) <= 1e-12
    with pytest.raises(ValueError, match="finished"):
        r.feed(x[:10])


def test_stream_resampler_reads_only_arrived_samples() -> None:
    """An output comes once every input it reads has arrived: changing later samples never
    changes an output already given (48 kHz: 30 input samples, 0.6 ms, of lookahead)."""
    rng = np.random.default_rng(9)
    x = rng.normal(0.0, 0.3, 4800)
    first = StreamResampler(48_000).feed(x[:2400])
    y = x.copy()
    y[2400:] = rng.normal(0.0, 0.3, 2400)
    again = StreamResampler(48_000).feed(y)
    assert np.array_equal(first, again[: len(first)])
    assert len(first) == (2400 - 1 - 30) // 3 + 1


@pytest.mark.parametrize("rate", [48_000, 22_050, 16_000])
def test_stream_at_the_wire_rate_equals_the_whole_track(rate: int) -> None:
    """A VisemeStream fed s16-valued float32 samples at the stream's own rate in 20 ms chunks
    gives the track the analysis computes from the whole audio (prepare_samples, then
    viseme_track) within STREAM_TOLERANCE, and the same bytes once quantised, but for
    rounding ties (at most one step, in under 0.1 % of the weights)."""
    x16 = _speechlike(2.0, 7)
    wire = resample(x16, RATE, rate)  # the audio as a sender at ``rate`` would have it
    wire32 = (np.round(np.clip(wire, -1, 1) * 32767) / 32768.0).astype(np.float32)
    whole = viseme_track(prepare_samples(wire32, rate).samples)
    stream = VisemeStream(load_default_viseme_model(), rate)
    step = rate // 50
    parts = [stream.feed(wire32[i : i + step]) for i in range(0, len(wire32), step)]
    streamed = np.concatenate([*parts, stream.finish()])
    assert streamed.shape == whole.shape
    assert np.max(np.abs(streamed - whole)) <= STREAM_TOLERANCE
    a = np.frombuffer(quantised_viseme_bytes(whole), np.uint8).astype(int)
    b = np.frombuffer(quantised_viseme_bytes(streamed), np.uint8).astype(int)
    assert np.max(np.abs(a - b)) <= 1
    assert np.count_nonzero(a != b) <= len(a) // 1000


def test_resample_track_keeps_time() -> None:
    """At 30 fps frame j is the 100 Hz track at j/30 s."""
    w = np.zeros((100, 15))
    w[:, 0] = np.linspace(0.0, 1.0, 100)
    out = resample_track(w, 30)
    assert len(out) == 30
    assert out[3, 0] == pytest.approx(w[10, 0])
    assert FRAME_RATE_HZ == 100
