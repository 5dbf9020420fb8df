"""Bad and odd audio inputs: each is a no_speech result or one clear error naming the input."""

from __future__ import annotations

import io

import numpy as np
import pytest
import soundfile as sf

from predictor import (
    AudioLimitError,
    AudioLimits,
    BadAudioError,
    PredictorError,
    extract_audio,
    extract_samples,
    predict,
)
from predictor.audio import decode_audio
from schemas import ERROR_CODES
from tests.unit._predictor_audio_fixtures import vowel, wav_bytes, with_silence

SPEECH = with_silence(vowel(1.2))


def _check_result(data: bytes, name: str) -> None:
    """The outcome every input must have: a finite analysis, or a PredictorError naming it."""
    try:
        ex = extract_audio(data, name=name)
    except PredictorError as exc:
        error = exc
    else:
        error = None
    if error is not None:
        assert error.code in ERROR_CODES
        assert name in str(error)
        return
    assert np.isfinite(ex.features).all()
    analysis = predict(ex, agent="a", utterance="u")
    for s in analysis.sentences:
        assert all(np.isfinite(v) and 0 <= v <= 1 for v in s.magnitudes.as_tuple())


def test_not_audio_is_a_named_bad_audio_error() -> None:
    """Text bytes give BadAudioError with the bad_audio code and the input's name."""
    with pytest.raises(BadAudioError, match=r"greeting\.wav") as info:
        extract_audio(b"hello, this is not a sound file at all" * 10, name="greeting.wav")
    assert info.value.code == "bad_audio"


def test_truncated_header_is_a_bad_audio_error() -> None:
    """A WAV cut inside its fmt chunk is rejected by the header check."""
    data = wav_bytes(SPEECH)[:30]
    with pytest.raises(BadAudioError, match=r"cut\.wav: WAV fmt chunk is truncated"):
        extract_audio(data, name="cut.wav")


def test_zero_samples_is_a_bad_audio_error() -> None:
    """A WAV with an empty data chunk says it has no samples."""
    with pytest.raises(BadAudioError, match="no samples"):
        extract_audio(wav_bytes(np.zeros(0)), name="empty.wav")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_samples_are_rejected(bad: float) -> None:
    """NaN or infinite float samples are a bad_audio error, never NaN features."""
    x = SPEECH.copy()
    x[1000] = bad
    with pytest.raises(BadAudioError, match="NaN or infinite"):
        extract_audio(wav_bytes(x, float_samples=True), name="nan.wav")
    with pytest.raises(BadAudioError, match="NaN or infinite"):
        extract_samples(x, 16_000, name="stream")


def test_all_silence_is_no_speech_with_zero_magnitudes() -> None:
    """Digital silence gives no_speech, no sentences and a neutral analysis."""
    ex = extract_audio(wav_bytes(np.zeros(16_000)), name="silence.wav")
    assert ex.no_speech
    assert ex.spans == ()
    assert ex.features.shape[0] == 0
    assert len(ex.envelope_db) == 100
    analysis = predict(ex, agent="a", utterance="u")
    assert analysis.no_speech
    assert analysis.sentences == ()


def test_quiet_noise_is_no_speech() -> None:
    """Faint room noise alone is not speech."""
    ex = extract_samples(np.random.default_rng(2).normal(0, 1e-4, 32_000), 16_000)
    assert ex.no_speech


def test_under_a_quarter_second_of_speech_is_no_speech() -> None:
    """0.15 s of voice in silence is below the minimum speech and gives no_speech."""
    ex = extract_samples(with_silence(vowel(0.15)), 16_000)
    assert ex.no_speech
    assert predict(ex, agent="a", utterance="u").sentences == ()


def test_96_khz_is_a_clear_error() -> None:
    """Rates above 48 kHz are rejected with the rate in the message."""
    x = with_silence(vowel(1.0, rate=96_000), rate=96_000)
    with pytest.raises(BadAudioError, match="96000 Hz"):
        extract_audio(wav_bytes(x, rate=96_000), name="hi.wav")


def test_8_khz_speech_is_analysed() -> None:
    """8 kHz audio is resampled; formants above its band are imputed, never NaN."""
    x = with_silence(vowel(1.2, rate=8_000), rate=8_000)
    ex = extract_audio(wav_bytes(x, rate=8_000), name="phone.wav")
    assert not ex.no_speech
    assert np.isfinite(ex.features).all()
    assert ex.duration == pytest.approx(len(x) / 8_000, abs=1e-3)


def test_stereo_is_mixed_down() -> None:
    """A stereo file with the same signal in both channels equals the mono file."""
    mono = extract_audio(wav_bytes(SPEECH), name="m")
    stereo = extract_audio(wav_bytes(np.column_stack([SPEECH, SPEECH])), name="s")
    assert stereo.spans == mono.spans
    np.testing.assert_allclose(stereo.features, mono.features, rtol=1e-9, atol=1e-9)


def test_clipped_noise_never_gives_nan() -> None:
    """Loud clipped white noise is either no_speech or finite magnitudes, never a traceback."""
    noise = np.clip(np.random.default_rng(3).normal(0, 2.0, 32_000), -1, 1)
    _check_result(wav_bytes(noise), "noise.wav")
    ex = extract_audio(wav_bytes(noise), name="noise.wav")
    assert ex.no_speech or np.isfinite(ex.features).all()


@pytest.mark.parametrize(
    ("bits", "float_samples", "tol"),
    [(8, False, 2e-2), (16, False, 1e-4), (24, False, 1e-6), (32, False, 1e-8), (32, True, 1e-7)],
)
def test_wav_sample_formats_decode_to_the_same_signal(
    bits: int, float_samples: bool, tol: float
) -> None:
    """8/16/24/32-bit PCM and 32-bit float WAV decode to the signal within quantisation."""
    audio = decode_audio(wav_bytes(SPEECH, bits=bits, float_samples=float_samples))
    assert audio.sample_rate == 16_000
    np.testing.assert_allclose(audio.samples, SPEECH, atol=tol)


def test_flac_decodes_through_soundfile() -> None:
    """FLAC bytes decode like the WAV of the same samples."""
    buf = io.BytesIO()
    sf.write(buf, SPEECH, 16_000, format="FLAC", subtype="PCM_16")
    audio = decode_audio(buf.getvalue())
    np.testing.assert_allclose(audio.samples, SPEECH, atol=1e-4)


def test_44k_input_is_resampled_to_16k() -> None:
    """44.1 kHz input comes out at the analysis rate with the same duration."""
    x = with_silence(vowel(1.0, rate=44_100), rate=44_100)
    audio = decode_audio(wav_bytes(x, rate=44_100))
    assert audio.sample_rate == 16_000
    assert audio.source_rate == 44_100
    assert audio.duration == pytest.approx(len(x) / 44_100, abs=1e-3)


def test_byte_limit_is_too_large() -> None:
    """Input over max_bytes is an AudioLimitError with the too_large code."""
    with pytest.raises(AudioLimitError, match="byte limit") as info:
        extract_audio(wav_bytes(SPEECH), limits=AudioLimits(max_bytes=1000), name="big")
    assert info.value.code == "too_large"


def test_duration_limit_is_too_large() -> None:
    """Audio longer than max_duration_s is rejected before analysis, WAV and samples alike."""
    limits = AudioLimits(max_duration_s=1.0)
    with pytest.raises(AudioLimitError, match="over the 1 s limit"):
        extract_audio(wav_bytes(SPEECH), limits=limits, name="long")
    with pytest.raises(AudioLimitError):
        extract_samples(SPEECH, 16_000, limits=limits)


def test_given_spans_are_used_and_clipped() -> None:
    """Spans from the sender are analysed as given, clipped to the audio."""
    ex = extract_samples(SPEECH, 16_000, spans=[(0.6, 1.1), (1.1, 99.0)])
    assert ex.spans == ((0.6, 1.1), (1.1, len(SPEECH) / 16_000))
    assert ex.features.shape == (2, len(ex.feature_names))


def test_speech_gives_one_sentence_with_magnitudes() -> None:
    """A voiced stretch between silences is one trimmed sentence with magnitudes in 0..1."""
    ex = extract_samples(SPEECH, 16_000)
    assert len(ex.spans) == 1
    start, end = ex.spans[0]
    assert start == pytest.approx(0.5, abs=0.05)
    assert end == pytest.approx(1.7, abs=0.05)
    analysis = predict(ex, agent="a", utterance="u")
    assert len(analysis.sentences) == 1
    assert not analysis.no_speech
    assert all(0.0 <= v <= 1.0 for v in analysis.sentences[0].magnitudes.as_tuple())
    assert analysis.model.startswith("emomorph-svr-")
    assert len(analysis.envelope_db) == len(ex.envelope_db)


def _harmonic_tone(seconds: float = 1.5, f0: float = 150.0, rate: int = 16_000) -> np.ndarray:
    """Harmonics of f0 with 1/k amplitudes (H1-H2 = 20 log10 2 = 6.02 dB), 0.5 s silence around."""
    t = np.arange(int(seconds * rate)) / rate
    tone = 0.1 * sum(np.sin(2 * np.pi * f0 * k * t) / k for k in range(1, 47) if f0 * k < 7000)
    return np.asarray(tone, np.float64)


def _pad(x: np.ndarray, seed: int = 0) -> np.ndarray:
    y = np.concatenate([np.zeros(8000), x, np.zeros(8000)])
    return y + np.random.default_rng(seed).normal(0, 1e-4, len(y))


def test_contour_phonation_and_pause_features_follow_the_signal() -> None:
    """On synthetic voices the new features read what was made: F0 in semitones, H1-H2 of 1/k
    harmonics, CPP falling with added noise, pause and run lengths of a 0.4 s gap."""
    tone = _harmonic_tone()

    def feats(x: np.ndarray) -> dict[str, float]:
        ex = extract_samples(_pad(x), 16_000, spans=[(0.5, 2.0)])
        assert np.isfinite(ex.features).all()
        return dict(zip(ex.feature_names, ex.features[0].tolist(), strict=True))

    clean = feats(tone)
    assert clean["f0_mean_st"] == pytest.approx(12 * np.log2(1.5), abs=0.05)
    assert clean["h1_h2_db"] == pytest.approx(6.02, abs=0.5)
    assert clean["pause_fraction"] == 0.0
    assert clean["voiced_run_max_s"] > 1.4
    assert clean["mel1_mean_db"] > clean["mel20_mean_db"] + 20  # 1/k harmonics: energy sits low
    gap = tone.copy()
    gap[8800:15200] = 0.0  # 0.4 s of silence inside the sentence
    gapped = feats(gap)
    assert gapped["pause_fraction"] == pytest.approx(0.4 / 1.5, abs=0.05)
    assert gapped["unvoiced_gap_max_s"] == pytest.approx(0.4, abs=0.03)
    noisy = feats(0.5 * tone + np.random.default_rng(1).normal(0, 0.05, len(tone)))
    assert noisy["cpp_mean_db"] < clean["cpp_mean_db"] - 2
