"""Lip-sync from audio alone: a weight for each of the 15 Oculus visemes every 10 ms.

Pure numpy, no I/O except :func:`load_viseme_model` / :meth:`VisemeModel.save`. The chain, per
10 ms frame ``i`` (centred at ``t = i / 100`` s, like the voice envelope):

1. Front end (:class:`FrontEnd`): pre-emphasis 0.97, a 25 ms Hamming window, 512-point FFT,
   40 mel bands 60-7600 Hz, log; cepstra c0..c20 of the log mel bands (a DCT-II), a voicing
   strength (the normalised autocorrelation peak for lags of 2.5-12.5 ms, 80-400 Hz) and the
   zero-crossing rate.
2. Causal normalisation, state carried from frame to frame (never a look at later audio): c1..c20
   minus a running mean of the sounding frames, started from the training population's mean with
   :data:`CMN_PSEUDO_FRAMES` pseudo-frames; the level c0 as dB under a running peak that falls
   :data:`PEAK_DECAY_DB_PER_S` per second, floored at -60 dB.
3. Context: the normalised rows of frames ``i + o`` for ``o`` in :data:`CONTEXT` (past 200 ms,
   :data:`LOOKAHEAD_FRAMES` ahead); rows before the first frame repeat the first, rows after the
   last (only at the end of the audio) repeat the last.
4. A small multi-layer perceptron (ReLU, softmax) gives viseme posteriors; a causal hidden-Markov
   forward filter over the 15 visemes (transition matrix learnt from the training labels; emission
   = posterior / class prior ** ``prior_power``) smooths them. The weights are
   ``smoother_mix`` x posterior + (1 - ``smoother_mix``) x filtered posterior: each in [0, 1],
   summing to 1 per frame (the mix keeps short closures the filter would smooth away).

Rules this file keeps:

- Streamed or whole, the same frames: :func:`viseme_track` is one :class:`VisemeStream` fed the
  whole audio at once, and a stream only emits a frame once every sample and context row it reads
  has arrived. What differs is float rounding of batched products (measured below 1e-9, tested
  against :data:`STREAM_TOLERANCE`).
- Lookahead: a frame reads audio up to :data:`LOOKAHEAD_S` after its centre (12.5 ms of window
  plus :data:`LOOKAHEAD_FRAMES` frames of context); the smoother reads none.
- Audio comes in at :data:`predictor.audio.ANALYSIS_RATE`, or at the rate a
  :class:`VisemeStream` is given: then it resamples piece by piece, exactly as
  :func:`predictor.audio.resample` does the whole audio (within float rounding).

Model file (format ``emomorph-visemes``), no pickle: ``NAME.npz`` (float64 arrays of
:data:`ARRAYS`, loaded with ``allow_pickle=False``) and ``NAME.json`` (``format``,
``format_version``, ``visemes``, ``context``, ``hidden``, ``prior_power``, ``smoother_mix``,
``arrays_sha256``,
``training``, ``metrics``, ``license``, ``attribution``).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.audio import ANALYSIS_RATE, StreamResampler
from predictor.errors import ModelFileError

FloatArray = npt.NDArray[np.float64]

#: The 15 Oculus / Ready Player Me visemes, in the order of every weight vector.
VISEMES = ("sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR", "aa", "E", "I", "O", "U")
#: Seven mouth shapes the benchmark scores (what a viewer can tell apart on a face).
MOUTH_CLASSES = ("silence", "closed", "lip-teeth", "open", "rounded", "spread", "other")
#: Mouth class of each viseme (index into :data:`MOUTH_CLASSES`), in :data:`VISEMES` order.
MOUTH_CLASS_OF = (0, 1, 2, 6, 6, 6, 6, 6, 6, 6, 3, 5, 5, 4, 4)

FRAME_RATE_HZ = 100
HOP = ANALYSIS_RATE // FRAME_RATE_HZ  # 160 samples
WINDOW = 400  # 25 ms
HALF_WINDOW = WINDOW // 2
N_FFT = 512
N_MEL = 40
N_CEPSTRA = 20  # c1..c20; c0 is the level
MEL_LOW_HZ = 60.0
MEL_HIGH_HZ = 7600.0
PRE_EMPHASIS = 0.97
#: Frame offsets read for one output frame: 200 ms back, 40 ms ahead.
CONTEXT = (-20, -15, -10, -7, -5, -3, -2, -1, 0, 1, 2, 3, 4)
LOOKAHEAD_FRAMES = max(CONTEXT)
#: Audio read after a frame's centre, seconds: half a window plus the context ahead.
LOOKAHEAD_S = (HALF_WINDOW + LOOKAHEAD_FRAMES * HOP) / ANALYSIS_RATE
#: Pseudo-frames of the population mean in the running cepstral mean (0.5 s of speech).
CMN_PSEUDO_FRAMES = 50.0
#: Frames more than this under the running peak do not update the cepstral mean (pauses, noise).
CMN_GATE_DB = 30.0
PEAK_DECAY_DB_PER_S = 6.0
LEVEL_FLOOR_DB = -60.0
#: Per-frame values of one normalised row: c1..c20, level, voicing, zero-crossing rate.
ROW = N_CEPSTRA + 3
#: Largest difference between streamed and whole weights that counts as equal (tested).
STREAM_TOLERANCE = 1e-6

FORMAT = "emomorph-visemes"
FORMAT_VERSION = 1
ARRAYS = (
    "cmn_prior",
    "input_mean",
    "input_scale",
    "w1",
    "b1",
    "w2",
    "b2",
    "w3",
    "b3",
    "log_transition",
    "log_prior",
)
#: Largest model file accepted, bytes (a security limit: the file is read into memory).
MAX_MODEL_BYTES = 64 << 20


def _mel_filterbank() -> FloatArray:
    """Triangular filters on the mel scale (HTK formula), ``(N_MEL, N_FFT // 2 + 1)``."""

    def mel(f: FloatArray) -> FloatArray:
        return 2595.0 * np.log10(1.0 + f / 700.0)

    def hz(m: FloatArray) -> FloatArray:
        return 700.0 * (10.0 ** (m / 2595.0) - 1.0)

    edges = hz(np.linspace(mel(np.array(MEL_LOW_HZ)), mel(np.array(MEL_HIGH_HZ)), N_MEL + 2))
    freqs = np.arange(N_FFT // 2 + 1) * ANALYSIS_RATE / N_FFT
    bank = np.zeros((N_MEL, freqs.size))
    for j in range(N_MEL):
        lo, mid, hi = edges[j], edges[j + 1], edges[j + 2]
        rising = (freqs - lo) / (mid - lo)
        falling = (hi - freqs) / (hi - mid)
        bank[j] = np.clip(np.minimum(rising, falling), 0.0, None)
    return bank


def _dct_matrix() -> FloatArray:
    """Orthonormal DCT-II rows 0..N_CEPSTRA of the log mel bands, ``(N_CEPSTRA + 1, N_MEL)``."""
    k = np.arange(N_CEPSTRA + 1)[:, None]
    n = np.arange(N_MEL)[None, :]
    m = np.cos(np.pi * k * (2 * n + 1) / (2 * N_MEL)) * math.sqrt(2.0 / N_MEL)
    m[0] /= math.sqrt(2.0)
    return m


_MEL = _mel_filterbank()
_DCT = _dct_matrix()
_WINDOW = np.hamming(WINDOW)
_LAG_LO = ANALYSIS_RATE // 400  # 2.5 ms
_LAG_HI = ANALYSIS_RATE // 80  # 12.5 ms


def frame_values(frames: FloatArray) -> FloatArray:
    """Raw per-frame values of pre-emphasised ``(n, WINDOW)`` frames: ``(n, N_CEPSTRA + 4)``.

    Columns: c0..c20 (natural-log mel energies through the DCT), level in dB (10·log10 of the
    mean power, floored at -100), voicing (0..1), zero-crossing rate (0..1).
    """
    w = frames * _WINDOW
    spec = np.fft.rfft(w, N_FFT, axis=1)
    power = spec.real**2 + spec.imag**2
    logmel = np.log(power @ _MEL.T + 1e-10)
    cep = logmel @ _DCT.T
    level = 10.0 * np.log10(np.mean(frames * frames, axis=1) + 1e-10)
    acf = np.fft.irfft(power, N_FFT, axis=1)
    zero = np.maximum(acf[:, 0], 1e-12)
    voicing = np.clip(acf[:, _LAG_LO : _LAG_HI + 1].max(axis=1) / zero, 0.0, 1.0)
    signs = np.signbit(frames)
    zcr = np.mean(signs[:, 1:] != signs[:, :-1], axis=1)
    return np.column_stack([cep, level, voicing, zcr])


class _Normaliser:
    """Causal normalisation of raw frame values, one frame at a time (see the module docstring)."""

    def __init__(self, cmn_prior: FloatArray) -> None:
        self._sum = np.asarray(cmn_prior, np.float64) * CMN_PSEUDO_FRAMES
        self._count = CMN_PSEUDO_FRAMES
        self._peak = -math.inf
        self._decay = PEAK_DECAY_DB_PER_S / FRAME_RATE_HZ

    def rows(self, values: FloatArray) -> FloatArray:
        n = len(values)
        if n == 0:
            return np.zeros((0, ROW))
        level = values[:, N_CEPSTRA + 1]
        # peak_t = max(peak_{t-1} - decay, level_t), unrolled into one running maximum.
        steps = np.arange(n) * self._decay
        held = np.maximum.accumulate(np.concatenate(([self._peak - self._decay], level + steps)))
        peak = held[1:] - steps
        self._peak = float(peak[-1])
        relative = level - peak
        cep = values[:, 1 : N_CEPSTRA + 1]
        gate = relative > -CMN_GATE_DB
        sums = self._sum + np.cumsum(cep * gate[:, None], axis=0)
        counts = self._count + np.cumsum(gate)
        self._sum, self._count = sums[-1].copy(), float(counts[-1])
        out = np.empty((n, ROW))
        out[:, :N_CEPSTRA] = cep - sums / counts[:, None]
        out[:, N_CEPSTRA] = np.maximum(relative, LEVEL_FLOOR_DB) / 20.0
        out[:, N_CEPSTRA + 1 :] = values[:, N_CEPSTRA + 2 :]
        return out


@dataclass(frozen=True)
class VisemeModel:
    """A trained viseme model in plain arrays; see the module docstring for the file format."""

    arrays: dict[str, FloatArray]
    meta: dict[str, Any] = field(hash=False)

    @property
    def id(self) -> str:
        """Short identity: format and content hash."""
        return f"{FORMAT}-{self.meta['arrays_sha256'][:12]}"

    @property
    def prior_power(self) -> float:
        """Exponent of the class prior divided out of the posteriors before smoothing."""
        return float(self.meta["prior_power"])

    @property
    def smoother_mix(self) -> float:
        """Share of the unsmoothed posterior in the weights (the rest is the filtered one)."""
        return float(self.meta["smoother_mix"])

    def posteriors(self, stacked: FloatArray) -> FloatArray:
        """MLP posteriors of stacked context rows ``(n, len(CONTEXT) * ROW)`` -> ``(n, 15)``."""
        a = self.arrays
        x = (stacked - a["input_mean"]) / a["input_scale"]
        h = np.maximum(x @ a["w1"] + a["b1"], 0.0)
        h = np.maximum(h @ a["w2"] + a["b2"], 0.0)
        z = h @ a["w3"] + a["b3"]
        z -= z.max(axis=1, keepdims=True)
        e = np.exp(z)
        p: FloatArray = e / e.sum(axis=1, keepdims=True)
        return p

    def save(self, base: str | Path) -> tuple[Path, Path]:
        """Write ``base.npz`` and ``base.json``; returns both paths."""
        base = Path(base)
        npz, js = base.with_suffix(".npz"), base.with_suffix(".json")
        arrays: dict[str, Any] = {k: np.asarray(self.arrays[k], "<f8") for k in ARRAYS}
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        npz.write_bytes(buf.getvalue())
        meta = dict(self.meta, arrays_sha256=_sha256(self.arrays))
        js.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
        return npz, js


def _sha256(arrays: dict[str, FloatArray]) -> str:
    h = hashlib.sha256()
    for name in ARRAYS:
        a = np.ascontiguousarray(arrays[name], dtype="<f8")
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def build_model(arrays: dict[str, FloatArray], meta: dict[str, Any]) -> VisemeModel:
    """A :class:`VisemeModel` from trained arrays; fills ``format``, version and hash."""
    full = dict(meta, format=FORMAT, format_version=FORMAT_VERSION, visemes=list(VISEMES))
    full["context"] = list(CONTEXT)
    full["arrays_sha256"] = _sha256(arrays)
    return VisemeModel({k: np.asarray(arrays[k], np.float64) for k in ARRAYS}, full)


def _expected_shapes(meta: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    h1, h2 = (int(v) for v in meta["hidden"])
    n_in = len(CONTEXT) * ROW
    v = len(VISEMES)
    return {
        "cmn_prior": (N_CEPSTRA,),
        "input_mean": (n_in,),
        "input_scale": (n_in,),
        "w1": (n_in, h1),
        "b1": (h1,),
        "w2": (h1, h2),
        "b2": (h2,),
        "w3": (h2, v),
        "b3": (v,),
        "log_transition": (v, v),
        "log_prior": (v,),
    }


def load_viseme_model(base: str | Path) -> VisemeModel:
    """Load ``base.npz`` + ``base.json``; every check failing is a :class:`ModelFileError`.

    Checks: format and version, the viseme list and context this code computes, array presence,
    shapes, finiteness and the SHA-256 of the arrays.
    """
    base = Path(base)
    if base.suffix in (".npz", ".json"):
        base = base.with_suffix("")
    npz, js = base.with_suffix(".npz"), base.with_suffix(".json")
    name = str(base)
    try:
        meta = json.loads(js.read_text())
        if npz.stat().st_size > MAX_MODEL_BYTES:
            raise ModelFileError(name, f"over the {MAX_MODEL_BYTES} byte limit")
        data = npz.read_bytes()
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k], np.float64) for k in ARRAYS}
    except OSError as exc:
        raise ModelFileError(name, f"cannot read the model ({exc.strerror or exc})") from None
    except (ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise ModelFileError(name, f"corrupt or truncated model file ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(name, f"not an {FORMAT} model")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            name, f"format version {meta.get('format_version')!r}; this reads {FORMAT_VERSION}"
        )
    if tuple(meta.get("visemes", ())) != VISEMES or tuple(meta.get("context", ())) != CONTEXT:
        raise ModelFileError(name, "visemes or context differ from this version's")
    try:
        shapes = _expected_shapes(meta)
        float(meta["prior_power"])
        mix = float(meta["smoother_mix"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(name, f"metadata incomplete ({exc})") from None
    if not 0.0 <= mix <= 1.0:
        raise ModelFileError(name, f"smoother_mix {mix} is outside 0..1")
    for key, shape in shapes.items():
        if arrays[key].shape != shape:
            raise ModelFileError(name, f"array {key} has shape {arrays[key].shape}, not {shape}")
        if not np.isfinite(arrays[key]).all():
            raise ModelFileError(name, f"array {key} holds NaN or infinite values")
    if _sha256(arrays) != meta.get("arrays_sha256"):
        raise ModelFileError(name, "arrays do not match their recorded SHA-256")
    return VisemeModel(arrays, meta)


DEFAULT_MODEL = Path(__file__).with_name("data") / "visemes"
_default: VisemeModel | None = None


def load_default_viseme_model() -> VisemeModel:
    """The shipped model (``predictor/data/visemes.{npz,json}``), loaded once."""
    global _default  # noqa: PLW0603 - a load-once cache of an immutable value
    if _default is None:
        _default = load_viseme_model(DEFAULT_MODEL)
    return _default


class FeatureStream:
    """Normalised per-frame rows (``(k, ROW)``) of one utterance as its audio arrives; pure.

    A row is final once its window's audio has arrived (12.5 ms after its centre); the stacking
    of context rows is the caller's (:func:`context_index`).
    """

    def __init__(self, cmn_prior: FloatArray) -> None:
        self._norm = _Normaliser(cmn_prior)
        self._audio = np.zeros(0)  # pre-emphasised samples from self._audio_start on
        self._audio_start = 0
        self._received = 0
        self._last_sample = 0.0
        self._n_rows = 0

    @property
    def received(self) -> int:
        """Samples fed so far."""
        return self._received

    def feed(self, samples: npt.ArrayLike) -> FloatArray:
        """Add samples; returns the rows now final."""
        x = np.asarray(samples, np.float64).reshape(-1)
        if x.size:
            prev = np.concatenate(([self._last_sample], x[:-1]))
            self._last_sample = float(x[-1])
            self._audio = np.concatenate((self._audio, x - PRE_EMPHASIS * prev))
            self._received += x.size
        # Row i reads samples i*HOP - HALF_WINDOW .. i*HOP + HALF_WINDOW - 1.
        ready = (self._received - HALF_WINDOW) // HOP + 1 if self._received >= HALF_WINDOW else 0
        return self._rows_upto(ready)

    def finish(self) -> FloatArray:
        """The last rows, up to ``ceil(samples / HOP)`` in all (audio past the end is silence)."""
        return self._rows_upto(-(-self._received // HOP))

    def _rows_upto(self, upto: int) -> FloatArray:
        if upto <= self._n_rows:
            return np.zeros((0, ROW))
        idx = np.arange(self._n_rows, upto)
        starts = idx * HOP - HALF_WINDOW - self._audio_start
        pad = WINDOW + HALF_WINDOW
        buf = np.concatenate((np.zeros(pad), self._audio, np.zeros(pad)))
        frames = buf[(starts + pad)[:, None] + np.arange(WINDOW)[None, :]]
        rows = self._norm.rows(frame_values(frames))
        self._n_rows = upto
        # Keep only the audio the next row reads (bounded memory on long streams).
        cut = upto * HOP - HALF_WINDOW - self._audio_start
        if cut > 0:
            self._audio = self._audio[cut:]
            self._audio_start += cut
        return rows


def context_index(first: int, stop: int, last_row: int | None) -> npt.NDArray[np.int64]:
    """Row numbers read by frames ``first .. stop - 1`` (``(n, len(CONTEXT))``): rows before 0
    repeat row 0; with ``last_row`` given (the audio has ended) rows after it repeat it."""
    idx = np.arange(first, stop)[:, None] + np.asarray(CONTEXT)[None, :]
    out: npt.NDArray[np.int64] = np.clip(idx, 0, last_row)
    return out


def utterance_rows(samples: npt.ArrayLike, cmn_prior: FloatArray) -> FloatArray:
    """Every normalised row of a whole utterance (what training reads)."""
    fs = FeatureStream(cmn_prior)
    return np.concatenate((fs.feed(samples), fs.finish()))


class VisemeStream:
    """Viseme weights of one utterance as its audio arrives; pure, no clock.

    Feed mono float samples at ``sample_rate`` with :meth:`feed`; each call returns the frames
    that became final (``(k, 15)``, frame numbers continuing from the last call). After the last
    chunk call :meth:`finish` for the frames that wait for audio past the end; the stream is
    then closed.

    Args:
        model: the viseme model.
        sample_rate: Hz of the samples fed. Other than :data:`ANALYSIS_RATE`, they are resampled
            piece by piece (:class:`predictor.audio.StreamResampler`: the samples
            :func:`predictor.audio.resample` gives the whole audio, within float rounding), which
            adds its filter's half-length (under 1.3 ms) to the lookahead.
    """

    def __init__(self, model: VisemeModel, sample_rate: int = ANALYSIS_RATE) -> None:
        self._model = model
        self._resampler = None if sample_rate == ANALYSIS_RATE else StreamResampler(sample_rate)
        self._features = FeatureStream(model.arrays["cmn_prior"])
        self._rows = np.zeros((0, ROW))  # rows from self._rows_start on
        self._rows_start = 0
        self._n_rows = 0
        self._emitted = 0
        self._transition = np.exp(model.arrays["log_transition"])
        self._emission_scale = np.exp(-model.prior_power * model.arrays["log_prior"])
        self._alpha: FloatArray | None = None
        self._closed = False

    @property
    def emitted(self) -> int:
        """Frames returned so far."""
        return self._emitted

    def feed(self, samples: npt.ArrayLike) -> FloatArray:
        """Add samples; returns the frames now final, ``(k, 15)``."""
        if self._closed:
            raise ValueError("the stream is finished")
        if self._resampler is not None:
            samples = self._resampler.feed(samples)
        self._add(self._features.feed(samples))
        return self._emit(self._n_rows - LOOKAHEAD_FRAMES, final=False)

    def finish(self) -> FloatArray:
        """The remaining frames, ``ceil(samples / HOP)`` in all (of the resampled audio); closes
        the stream."""
        if self._closed:
            raise ValueError("the stream is finished")
        if self._resampler is not None:
            self._add(self._features.feed(self._resampler.finish()))
        self._add(self._features.finish())
        self._closed = True
        return self._emit(self._n_rows, final=True)

    def _add(self, rows: FloatArray) -> None:
        if len(rows):
            self._rows = np.concatenate((self._rows, rows))
            self._n_rows += len(rows)

    def _emit(self, upto: int, final: bool) -> FloatArray:
        if upto <= self._emitted:
            return np.zeros((0, len(VISEMES)))
        idx = context_index(self._emitted, upto, self._n_rows - 1 if final else None)
        stacked = self._rows[idx - self._rows_start].reshape(len(idx), -1)
        out = self._smooth(self._model.posteriors(stacked))
        self._emitted = upto
        # Drop rows no later frame reads.
        keep = max(0, self._emitted + min(CONTEXT))
        if keep > self._rows_start:
            self._rows = self._rows[keep - self._rows_start :]
            self._rows_start = keep
        return out

    def _smooth(self, post: FloatArray) -> FloatArray:
        out, self._alpha = forward_filter(post, self._transition, self._emission_scale, self._alpha)
        mix = self._model.smoother_mix
        return mix * post + (1.0 - mix) * out


def forward_filter(
    post: FloatArray,
    transition: FloatArray,
    emission_scale: FloatArray,
    alpha: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray | None]:
    """Causal HMM forward filter over the visemes (hybrid emission: posterior x
    ``emission_scale``, i.e. / prior ** prior_power); ``alpha`` is the last frame's state.

    Returns:
        The filtered posteriors (one row per frame, each summing to 1) and the new state.
    """
    emission = post * emission_scale
    out = np.empty_like(post)
    uniform = np.full(post.shape[1], 1.0 / post.shape[1])
    for k in range(len(post)):
        a = (uniform if alpha is None else alpha @ transition) * emission[k]
        total = a.sum()
        alpha = a / total if total > 0 else uniform
        out[k] = alpha
    return out, alpha


def viseme_track(
    samples: npt.ArrayLike, model: VisemeModel | None = None, chunks: Sequence[int] = ()
) -> FloatArray:
    """Viseme weights ``(n_frames, 15)`` of mono samples at :data:`ANALYSIS_RATE`, frame i at
    ``i / FRAME_RATE_HZ`` s. ``chunks`` (sample counts) feeds the audio in pieces, as a stream
    would; the result is the same within :data:`STREAM_TOLERANCE`."""
    stream = VisemeStream(model or load_default_viseme_model())
    x = np.asarray(samples, np.float64).reshape(-1)
    parts = []
    pos = 0
    for n in chunks:
        parts.append(stream.feed(x[pos : pos + n]))
        pos += n
    parts.append(stream.feed(x[pos:]))
    parts.append(stream.finish())
    return np.concatenate(parts)


def mouth_classes(weights: FloatArray) -> npt.NDArray[np.int64]:
    """The mouth class (index into :data:`MOUTH_CLASSES`) of each frame's top viseme."""
    out: npt.NDArray[np.int64] = np.asarray(MOUTH_CLASS_OF, np.int64)[np.argmax(weights, axis=1)]
    return out


def resample_track(weights: FloatArray, fps: float) -> FloatArray:
    """The track at another frame rate, frame j at ``j / fps`` s, linear between 10 ms frames."""
    n = len(weights)
    if n == 0:
        return weights
    duration = n / FRAME_RATE_HZ
    t = np.arange(math.ceil(duration * fps - 1e-9)) / fps * FRAME_RATE_HZ
    out = np.empty((len(t), weights.shape[1]))
    for j in range(weights.shape[1]):
        out[:, j] = np.interp(t, np.arange(n), weights[:, j])
    return out
