"""Synthetic test signals and WAV writers for the predictor tests (no corpus needed)."""

from __future__ import annotations

import struct

import numpy as np
import numpy.typing as npt


def vowel(
    seconds: float, rate: int = 16_000, f0: float = 130.0, amplitude: float = 0.3
) -> npt.NDArray[np.float64]:
    """A voiced, vowel-like signal: harmonics of ``f0`` under formant-like peaks, with a slow
    F0 glide and syllable-rate amplitude modulation so Praat tracks it as voiced speech."""
    t = np.arange(int(seconds * rate)) / rate
    f = f0 * (1 + 0.08 * np.sin(2 * np.pi * 0.7 * t))
    phase = 2 * np.pi * np.cumsum(f) / rate
    x = np.zeros_like(t)
    for h in range(1, 30):
        fh = h * f0
        if fh > rate / 2 - 200:
            break
        gain = (
            sum(
                np.exp(-(((fh - fc) / bw) ** 2))
                for fc, bw in ((600, 200), (1100, 250), (2500, 400))
            )
            + 0.05
        )
        x += gain / h**0.5 * np.sin(h * phase)
    x *= 0.6 + 0.4 * np.sin(2 * np.pi * 4.0 * t) ** 2
    return amplitude * x / np.max(np.abs(x))


def with_silence(
    x: npt.NDArray[np.float64], rate: int = 16_000, lead: float = 0.5, tail: float = 0.5
) -> npt.NDArray[np.float64]:
    """``x`` between stretches of faint noise (a quiet room)."""
    rng = np.random.default_rng(1)
    pre = rng.normal(0, 1e-4, int(lead * rate))
    post = rng.normal(0, 1e-4, int(tail * rate))
    return np.concatenate([pre, x, post])


def wav_bytes(
    x: npt.ArrayLike, rate: int = 16_000, bits: int = 16, float_samples: bool = False
) -> bytes:
    """A RIFF/WAVE file of ``x`` (``(n,)`` or ``(n, channels)``, full scale 1.0)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    channels = a.shape[1]
    flat = a.reshape(-1)
    if float_samples:
        data = flat.astype("<f4").tobytes()
        tag, bits = 3, 32
    elif bits == 8:
        data = np.clip(np.round(flat * 127 + 128), 0, 255).astype(np.uint8).tobytes()
        tag = 1
    elif bits == 16:
        data = np.clip(np.round(flat * 32767), -32768, 32767).astype("<i2").tobytes()
        tag = 1
    elif bits == 24:
        v = np.clip(np.round(flat * 8388607), -8388608, 8388607).astype(np.int32)
        b = v.astype("<i4").view(np.uint8).reshape(-1, 4)[:, :3]
        data = b.tobytes()
        tag = 1
    else:
        data = np.clip(np.round(flat * 2147483647), -2147483648, 2147483647).astype("<i4").tobytes()
        tag = 1
    block = channels * bits // 8
    fmt = struct.pack("<HHIIHH", tag, channels, rate, rate * block, block, bits)
    body = (
        b"WAVE"
        + b"fmt "
        + struct.pack("<I", len(fmt))
        + fmt
        + b"data"
        + struct.pack("<I", len(data))
        + data
    )
    return b"RIFF" + struct.pack("<I", len(body)) + body
