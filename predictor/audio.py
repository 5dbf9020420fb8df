"""Audio in: bytes or files to mono float64 samples at the analysis rate.

WAV (8-bit unsigned, 16/24/32-bit PCM, 32-bit IEEE float) is decoded here with numpy after
:func:`schemas.parse_wav_header` has checked the header; FLAC, OGG and anything else libsndfile
reads go through ``soundfile``. Channels are averaged (mono mixdown) and the signal is resampled to
:data:`ANALYSIS_RATE` with a polyphase filter (``scipy.signal.resample_poly``, Kaiser window).

Size limits are security limits: they are checked before samples are decoded, so a hostile header
cannot make this allocate more than :attr:`AudioLimits.max_bytes` worth of audio.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from predictor.errors import AudioLimitError, BadAudioError
from schemas import MAX_WAV_BYTES, SchemaError, parse_wav_header

#: The one rate every feature is computed at, Hz. 16 kHz keeps the 0-8 kHz band, enough for the
#: formant ceiling of 5500 Hz (Praat's default for female voices) and for Praat's MFCC filters.
ANALYSIS_RATE = 16_000
#: Accepted input rates, Hz (the DESIGN.md contract: any rate 8-48 kHz).
MIN_SAMPLE_RATE = 8_000
MAX_SAMPLE_RATE = 48_000


@dataclass(frozen=True)
class AudioLimits:
    """Security limits on one utterance. Inputs over a limit raise :class:`AudioLimitError`.

    Attributes:
        max_bytes: largest encoded input, bytes (default: the MQTT WAV limit of :mod:`schemas`).
        max_duration_s: longest audio, seconds.
        max_channels: most channels accepted before mixdown.
    """

    max_bytes: int = MAX_WAV_BYTES
    max_duration_s: float = 60.0
    max_channels: int = 2


DEFAULT_LIMITS = AudioLimits()


@dataclass(frozen=True)
class Audio:
    """Decoded mono audio at :data:`ANALYSIS_RATE`.

    Attributes:
        samples: float64, full scale = 1.0, finite.
        sample_rate: Hz (always :data:`ANALYSIS_RATE`).
        source_rate: the input's rate, Hz.
    """

    samples: npt.NDArray[np.float64]
    sample_rate: int
    source_rate: int

    @property
    def duration(self) -> float:
        """Seconds."""
        return len(self.samples) / self.sample_rate


def _data_chunk_offset(data: bytes) -> int:
    """Offset of the ``data`` chunk body (the header was already checked to contain one)."""
    pos = 12
    while pos + 8 <= len(data):
        size = int.from_bytes(data[pos + 4 : pos + 8], "little")
        if data[pos : pos + 4] == b"data":
            return pos + 8
        pos += 8 + size + (size & 1)
    return len(data)


def _decode_wav(data: bytes, name: str, limits: AudioLimits) -> tuple[npt.NDArray[np.float64], int]:
    try:
        header = parse_wav_header(data, limit=limits.max_bytes)
    except SchemaError as exc:
        if "byte limit" in exc.reason:
            raise AudioLimitError(name, exc.reason) from None
        raise BadAudioError(name, exc.reason) from None
    if header.channels > limits.max_channels:
        raise BadAudioError(name, f"{header.channels} channels; at most {limits.max_channels}")
    if header.duration > limits.max_duration_s:
        raise AudioLimitError(
            name, f"{header.duration:.1f} s of audio, over the {limits.max_duration_s:g} s limit"
        )
    width = header.bits // 8
    frame = width * header.channels
    n_frames = header.data_bytes // frame
    start = _data_chunk_offset(data)
    raw = data[start : start + n_frames * frame]
    if header.float_samples:
        x = np.frombuffer(raw, dtype="<f4").astype(np.float64)
    elif width == 1:  # 8-bit WAV is unsigned, centred on 128 (Microsoft RIFF spec).
        x = (np.frombuffer(raw, dtype=np.uint8).astype(np.float64) - 128.0) / 128.0
    elif width == 2:
        x = np.frombuffer(raw, dtype="<i2").astype(np.float64) / 32768.0
    elif width == 3:
        b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        v = np.where(v >= 1 << 23, v - (1 << 24), v)
        x = v.astype(np.float64) / float(1 << 23)
    else:
        x = np.frombuffer(raw, dtype="<i4").astype(np.float64) / float(1 << 31)
    return x.reshape(-1, header.channels), header.sample_rate


def _decode_soundfile(
    data: bytes, name: str, limits: AudioLimits
) -> tuple[npt.NDArray[np.float64], int]:
    import soundfile as sf

    try:
        with sf.SoundFile(io.BytesIO(data)) as f:
            rate, channels, frames = int(f.samplerate), int(f.channels), int(f.frames)
            if channels > limits.max_channels:
                raise BadAudioError(name, f"{channels} channels; at most {limits.max_channels}")
            if rate > 0 and frames / rate > limits.max_duration_s:
                raise AudioLimitError(
                    name,
                    f"{frames / rate:.1f} s of audio, over the {limits.max_duration_s:g} s limit",
                )
            x = f.read(dtype="float64", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as exc:
        raise BadAudioError(name, f"not decodable audio ({exc})") from None
    return np.asarray(x, dtype=np.float64), rate


#: Window of the low-pass filter :func:`resample` designs (``scipy.signal.resample_poly``'s
#: default, so :class:`StreamResampler` uses the same taps).
RESAMPLE_WINDOW = ("kaiser", 5.0)


def resample(
    samples: npt.NDArray[np.float64], source_rate: int, target_rate: int = ANALYSIS_RATE
) -> npt.NDArray[np.float64]:
    """Polyphase resampling of mono ``samples`` from ``source_rate`` to ``target_rate``."""
    if source_rate == target_rate:
        return samples
    from scipy.signal import resample_poly

    g = math.gcd(source_rate, target_rate)
    up, down = target_rate // g, source_rate // g
    return np.asarray(resample_poly(samples, up, down, window=RESAMPLE_WINDOW), np.float64)


class StreamResampler:
    """:func:`resample` of audio that arrives in pieces: the same samples, within float rounding.

    ``resample_poly`` upsamples by ``up``, filters with a centred low-pass of ``2 * half + 1``
    taps (``half = 10 * max(up, down)``, zeros outside the audio) and keeps every ``down``-th
    sample; output sample ``m`` is ``sum_n x[n] * h[m * down + half - n * up]``. This computes
    that sum as soon as every input sample it reads has arrived (``half / up`` input samples
    after it: 0.6 ms from 22.05-48 kHz, 1.25 ms from 8 kHz), keeping only the inputs later
    outputs read. Pure numpy (the taps come from ``scipy.signal.firwin``, once).

    After the last :meth:`feed`, :meth:`finish` gives the outputs that read past the end (as
    zeros); ``ceil(n * up / down)`` samples in all, as :func:`resample` gives.
    """

    #: Outputs computed per block (bounds the gather arrays on a long catch-up).
    BLOCK = 4096

    def __init__(self, source_rate: int, target_rate: int = ANALYSIS_RATE) -> None:
        g = math.gcd(source_rate, target_rate)
        self.up, self.down = target_rate // g, source_rate // g
        self._received = 0
        self._emitted = 0
        self._buf = np.zeros(0)  # input samples from self._buf_start on
        self._buf_start = 0
        self._closed = False
        if self.up == self.down == 1:
            self._half, self._phases = 0, np.ones((1, 1))
            return
        from scipy.signal import firwin

        max_rate = max(self.up, self.down)
        self._half = 10 * max_rate
        h = np.asarray(firwin(2 * self._half + 1, 1.0 / max_rate, window=RESAMPLE_WINDOW))
        h = h * self.up
        taps = -(-len(h) // self.up)
        padded = np.concatenate((h, np.zeros(taps * self.up - len(h))))
        # phases[p, j] = h[p + j * up]: the taps that meet input n0 - j for phase p.
        self._phases = padded.reshape(taps, self.up).T.copy()

    @property
    def received(self) -> int:
        """Input samples fed so far."""
        return self._received

    def feed(self, samples: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Add input samples; returns the output samples now final."""
        if self._closed:
            raise ValueError("the resampler is finished")
        x = np.asarray(samples, np.float64).reshape(-1)
        if x.size:
            self._buf = np.concatenate((self._buf, x))
            self._received += x.size
        # Output m reads inputs up to (m * down + half) // up.
        last = self._received * self.up - 1 - self._half
        return self._emit(last // self.down + 1 if last >= 0 else 0)

    def finish(self) -> npt.NDArray[np.float64]:
        """The outputs that read past the end of the audio; closes the resampler."""
        if self._closed:
            raise ValueError("the resampler is finished")
        self._closed = True
        return self._emit(-(-self._received * self.up // self.down))

    def _emit(self, upto: int) -> npt.NDArray[np.float64]:
        if upto <= self._emitted:
            return np.zeros(0)
        if self.up == self.down == 1:
            out = self._buf[self._emitted - self._buf_start : upto - self._buf_start].copy()
        else:
            out = np.concatenate(
                [
                    self._block(m, min(upto, m + self.BLOCK))
                    for m in range(self._emitted, upto, self.BLOCK)
                ]
            )
        self._emitted = upto
        # Keep the inputs the next output reads: from (m * down - half) / up, rounded up.
        keep = max(0, -(-(upto * self.down - self._half) // self.up))
        if keep > self._buf_start:
            self._buf = self._buf[keep - self._buf_start :]
            self._buf_start = keep
        return out

    def _block(self, first: int, stop: int) -> npt.NDArray[np.float64]:
        pos = np.arange(first, stop) * self.down + self._half
        newest = pos // self.up  # the latest input each output reads
        taps = self._phases.shape[1]
        idx = newest[:, None] - np.arange(taps)[None, :] - self._buf_start
        pad = taps  # zeros before and after what is held (before 0, after the end)
        buf = np.concatenate((np.zeros(pad), self._buf, np.zeros(pad)))
        gathered = buf[np.clip(idx + pad, 0, len(buf) - 1)]
        weights = self._phases[pos - newest * self.up]
        out: npt.NDArray[np.float64] = (gathered * weights).sum(axis=1)
        return out


def prepare_samples(
    samples: npt.ArrayLike,
    sample_rate: int,
    *,
    name: str = "utterance",
    limits: AudioLimits = DEFAULT_LIMITS,
) -> Audio:
    """Check, mix down and resample float samples, mono ``(n,)`` or ``(n, channels)``.

    Raises:
        BadAudioError: no samples, NaN or infinite samples, a rate outside 8-48 kHz, bad shape.
        AudioLimitError: longer than ``limits.max_duration_s``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if isinstance(sample_rate, bool) or not isinstance(sample_rate, int | np.integer):
        raise BadAudioError(name, f"sample rate {sample_rate!r} is not an integer")
    rate = int(sample_rate)
    if not MIN_SAMPLE_RATE <= rate <= MAX_SAMPLE_RATE:
        raise BadAudioError(
            name, f"sample rate {rate} Hz is outside {MIN_SAMPLE_RATE}..{MAX_SAMPLE_RATE} Hz"
        )
    if x.ndim == 2:
        if not 1 <= x.shape[1] <= limits.max_channels:
            raise BadAudioError(name, f"{x.shape[1]} channels; at most {limits.max_channels}")
        x = x.mean(axis=1)
    elif x.ndim != 1:
        raise BadAudioError(name, f"samples must be (n,) or (n, channels), not {x.shape}")
    if len(x) == 0:
        raise BadAudioError(name, "the audio has no samples")
    if len(x) / rate > limits.max_duration_s:
        raise AudioLimitError(
            name, f"{len(x) / rate:.1f} s of audio, over the {limits.max_duration_s:g} s limit"
        )
    if not np.isfinite(x).all():
        raise BadAudioError(name, "the audio holds NaN or infinite samples")
    return Audio(resample(x, rate), ANALYSIS_RATE, rate)


def decode_audio(
    data: bytes, *, name: str = "utterance", limits: AudioLimits = DEFAULT_LIMITS
) -> Audio:
    """Decode encoded audio bytes (WAV, FLAC, ...) to :class:`Audio`.

    Raises:
        BadAudioError: not audio, truncated, unsupported format, no or non-finite samples.
        AudioLimitError: over ``limits.max_bytes`` or ``limits.max_duration_s``.
    """
    if len(data) > limits.max_bytes:
        raise AudioLimitError(name, f"{len(data)} bytes, over the {limits.max_bytes} byte limit")
    if len(data) < 12:
        raise BadAudioError(name, f"only {len(data)} bytes; not an audio file")
    if data[:4] == b"RIFF":
        x, rate = _decode_wav(data, name, limits)
    else:
        x, rate = _decode_soundfile(data, name, limits)
    return prepare_samples(x, rate, name=name, limits=limits)


def read_audio(path: str | Path, *, limits: AudioLimits = DEFAULT_LIMITS) -> Audio:
    """Read and decode an audio file; errors name the path.

    Raises:
        BadAudioError: unreadable or not audio.
        AudioLimitError: over a limit.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > limits.max_bytes:
            raise AudioLimitError(str(p), f"{size} bytes, over the {limits.max_bytes} byte limit")
        data = p.read_bytes()
    except OSError as exc:
        raise BadAudioError(str(p), f"cannot read the file ({exc.strerror})") from None
    return decode_audio(data, name=str(p), limits=limits)
