"""Sentence features from Praat analyses (parselmouth) and numpy, in fixed, named orders.

Two feature sets; ``extended`` starts with the 33 of ``paper33``, so a model trained on either set
can take its columns from an ``extended`` extraction by name.

``paper33`` (Calix, "Emotion Expression 3-D Synthesis from Predicted Emotion Magnitudes"):
F0 max and mean over voiced frames, intensity max and mean, the means of formants F1-F5, and the
mean and standard deviation of MFCC 1-12 (Praat's MFCC; its row 0, c0, is skipped).

``extended`` adds prosody, voice quality, spectral balance, speaking rate and MFCC dynamics: the
cues speech-emotion work relies on (eGeMAPS, Eyben et al. 2016, IEEE Trans. Affective Computing
7(2)), computed from the same Praat tracks where possible so they cost little; then F0 contour
shape, voiced-segment and pause timing, loudness movement, phonation (CPP, H1-H2, H1-A3, from
numpy spectra of 40 ms frames) and log mel band levels (from the 25 ms spectra).

Praat settings (``Sound: To ...`` commands; defaults from the Praat manual unless said):

============  =================================================================================
Pitch         ``To Pitch`` (autocorrelation, Boersma 1993): time step 0.01 s (Praat's auto step
              is 0.75/floor = 0.01 s), floor 75 Hz, ceiling 600 Hz (Praat defaults). Frequency
              is 0 on unvoiced frames; only voiced frames enter the F0 statistics.
Intensity     ``To Intensity``: minimum pitch 100 Hz, time step auto (0.008 s), subtract mean
              on (Praat defaults). Digital silence reads -300 dB; frames at -300 dB are left out.
              Means are energy means (Praat's ``Get mean`` default averaging "energy").
Formant       ``To Formant (burg)``: 5 formants, maximum formant 5500 Hz, window 0.025 s,
              pre-emphasis from 50 Hz (Praat defaults); time step 0.01 s instead of the auto
              0.00625 s (same frame rate as Pitch; ~35 % less time, means unchanged); input
              resampled to 11 kHz beforehand (see ``_formant_sound``). Undefined formants
              (NaN; 0 in Praat's matrix form) are skipped per frame.
MFCC          ``To MFCC``: 12 coefficients, window 0.015 s, time step 0.005 s, first filter
              100 mel, filter distance 100 mel, maximum frequency Nyquist (Praat defaults;
              parselmouth spells the keyword ``firstFilterFreqency``).
Jitter and    ``To PointProcess (periodic, cc)`` from Sound + Pitch, then ``Get jitter (local)``
shimmer       and ``Get shimmer (local)`` with period range 0.0001-0.02 s, maximum period
              factor 1.3, maximum amplitude factor 1.6 (Praat's voice report defaults).
============  =================================================================================

No NaN leaves this module: a statistic without frames (F5 in a short low-voiced sentence, jitter
without enough periods) is replaced by its documented default in :data:`IMPUTE`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Bumped whenever a feature's computation changes, so cached corpus features are recomputed.
FEATURES_VERSION = 3

#: Praat analysis settings (see the module docstring for the sources).
PITCH_TIME_STEP = 0.01
PITCH_FLOOR_HZ = 75.0
PITCH_CEILING_HZ = 600.0
#: Praat's pitch silence threshold, a fraction of the analysed sound's loudest sample.
PITCH_SILENCE_THRESHOLD = 0.03
INTENSITY_MIN_PITCH_HZ = 100.0
FORMANT_TIME_STEP = 0.01
FORMANT_COUNT = 5
FORMANT_CEILING_HZ = 5500.0
FORMANT_WINDOW_S = 0.025
FORMANT_PRE_EMPHASIS_HZ = 50.0
MFCC_COUNT = 12
MFCC_WINDOW_S = 0.015
MFCC_TIME_STEP = 0.005
MFCC_FIRST_FILTER_MEL = 100.0
MFCC_FILTER_DISTANCE_MEL = 100.0
#: Digital silence in Praat's Intensity.
SILENT_DB = -300.0
#: Numpy spectrum frames for the spectral-balance features: 25 ms Hann every 10 ms.
SPECTRUM_WINDOW_S = 0.025
SPECTRUM_STEP_S = 0.01
SPECTRUM_FFT = 512
#: Log mel band levels: 20 triangular bands, edges equally spaced on the mel scale 50-8000 Hz.
MEL_BANDS = 20
MEL_LOW_HZ = 50.0
MEL_HIGH_HZ = 8000.0
#: Harmonic and cepstral voice-quality measures: 40 ms Hann windows (at least three periods at the
#: 75 Hz pitch floor) zero-padded to 2048 points, on every second voiced pitch frame.
HARMONIC_WINDOW_S = 0.04
HARMONIC_FFT = 2048
#: Pause frames: intensity more than this below the sentence's loudest frame (Praat's silence
#: threshold, as in :mod:`predictor.segment`).
PAUSE_BELOW_MAX_DB = 25.0

PAPER_FEATURES: tuple[str, ...] = (
    "f0_max_hz",
    "f0_mean_hz",
    "intensity_max_db",
    "intensity_mean_db",
    *(f"f{k}_mean_hz" for k in range(1, 6)),
    *(f"mfcc{k}_mean" for k in range(1, 13)),
    *(f"mfcc{k}_std" for k in range(1, 13)),
)

EXTRA_FEATURES: tuple[str, ...] = (
    # F0 in semitones re 100 Hz: level, spread, contour shape and movement.
    "f0_min_hz",
    "f0_p10_st",
    "f0_p50_st",
    "f0_p90_st",
    "f0_range_st",
    "f0_std_st",
    "f0_slope_st_per_s",
    "f0_delta_st",
    "voiced_fraction",
    # Voice quality.
    "hnr_db",
    "jitter_local",
    "shimmer_local",
    # Loudness dynamics.
    "intensity_std_db",
    "intensity_range_db",
    "intensity_slope_db_per_s",
    # Spectral balance over voiced frames (eGeMAPS-style definitions).
    "alpha_ratio_db",
    "hammarberg_db",
    "spectral_centroid_hz",
    "spectral_slope_0_500",
    "spectral_slope_500_1500",
    "spectral_flux",
    # Timing.
    "syllable_rate_per_s",
    "voiced_runs_per_s",
    "duration_s",
    # Formant movement.
    "f1_std_hz",
    "f2_std_hz",
    "f3_std_hz",
    # MFCC dynamics: spread of the frame-to-frame change.
    *(f"mfcc{k}_delta_std" for k in range(1, 13)),
    # Vowel quality: formants of voiced frames only (unvoiced frames give noise resonances).
    "f1_voiced_mean_hz",
    "f2_voiced_mean_hz",
    "f3_voiced_mean_hz",
    # Long-term average spectrum of voiced frames: band levels relative to the 0-8 kHz total.
    *(
        f"ltas_{lo}_{hi}_db"
        for lo, hi in ((0, 250), (250, 500), (500, 1000), (1000, 2000), (2000, 4000), (4000, 8000))
    ),
    # Loudness distribution of voiced frames.
    "intensity_voiced_p10_db",
    "intensity_voiced_p50_db",
    "intensity_voiced_p90_db",
    # F0 distribution and contour (semitones re 100 Hz): level, quartiles, tails, the mean rise
    # and fall speed between consecutive voiced frames, and how the first and last fifth of the
    # voiced frames sit against the mean (onset height, final lowering).
    "f0_mean_st",
    "f0_p05_st",
    "f0_p25_st",
    "f0_p75_st",
    "f0_p95_st",
    "f0_rise_st_per_s",
    "f0_fall_st_per_s",
    "f0_onset_st",
    "f0_final_st",
    # Voiced segments, voiceless gaps between them and pauses.
    "voiced_run_mean_s",
    "voiced_run_std_s",
    "voiced_run_max_s",
    "unvoiced_gap_mean_s",
    "unvoiced_gap_max_s",
    "pause_fraction",
    # Loudness movement and quartiles (all non-silent frames).
    "intensity_rise_db_per_s",
    "intensity_fall_db_per_s",
    "intensity_p25_db",
    "intensity_p75_db",
    "intensity_delta_db",
    # Phonation: cepstral peak prominence, H1-H2 and H1-A3 (uncorrected) of voiced frames.
    "cpp_mean_db",
    "cpp_std_db",
    "h1_h2_db",
    "h1_a3_db",
    # Log mel band levels of voiced frames relative to the frame's total power: mean and spread.
    *(f"mel{k}_mean_db" for k in range(1, MEL_BANDS + 1)),
    *(f"mel{k}_std_db" for k in range(1, MEL_BANDS + 1)),
)

#: Bands of the ``ltas_*`` features, Hz.
LTAS_BANDS: tuple[tuple[int, int], ...] = (
    (0, 250),
    (250, 500),
    (500, 1000),
    (1000, 2000),
    (2000, 4000),
    (4000, 8000),
)

EXTENDED_FEATURES: tuple[str, ...] = PAPER_FEATURES + EXTRA_FEATURES

FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "paper33": PAPER_FEATURES,
    "extended": EXTENDED_FEATURES,
}
DEFAULT_FEATURE_SET = "extended"

#: Values used when a statistic has no frames to be computed from. Formants: the resonances of a
#: uniform 17.5 cm tube closed at the glottis, (2k - 1) c / 4L = 500, 1500, ... Hz (the neutral
#: vowel); F0 statistics: 0 Hz / 0 st (no voicing); jitter and shimmer: Praat's voice-report
#: pathology thresholds (1.04 %, 3.81 %), a neutral middle; everything else 0.
IMPUTE: dict[str, float] = {
    **{f"f{k}_mean_hz": 500.0 * (2 * k - 1) for k in range(1, 6)},
    "jitter_local": 0.0104,
    "shimmer_local": 0.0381,
    "intensity_max_db": SILENT_DB,
    "intensity_mean_db": SILENT_DB,
}


def impute_value(name: str) -> float:
    """The documented replacement of feature ``name`` when it is undefined."""
    return IMPUTE.get(name, 0.0)


@dataclass(frozen=True)
class Tracks:
    """Frame tracks of one stretch of audio, the input of :func:`sentence_features`.

    Times are seconds from the start of the utterance.
    """

    pitch_t: FloatArray
    f0_hz: FloatArray
    strength: FloatArray
    intensity_t: FloatArray
    intensity_db: FloatArray
    formant_t: FloatArray
    formants_hz: FloatArray  # (5, n), NaN where undefined
    mfcc_t: FloatArray
    mfcc: FloatArray  # (12, n), c1..c12
    spectrum_t: FloatArray
    power: FloatArray  # (n_fft // 2 + 1, n) power spectrum
    point_process: Any  # parselmouth.Data (PointProcess) or None
    sound: Any  # parselmouth.Sound of the analysed region, or None
    offset: float  # start of the analysed region within the utterance, seconds


def intensity_contour(sound: Any) -> tuple[FloatArray, FloatArray]:
    """Praat intensity (dB) and frame times of a ``parselmouth.Sound`` (Praat defaults)."""
    intensity = sound.to_intensity(minimum_pitch=INTENSITY_MIN_PITCH_HZ)
    return np.asarray(intensity.xs(), np.float64), np.asarray(intensity.values[0], np.float64)


def _power_spectrum(x: FloatArray, rate: int) -> tuple[FloatArray, FloatArray]:
    win = round(SPECTRUM_WINDOW_S * rate)
    hop = round(SPECTRUM_STEP_S * rate)
    if len(x) < win:
        return np.zeros(0), np.zeros((SPECTRUM_FFT // 2 + 1, 0))
    n = 1 + (len(x) - win) // hop
    idx = np.arange(win)[None, :] + hop * np.arange(n)[:, None]
    frames = x[idx] * np.hanning(win)[None, :]
    power = np.abs(np.fft.rfft(frames, SPECTRUM_FFT, axis=1)) ** 2
    times = (np.arange(n) * hop + win / 2) / rate
    return times, power.T


def _formant_sound(part: Any) -> Any:
    """``part`` at twice the formant ceiling, the rate Burg's method works at.

    Praat's ``To Formant (burg)`` resamples to 2 x ceiling itself with sinc interpolation, which
    costs as much as the analysis; a polyphase filter (scipy) does the same band-limiting for a
    fraction of it, and Praat then skips its own resampling. Formant means agree within ~1 %.
    """
    import parselmouth
    from scipy.signal import resample_poly

    rate = int(part.sampling_frequency)
    target = int(2 * FORMANT_CEILING_HZ)
    g = math.gcd(rate, target)
    x = resample_poly(np.asarray(part.values[0], np.float64), target // g, rate // g)
    return parselmouth.Sound(x, sampling_frequency=target, start_time=part.xmin)


def analyse(
    sound: Any,
    intensity: tuple[FloatArray, FloatArray],
    region: tuple[float, float],
    feature_set: str = DEFAULT_FEATURE_SET,
    reference_peak: float | None = None,
) -> Tracks:
    """Run the Praat analyses over ``region`` (seconds) of ``sound`` (a ``parselmouth.Sound``).

    ``intensity`` is :func:`intensity_contour` of the whole sound (already computed for
    segmentation, so it is reused rather than recomputed). ``reference_peak`` (full scale 1.0)
    is the loudest sample of the utterance when ``region`` is only a part of what the whole
    analysis would cover; pitch voicing is then judged against it.
    """
    import parselmouth

    extended = feature_set == "extended"
    part = sound.extract_part(from_time=region[0], to_time=region[1], preserve_times=False)
    off = region[0]
    # Praat weighs voicing by each frame's peak relative to the sound's loudest sample; with a
    # reference peak (a stream analysed sentence by sentence) the threshold is rescaled so a
    # quiet sentence is judged against the loudest audio heard, as in the whole utterance.
    own_peak = float(np.max(np.abs(part.values))) if part.values.size else 0.0
    silence = PITCH_SILENCE_THRESHOLD
    if reference_peak is not None and own_peak > 0.0:
        silence = min(1.0, PITCH_SILENCE_THRESHOLD * max(reference_peak, own_peak) / own_peak)
    pitch = part.to_pitch_ac(
        time_step=PITCH_TIME_STEP,
        pitch_floor=PITCH_FLOOR_HZ,
        pitch_ceiling=PITCH_CEILING_HZ,
        silence_threshold=silence,
    )
    sel = pitch.selected_array
    formant = _formant_sound(part).to_formant_burg(
        time_step=FORMANT_TIME_STEP,
        max_number_of_formants=FORMANT_COUNT,
        maximum_formant=FORMANT_CEILING_HZ,
        window_length=FORMANT_WINDOW_S,
        pre_emphasis_from=FORMANT_PRE_EMPHASIS_HZ,
    )
    call = parselmouth.praat.call
    fm = np.vstack([call(formant, "To Matrix", k).values[0] for k in range(1, FORMANT_COUNT + 1)])
    fm = np.where(fm > 0, fm, np.nan)  # Praat's matrix form writes 0 for an undefined formant
    mfcc = part.to_mfcc(
        number_of_coefficients=MFCC_COUNT,
        window_length=MFCC_WINDOW_S,
        time_step=MFCC_TIME_STEP,
        firstFilterFreqency=MFCC_FIRST_FILTER_MEL,
        distance_between_filters=MFCC_FILTER_DISTANCE_MEL,
    )
    mfcc_values = np.asarray(mfcc.to_array(), np.float64)[1:]  # row 0 is c0
    if extended:
        spec_t, power = _power_spectrum(
            np.asarray(part.values[0], np.float64), int(part.sampling_frequency)
        )
        point_process = call([part, pitch], "To PointProcess (cc)")
    else:
        spec_t, power, point_process = np.zeros(0), np.zeros((SPECTRUM_FFT // 2 + 1, 0)), None
    return Tracks(
        pitch_t=np.asarray(pitch.xs(), np.float64) + off,
        f0_hz=np.asarray(sel["frequency"], np.float64),
        strength=np.asarray(sel["strength"], np.float64),
        intensity_t=intensity[0],
        intensity_db=intensity[1],
        formant_t=np.asarray(formant.xs(), np.float64) + off,
        formants_hz=fm,
        mfcc_t=np.asarray(mfcc.xs(), np.float64) + off,
        mfcc=mfcc_values,
        spectrum_t=spec_t + off,
        power=power,
        point_process=point_process,
        sound=part if extended else None,
        offset=off,
    )


def voiced_frames(tracks: Tracks, span: tuple[float, float]) -> int:
    """Number of voiced pitch frames inside ``span``."""
    m = (tracks.pitch_t >= span[0]) & (tracks.pitch_t <= span[1])
    return int(np.count_nonzero(tracks.f0_hz[m] > 0))


def _energy_mean_db(db: FloatArray) -> float:
    # Praat's Intensity "Get mean" default: average the energy, not the dB values.
    return float(10.0 * np.log10(np.mean(10.0 ** (db / 10.0))))


def _slope(t: FloatArray, y: FloatArray) -> float:
    if len(t) < 2 or np.ptp(t) == 0:
        return 0.0
    tc = t - t.mean()
    return float(np.dot(tc, y - y.mean()) / np.dot(tc, tc))


def _nanstat(fn: Any, x: FloatArray) -> float:
    x = x[np.isfinite(x)]
    return float(fn(x)) if len(x) else float("nan")


def _near(t: FloatArray, ref: FloatArray, tol: float) -> npt.NDArray[np.bool_]:
    """Which of the times ``t`` lie within ``tol`` of some time in sorted ``ref``."""
    if len(ref) == 0 or len(t) == 0:
        return np.zeros(len(t), dtype=bool)
    i = (
        np.clip(np.searchsorted(ref, t), 1, len(ref) - 1)
        if len(ref) > 1
        else np.zeros(len(t), dtype=np.intp)
    )
    d = np.abs(t - ref[i])
    if len(ref) > 1:
        d = np.minimum(d, np.abs(t - ref[i - 1]))
    return np.asarray(d <= tol + 1e-9)


def _spectral(tracks: Tracks, span: tuple[float, float], voiced_t: FloatArray) -> list[float]:
    m = (tracks.spectrum_t >= span[0]) & (tracks.spectrum_t <= span[1])
    power = tracks.power[:, m]
    nan = [float("nan")] * (6 + len(LTAS_BANDS))
    if power.shape[1] == 0:
        return nan
    flux_frames = np.sqrt(power)
    norm = flux_frames / np.maximum(flux_frames.sum(axis=0, keepdims=True), 1e-12)
    flux = float(np.mean(np.sum(np.diff(norm, axis=1) ** 2, axis=0))) if power.shape[1] > 1 else 0.0
    # Voiced frames only for the balance measures (eGeMAPS computes them on voiced regions).
    if len(voiced_t):
        nearest = np.abs(tracks.spectrum_t[m][:, None] - voiced_t[None, :]).min(axis=1)
        keep = nearest <= SPECTRUM_STEP_S
        if keep.any():
            power = power[:, keep]
    freqs = np.fft.rfftfreq(SPECTRUM_FFT, 1.0 / 16_000)
    mean_power = power.mean(axis=1) + 1e-12

    def band(lo: float, hi: float) -> FloatArray:
        return np.asarray(mean_power[(freqs >= lo) & (freqs < hi)], np.float64)

    alpha = 10 * np.log10(band(50, 1000).sum() / band(1000, 5000).sum())
    hammarberg = 10 * np.log10(band(0, 2000).max() / band(2000, 5000).max())
    centroid = float(np.sum(freqs * mean_power) / np.sum(mean_power))
    log_power = 10 * np.log10(mean_power)

    def band_slope(lo: float, hi: float) -> float:
        sel = (freqs >= lo) & (freqs <= hi)
        return _slope(np.asarray(freqs[sel] / 1000.0, np.float64), log_power[sel])  # dB per kHz

    total = mean_power.sum()
    ltas = [float(10 * np.log10(band(lo, hi).sum() / total)) for lo, hi in LTAS_BANDS]
    return [
        float(alpha),
        float(hammarberg),
        centroid,
        band_slope(0, 500),
        band_slope(500, 1500),
        flux,
        *ltas,
    ]


def _syllable_rate(t: FloatArray, db: FloatArray, voiced_t: FloatArray, length: float) -> float:
    # Syllable nuclei as intensity peaks standing 2 dB above their surroundings, within 25 dB of
    # the sentence maximum and on voiced frames (after de Jong & Wempe 2009, Behav. Res. Methods
    # 41(2)).
    from scipy.signal import find_peaks

    if len(db) < 3 or length <= 0:
        return 0.0
    peaks, _ = find_peaks(db, prominence=2.0)
    peaks = peaks[db[peaks] >= db.max() - 25.0]
    if len(voiced_t) == 0:
        return 0.0
    near = np.abs(t[peaks][:, None] - voiced_t[None, :]).min(axis=1) <= PITCH_TIME_STEP
    return float(np.count_nonzero(near)) / length


@functools.cache
def _mel_filterbank() -> FloatArray:
    """Triangular mel filters ``(MEL_BANDS, SPECTRUM_FFT // 2 + 1)`` on the 16 kHz spectrum."""

    def mel(f: FloatArray) -> FloatArray:
        return np.asarray(2595.0 * np.log10(1.0 + f / 700.0), np.float64)

    freqs = np.fft.rfftfreq(SPECTRUM_FFT, 1.0 / 16_000)
    edges_mel = np.linspace(
        mel(np.array(MEL_LOW_HZ)), mel(np.array(MEL_HIGH_HZ)), MEL_BANDS + 2, dtype=np.float64
    )
    edges = 700.0 * (10.0 ** (edges_mel / 2595.0) - 1.0)
    bank = np.zeros((MEL_BANDS, len(freqs)))
    for k in range(MEL_BANDS):
        lo, mid, hi = edges[k], edges[k + 1], edges[k + 2]
        bank[k] = np.clip(np.minimum((freqs - lo) / (mid - lo), (hi - freqs) / (hi - mid)), 0, None)
    return bank


def _voiced_spectra(tracks: Tracks, span: tuple[float, float], voiced_t: FloatArray) -> FloatArray:
    """Power spectra of the frames in ``span`` nearest a voiced pitch frame (all if none)."""
    m = (tracks.spectrum_t >= span[0]) & (tracks.spectrum_t <= span[1])
    power = tracks.power[:, m]
    keep = _near(tracks.spectrum_t[m], voiced_t, SPECTRUM_STEP_S)
    return np.asarray(power[:, keep] if keep.any() else power, np.float64)


def _mel_levels(power: FloatArray) -> list[float]:
    """Mean and SD over frames of each mel band's level relative to the frame total, dB."""
    if power.shape[1] == 0:
        return [float("nan")] * (2 * MEL_BANDS)
    total = 10.0 * np.log10(power.sum(axis=0) + 1e-12)
    levels = 10.0 * np.log10(_mel_filterbank() @ power + 1e-12) - total[None, :]
    return [*levels.mean(axis=1).tolist(), *levels.std(axis=1).tolist()]


def _f0_contour(st: FloatArray, voiced: npt.NDArray[np.bool_]) -> list[float]:
    """Mean, percentiles, rise/fall speeds, onset and final height of an F0 track in semitones."""
    nan = float("nan")
    if len(st) == 0:
        return [nan] * 9
    p05, p25, p75, p95 = np.percentile(st, [5, 25, 75, 95])
    consecutive = np.diff(np.flatnonzero(voiced)) == 1
    speed = np.diff(st)[consecutive] / PITCH_TIME_STEP if len(st) > 1 else np.zeros(0)
    rise = float(speed[speed > 0].mean()) if (speed > 0).any() else 0.0
    fall = float(-speed[speed < 0].mean()) if (speed < 0).any() else 0.0
    fifth = max(1, len(st) // 5)
    mean = float(st.mean())
    return [
        mean,
        float(p05),
        float(p25),
        float(p75),
        float(p95),
        rise,
        fall,
        float(st[:fifth].mean()) - mean,
        float(st[-fifth:].mean()) - mean,
    ]


def _segments(voiced: npt.NDArray[np.bool_], db_all: FloatArray) -> list[float]:
    """Voiced-run and voiceless-gap lengths (s) and the fraction of pause frames."""
    nan = float("nan")
    edges = np.diff(np.concatenate(([0], voiced.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    runs = (ends - starts) * PITCH_TIME_STEP
    gaps = (starts[1:] - ends[:-1]) * PITCH_TIME_STEP
    sounding = db_all[db_all > SILENT_DB]
    pause = float(np.mean(db_all < sounding.max() - PAUSE_BELOW_MAX_DB)) if len(sounding) else nan
    return [
        float(runs.mean()) if len(runs) else nan,
        float(runs.std()) if len(runs) else nan,
        float(runs.max()) if len(runs) else nan,
        float(gaps.mean()) if len(gaps) else 0.0,
        float(gaps.max()) if len(gaps) else 0.0,
        pause,
    ]


def _intensity_dynamics(db: FloatArray, step: float) -> list[float]:
    """Mean rise and fall speed (dB/s), quartiles and mean absolute frame change of intensity."""
    nan = float("nan")
    if len(db) < 2 or step <= 0:
        return [nan] * 5
    speed = np.diff(db) / step
    p25, p75 = np.percentile(db, [25, 75])
    return [
        float(speed[speed > 0].mean()) if (speed > 0).any() else 0.0,
        float(-speed[speed < 0].mean()) if (speed < 0).any() else 0.0,
        float(p25),
        float(p75),
        float(np.abs(np.diff(db)).mean()),
    ]


def _phonation(tracks: Tracks, voiced_t: FloatArray, f0: FloatArray) -> list[float]:
    """CPP (mean, SD), H1-H2 and H1-A3 in dB over every second voiced frame.

    CPP: the peak of the real cepstrum of the dB spectrum between 1/600 and 1/75 s quefrency
    above the regression line over that range (after Hillenbrand et al. 1994). H1, H2: the
    spectrum's maxima within 10 % of F0 and 2·F0; A3: the maximum within 15 % of F3.
    """
    nan = float("nan")
    if tracks.sound is None or len(f0) == 0:
        return [nan] * 4
    rate = int(tracks.sound.sampling_frequency)
    x = np.asarray(tracks.sound.values[0], np.float64)
    win = round(HARMONIC_WINDOW_S * rate)
    starts = np.round((voiced_t[::2] - tracks.offset) * rate).astype(np.int64) - win // 2
    ok = (starts >= 0) & (starts + win <= len(x))
    starts, f0s, times = starts[ok], f0[::2][ok], voiced_t[::2][ok]
    if len(starts) == 0:
        return [nan] * 4
    frames = x[starts[:, None] + np.arange(win)[None, :]] * np.hanning(win)[None, :]
    level = 10.0 * np.log10(np.abs(np.fft.rfft(frames, HARMONIC_FFT, axis=1)) ** 2 + 1e-12)
    quefrency = np.arange(HARMONIC_FFT) / rate
    qsel = (quefrency >= 1.0 / PITCH_CEILING_HZ) & (quefrency <= 1.0 / PITCH_FLOOR_HZ)
    ceps = np.fft.irfft(level, HARMONIC_FFT, axis=1)[:, qsel]
    q = quefrency[qsel]
    qc = q - q.mean()
    slope = (ceps - ceps.mean(axis=1, keepdims=True)) @ qc / np.dot(qc, qc)
    line = ceps.mean(axis=1, keepdims=True) + slope[:, None] * qc[None, :]
    peak = np.argmax(ceps, axis=1)
    rows = np.arange(len(ceps))
    cpp = ceps[rows, peak] - line[rows, peak]
    freqs = np.fft.rfftfreq(HARMONIC_FFT, 1.0 / rate)

    def band_max(row: int, lo: float, hi: float) -> float:
        sel = (freqs >= lo) & (freqs <= hi)
        return float(level[row, sel].max()) if sel.any() else nan

    formant_i = np.clip(np.searchsorted(tracks.formant_t, times), 0, len(tracks.formant_t) - 1)
    f3 = tracks.formants_hz[2, formant_i] if len(tracks.formant_t) else np.full(len(times), nan)
    h1h2, h1a3 = [], []
    for row, (hz, f3_hz) in enumerate(zip(f0s, f3, strict=True)):
        h1 = band_max(row, 0.9 * hz, 1.1 * hz)
        h1h2.append(h1 - band_max(row, 1.8 * hz, 2.2 * hz))
        if np.isfinite(f3_hz):
            h1a3.append(h1 - band_max(row, 0.85 * f3_hz, 1.15 * f3_hz))
    return [
        float(cpp.mean()),
        float(cpp.std()),
        _nanstat(np.mean, np.asarray(h1h2, np.float64)),
        _nanstat(np.mean, np.asarray(h1a3, np.float64)),
    ]


def sentence_features(
    tracks: Tracks, span: tuple[float, float], feature_set: str = DEFAULT_FEATURE_SET
) -> FloatArray:
    """The feature vector of one sentence, in the order of ``FEATURE_SETS[feature_set]``.

    Never NaN: undefined statistics get :func:`impute_value`.
    """
    import parselmouth

    names = FEATURE_SETS[feature_set]
    a, b = span
    pm = (tracks.pitch_t >= a) & (tracks.pitch_t <= b)
    f0_all = tracks.f0_hz[pm]
    voiced = f0_all > 0
    f0 = f0_all[voiced]
    im = (tracks.intensity_t >= a) & (tracks.intensity_t <= b)
    db_all = tracks.intensity_db[im]
    db = db_all[db_all > SILENT_DB]
    fmask = (tracks.formant_t >= a) & (tracks.formant_t <= b)
    formants = tracks.formants_hz[:, fmask]
    mm = (tracks.mfcc_t >= a) & (tracks.mfcc_t <= b)
    cc = tracks.mfcc[:, mm]
    nan = float("nan")

    values: list[float] = [
        float(f0.max()) if len(f0) else nan,
        float(f0.mean()) if len(f0) else nan,
        float(db.max()) if len(db) else nan,
        _energy_mean_db(db) if len(db) else nan,
        *(_nanstat(np.mean, formants[k]) for k in range(FORMANT_COUNT)),
        *(cc.mean(axis=1) if cc.shape[1] else [nan] * MFCC_COUNT),
        *(cc.std(axis=1) if cc.shape[1] else [nan] * MFCC_COUNT),
    ]
    if feature_set == "extended":
        st = 12.0 * np.log2(f0 / 100.0) if len(f0) else np.zeros(0)
        voiced_t = tracks.pitch_t[pm][voiced]
        if len(st):
            p10, p50, p90 = np.percentile(st, [10, 50, 90])
        else:
            p10 = p50 = p90 = nan
        # Movement between consecutive voiced frames only (a jump across a pause is not a glide).
        consecutive = np.diff(np.flatnonzero(voiced)) == 1
        delta = np.abs(np.diff(st))[consecutive] if len(st) > 1 else np.zeros(0)
        r = np.clip(tracks.strength[pm][voiced], 1e-4, 1 - 1e-4)
        # HNR from the autocorrelation peak r: 10 log10(r / (1 - r)) (Boersma 1993, eq. 4).
        hnr = float(np.mean(10 * np.log10(r / (1 - r)))) if len(r) else nan
        jitter = shimmer = nan
        if tracks.point_process is not None and len(f0) >= 3:
            call = parselmouth.praat.call
            ra, rb = a - tracks.offset, b - tracks.offset
            jitter = call(tracks.point_process, "Get jitter (local)", ra, rb, 0.0001, 0.02, 1.3)
            shimmer = call(
                [tracks.sound, tracks.point_process],
                "Get shimmer (local)",
                ra,
                rb,
                0.0001,
                0.02,
                1.3,
                1.6,
            )
        db_t = tracks.intensity_t[im][db_all > SILENT_DB]
        spectral = _spectral(tracks, span, voiced_t)
        # Formant and intensity frames nearest to a voiced pitch frame count as voiced.
        voiced_formant = _near(tracks.formant_t[fmask], voiced_t, FORMANT_TIME_STEP / 2)
        db_voiced = db_all[_near(tracks.intensity_t[im], voiced_t, PITCH_TIME_STEP / 2)]
        db_voiced = db_voiced[db_voiced > SILENT_DB]
        voiced_runs = int(np.count_nonzero(np.diff(np.concatenate(([0], voiced.astype(int)))) == 1))
        length = b - a
        values += [
            float(f0.min()) if len(f0) else nan,
            float(p10),
            float(p50),
            float(p90),
            float(p90 - p10),
            float(st.std()) if len(st) else nan,
            _slope(voiced_t, st),
            float(delta.mean()) if len(delta) else 0.0,
            float(np.mean(voiced)) if len(voiced) else 0.0,
            hnr,
            float(jitter),
            float(shimmer),
            float(db.std()) if len(db) else nan,
            float(np.subtract(*np.percentile(db, [95, 5]))) if len(db) else nan,
            _slope(db_t, db),
            *spectral[:6],
            _syllable_rate(db_t, db, voiced_t, length),
            voiced_runs / length if length > 0 else 0.0,
            length,
            *(_nanstat(np.std, formants[k]) for k in range(3)),
            *(np.diff(cc, axis=1).std(axis=1) if cc.shape[1] > 1 else [nan] * MFCC_COUNT),
            *(_nanstat(np.mean, formants[k][voiced_formant]) for k in range(3)),
            *spectral[6:],
            *(np.percentile(db_voiced, [10, 50, 90]) if len(db_voiced) else [nan] * 3),
            *_f0_contour(st, voiced),
            *_segments(voiced, db_all),
            *_intensity_dynamics(db, float(np.median(np.diff(db_t))) if len(db_t) > 1 else 0.0),
            *_phonation(tracks, voiced_t, f0),
            *_mel_levels(_voiced_spectra(tracks, span, voiced_t)),
        ]
    out = np.asarray(values, dtype=np.float64)
    if len(out) != len(names):  # pragma: no cover - a bug in this file, not in the input
        raise RuntimeError(f"{len(out)} values for {len(names)} feature names")
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = [impute_value(names[i]) for i in np.flatnonzero(bad)]
    return out
