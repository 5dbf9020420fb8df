"""The talking mouth: voice envelope to opening, and the paper's triangle-wave oscillator.

Pure functions on plain floats; the engine calls them once per fed utterance (envelope) or per
query (oscillator).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def envelope_opening(envelope_db: Sequence[float], floor_db: float, range_db: float) -> list[float]:
    """Map an RMS level track (dB re full scale) linearly to a mouth opening in 0..1.

    The top of the scale is the utterance's own peak level, so loud and quiet voices both open the
    mouth fully; the bottom is ``range_db`` below it, but never below ``floor_db`` (levels at or
    under the floor are silence: room noise, breath). An utterance whose peak does not rise above
    the floor keeps the mouth closed.

    Returns:
        One opening per envelope sample.
    """
    if not envelope_db:
        return []
    peak = max(envelope_db)
    low = max(peak - range_db, floor_db)
    if peak <= low:
        return [0.0] * len(envelope_db)
    scale = 1.0 / (peak - low)
    return [min(1.0, max(0.0, (v - low) * scale)) for v in envelope_db]


def smooth_attack_release(
    values: Sequence[float], rate: float, attack_s: float, release_s: float
) -> list[float]:
    """One-pole smoothing with separate time constants for rising and falling input.

    Runs on the envelope's own sample clock (``rate`` Hz), never on frame times, so the result is
    a property of the utterance and every frame rate samples the same curve. Starts from 0 (a
    closed mouth).
    """
    up = 1.0 - math.exp(-1.0 / (rate * attack_s))
    down = 1.0 - math.exp(-1.0 / (rate * release_s))
    y = 0.0
    out = []
    for x in values:
        y += (up if x > y else down) * (x - y)
        out.append(y)
    return out


def triangle(phase: float) -> float:
    """The unit triangle wave: rises 0 -> 1 over phase 0..1, falls back over 1..2, period 2.

    Evaluated from the phase, not stepped, so it reverses exactly at 0 and 1 (the paper's
    turning points) whatever the frame rate.
    """
    p = phase % 2.0
    return p if p <= 1.0 else 2.0 - p
