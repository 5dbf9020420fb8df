"""Random numbers that are a pure function of (seed, stream, index): the same in every process.

The living layers (eyes, head) need randomness - when to blink, where to look - but the engine's
rule is that every process fed the same analyses shows the same face, and that any ``t`` in any
order gives the same answer. So nothing here keeps a generator's state: each number is a hash of
its coordinates (BLAKE2b, stable across Python and numpy versions), and a layer asks again for
the numbers of the block of time it is looking at.
"""

from __future__ import annotations

import hashlib
import math
import struct

_SCALE = 1.0 / 2.0**64


def uniforms(seed: int, stream: str, index: int, count: int) -> list[float]:
    """``count`` numbers uniform in [0, 1) for block ``index`` of ``stream`` under ``seed``."""
    out: list[float] = []
    counter = 0
    while len(out) < count:
        key = f"{seed}:{stream}:{index}:{counter}".encode()
        digest = hashlib.blake2b(key, digest_size=64).digest()
        out.extend(v * _SCALE for v in struct.unpack(">8Q", digest))
        counter += 1
    return out[:count]


def exponential(u: float, mean: float) -> float:
    """An exponential variate of the given mean from a uniform ``u`` in [0, 1)."""
    return -mean * math.log(1.0 - u)


def smoothstep(u: float) -> float:
    """0 below 0, 1 above 1, ``3u^2 - 2u^3`` between (zero slope at both ends)."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)
