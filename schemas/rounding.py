"""How many decimals each kind of published number keeps: one rule for every message and output.

Published JSON carries rounded numbers, so messages stay small and every process that decodes one
sees the same values. Rules this file keeps:

- every codec in :mod:`schemas` rounds through these functions, and nothing outside :mod:`schemas`
  calls ``round`` on a number it publishes;
- a value that reaches an engine both directly and through a published message (a streamed
  sentence, then the final analysis; a voice envelope track) is rounded with :func:`published` or
  the function for its kind *before* the engine sees it, so both copies are equal;
- rounding is idempotent: ``seconds(seconds(x)) == seconds(x)``, so re-encoding a decoded message
  gives the same bytes.
"""

from __future__ import annotations

#: Times in seconds (sentence spans, frame times, durations): 0.1 ms, far below a frame at 120 fps.
SECONDS_DECIMALS = 4
#: Emotion magnitudes, 0..1.
MAGNITUDE_DECIMALS = 4
#: Morph-target weights, 0..1 (a step of 1e-4 is invisible on an 8-bit display).
WEIGHT_DECIMALS = 4
#: Voice levels in dB re full scale (0.01 dB).
LEVEL_DB_DECIMALS = 2
#: Unit-quaternion components of a pose (1e-4 is about 0.01 degrees of rotation).
QUATERNION_DECIMALS = 4


def seconds(value: float) -> float:
    """A time in seconds as published."""
    return round(float(value), SECONDS_DECIMALS)


def magnitude(value: float) -> float:
    """An emotion magnitude as published."""
    return round(float(value), MAGNITUDE_DECIMALS)


def weight(value: float) -> float:
    """A morph-target weight as published."""
    return round(float(value), WEIGHT_DECIMALS)


def level_db(value: float) -> float:
    """A voice level (dB) as published."""
    return round(float(value), LEVEL_DB_DECIMALS)


def quaternion_component(value: float) -> float:
    """One component of a pose quaternion as published."""
    return round(float(value), QUATERNION_DECIMALS)
